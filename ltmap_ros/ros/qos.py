"""QoS profiles of the ltmap_ros nodes: sensor data, commands, latched state."""

from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.params import RELIABILITIES


def reliability_policy(name: str) -> ReliabilityPolicy:
    """Return the rclpy reliability policy called ``name``.

    :param name: ``'best_effort'`` or ``'reliable'``.
    :returns: the matching :class:`ReliabilityPolicy`.
    :raises ConfigError: for any other name.
    """
    if name == 'best_effort':
        return ReliabilityPolicy.BEST_EFFORT
    if name == 'reliable':
        return ReliabilityPolicy.RELIABLE
    raise ConfigError(f'reliability must be one of {RELIABILITIES}, got {name!r}')


def sensor_qos(reliability: str = 'best_effort', depth: int = 5) -> QoSProfile:
    """Return the sensor-data profile (keep last, volatile) with a chosen reliability.

    Best effort suits a live camera (drop rather than queue); reliable suits a replayed bag
    whose every frame must arrive. A reliable subscriber does not match a best-effort publisher.

    :param reliability: ``'best_effort'`` or ``'reliable'``.
    :param depth: history depth [messages], >= 1.
    :returns: a new :class:`QoSProfile`.
    :raises ConfigError: for an unknown reliability or a depth < 1.
    """
    if depth < 1:
        raise ConfigError(f'QoS depth must be >= 1, got {depth}')
    profile = QoSProfile(
        history=qos_profile_sensor_data.history, depth=depth,
        reliability=reliability_policy(reliability),
        durability=qos_profile_sensor_data.durability)
    return profile


def command_qos(depth: int = 10) -> QoSProfile:
    """Return the profile for commands (``/cmd_vel``): reliable, volatile, keep last ``depth``.

    :param depth: history depth [messages], >= 1.
    :returns: a new :class:`QoSProfile`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Return the profile of latched state topics: reliable, transient local, depth 1.

    A subscriber that joins late still receives the last state published.

    :returns: a new :class:`QoSProfile`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
