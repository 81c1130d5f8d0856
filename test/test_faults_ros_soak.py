"""Issue 12, class 1 and the soak: bad messages of every class into the installed nodes.

A bag with bad messages of every class (``faults_ros_support.make_faulty_bag``: unreadable
image, NaN odometry, odometry stamped 11 days ahead, repeated, out of order, 100 s back, an
image from another clock, a repeated image stamp) replayed into ``teach`` gives the map of
the clean bag, every bad message counted. Before issue 12 the odometry stamped in the future
froze the compass (every later reading dropped as out of order, uncounted), so the map was
not the clean one. The soak plays it pass after pass into ``teach`` and ``repeat`` together
(long form: ``python test/faults_ros_support.py soak --minutes 5``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from faults_ros_support import (diagnostic_values, make_bag, make_faulty_bag, SMALL, soak,
                                soak_problems, stamp_counts, teach_offline)
import numpy as np
import pytest
from std_msgs.msg import String

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.ros.conversions import parse_json_message
from ltmap_ros.ros.qos import latched_qos
from ros_support import Collector, config_file, NodeProcess, ros_args, RosTestContext

DEADLINE_S = 60.0


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp('faulty')
    clean = make_bag(folder)
    injected = make_faulty_bag(clean, folder / 'faulty')
    with BagReader(folder / 'faulty') as reader:
        readable = reader.topics['/camera/image_raw'].count - injected.bad_images
    return {'readable_images': readable, 'clean': clean, 'faulty': folder / 'faulty',
            'injected': injected,
            'reference': teach_offline(clean, folder / 'reference.ltmap')}


def test_teaching_a_bag_with_bad_messages_gives_the_clean_map_and_counts_them(
        bags: dict[str, Any], tmp_path: Path) -> None:
    node_map = tmp_path / 'node.ltmap'
    teach_args = ros_args(config_file('teach.yaml'), {
        'map_path': str(node_map), 'camera_yaml': str(bags['faulty'] / 'camera.yaml'),
        'image_reliability': 'reliable', **{k: str(v) for k, v in SMALL.items()}})
    replay_args = ros_args(config_file('replay.yaml'), {
        'bag': str(bags['faulty']), 'rate': '8.0', 'qos_depth': '0',
        'topics': "['/camera/image_raw', '/odom']", 'wait_for_subscribers': '2'})
    injected = bags['injected']
    with RosTestContext() as ros:
        helper = ros.node('faulty_probe')
        states = Collector(helper, String, '/teach/state', latched_qos())
        diagnostics = Collector(helper, DiagnosticArray, '/diagnostics', 100)
        with NodeProcess('teach', teach_args, tmp_path) as teach, \
                NodeProcess('replay', replay_args, tmp_path) as replay:
            def all_counted(msg: String) -> bool:
                state = parse_json_message(msg)
                return state['images'] == bags['readable_images'] and state['waiting'] <= 1
            last = states.wait_until(all_counted, DEADLINE_S)
            assert last is not None, (states.last(), teach.output(), replay.output())

            def stamps_counted(msg: DiagnosticArray) -> bool:
                return any(status.name == 'teach: teaching' and
                           stamp_counts({kv.key: kv.value for kv in status.values}) ==
                           injected.stamp_faults for status in msg.status)
            # /diagnostics comes at its own period: wait for it (on a loaded machine the first
            # one can come after ~/state has counted every image)
            counted = diagnostics.wait_until(stamps_counted, DEADLINE_S)
            assert counted is not None, (diagnostic_values(diagnostics, 'teach: teaching'),
                                         teach.output())
            replay.stop()
            assert teach.stop() == 0, teach.output()
        values = diagnostic_values(diagnostics, 'teach: teaching')
    state = parse_json_message(states.last())
    assert state['bad_compass'] == injected.bad_compass
    assert state['no_compass'] == injected.unpaired
    assert {k: v for k, v in state['stamp_faults'].items() if v} == injected.stamp_faults
    assert values is not None and stamp_counts(values) == injected.stamp_faults
    assert int(values['bad_images']) == injected.bad_images
    online, offline = LandmarkTree.load(node_map), LandmarkTree.load(bags['reference'])
    assert online.stats().viewframes == offline.stats().viewframes
    assert online.stats().entries == offline.stats().entries
    for on, off in zip(online.viewframes(), offline.viewframes()):
        np.testing.assert_array_equal(on.descriptors, off.descriptors)
        np.testing.assert_allclose(on.bearings, off.bearings, atol=1e-6)
    # the positions come from the odometry too: a frozen compass would freeze them
    np.testing.assert_allclose(np.array([leaf.position for leaf in online.leaves()]),
                               np.array([leaf.position for leaf in offline.leaves()]),
                               atol=1e-6)


@pytest.mark.slow
def test_soak_teach_and_repeat_stay_alive_fresh_and_count_every_bad_message(
        bags: dict[str, Any], tmp_path: Path) -> None:
    result = soak(tmp_path, bags['faulty'], bags['reference'], seconds=0.0, rate=2.0,
                  min_passes=2)
    assert result.passes == 2
    problems = soak_problems(result, bags['injected'])
    assert not problems, problems
