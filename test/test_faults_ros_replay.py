"""Issue 12, class 7: replay loses the first messages to a subscriber that was there first.

Over real DDS with the installed ``replay``: a subscriber already running gets every recorded
message with the default parameters, and ``~/state`` says how many each topic's subscribers
acknowledged. Before issue 12 the played topics started before discovery had matched the
subscriber (``wait_for_subscribers`` 0): the first messages were lost, and ``~/state`` had no
``acknowledged``.
"""

from __future__ import annotations

from pathlib import Path
import time

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from ltmap_ros.ros.conversions import parse_json_message
from ltmap_ros.ros.qos import latched_qos
from ros_support import Collector, NodeProcess, ros_args, RosTestContext, write_string_bag

DEADLINE_S = 30.0
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def test_a_running_subscriber_gets_the_first_messages_and_state_says_acknowledged(
        tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/first': 10, '/second': 5})
    with RosTestContext() as ros:
        probe = ros.node('first_messages_probe')
        first = Collector(probe, String, '/first', KEEP_ALL)
        second = Collector(probe, String, '/second', KEEP_ALL)
        states = Collector(probe, String, '/replay/state', latched_qos())
        started = time.monotonic()
        with NodeProcess('replay', ros_args(parameters={'bag': str(bag)}), tmp_path) as replay:
            done = states.wait_until(
                lambda m: parse_json_message(m)['state'] == 'finished'
                and parse_json_message(m)['acknowledged'] == {'/first': 10, '/second': 5},
                DEADLINE_S)
            assert done is not None, (states.last(), replay.output())
            assert first.wait(10, DEADLINE_S) and second.wait(5, DEADLINE_S), (
                done.data, len(first), len(second), replay.output())
            assert replay.stop() == 0, replay.output()
        took = time.monotonic() - started
    assert [m.data for m in first.messages] == [f'/first {i}' for i in range(10)]
    assert [m.data for m in second.messages] == [f'/second {i}' for i in range(5)]
    state = parse_json_message(done)
    assert state['acknowledged'] == {'/first': 10, '/second': 5}
    assert state['subscribers'] == {'/first': 1, '/second': 1}
    assert state['unmatched'] == {'/first': 0, '/second': 0}
    assert took < DEADLINE_S


def test_the_wait_for_discovery_is_bounded(tmp_path: Path) -> None:
    # nobody subscribes to /lonely: the replay starts after discovery_timeout, not never
    bag = write_string_bag(tmp_path / 'bag', {'/lonely': 3})
    with RosTestContext() as ros:
        states = Collector(ros.node('lonely_probe'), String, '/replay/state', latched_qos())
        args = ros_args(parameters={'bag': str(bag), 'discovery_timeout': 1.5})
        with NodeProcess('replay', args, tmp_path) as replay:
            playing = states.wait_until(lambda m: parse_json_message(m)['published'] == 3,
                                        DEADLINE_S)
            assert playing is not None, (states.last(), replay.output())
            state = parse_json_message(playing)
            assert replay.stop() == 0
    assert state['acknowledged'] == {'/lonely': 0}      # nobody there to acknowledge
    assert state['subscribers'] == {'/lonely': 0}
    assert state['unmatched'] == {'/lonely': 3}
