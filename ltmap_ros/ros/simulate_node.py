"""``simulate``: the synthetic world in closed loop over ROS.

Subscribes ``/cmd_vel`` (Twist or TwistStamped), and at the camera rate publishes
``/camera/image_raw`` (sensor_msgs/Image mono8), ``/odom`` (ground truth) and ``/imu``
(orientation, angular velocity), optionally ``/clock`` (the simulated time), and a latched JSON
``~/state``. The stepping lives in :class:`ltmap_ros.synth.closed_loop.ClosedLoopSimulator`.
Parameters: the table :class:`ltmap_ros.node_params.SimulateParameters`
(``config/simulate.yaml``).
"""

from __future__ import annotations

import threading
from typing import Any, Sequence

from geometry_msgs.msg import Twist as TwistMsg
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu
from std_msgs.msg import String

from ltmap_ros.node_params import SimulateParameters
from ltmap_ros.ros.conversions import array_to_image, json_message, time_msg, twist_components
from ltmap_ros.ros.diagnostics import ErrorCounter
from ltmap_ros.ros.parameters import NodeParameters
from ltmap_ros.ros.qos import command_qos, latched_qos, sensor_qos
from ltmap_ros.ros.runner import run_node
from ltmap_ros.synth.closed_loop import ClosedLoopSimulator, SimFrame, start_pose
from ltmap_ros.synth.kinematics import Twist

GRAVITY = 9.80665  # [m/s^2], what an IMU at rest measures along +z


def build_simulator(config: SimulateParameters) -> tuple[ClosedLoopSimulator, Any]:
    """Make the world, camera, renderer and simulator a config describes.

    :param config: the node's config.
    :returns: ``(simulator, world)``.
    :raises ConfigError: for an unusable route or render option.
    :raises CameraModelError: if the camera YAML cannot be loaded.
    """
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World, world_config
    from ltmap_ros.vision.camera import load_camera

    world = World.from_seed(config.seed, world_config(config.world), RouteConfig(
        kind=config.route_kind, length_m=config.route_length_m))
    camera = load_camera(config.camera_path())
    options = RenderOptions(noise_std=config.noise_std, blur_sigma_px=config.blur_sigma_px,
                            brightness_gain=config.brightness_gain, occluders=config.occluders,
                            seed=config.seed)
    renderer = Renderer(world, camera, options)
    pose = start_pose(world.route, config.start, config.start_lateral_offset_m,
                      config.start_yaw_offset, (config.start_x, config.start_y,
                                                config.start_yaw))
    return ClosedLoopSimulator(renderer, pose, config.motion()), world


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
        self._params = NodeParameters(self, SimulateParameters, self._on_parameters)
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
        self.create_timer(config.motion().period, self._on_timer)
        self.get_logger().info(
            f'world seed {config.seed}: {len(self._world.boards)} boards, route '
            f'{self._world.route.length:.1f} m; start {self._sim.pose}')

    # --------------------------------------------------------------------- inputs

    def _on_parameters(self, old: SimulateParameters, new: SimulateParameters,
                       changed: frozenset[str]) -> None:
        with self._lock:   # only the speed limits and the command timeout change ('live')
            self._sim.set_config(new.motion())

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


__all__ = ['SimulateNode', 'build_simulator', 'main']
