"""Angles and planar orientations [rad], REP-103 (z up, counter-clockwise positive)."""

from __future__ import annotations

import math

import numpy as np

from ltmap_ros.core.errors import MessageError


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Return ``angle`` [rad] wrapped into [-pi, pi): a float for a scalar, else an array.

    :param angle: an angle [rad], or an array of angles.
    :returns: the wrapped angle(s) [rad].
    """
    wrapped = (np.asarray(angle, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Return the yaw (rotation about z, z-y-x Euler) of a quaternion [rad] in (-pi, pi].

    :param x: quaternion x.
    :param y: quaternion y.
    :param z: quaternion z.
    :param w: quaternion w (scalar part); need not be normalised.
    :returns: yaw [rad].
    :raises MessageError: for a zero or non-finite quaternion.
    """
    norm2 = x * x + y * y + z * z + w * w
    if not math.isfinite(norm2) or norm2 < 1e-12:
        raise MessageError(f'invalid orientation quaternion ({x}, {y}, {z}, {w})')
    return math.atan2(2.0 * (w * z + x * y), norm2 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Return the unit quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about z.

    :param yaw: yaw [rad].
    :returns: (x, y, z, w).
    """
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def yaw_rotation(yaw: float) -> np.ndarray:
    """Return the (3, 3) rotation about +z by ``yaw`` [rad] (REP-103: counter-clockwise).

    :param yaw: yaw [rad].
    :returns: (3, 3) rotation matrix.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
