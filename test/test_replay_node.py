"""The replay node, on our own small bags and on the real ones in ../shared.

Recorded bytes on the wire, timing, selection, remap, loop, clock, state, parameters refused
with a reason.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.bag.reader import BagReader, TopicInfo
from ltmap_ros.core.errors import BagError, ConfigError
from ltmap_ros.node_params import ReplayParameters
from ltmap_ros.params import from_mapping
from ltmap_ros.ros.conversions import image_to_gray, parse_json_message, time_ns
from ltmap_ros.ros.qos import latched_qos
from ltmap_ros.ros.replay_node import message_class, plan_topics, PlaybackClock, ReplayNode
from ros_support import Collector, RosTestContext, wait_for, write_string_bag

DEADLINE_S = 30.0
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


def start_replay(ros: RosTestContext, **parameters: Any) -> Any:
    """Start a replay node in ``ros`` with the given parameter overrides."""
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return ros.add(ReplayNode(context=ros.context, parameter_overrides=overrides))


def states(ros: RosTestContext, name: str = 'replay') -> Collector:
    return Collector(ros.node(f'{name}_state_probe'), String, f'/{name}/state', latched_qos())


def wait_state(collector: Collector, wanted: str, timeout_s: float = DEADLINE_S) -> dict:
    msg = collector.wait_until(lambda m: parse_json_message(m)['state'] == wanted, timeout_s)
    assert msg is not None, f'state never became {wanted!r}; last: ' + (
        collector.last().data if collector.last() else 'none')
    return parse_json_message(msg)


# ------------------------------------------------------------------ plain parts (no DDS)

def test_config_refuses_out_of_range_values_with_a_reason() -> None:
    with pytest.raises(ConfigError, match="'bag' is empty"):
        ReplayParameters(bag='')
    with pytest.raises(ConfigError, match="'rate' is 0.0"):
        ReplayParameters(bag='b', rate=0.0)
    with pytest.raises(ConfigError, match='start_offset'):
        ReplayParameters(bag='b', start_offset=-1.0)
    with pytest.raises(ConfigError, match='qos_reliability'):
        ReplayParameters(bag='b', qos_reliability='sometimes')
    with pytest.raises(ConfigError, match="not 'recorded:=published'"):
        ReplayParameters(bag='b', remap=('/a=/b',))
    with pytest.raises(ConfigError, match='renames a topic twice'):
        ReplayParameters(bag='b', remap=('/a:=/b', 'a:=/c'))
    config = from_mapping(ReplayParameters, {'bag': 'b', 'remap': ['/a:=/b'], 'topics': ['/a']})
    assert config.remap_pairs() == (('/a', '/b'),) and config.topics == ('/a',)
    with pytest.raises(ConfigError, match='list of strings'):
        from_mapping(ReplayParameters, {'bag': 'b', 'topics': '/a'})


def test_plan_skips_unknown_types_and_renames() -> None:
    topics = {name: TopicInfo(name, kind, 1, 'cdr') for name, kind in [
        ('/a', 'std_msgs/msg/String'), ('b', 'std_msgs/msg/String'),
        ('/c', 'no_such_pkg/msg/Thing')]}
    plan = plan_topics(topics, ReplayParameters(bag='x', remap=('/b:=/renamed',)))
    assert sorted(plan.topics) == ['/a', 'b']
    assert plan.topics['b'].published == '/renamed'
    assert plan.skipped == {'/c': 'type no_such_pkg/msg/Thing is not installed'}
    with pytest.raises(ConfigError, match=r"\['/nope'\] are not in the bag"):
        plan_topics(topics, ReplayParameters(bag='x', topics=('/a', '/nope')))
    with pytest.raises(ConfigError, match='would both be published'):
        plan_topics(topics, ReplayParameters(bag='x', remap=('/a:=/b',)))


def test_message_class_resolves_installed_types_only() -> None:
    assert message_class('std_msgs/msg/String') is String
    assert message_class('std_msgs/String') is String
    assert message_class('std_msgs/msg/NoSuchType') is None
    assert message_class('std_srvs/srv/Trigger') is None
    assert message_class('not a type') is None


def test_playback_clock_pauses_and_changes_rate_without_jumps() -> None:
    clock = PlaybackClock(2.0)
    clock.start(wall_ns=1_000, bag_ns=50_000)
    assert clock.bag_time(1_500) == 51_000
    assert clock.wall_time(52_000) == pytest.approx(2_000)
    clock.pause(2_000)
    assert clock.bag_time(9_000) == 52_000 and math.isinf(clock.wall_time(52_001))
    clock.resume(10_000)
    assert clock.bag_time(10_000) == 52_000 and clock.bag_time(10_500) == 53_000
    clock.set_rate(0.5, 10_500)
    assert clock.bag_time(10_500) == 53_000 and clock.bag_time(12_500) == 54_000


# ------------------------------------------------------------------ the node over DDS

def test_replays_recorded_bytes_unchanged_with_renames(ros: RosTestContext,
                                                       tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/a': 30, 'b': 20})
    probe = ros.node('probe')
    raw_a = Collector(probe, String, '/a', KEEP_ALL, raw=True)
    renamed = Collector(probe, String, '/renamed', KEEP_ALL)
    state = states(ros)
    start_replay(ros, bag=str(bag), rate=20.0, remap=['b:=/renamed'], qos_depth=0,
                 wait_for_subscribers=2)
    final = wait_state(state, 'finished')
    assert final['topics'] == {'/a': 30, '/renamed': 20} and final['published'] == 50
    assert raw_a.wait(30, DEADLINE_S) and renamed.wait(20, DEADLINE_S)
    with BagReader(bag) as reader:
        recorded = [m.data for m in reader.messages(['/a'])]
    assert raw_a.messages == recorded  # byte for byte: no re-serialisation
    assert [m.data for m in renamed.messages] == [f'b {i}' for i in range(20)]


def test_malformed_messages_are_skipped_and_counted_not_republished(
        ros: RosTestContext, tmp_path: Path) -> None:
    from ltmap_ros.bag.messages import typestore
    from ltmap_ros.bag.writer import BagWriter

    string = typestore().types['std_msgs/msg/String']
    bag = tmp_path / 'bag'
    broken = {3, 7}   # CDR whose string length claims far more bytes than there are
    with BagWriter(bag) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        for i in range(10):
            data = (b'\x00\x01\x00\x00\xff\xff\x00\x00ab' if i in broken
                    else string(data=f'/a {i}'))
            writer.write('/a', 1_000_000_000 + i * 10_000_000, data)
    probe = ros.node('probe')
    received = Collector(probe, String, '/a', KEEP_ALL)
    state = states(ros)
    start_replay(ros, bag=str(bag), rate=20.0, qos_depth=0, wait_for_subscribers=1)
    final = wait_state(state, 'finished')
    assert final['malformed'] == {'/a': 2} and final['published'] == 8
    assert received.wait(8, DEADLINE_S)
    expected = [f'/a {i}' for i in range(10) if i not in broken]
    assert [m.data for m in received.messages] == expected


def test_replays_full_size_images_and_compressed_images_intact(
        ros: RosTestContext, tmp_path: Path, rng: np.random.Generator) -> None:
    from ltmap_ros.bag.messages import compressed_image_message, image_message
    from ltmap_ros.bag.writer import BagWriter

    frames = [rng.integers(0, 256, size=(640, 640), dtype=np.uint8) for _ in range(4)]
    with BagWriter(tmp_path / 'images') as writer:
        writer.add_topic('/camera/image_raw', 'sensor_msgs/msg/Image')
        writer.add_topic('/camera/image_raw/compressed', 'sensor_msgs/msg/CompressedImage')
        for i, frame in enumerate(frames):
            stamp = 1_000_000_000 + i * 100_000_000
            writer.write('/camera/image_raw', stamp, image_message(frame, stamp))
            writer.write('/camera/image_raw/compressed', stamp,
                         compressed_image_message(frame, stamp, fmt='png'))
    probe = ros.node('probe')
    raw = Collector(probe, Image, '/camera/image_raw', KEEP_ALL)
    compressed = Collector(probe, CompressedImage, '/camera/image_raw/compressed', KEEP_ALL)
    state = states(ros)
    start_replay(ros, bag=str(tmp_path / 'images'), rate=10.0, qos_depth=0,
                 wait_for_subscribers=2)
    assert wait_state(state, 'finished')['published'] == 8
    assert raw.wait(4, DEADLINE_S) and compressed.wait(4, DEADLINE_S)
    for frame, image, packed in zip(frames, raw.messages, compressed.messages):
        np.testing.assert_array_equal(image_to_gray(image), frame)
        np.testing.assert_array_equal(image_to_gray(packed), frame)


def test_replays_amcl_pose_of_the_nav2_bag_completely(ros: RosTestContext,
                                                      shared_data: Path) -> None:
    bag = shared_data / 'bags' / 'nav2_turtlebot'
    probe = ros.node('probe')
    poses = Collector(probe, PoseWithCovarianceStamped, '/amcl_pose', KEEP_ALL)
    state = states(ros)
    start_replay(ros, bag=str(bag), rate=50.0, topics=['/amcl_pose'],
                 qos_reliability='reliable', wait_for_subscribers=1)
    final = wait_state(state, 'finished')
    assert final['published'] == 135 and final['topics'] == {'/amcl_pose': 135}
    assert poses.wait(135, DEADLINE_S), f'{len(poses)} of 135 arrived'
    stamps = [time_ns(m.header.stamp) for m in poses.messages]
    assert stamps == sorted(stamps)  # played in recorded order


def test_split_bag_plays_every_file_and_relative_topic_names(ros: RosTestContext,
                                                             shared_data: Path) -> None:
    bag = shared_data / 'bags' / 'split_bag'
    with BagReader(bag) as reader:
        counts = {name: info.count for name, info in reader.topics.items()}
    probe = ros.node('probe')
    collectors = {name: Collector(probe, String, '/' + name.lstrip('/'), KEEP_ALL)
                  for name in counts}
    state = states(ros)
    start_replay(ros, bag=str(bag), qos_depth=0, wait_for_subscribers=len(counts))
    final = wait_state(state, 'finished')
    assert final['published'] == sum(counts.values())
    assert wait_for(lambda: all(len(collectors[n]) == c for n, c in counts.items()),
                    DEADLINE_S), {n: len(c) for n, c in collectors.items()}


def test_unknown_types_are_skipped_not_fatal(ros: RosTestContext, shared_data: Path) -> None:
    state = states(ros)
    start_replay(ros, bag=str(shared_data / 'bags' / 'cdr_test'))
    final = wait_state(state, 'finished')
    assert final['published'] == 0
    assert set(final['skipped']) == {'/test_topic', '/array_topic'}


def test_many_types_bag_with_broken_images_plays_what_is_installed(
        ros: RosTestContext, shared_data: Path) -> None:
    bag = shared_data / 'bags' / 'many_types_dummy_images'
    with BagReader(bag) as reader:
        playable = {n: i.count for n, i in reader.topics.items() if message_class(i.type)}
        recorded = [m.data for m in reader.messages(['/test/sensor_msgs/image'])]
    probe = ros.node('probe')
    images = Collector(probe, Image, '/test/sensor_msgs/image', KEEP_ALL, raw=True)
    state = states(ros)
    start_replay(ros, bag=str(bag), rate=100.0, qos_depth=0, wait_for_subscribers=1)
    final = wait_state(state, 'finished')
    assert final['published'] == sum(playable.values()) and final['errors'] == 0
    assert len(final['topics']) == len(playable) and len(playable) > 80
    assert images.wait(len(recorded), DEADLINE_S)
    assert images.messages == recorded  # the 30-byte 'rgb8 640x480' image, bytes as recorded


def test_start_offset_loop_and_runtime_loop_switch(ros: RosTestContext, tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/a': 10}, period_ns=100_000_000)
    probe = ros.node('probe')
    got = Collector(probe, String, '/a', KEEP_ALL)
    state = states(ros)
    node = start_replay(ros, bag=str(bag), rate=10.0, start_offset=0.65, loop=True,
                        qos_depth=0, wait_for_subscribers=1)
    # offset 0.65 s skips messages 0..6 (at 0.0 .. 0.6 s): each pass plays 7, 8, 9
    assert state.wait_until(lambda m: parse_json_message(m)['loops'] >= 2, DEADLINE_S)
    result = node.set_parameters([Parameter('loop', value=False)])[0]
    assert result.successful, result.reason
    final = wait_state(state, 'finished')
    assert got.wait(final['published'], DEADLINE_S)
    data = [m.data for m in got.messages]
    assert final['published'] == 3 * (final['loops'] + 1)
    assert data == ['/a 7', '/a 8', '/a 9'] * (final['loops'] + 1)


def test_out_of_range_and_read_only_parameters_are_refused(ros: RosTestContext,
                                                           tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/a': 5})
    node = start_replay(ros, bag=str(bag), start_paused=True)
    for name, value, reason in [('rate', 0.0, 'out of range'),
                                ('rate', 5000.0, 'out of range'),
                                ('bag', '/elsewhere', 'read-only'),
                                ('rate', 'fast', 'Wrong parameter type')]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason, (name, value, result)
    assert node.get_parameter('rate').value == 1.0
    assert node.get_parameter('bag').value == str(bag)
    result = node.set_parameters([Parameter('rate', value=3.0)])[0]
    assert result.successful and node.state()['rate'] == 3.0


def test_start_paused_then_resume_service(ros: RosTestContext, tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/a': 5})
    probe = ros.node('probe')
    got = Collector(probe, String, '/a', KEEP_ALL)
    state = states(ros)
    node = start_replay(ros, bag=str(bag), start_paused=True, rate=10.0)
    assert wait_state(state, 'paused')['published'] == 0
    assert wait_for(lambda: node._outputs['/a'].get_subscription_count() >= 1, DEADLINE_S)
    client = probe.create_client(Trigger, '/replay/resume')
    assert client.wait_for_service(timeout_sec=DEADLINE_S)
    future = client.call_async(Trigger.Request())
    assert ros.wait_for_future(future, DEADLINE_S) and future.result().success
    assert wait_state(state, 'finished')['published'] == 5
    assert got.wait(5, DEADLINE_S)
    again = client.call_async(Trigger.Request())
    assert ros.wait_for_future(again, DEADLINE_S)
    assert not again.result().success and 'finished' in again.result().message


def test_publishes_the_bag_time_on_clock(ros: RosTestContext, tmp_path: Path) -> None:
    start_ns = 5_000_000_000
    bag = write_string_bag(tmp_path / 'bag', {'/a': 20}, period_ns=50_000_000,
                           start_ns=start_ns)
    probe = ros.node('probe')
    clock = Collector(probe, Clock, '/clock', 100)
    state = states(ros)
    start_replay(ros, bag=str(bag), publish_clock=True, clock_frequency=100.0,
                 wait_for_subscribers=0, start_paused=True)
    assert wait_for(lambda: probe.count_publishers('/clock') >= 1, DEADLINE_S)
    wait_state(state, 'paused')
    resume = probe.create_client(Trigger, '/replay/resume')
    assert resume.wait_for_service(timeout_sec=DEADLINE_S)
    assert ros.wait_for_future(resume.call_async(Trigger.Request()), DEADLINE_S)
    wait_state(state, 'finished')
    assert clock.wait(3, DEADLINE_S)
    times = [time_ns(m.clock) for m in clock.messages]
    assert times == sorted(times)
    assert start_ns <= times[0] and times[-1] <= start_ns + 19 * 50_000_000


def test_missing_bag_and_missing_topic_fail_at_construction(ros: RosTestContext,
                                                            tmp_path: Path) -> None:
    with pytest.raises(BagError):
        ReplayNode(context=ros.context,
                   parameter_overrides=[Parameter('bag', value=str(tmp_path / 'none'))])
    bag = write_string_bag(tmp_path / 'bag', {'/a': 1})
    with pytest.raises(ConfigError, match='not in the bag'):
        ReplayNode(context=ros.context, parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('topics', value=['/b'])])
    with pytest.raises(ConfigError, match='rate'):
        ReplayNode(context=ros.context, parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('rate', value=-1.0)])
