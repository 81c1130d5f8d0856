"""``simulate``: the synthetic world in closed loop over ROS.

Subscribes ``/cmd_vel`` (Twist or TwistStamped), and at the camera rate publishes
``/camera/image_raw`` (sensor_msgs/Image mono8), ``/odom`` (ground truth) and ``/imu``
(orientation, angular velocity), optionally ``/clock`` (the simulated time), and a latched JSON
``~/state``. The stepping lives in :class:`ltmap_ros.sim.closed_loop.ClosedLoopSimulator`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
import threading
from typing import Any, Mapping, Sequence

from geometry_msgs.msg import Twist as TwistMsg
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu
from std_msgs.msg import String

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.ros.conversions import array_to_image, json_message, time_msg, twist_components
from ltmap_ros.ros.diagnostics import ErrorCounter
from ltmap_ros.ros.parameters import NodeParameters, ParamSpec
from ltmap_ros.ros.qos import command_qos, latched_qos, sensor_qos
from ltmap_ros.ros.runner import run_node
from ltmap_ros.sim.closed_loop import (ClosedLoopConfig, ClosedLoopSimulator, DRIVES, SimFrame,
                                       START_MODES, start_pose)
from ltmap_ros.sim.kinematics import Twist

_RELIABILITIES = ('best_effort', 'reliable')
_ROUTE_KINDS = ('random', 'straight', 's_curve')
GRAVITY = 9.80665  # [m/s^2], what an IMU at rest measures along +z


def simulate_parameters() -> list[ParamSpec]:
    """Return every parameter of the simulate node (config/simulate.yaml mirrors this table).

    :returns: the parameter specs, in declaration order.
    """
    return [
        ParamSpec('seed', 0, 'World and route seed: the same seed as ltmap make-bag --seed '
                  'gives the same world and route.', minimum=0, maximum=2 ** 31 - 1,
                  read_only=True),
        ParamSpec('route_kind', 'random', 'Route shape.', choices=_ROUTE_KINDS, read_only=True),
        ParamSpec('route_length_m', 100.0, 'Route length [m].', minimum=1.0, maximum=10000.0,
                  read_only=True),
        ParamSpec('camera_yaml', '', "Camera model YAML; empty: the package's "
                  'config/camera_catadioptric.yaml.', read_only=True),
        ParamSpec('start', 'route_start', 'Where the robot starts: the route start or end '
                  '(looking along the route as driven when taught), or start_x/start_y/'
                  'start_yaw_deg.', choices=START_MODES, read_only=True),
        ParamSpec('start_lateral_offset_m', 0.0, 'Start this far left of the route (right if '
                  'negative) [m]; route_start/route_end only.', minimum=-100.0, maximum=100.0,
                  read_only=True),
        ParamSpec('start_yaw_offset_deg', 0.0, 'Added to the route direction at the start '
                  '[deg]; route_start/route_end only.', minimum=-180.0, maximum=180.0,
                  read_only=True),
        ParamSpec('start_x', 0.0, 'Explicit start x in the world frame [m].', read_only=True),
        ParamSpec('start_y', 0.0, 'Explicit start y in the world frame [m].', read_only=True),
        ParamSpec('start_yaw_deg', 0.0, 'Explicit start heading [deg].', minimum=-180.0,
                  maximum=180.0, read_only=True),
        ParamSpec('rate', 10.0, 'Camera rate = simulation rate [Hz]; each frame advances the '
                  'simulated time by 1/rate.', minimum=0.5, maximum=100.0, read_only=True),
        ParamSpec('drive', 'differential', 'Kinematics: differential (linear.x, angular.z) or '
                  'holonomic (full 3D twist).', choices=DRIVES, read_only=True),
        ParamSpec('max_linear_speed', 1.0, 'Commands are clipped to this speed [m/s].',
                  minimum=0.01, maximum=20.0),
        ParamSpec('max_angular_speed', 1.5, 'Commands are clipped to this turn rate [rad/s].',
                  minimum=0.01, maximum=20.0),
        ParamSpec('command_timeout', 0.5, 'The robot stops when the last /cmd_vel is older '
                  'than this, in simulated time [s].', minimum=0.01, maximum=60.0),
        ParamSpec('stamped_cmd_vel', True, 'Subscribe geometry_msgs/TwistStamped (as Jazzy '
                  'Nav2 publishes) instead of geometry_msgs/Twist.', read_only=True),
        ParamSpec('image_reliability', 'best_effort', 'QoS reliability of the image topic: '
                  'best_effort as a live camera, reliable when no frame may be lost.',
                  choices=_RELIABILITIES, read_only=True),
        ParamSpec('publish_clock', False, 'Publish the simulated time on /clock and stamp '
                  'every message with it (nodes then need use_sim_time); else stamps are the '
                  'node clock.', read_only=True),
        ParamSpec('noise_std', 2.0, 'Additive Gaussian pixel noise [grey levels].',
                  minimum=0.0, maximum=100.0, read_only=True),
        ParamSpec('blur_sigma_px', 0.6, 'Gaussian blur of the optics [px]; 0: none.',
                  minimum=0.0, maximum=20.0, read_only=True),
        ParamSpec('brightness_gain', 1.0, 'Multiplies the scene grey levels (lighting '
                  'change).', minimum=0.01, maximum=10.0, read_only=True),
        ParamSpec('occluders', 0, 'Occluding sectors (people next to the robot) drawn at '
                  'random azimuths in every frame [count].', minimum=0, maximum=16,
                  read_only=True),
        ParamSpec('odom_frame', 'odom', 'Frame of /odom poses.', read_only=True),
        ParamSpec('base_frame', 'base_link', 'Robot frame (/odom child frame, /imu frame).',
                  read_only=True),
        ParamSpec('camera_frame', 'camera', 'Frame id of the images.', read_only=True),
    ]


@dataclass(frozen=True)
class SimulateConfig:
    """Everything the simulate node is configured with (see :func:`simulate_parameters`).

    Angles in radians here; the parameters give them in degrees.

    :raises ConfigError: for a value out of its range, naming it.
    """

    seed: int = 0
    route_kind: str = 'random'
    route_length_m: float = 100.0
    camera_yaml: str = ''
    start: str = 'route_start'
    start_lateral_offset_m: float = 0.0
    start_yaw_offset: float = 0.0
    start_x: float = 0.0
    start_y: float = 0.0
    start_yaw: float = 0.0
    motion: ClosedLoopConfig = ClosedLoopConfig()
    stamped_cmd_vel: bool = True
    image_reliability: str = 'best_effort'
    publish_clock: bool = False
    noise_std: float = 2.0
    blur_sigma_px: float = 0.6
    brightness_gain: float = 1.0
    occluders: int = 0
    odom_frame: str = 'odom'
    base_frame: str = 'base_link'
    camera_frame: str = 'camera'

    def __post_init__(self) -> None:
        if self.route_kind not in _ROUTE_KINDS:
            raise ConfigError(f"parameter 'route_kind' is {self.route_kind!r}; allowed: "
                              f'{"|".join(_ROUTE_KINDS)}')
        if self.start not in START_MODES:
            raise ConfigError(f"parameter 'start' is {self.start!r}; allowed: "
                              f'{"|".join(START_MODES)}')
        if self.image_reliability not in _RELIABILITIES:
            raise ConfigError(f"parameter 'image_reliability' is {self.image_reliability!r}; "
                              f'allowed: {"|".join(_RELIABILITIES)}')
        if not (math.isfinite(self.route_length_m) and self.route_length_m > 0):
            raise ConfigError(f"parameter 'route_length_m' is {self.route_length_m}; "
                              'allowed: > 0')
        for name in ('start_x', 'start_y', 'start_lateral_offset_m'):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f'parameter {name!r} must be finite')
        for name in ('odom_frame', 'base_frame', 'camera_frame'):
            if not getattr(self, name):
                raise ConfigError(f'parameter {name!r} must not be empty')

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> SimulateConfig:
        """Build the config from the node's parameters.

        :param values: ``{parameter name: value}``.
        :returns: the config.
        :raises ConfigError: for a value out of its range.
        """
        motion = ClosedLoopConfig(
            rate=values['rate'], drive=values['drive'],
            max_linear_speed=values['max_linear_speed'],
            max_angular_speed=values['max_angular_speed'],
            command_timeout=values['command_timeout'])
        plain = {name: values[name] for name in (
            'seed', 'route_kind', 'route_length_m', 'camera_yaml', 'start',
            'start_lateral_offset_m', 'start_x', 'start_y', 'stamped_cmd_vel',
            'image_reliability', 'publish_clock', 'noise_std', 'blur_sigma_px',
            'brightness_gain', 'occluders', 'odom_frame', 'base_frame', 'camera_frame')}
        return cls(motion=motion, start_yaw_offset=math.radians(values['start_yaw_offset_deg']),
                   start_yaw=math.radians(values['start_yaw_deg']), **plain)

    def camera_path(self) -> Path:
        """Return the camera YAML to load (the package default when none is given)."""
        if self.camera_yaml:
            return Path(self.camera_yaml).expanduser()
        from ltmap_ros.teach import default_camera_yaml
        return default_camera_yaml()


def build_simulator(config: SimulateConfig) -> tuple[ClosedLoopSimulator, Any]:
    """Make the world, camera, renderer and simulator a config describes.

    :param config: the node's config.
    :returns: ``(simulator, world)``.
    :raises ConfigError: for an unusable route or render option.
    :raises CameraModelError: if the camera YAML cannot be loaded.
    """
    from ltmap_ros.sim.render import Renderer, RenderOptions
    from ltmap_ros.sim.route import RouteConfig
    from ltmap_ros.sim.world import World
    from ltmap_ros.vision.camera import load_camera

    world = World.from_seed(config.seed, route_config=RouteConfig(
        kind=config.route_kind, length_m=config.route_length_m))
    camera = load_camera(config.camera_path())
    options = RenderOptions(noise_std=config.noise_std, blur_sigma_px=config.blur_sigma_px,
                            brightness_gain=config.brightness_gain, occluders=config.occluders,
                            seed=config.seed)
    renderer = Renderer(world, camera, options)
    pose = start_pose(world.route, config.start, config.start_lateral_offset_m,
                      config.start_yaw_offset, (config.start_x, config.start_y,
                                                config.start_yaw))
    return ClosedLoopSimulator(renderer, pose, config.motion), world


class SimulateNode(Node):
    """The closed-loop simulator as a node; see the module docstring.

    :param node_name: node name.
    :param kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``).
    :raises ConfigError: for invalid parameters.
    :raises CameraModelError: if the camera YAML cannot be loaded.
    """

    def __init__(self, node_name: str = 'simulate', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            Node.destroy_node(self)
            raise

    def _setup(self) -> None:
        self._params = NodeParameters(self, simulate_parameters(),
                                      SimulateConfig.from_parameters, self._on_parameters)
        config = self._params.config
        self._lock = threading.Lock()
        self._sim, self._world = build_simulator(config)
        self._bad_commands = ErrorCounter(self.get_logger(), 'reading /cmd_vel')
        self._errors = ErrorCounter(self.get_logger(), 'simulating a frame')
        self._image_pub = self.create_publisher(
            Image, '/camera/image_raw', sensor_qos(config.image_reliability))
        self._odom_pub = self.create_publisher(Odometry, '/odom', 10)
        self._imu_pub = self.create_publisher(Imu, '/imu', sensor_qos('reliable', 10))
        self._clock_pub = (self.create_publisher(Clock, '/clock', 10)
                           if config.publish_clock else None)
        self._state_pub = self.create_publisher(String, '~/state', latched_qos())
        command_type = TwistStamped if config.stamped_cmd_vel else TwistMsg
        self.create_subscription(command_type, '/cmd_vel', self._on_command, command_qos())
        self._last_frame: SimFrame | None = None
        self.create_timer(config.motion.period, self._on_timer)
        self.get_logger().info(
            f'world seed {config.seed}: {len(self._world.boards)} boards, route '
            f'{self._world.route.length:.1f} m; start {self._sim.pose}')

    # --------------------------------------------------------------------- inputs

    def _on_parameters(self, old: SimulateConfig, new: SimulateConfig,
                       changed: frozenset[str]) -> None:
        with self._lock:
            self._sim.set_config(new.motion)

    def _on_command(self, msg: TwistMsg | TwistStamped) -> None:
        try:
            linear, angular = twist_components(msg)
            with self._lock:
                self._sim.command(Twist(tuple(linear), tuple(angular)))
        except Exception as error:  # noqa: BLE001 - a bad message must not kill the node
            self._bad_commands.record(error)

    # --------------------------------------------------------------------- output

    def _on_timer(self) -> None:
        try:
            with self._lock:
                frame = self._sim.step()
                age = self._sim.command_age()
            self._publish(frame, age)
        except Exception as error:  # noqa: BLE001 - count it, keep simulating
            if self.context.ok():
                self._errors.record(error)

    def _stamp(self, frame: SimFrame) -> Any:
        if self._params.config.publish_clock:
            return time_msg(int(round(frame.time_s * 1e9)))
        return self.get_clock().now().to_msg()

    def _publish(self, frame: SimFrame, command_age: float | None) -> None:
        config = self._params.config
        stamp = self._stamp(frame)
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp))
        self._image_pub.publish(array_to_image(frame.image, stamp, config.camera_frame,
                                               'mono8'))
        x, y, z, w = (float(v) for v in frame.pose.quaternion)
        px, py, pz = (float(v) for v in frame.pose.position)
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id = config.odom_frame
        odom.child_frame_id = config.base_frame
        position = odom.pose.pose.position
        position.x, position.y, position.z = px, py, pz
        orientation = odom.pose.pose.orientation
        orientation.x, orientation.y, orientation.z, orientation.w = x, y, z, w
        linear, angular = frame.twist.linear, frame.twist.angular
        odom.twist.twist.linear.x, odom.twist.twist.linear.y, odom.twist.twist.linear.z = linear
        (odom.twist.twist.angular.x, odom.twist.twist.angular.y,
         odom.twist.twist.angular.z) = angular
        self._odom_pub.publish(odom)
        imu = Imu()
        imu.header.stamp = stamp
        imu.header.frame_id = config.base_frame
        imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = x, y, z, w
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = angular
        gravity_base = frame.pose.rotation.T @ (0.0, 0.0, GRAVITY)
        (imu.linear_acceleration.x, imu.linear_acceleration.y,
         imu.linear_acceleration.z) = (float(v) for v in gravity_base)
        self._imu_pub.publish(imu)
        self._state_pub.publish(json_message({
            'state': 'running', 'frame': frame.index, 'time_s': frame.time_s,
            'x': px, 'y': py, 'z': pz, 'yaw': frame.pose.yaw, 'stale': frame.stale,
            'command_age_s': command_age, 'commands': self._sim.commands,
            'bad_commands': self._bad_commands.count, 'errors': self._errors.count,
            'seed': config.seed, 'route_length_m': self._world.route.length}))
        self._last_frame = frame

    @property
    def simulator(self) -> ClosedLoopSimulator:
        """The plain simulator this node wraps (for tests and tools in the same process)."""
        return self._sim

    @property
    def world(self) -> Any:
        """The synthetic world being simulated: its route and boards."""
        return self._world


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``simulate``: ``ros2 run ltmap_ros simulate --ros-args -p seed:=3``.

    :param args: command line (default ``sys.argv``).
    :returns: the exit code.
    """
    return run_node(SimulateNode, args)


__all__ = ['SimulateConfig', 'SimulateNode', 'build_simulator', 'main', 'simulate_parameters']
