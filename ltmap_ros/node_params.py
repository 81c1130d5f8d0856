"""Parameter tables of the ``simulate`` and ``replay`` nodes (no ROS).

The same kind of table as :class:`ltmap_ros.teach.TeachParameters` and
:class:`ltmap_ros.repeat.RepeatParameters` (see :mod:`ltmap_ros.params`): the node declares
its rows, ``config/simulate.yaml`` and ``config/replay.yaml`` are generated from them
(``python -m ltmap_ros.param_files``), and each row says when a running node takes a new value.
Angles are in degrees here (``*_deg``) and radians inside the code.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.params import parameter, RELIABILITIES, validate_fields
from ltmap_ros.synth.closed_loop import DRIVES, START_MODES
from ltmap_ros.synth.route import ROUTE_KINDS
from ltmap_ros.synth.world import WORLD_KINDS

SIMULATE_NODE_NAME = 'simulate'
REPLAY_NODE_NAME = 'replay'


@dataclass(frozen=True)
class SimulateParameters:
    """Every parameter of the ``simulate`` node: world, start pose, motion, rendering, frames.

    :raises ConfigError: for a value out of its range or an empty frame name, naming it.
    """

    seed: int = parameter(
        0, 'World and route seed: the same seed as `ltmap make-bag --seed` gives the same '
        'world and route.', low=0, high=2 ** 31 - 1, runtime='never')
    route_kind: str = parameter(
        'random', 'Route shape: random (seeded, smooth, loop-free), straight (along +x) or '
        's_curve.', choices=ROUTE_KINDS, runtime='never')
    route_length_m: float = parameter(
        100.0, 'Route length.', unit='m', low=1.0, high=10000.0, runtime='never')
    world: str = parameter(
        'street', 'World kind: street (boards at every range, a skyline) or indoor (corridors '
        'and halls, walls 1.5-6 m from the route, no skyline); as `ltmap make-bag --world`.',
        choices=WORLD_KINDS, runtime='never')
    camera_yaml: str = parameter(
        '', "Camera model YAML; '' uses the package's config/camera_catadioptric.yaml.",
        runtime='never')
    start: str = parameter(
        'route_start', 'Where the robot starts: route_start or route_end (looking along the '
        'route as it was driven when taught), or explicit (start_x, start_y, start_yaw_deg).',
        choices=START_MODES, runtime='never')
    start_lateral_offset_m: float = parameter(
        0.0, 'Start this far left of the route (right if negative); route_start/route_end '
        'only.', unit='m', low=-100.0, high=100.0, runtime='never')
    start_yaw_offset_deg: float = parameter(
        0.0, 'Added to the route direction at the start; route_start/route_end only.',
        unit='deg', low=-180.0, high=180.0, runtime='never')
    start_x: float = parameter(0.0, 'Explicit start x in the world frame.', unit='m',
                               runtime='never')
    start_y: float = parameter(0.0, 'Explicit start y in the world frame.', unit='m',
                               runtime='never')
    start_yaw_deg: float = parameter(0.0, 'Explicit start heading.', unit='deg', low=-180.0,
                                     high=180.0, runtime='never')
    rate: float = parameter(
        10.0, 'Camera rate = simulation rate; every frame advances the simulated time by '
        '1/rate.', unit='Hz', low=0.5, high=100.0, runtime='never')
    drive: str = parameter(
        'differential', 'Kinematics: differential (uses linear.x and angular.z) or holonomic '
        '(full 3D twist).', choices=DRIVES, runtime='never')
    max_linear_speed: float = parameter(
        1.0, 'Commands are clipped to this speed.', unit='m/s', low=0.01, high=20.0)
    max_angular_speed: float = parameter(
        1.5, 'Commands are clipped to this turn rate.', unit='rad/s', low=0.01, high=20.0)
    command_timeout: float = parameter(
        0.5, 'The robot stops when the last /cmd_vel is older than this, in simulated time.',
        unit='s', low=0.01, high=60.0)
    stamped_cmd_vel: bool = parameter(
        True, "Subscribe geometry_msgs/TwistStamped (as Jazzy's Nav2 publishes) instead of "
        'geometry_msgs/Twist.', runtime='never')
    image_reliability: str = parameter(
        'best_effort', 'QoS reliability of /camera/image_raw: best_effort as a live camera, '
        'reliable when no frame may be lost (a best-effort subscriber matches either).',
        choices=RELIABILITIES, runtime='never')
    publish_clock: bool = parameter(
        False, 'Publish the simulated time on /clock and stamp every message with it (the '
        "other nodes then need use_sim_time: true); otherwise stamps are the node's clock.",
        runtime='never')
    noise_std: float = parameter(
        2.0, 'Additive Gaussian pixel noise.', unit='grey levels', low=0.0, high=100.0,
        runtime='never')
    blur_sigma_px: float = parameter(
        0.6, 'Gaussian blur of the optics; 0.0: none.', unit='px', low=0.0, high=20.0,
        runtime='never')
    brightness_gain: float = parameter(
        1.0, "Multiplies the scene's grey levels (a lighting change).", low=0.01, high=10.0,
        runtime='never')
    occluders: int = parameter(
        0, 'Occluding sectors (people next to the robot) drawn at random azimuths in every '
        'frame.', unit='count', low=0, high=16, runtime='never')
    odom_frame: str = parameter('odom', 'Frame of the /odom poses.', runtime='never')
    base_frame: str = parameter('base_link', 'Robot frame: /odom child frame and /imu frame.',
                                runtime='never')
    camera_frame: str = parameter('camera', 'Frame id of the images.', runtime='never')

    def __post_init__(self) -> None:
        validate_fields(self)
        for name in ('odom_frame', 'base_frame', 'camera_frame'):
            if not getattr(self, name):
                raise ConfigError(f'parameter {name!r} must not be empty')

    def motion(self) -> Any:
        """Return the ``ltmap_ros.synth.closed_loop.ClosedLoopConfig`` of these parameters."""
        from ltmap_ros.synth.closed_loop import ClosedLoopConfig

        return ClosedLoopConfig(rate=self.rate, drive=self.drive,
                                max_linear_speed=self.max_linear_speed,
                                max_angular_speed=self.max_angular_speed,
                                command_timeout=self.command_timeout)

    @property
    def start_yaw_offset(self) -> float:
        """Return ``start_yaw_offset_deg`` [rad]."""
        return math.radians(self.start_yaw_offset_deg)

    @property
    def start_yaw(self) -> float:
        """Return ``start_yaw_deg`` [rad]."""
        return math.radians(self.start_yaw_deg)

    def camera_path(self) -> Path:
        """Return the camera YAML to load (the package default when none is given)."""
        if self.camera_yaml:
            return Path(self.camera_yaml).expanduser()
        from ltmap_ros.param_files import default_camera_yaml
        return default_camera_yaml()


def topic_key(name: str) -> str:
    """Return a topic name with a leading slash (rosbag2 may record ``AAA`` for ``/AAA``)."""
    return name if name.startswith('/') else '/' + name


def _check_topic_name(name: str, where: str) -> None:
    if not name or name.strip() != name or any(ch in name for ch in ' #:\t'):
        raise ConfigError(f'{where}: {name!r} is not a topic name')


def _remap_pair(rule: str) -> tuple[str, str]:
    source, sep, target = rule.partition(':=')
    if not sep:
        raise ConfigError(f"parameter 'remap': {rule!r} is not 'recorded:=published'")
    _check_topic_name(source, "parameter 'remap'")
    _check_topic_name(target, "parameter 'remap'")
    return source, target


@dataclass(frozen=True)
class ReplayParameters:
    """Every parameter of the ``replay`` node: what it plays, how fast, and how.

    :raises ConfigError: for an empty ``bag``, a value out of its range, a malformed topic
        name or remap rule, or a topic renamed twice, saying which and what is allowed.
    """

    bag: str = parameter(
        '', 'Bag to play: a rosbag2 folder (metadata.yaml optional), a single .mcap file, or '
        'a .db3 file. Required (the node refuses to start without it).', runtime='never')
    rate: float = parameter(
        1.0, 'Playback speed factor: 2.0 plays twice as fast as recorded.', low=1e-3,
        high=1000.0)
    loop: bool = parameter(False, 'Start again from start_offset after the last message.')
    topics: tuple[str, ...] = parameter(
        (), 'Recorded topics to play; [] plays every topic. A name missing from the bag is an '
        'error.', runtime='never')
    remap: tuple[str, ...] = parameter(
        (), "Topic renames, each 'recorded:=published', e.g. "
        "['/camera/image_raw:=/image']. (The usual --ros-args -r remappings work as well.)",
        runtime='never')
    start_offset: float = parameter(
        0.0, 'Skip this much of the bag from its start.', unit='s', low=0.0, runtime='never')
    publish_clock: bool = parameter(
        False, 'Publish the bag time on /clock (rosgraph_msgs/Clock) while playing; nodes with '
        "use_sim_time then follow the bag's clock.", runtime='never')
    clock_frequency: float = parameter(
        40.0, 'How often /clock is published.', unit='Hz', low=1.0, high=1000.0,
        runtime='never')
    qos_reliability: str = parameter(
        'reliable', 'Reliability of the played topics: reliable (nothing lost on the way; a '
        'best-effort subscriber still matches) or best_effort (as a live sensor).',
        choices=RELIABILITIES, runtime='never')
    qos_depth: int = parameter(
        10, 'History depth of each played topic; 0 keeps all (nothing is ever dropped by the '
        'publisher: it waits for slow reliable readers).', unit='messages', low=0,
        high=10000, runtime='never')
    latched_topics: tuple[str, ...] = parameter(
        ('/tf_static',), 'Recorded topics published transient-local, so late subscribers '
        'still get them.', runtime='never')
    wait_for_subscribers: int = parameter(
        0, 'Wait until the played topics have at least this many subscriptions in total '
        'before playing; 0 starts at once.', unit='count', low=0, high=1000, runtime='never')
    discovery_timeout: float = parameter(
        5.0, 'Before the first message, wait at most this long for discovery to match the '
        'subscribers that are already running (until every played topic has one and no more '
        'come for a moment), so none of them misses the first messages; 0 starts at once.',
        unit='s', low=0.0, high=600.0, runtime='never')
    start_paused: bool = parameter(False, 'Start paused; call ~/resume to play.',
                                   runtime='never')
    state_period: float = parameter(
        1.0, 'How often ~/state is refreshed while playing; it is also published on every '
        'change of state.', unit='s', low=0.05, high=60.0, runtime='never')

    def __post_init__(self) -> None:
        validate_fields(self)
        if not self.bag:
            raise ConfigError("parameter 'bag' is empty: give a bag folder, .mcap or .db3 file")
        for name in self.topics + self.latched_topics:
            _check_topic_name(name, 'parameter topics/latched_topics')
        sources = [source for source, _ in self.remap_pairs()]
        if len(set(map(topic_key, sources))) != len(sources):
            raise ConfigError(f"parameter 'remap' renames a topic twice: {sources}")

    def remap_pairs(self) -> tuple[tuple[str, str], ...]:
        """Return ``remap`` as ``(recorded, published)`` pairs.

        :raises ConfigError: for a rule that is not ``'recorded:=published'``.
        """
        return tuple(_remap_pair(rule) for rule in self.remap)


__all__ = ['REPLAY_NODE_NAME', 'ReplayParameters', 'SIMULATE_NODE_NAME', 'SimulateParameters',
           'topic_key']
