"""The simulate node and the plain closed-loop simulator it wraps.

Commands move the robot, stale commands stop it, images are the renderer's, bad input is
counted, parameters checked.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

from geometry_msgs.msg import Twist as TwistMsg
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu
from std_msgs.msg import String

from ltmap_ros.bag.messages import image_from_message
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.node_params import SimulateParameters
from ltmap_ros.params import from_mapping, parameter_specs
from ltmap_ros.ros.conversions import make_twist, odometry_yaw, parse_json_message, time_ns
from ltmap_ros.ros.qos import latched_qos, sensor_qos
from ltmap_ros.ros.simulate_node import build_simulator, SimulateNode
from ltmap_ros.synth.closed_loop import ClosedLoopConfig, ClosedLoopSimulator, start_pose
from ltmap_ros.synth.kinematics import Pose, Twist
from ltmap_ros.synth.route import Route
from ros_support import Collector, RosTestContext, wait_for

DEADLINE_S = 30.0
SMALL_CAMERA = """\
model: equirectangular
name: small_test_panorama
width: 180
height: 36
min_elevation_deg: -30.0
max_elevation_deg: 40.0
mount:
  preset: identity
"""


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


@pytest.fixture
def small_camera(tmp_path: Path) -> Path:
    path = tmp_path / 'camera_small.yaml'
    path.write_text(SMALL_CAMERA)
    return path


def node_parameters(camera: Path, **values: Any) -> list[Parameter]:
    """Return parameters for a short route, a small panorama camera, a fast rate, ``values``."""
    base = {'seed': 4, 'route_length_m': 15.0, 'camera_yaml': str(camera), 'rate': 20.0}
    base.update(values)
    return [Parameter(name, value=value) for name, value in base.items()]


def start_simulate(ros: RosTestContext, camera: Path, **values: Any) -> Any:
    return ros.add(SimulateNode(context=ros.context,
                                parameter_overrides=node_parameters(camera, **values)))


# ------------------------------------------------------------------ plain simulator

class _FlatRenderer:
    def __init__(self) -> None:
        self.poses: list[Pose] = []

    def render(self, pose: Pose) -> np.ndarray:
        self.poses.append(pose)
        return np.full((2, 3), len(self.poses), dtype=np.uint8)


def test_simulator_moves_with_fresh_commands_and_stops_when_they_go_stale() -> None:
    renderer = _FlatRenderer()
    sim = ClosedLoopSimulator(renderer, Pose.planar(1.0, 2.0, 0.0),
                              ClosedLoopConfig(rate=10.0, command_timeout=0.25))
    first = sim.step()
    assert first.index == 0 and first.time_s == 0.0 and first.pose.x == 1.0
    assert not first.stale and first.image[0, 0] == 1
    sim.command(Twist.planar(0.5, 0.0))
    xs = [sim.step().pose.x for _ in range(5)]
    # fresh for 0.0, 0.1, 0.2 s of age (timeout 0.25 s), then stopped
    np.testing.assert_allclose(xs, [1.05, 1.10, 1.15, 1.15, 1.15], atol=1e-12)
    assert sim.step().stale and sim.pose.x == pytest.approx(1.15)
    assert sim.command_age() == pytest.approx(0.6)
    assert len(renderer.poses) == 7 and sim.time_s == pytest.approx(0.7)


def test_simulator_clips_to_its_limits_which_can_change_but_not_rate_or_drive() -> None:
    sim = ClosedLoopSimulator(_FlatRenderer(), Pose.planar(0.0, 0.0, 0.0),
                              ClosedLoopConfig(rate=10.0, max_linear_speed=0.2))
    sim.step()
    sim.command(Twist.planar(5.0, 0.0))
    assert sim.step().pose.x == pytest.approx(0.02)
    sim.set_config(ClosedLoopConfig(rate=10.0, max_linear_speed=1.0))
    sim.command(Twist.planar(5.0, 0.0))
    assert sim.step().pose.x == pytest.approx(0.12)
    with pytest.raises(ConfigError, match='rate and drive'):
        sim.set_config(ClosedLoopConfig(rate=5.0))
    with pytest.raises(ConfigError, match='drive'):
        ClosedLoopConfig(drive='tracked')
    with pytest.raises(ConfigError, match='command_timeout'):
        ClosedLoopConfig(command_timeout=0.0)


def test_holonomic_drive_moves_sideways() -> None:
    sim = ClosedLoopSimulator(_FlatRenderer(), Pose.planar(0.0, 0.0, math.pi / 2),
                              ClosedLoopConfig(rate=10.0, drive='holonomic'))
    sim.step()
    sim.command(Twist((0.0, 0.5, 0.0), (0.0, 0.0, 0.0)))  # to the robot's left: world -x
    pose = sim.step().pose
    assert pose.x == pytest.approx(-0.05) and pose.y == pytest.approx(0.0, abs=1e-12)


def test_start_poses_follow_the_route() -> None:
    route = Route([[0.0, 0.0], [10.0, 0.0]])
    start = start_pose(route, 'route_start', lateral_offset_m=1.0)
    assert (start.x, start.y) == pytest.approx((0.0, 1.0)) and start.yaw == pytest.approx(0.0)
    end = start_pose(route, 'route_end', yaw_offset=math.pi / 2)
    assert end.x == pytest.approx(route.length) and end.yaw == pytest.approx(math.pi / 2)
    explicit = start_pose(route, 'explicit', explicit=(3.0, -4.0, 1.0))
    assert (explicit.x, explicit.y, explicit.yaw) == pytest.approx((3.0, -4.0, 1.0))
    with pytest.raises(ConfigError, match='start is'):
        start_pose(route, 'middle')


def test_the_world_parameter_builds_that_world_kind(small_camera: Path) -> None:
    for kind in ('street', 'indoor'):
        config = from_mapping(SimulateParameters, _values(small_camera, world=kind,
                                                          route_length_m=10.0))
        _, world = build_simulator(config)
        assert world.config.kind == kind
        assert ('wall' in world.summary()['boards']) == (kind == 'indoor')
    with pytest.raises(ConfigError, match='world'):
        from_mapping(SimulateParameters, _values(small_camera, world='cave'))


# ------------------------------------------------------------------ the node over DDS

def test_publishes_image_odom_imu_state_that_match_the_renderer(
        ros: RosTestContext, small_camera: Path) -> None:
    probe = ros.node('probe')
    images = Collector(probe, Image, '/camera/image_raw', sensor_qos('best_effort', 10))
    odoms = Collector(probe, Odometry, '/odom', 50)
    imus = Collector(probe, Imu, '/imu', sensor_qos('reliable', 10))
    state = Collector(probe, String, '/simulate/state', latched_qos())
    start_simulate(ros, small_camera, noise_std=0.0, start_lateral_offset_m=0.5)
    assert images.wait(2, DEADLINE_S) and odoms.wait(2, DEADLINE_S) and imus.wait(2,
                                                                                  DEADLINE_S)
    assert state.wait(1, DEADLINE_S)
    image = images.last()
    assert (image.width, image.height, image.encoding) == (180, 36, 'mono8')
    assert image.header.frame_id == 'camera'
    stamp = time_ns(image.header.stamp)
    odom = next((o for o in odoms.messages if time_ns(o.header.stamp) == stamp), None)
    assert odom is not None, 'no /odom with the stamp of the image'
    assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
    config = from_mapping(SimulateParameters, _values(small_camera, noise_std=0.0,
                                                      start_lateral_offset_m=0.5))
    reference, world = build_simulator(config)
    start = reference.pose
    p = odom.pose.pose.position
    assert (p.x, p.y) == pytest.approx((start.x, start.y))  # no command: still at the start
    assert odometry_yaw(odom) == pytest.approx(start.yaw)
    np.testing.assert_array_equal(image_from_message(image), reference.step().image)
    imu = imus.last()
    assert imu.linear_acceleration.z == pytest.approx(9.80665)
    assert parse_json_message(state.last())['state'] == 'running'


def _values(camera: Path, **values: Any) -> dict[str, Any]:
    """Return the node's effective parameter values for ``node_parameters(camera, **values)``."""
    merged = {spec.name: spec.default for spec in parameter_specs(SimulateParameters)}
    merged.update({p.name: p.value for p in node_parameters(camera, **values)})
    return merged


@pytest.mark.parametrize('stamped', [True, False])
def test_commands_drive_the_robot_and_it_stops_after_the_timeout(
        ros: RosTestContext, small_camera: Path, stamped: bool) -> None:
    probe = ros.node('probe')
    odoms = Collector(probe, Odometry, '/odom', 200)
    state = Collector(probe, String, '/simulate/state', latched_qos())
    command_type = TwistStamped if stamped else TwistMsg
    commands = probe.create_publisher(command_type, '/cmd_vel', 10)
    node = start_simulate(ros, small_camera, stamped_cmd_vel=stamped, command_timeout=0.3,
                          start='explicit', start_x=1.0, start_y=2.0, start_yaw_deg=90.0)
    assert wait_for(lambda: commands.get_subscription_count() >= 1, DEADLINE_S)
    assert odoms.wait(1, DEADLINE_S)
    commanded = make_twist((0.8, 0.0, 0.0), (0.0, 0.0, 0.0), stamped=stamped)

    def command_and_check() -> bool:
        commands.publish(commanded)
        return odoms.last().pose.pose.position.y > 2.5

    # keep commanding until the robot has moved half a metre along +y (heading 90 deg)
    assert wait_for(command_and_check, DEADLINE_S)
    moving = odoms.last()
    assert moving.pose.pose.position.x == pytest.approx(1.0, abs=1e-6)
    # no more commands: within the timeout (in simulated time) the robot stops
    stopped = state.wait_until(lambda m: parse_json_message(m)['stale'], DEADLINE_S)
    assert stopped is not None
    stale_frame = parse_json_message(stopped)['frame']
    later = odoms.wait_until(lambda o: o.twist.twist.linear.x == 0.0 and
                             time_ns(o.header.stamp) > time_ns(moving.header.stamp),
                             DEADLINE_S)
    assert later is not None
    age = node.simulator.command_age()
    assert age is not None and age > 0.3
    assert stale_frame >= 1 and node.simulator.commands >= 1


def test_bad_commands_are_counted_and_the_node_carries_on(ros: RosTestContext,
                                                          small_camera: Path) -> None:
    probe = ros.node('probe')
    state = Collector(probe, String, '/simulate/state', latched_qos())
    commands = probe.create_publisher(TwistStamped, '/cmd_vel', 10)
    node = start_simulate(ros, small_camera)
    assert wait_for(lambda: commands.get_subscription_count() >= 1, DEADLINE_S)
    bad = TwistStamped()
    bad.twist.linear.x = math.nan
    commands.publish(bad)
    counted = state.wait_until(lambda m: parse_json_message(m)['bad_commands'] >= 1,
                               DEADLINE_S)
    assert counted is not None and parse_json_message(counted)['commands'] == 0
    frame = parse_json_message(counted)['frame']
    assert state.wait_until(lambda m: parse_json_message(m)['frame'] > frame + 2, DEADLINE_S)
    assert node.simulator.pose.x == pytest.approx(node.world.route.pose_at(0.0).x)


def test_parameters_out_of_range_or_read_only_are_refused(ros: RosTestContext,
                                                          small_camera: Path) -> None:
    node = start_simulate(ros, small_camera)
    for name, value, reason in [('max_linear_speed', 0.0, 'out of range'),
                                ('command_timeout', 1000.0, 'out of range'),
                                ('drive', 'holonomic', 'read-only'),
                                ('seed', 5, 'read-only')]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason, (name, result.reason)
    assert node.simulator.config.max_linear_speed == 1.0
    assert node.set_parameters([Parameter('max_linear_speed', value=0.4)])[0].successful
    assert node.simulator.config.max_linear_speed == 0.4
    assert node.simulator.robot.limits.max_linear_speed == 0.4
    with pytest.raises(ConfigError, match="parameter 'start'"):
        SimulateNode(context=ros.context,
                     parameter_overrides=node_parameters(small_camera, start='middle'))


def test_publish_clock_stamps_everything_with_simulated_time(
        ros: RosTestContext, small_camera: Path) -> None:
    probe = ros.node('probe')
    clock = Collector(probe, Clock, '/clock', 50)
    images = Collector(probe, Image, '/camera/image_raw', sensor_qos('best_effort', 50))
    start_simulate(ros, small_camera, publish_clock=True, rate=20.0)
    assert images.wait(3, DEADLINE_S) and clock.wait(3, DEADLINE_S)
    clock_times = {time_ns(m.clock) for m in clock.messages}
    image_times = [time_ns(m.header.stamp) for m in images.messages]
    assert all(t % 50_000_000 == 0 for t in image_times + sorted(clock_times))  # k / 20 Hz
    assert clock_times & set(image_times)
