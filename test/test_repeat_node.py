"""The repeat node in one process, on a simulated clock, and its installed executable.

The clock is simulated so that no assertion depends on how loaded the machine is. Commands drop
to zero within ``image_timeout`` of the last image, ~/stop and ~/start, parameters refused with
a reason over a real client (old value kept), bad messages counted, and every command finite and
within its limits. The installed ``repeat`` publishes a last zero command on SIGINT and SIGTERM
(over real DDS, to another process) and exits 0.
"""

from __future__ import annotations

import math
from pathlib import Path
import signal
from typing import Any, Iterator

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Twist, TwistStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.cli import main as ltmap
from ltmap_ros.params import parameter_specs
from ltmap_ros.repeat import RepeatConfig, RepeatParameters, VelocityCommand
from ltmap_ros.ros.conversions import parse_json_message, time_msg
from ltmap_ros.ros.parameters import descriptor
from ltmap_ros.ros.qos import command_qos, latched_qos
from ltmap_ros.ros.repeat_node import limited_command, RepeatNode
from ros_support import (Collector, config_file, NodeProcess, RemoteParameters, ros_args,
                         RosTestContext, wait_for)

DEADLINE_S = 30.0
SEED = 4
SMALL = {'orb_n_features': 300, 'orb_edge_threshold': 15, 'orb_patch_size': 15}
IMAGE_TIMEOUT = 0.5
CONTROL_RATE = 20.0


@pytest.fixture(scope='module')
def route(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Return a taught 8 m route and the first frames of its bag (image + odometry per stamp)."""
    folder = tmp_path_factory.mktemp('repeat_node')
    bag = folder / 'bag'
    assert ltmap(['make-bag', '--out', str(bag), '--seed', str(SEED), '--route', 'straight',
                  '--length-m', '8', '--rate', '2.5', '--scale', '0.5', '--frames', '12',
                  '--quiet']) == 0
    route_map = folder / 'route.ltmap'
    assert ltmap(['teach', str(bag), '--out', str(route_map), '--quiet',
                  *[f'-p{name}:={value}' for name, value in SMALL.items()]]) == 0
    images: list[tuple[int, Image]] = []
    odometry: dict[int, Odometry] = {}
    with BagReader(bag) as reader:
        for raw in reader.messages(topics=['/camera/image_raw', '/odom']):
            if raw.topic == '/odom':
                odometry[raw.log_time_ns] = deserialize_message(raw.data, Odometry)
            else:
                images.append((raw.log_time_ns, deserialize_message(raw.data, Image)))
    frames = [(image, odometry[stamp]) for stamp, image in images]   # same-stamp pairs
    return {'map': route_map, 'camera': bag / 'camera.yaml', 'frames': frames}


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


class Robot:
    """The test's side: a simulated clock, the camera and odometry, and what comes back."""

    def __init__(self, ros: RosTestContext, route: dict[str, Any], **values: Any) -> None:
        overrides = {'use_sim_time': True, 'map_path': str(route['map']),
                     'camera_yaml': str(route['camera']), 'image_reliability': 'reliable',
                     'image_timeout': IMAGE_TIMEOUT, 'control_rate': CONTROL_RATE,
                     'start': 0, 'nav_lookahead': 0, **SMALL, **values}
        self.ros = ros
        self.frames = route['frames']
        helper = ros.node('repeat_test_robot')
        self.clock_pub = helper.create_publisher(Clock, '/clock', 10)
        self.node = ros.add(RepeatNode(context=ros.context, parameter_overrides=[
            Parameter(name, value=value) for name, value in overrides.items()]))
        self.image_pub = helper.create_publisher(Image, '/camera/image_raw', 10)
        self.odom_pub = helper.create_publisher(Odometry, '/odom', 10)
        stamped = overrides.get('stamped_cmd_vel', True)
        self.commands = Collector(helper, TwistStamped if stamped else Twist, '/cmd_vel',
                                  command_qos(100))
        self.states = Collector(helper, String, '/repeat/state', latched_qos())
        self.helper = helper
        assert wait_for(lambda: all(p.get_subscription_count() for p in (
            self.clock_pub, self.image_pub, self.odom_pub)), DEADLINE_S)
        self.sent = 0
        self.image_stamps: set[int] = set()    # header stamps of the images sent [ns]

    def set_clock(self, seconds: float) -> None:
        self.clock_pub.publish(Clock(clock=time_msg(int(round(seconds * 1e9)))))

    def state(self) -> dict[str, Any]:
        return parse_json_message(self.states.last())

    def send_frame(self, index: int, clock_s: float) -> dict[str, Any]:
        """Set the clock, publish frame ``index`` (odometry first) and wait until it is used."""
        image, odom = self.frames[index]
        self.set_clock(clock_s)
        # the node must see the new time before the image arrives
        assert wait_for(lambda: abs(self.node.get_clock().now().nanoseconds * 1e-9 - clock_s)
                        < 1e-6, DEADLINE_S)
        self.odom_pub.publish(odom)
        self.image_pub.publish(image)
        self.sent += 1
        self.image_stamps.add(stamp_ns(image))
        used = self.states.wait_until(
            lambda m: parse_json_message(m)['images'] >= self.sent and
            parse_json_message(m)['last_image_time'] == pytest.approx(clock_s), DEADLINE_S)
        assert used is not None, self.states.last()
        return parse_json_message(used)

    def command_at(self, clock_s: float) -> TwistStamped:
        """Advance the clock to ``clock_s`` and return the command the timer publishes then.

        The timer's commands carry the node clock; the answers to images carry their stamps.
        """
        self.set_clock(clock_s)
        wanted = int(round(clock_s * 1e9))
        command = self.commands.wait_until(
            lambda c: stamp_ns(c) >= wanted and stamp_ns(c) not in self.image_stamps,
            DEADLINE_S)
        assert command is not None, (clock_s, self.state())
        return command

    def call(self, service: str) -> Trigger.Response:
        client = self.helper.create_client(Trigger, f'/repeat/{service}')
        assert client.wait_for_service(timeout_sec=DEADLINE_S)
        future = client.call_async(Trigger.Request())
        assert self.ros.wait_for_future(future, DEADLINE_S)
        return future.result()


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 10 ** 9 + int(msg.header.stamp.nanosec)


def is_zero(command: TwistStamped) -> bool:
    t = command.twist
    return all(v == 0.0 for v in (t.linear.x, t.linear.y, t.linear.z, t.angular.x,
                                  t.angular.y, t.angular.z))


def test_stopping_the_images_gives_a_zero_command_within_image_timeout(
        route: dict[str, Any], ros: RosTestContext) -> None:
    robot = Robot(ros, route)
    clock = 100.0
    state = {}
    for index in range(4):
        state = robot.send_frame(index, clock)
        clock += 0.4
    assert state['state'] == 'following', state
    last_image = state['last_image_time']
    driving = robot.command_at(last_image + 0.6 * IMAGE_TIMEOUT)
    assert not is_zero(driving), 'the robot should still be driven before the timeout'
    assert driving.twist.linear.x > 0.0
    stopped = robot.command_at(last_image + IMAGE_TIMEOUT + 0.5 / CONTROL_RATE)
    assert is_zero(stopped)
    assert robot.states.wait_until(lambda m: parse_json_message(m)['stale'], DEADLINE_S)
    assert robot.state()['state'] == 'following'     # still on the route: only waiting
    # images again: commands again
    state = robot.send_frame(4, clock + 1.0)
    assert not is_zero(robot.command_at(clock + 1.0 + 0.2 * IMAGE_TIMEOUT))

    # ~/stop: zero at once and the state says so; ~/start: following the route again
    response = robot.call('stop')
    assert response.success
    assert robot.states.wait_until(lambda m: parse_json_message(m)['state'] == 'stopped',
                                   DEADLINE_S)
    assert is_zero(robot.commands.last())
    robot.send_frame(5, clock + 1.4)
    assert is_zero(robot.command_at(clock + 1.45))
    assert robot.state()['state'] == 'stopped'
    response = robot.call('start')
    assert response.success and 'started' in response.message
    state = robot.send_frame(6, clock + 1.8)
    assert state['state'] in ('localising', 'following') and state['running']
    for command in robot.commands.messages:
        assert math.hypot(command.twist.linear.x, command.twist.linear.y) <= 0.5 + 1e-9
        assert abs(command.twist.angular.z) <= 1.0 + 1e-9


def test_each_image_is_answered_at_once_by_a_command_carrying_its_stamp(
        route: dict[str, Any], ros: RosTestContext) -> None:
    robot = Robot(ros, route)
    clock = 100.0
    for index in range(4):
        # the clock stands still while the image is processed: the timer cannot publish then
        state = robot.send_frame(index, clock)
        image_stamp = stamp_ns(robot.frames[index][0])
        answer = robot.commands.wait_until(lambda c: stamp_ns(c) == image_stamp, DEADLINE_S)
        assert answer is not None, (index, state, robot.commands.messages[-3:])
        assert [stamp_ns(c) for c in robot.commands.messages].count(image_stamp) == 1
        assert answer.header.frame_id == 'base_link'
        expected = limited_command(robot.node.controller.command_at(clock),
                                   robot.node.controller.config)
        t = answer.twist
        assert (t.linear.x, t.linear.y, t.linear.z) == tuple(expected.linear)
        assert (t.angular.x, t.angular.y, t.angular.z) == tuple(expected.angular)
        if index >= 1:
            # driven forwards; the images are the taught ones, so the robot sits on its
            # viewframes, where the epipolar direction's sign is noise (on the format 2 map it
            # turned frame 1 round in place): the steering keeps the secant vector's sign
            assert state['state'] == 'following' and t.linear.x > 0.0, (state, t)
        # ~/state: the images processed, and (node clock) the wait from the stamp to the
        # start of processing; the clock stood still while processing
        assert state['processed'] == index + 1
        assert state['image_times']['processing_p99_ms'] == 0.0
        if index == 0:
            assert state['image_times']['wait_p50_ms'] == pytest.approx(
                1e3 * clock - 1e-6 * image_stamp)
        clock += 0.4
    # the timer's commands carry the node clock, never an image's stamp
    timer = robot.command_at(clock)
    assert stamp_ns(timer) >= int(round(clock * 1e9))
    assert len({stamp_ns(c) for c in robot.commands.messages} & robot.image_stamps) == 4
    # stopped: an image gets no answer (only the zeros of the timer for image_timeout)
    assert robot.call('stop').success
    robot.send_frame(4, clock + 0.1)
    robot.command_at(clock + 0.15)
    assert stamp_ns(robot.frames[4][0]) not in {stamp_ns(c) for c in robot.commands.messages}


def test_parameters_out_of_range_are_refused_with_a_reason_and_the_old_value_kept(
        route: dict[str, Any], ros: RosTestContext) -> None:
    robot = Robot(ros, route)
    remote = RemoteParameters(ros, 'repeat', DEADLINE_S)
    set_remote, get_remote = remote.assign, remote.value

    refusals = [('max_linear_speed', 50.0, 'out of range'),
                ('image_timeout', 0.0, 'out of range'),
                ('direction', 'sideways', 'forward|reverse'),
                ('nav_goal_threshold', 0.01, 'arrival_threshold'),
                ('drive', 'holonomic', 'read-only'),
                ('map_path', '/elsewhere.ltmap', 'read-only')]
    for name, value, words in refusals:
        before = get_remote(name)
        result = set_remote(name, value)
        assert not result.successful, name
        assert words in result.reason, (name, result.reason)
        assert get_remote(name) == before, name
    assert robot.node.controller.config.max_linear_speed == 0.5
    # a good value is taken at once, without starting the route again
    controller = robot.node.controller
    assert set_remote('max_linear_speed', 0.3).successful
    assert get_remote('max_linear_speed') == pytest.approx(0.3)
    assert robot.node.controller is controller
    assert controller.config.max_linear_speed == pytest.approx(0.3)
    # direction needs a new route plan: reverse now heads for the first viewframe
    assert set_remote('direction', 'reverse').successful
    assert robot.node.controller.reverse and robot.node.controller.running
    assert robot.call('start').success
    assert robot.node.controller.state['goal'] == 0


def test_bad_messages_are_counted_and_the_node_goes_on(route: dict[str, Any],
                                                       ros: RosTestContext) -> None:
    robot = Robot(ros, route)
    broken = Image(height=8, width=8, encoding='mono8', step=8)
    broken.data = bytes(10)
    broken.header.stamp = TimeMsg(sec=5)
    robot.image_pub.publish(broken)
    bad_odom = Odometry()
    bad_odom.header.stamp = TimeMsg(sec=6)
    bad_odom.pose.pose.orientation.w = 0.0      # an all-zero quaternion: no yaw
    robot.odom_pub.publish(bad_odom)
    assert wait_for(lambda: robot.node.summary()['bad_images'] == 1 and
                    robot.node.summary()['bad_compass'] == 1, DEADLINE_S), robot.node.summary()
    state = robot.send_frame(0, 50.0)
    assert state['images'] == 1 and state['errors'] == 0
    assert state['state'] == 'following'


def test_holonomic_drive_with_plain_twist_commands(route: dict[str, Any],
                                                   ros: RosTestContext) -> None:
    robot = Robot(ros, route, drive='holonomic', stamped_cmd_vel=False, max_linear_speed=0.4)
    state = {}
    for index in range(3):
        state = robot.send_frame(index, 10.0 + 0.4 * index)
    assert state['state'] == 'following', state
    assert robot.commands.wait_until(lambda c: c.linear.x != 0.0 or c.linear.y != 0.0,
                                     DEADLINE_S) is not None
    commands = robot.commands.messages
    assert all(isinstance(c, Twist) for c in commands)
    moving = [c for c in commands if c.linear.x or c.linear.y]
    assert all(c.angular.z == 0.0 and c.linear.z == 0.0 for c in commands)   # planar
    # along the homing direction at the speed limit (half of it on the final approach)
    speeds = {round(math.hypot(c.linear.x, c.linear.y), 9) for c in moving}
    assert speeds <= {0.4, 0.2}, speeds


class CountingRepeatNode(RepeatNode):
    """A repeat node that counts the states it publishes."""

    states_published = 0

    def _publish_state(self) -> None:
        self.states_published += 1
        super()._publish_state()


def test_the_first_state_comes_from_the_spinning_node(route: dict[str, Any],
                                                      ros: RosTestContext) -> None:
    # the process test below signals once the first state has arrived; published by the
    # constructor, a signal right after it could interrupt the construction and no zero
    # command would follow
    node = CountingRepeatNode(context=ros.context, parameter_overrides=[
        Parameter('map_path', value=str(route['map'])),
        Parameter('camera_yaml', value=str(route['camera'])), Parameter('autostart', value=False)])
    assert node.states_published == 0
    states = Collector(ros.node('repeat_state_probe'), String, '/repeat/state', latched_qos())
    ros.add(node)
    assert states.wait(1, DEADLINE_S)
    assert parse_json_message(states.last())['state'] == 'idle'
    assert node.states_published >= 1


@pytest.mark.parametrize('signum, stamped', [(signal.SIGINT, True), (signal.SIGTERM, False)],
                         ids=['sigint-twist-stamped', 'sigterm-twist'])
def test_a_signal_to_the_repeat_process_publishes_a_last_zero_command(
        route: dict[str, Any], ros: RosTestContext, tmp_path: Path, signum: int,
        stamped: bool) -> None:
    # not started: the node publishes no command before the signal, so what arrives after
    # it is the shutdown's
    args = ros_args(config_file('repeat.yaml'), {
        'map_path': str(route['map']), 'camera_yaml': str(route['camera']), 'autostart': False,
        'stamped_cmd_vel': stamped, **SMALL})
    helper = ros.node('repeat_signal_probe')
    # /cmd_vel before the state: once the latched state has come, the node has matched both
    commands = Collector(helper, TwistStamped if stamped else Twist, '/cmd_vel', command_qos())
    states = Collector(helper, String, '/repeat/state', latched_qos())
    with NodeProcess('repeat', args, tmp_path) as child:
        assert states.wait(1, DEADLINE_S), child.output()
        assert wait_for(lambda: commands.subscription.get_publisher_count() == 1, DEADLINE_S)
        state = parse_json_message(states.last())
        assert state['state'] == 'idle' and not state['running'], state
        assert len(commands) == 0, commands.messages
        child.process.send_signal(signum)
        code = child.process.wait(timeout=DEADLINE_S)
    output = child.output()
    assert code == 0, f'exit code {code}; output:\n{output}'
    assert 'Traceback' not in output, output
    assert commands.wait(1, DEADLINE_S), f'no command after the signal; output:\n{output}'
    assert len(commands) == 1, commands.messages
    last = commands.last()
    assert isinstance(last, TwistStamped if stamped else Twist)
    twist = last.twist if stamped else last
    assert all(v == 0.0 for v in (twist.linear.x, twist.linear.y, twist.linear.z,
                                  twist.angular.x, twist.angular.y, twist.angular.z)), last
    if stamped:
        assert last.header.frame_id == 'base_link' and last.header.stamp.sec > 0, last.header


def test_node_parameters_are_the_repeat_table() -> None:
    by_name = {spec.name: spec for spec in parameter_specs(RepeatParameters)}
    speed = descriptor(by_name['max_linear_speed'])
    assert speed.floating_point_range[0].to_value == 10.0 and 'm/s' in speed.description
    assert descriptor(by_name['drive']).read_only
    assert not descriptor(by_name['direction']).read_only
    assert 'forward' in descriptor(by_name['direction']).additional_constraints
    # what the running controller takes over without starting the route again
    assert {name for name, spec in by_name.items() if spec.runtime == 'live'} == {
        'max_linear_speed', 'max_angular_speed', 'heading_gain', 'turn_in_place_angle_deg',
        'allow_backwards', 'approach_speed_fraction', 'homing_smoothing', 'image_timeout',
        'autostart', 'epipolar_homing', 'epipolar_max_conditioning', 'epipolar_fallback',
        'epipolar_max_secant_deg', 'epipolar_steady_deg'}
    assert by_name['nav_max_hamming'].runtime == by_name['direction'].runtime == 'restart'


components = st.floats(-1e6, 1e6)


@settings(max_examples=200, deadline=None)
@given(st.lists(components, min_size=6, max_size=6),
       st.floats(0.001, 10.0), st.floats(0.001, 10.0))
def test_a_published_command_is_never_nan_nor_over_its_limits(values: list[float],
                                                              speed: float,
                                                              turn: float) -> None:
    config = RepeatConfig(max_linear_speed=speed, max_angular_speed=turn)
    command = VelocityCommand(linear=np.array(values[:3]), angular=np.array(values[3:]))
    limited = limited_command(command, config)
    assert np.all(np.isfinite(limited.linear)) and np.all(np.isfinite(limited.angular))
    assert np.linalg.norm(limited.linear) <= speed * (1 + 1e-9)
    assert np.linalg.norm(limited.angular) <= turn * (1 + 1e-9)
    if np.linalg.norm(command.linear) <= speed:
        np.testing.assert_array_equal(limited.linear, command.linear)
