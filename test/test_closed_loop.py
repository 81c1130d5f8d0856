"""Closed loop over DDS, as separate processes (installed executables, parameter files).

The ``simulate`` node drives the synthetic robot on the ``repeat`` node's commands to the goal of
a route taught from a generated bag, forwards and back home; a ``prune_level`` given in the
parameter file is what the repeat node follows.

Small on purpose: an 8 m straight route, a half-size camera, 5 Hz; each run takes 20-40 s.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from std_msgs.msg import String
import yaml

from ltmap_ros.cli import main as ltmap
from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.ros.conversions import parse_json_message
from ltmap_ros.ros.qos import command_qos, latched_qos
from ros_support import Collector, config_file, NodeProcess, ros_args, RosTestContext

SEED = 4
LENGTH_M = 8.0
RUN_DEADLINE_S = 150.0
START_DEADLINE_S = 60.0
MAX_LINEAR = 0.5     # repeat.yaml's speed and turn limits, checked on every command
MAX_ANGULAR = 1.0
SMALL = {'orb_n_features': 300, 'orb_edge_threshold': 15, 'orb_patch_size': 15}


@pytest.fixture(scope='module')
def route(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Return a bag of the route, from ``ltmap make-bag``, and the map ``ltmap teach`` makes."""
    folder = tmp_path_factory.mktemp('closed_loop')
    bag = folder / 'bag'
    assert ltmap(['make-bag', '--out', str(bag), '--seed', str(SEED), '--route', 'straight',
                  '--length-m', str(LENGTH_M), '--rate', '2.5', '--scale', '0.5',
                  '--quiet']) == 0
    route_map = folder / 'route.ltmap'
    assert ltmap(['teach', str(bag), '--out', str(route_map), '--quiet',
                  *[f'-p{name}:={value}' for name, value in SMALL.items()]]) == 0
    tree = LandmarkTree.load(route_map)
    leaves = tree.leaves()
    return {'folder': folder, 'camera': bag / 'camera.yaml', 'map': route_map, 'tree': tree,
            'start_xy': np.asarray(leaves[0].position[:2]),
            'goal_xy': np.asarray(leaves[-1].position[:2])}


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


def repeat_arguments(route: dict[str, Any], folder: Path, **values: Any) -> list[str]:
    """Return the ROS arguments: the installed repeat.yaml, then a file with this test's values."""
    overrides = {'map_path': str(route['map']), 'camera_yaml': str(route['camera']),
                 'nav_lookahead': 0, **SMALL, **values}
    path = folder / 'repeat_test.yaml'
    path.write_text(yaml.safe_dump({'repeat': {'ros__parameters': overrides}}))
    return ['--ros-args', '--params-file', str(config_file('repeat.yaml')),
            '--params-file', str(path)]


def simulate_arguments(route: dict[str, Any], start: str) -> list[str]:
    return ros_args(config_file('simulate.yaml'), {
        'seed': str(SEED), 'route_kind': 'straight', 'route_length_m': str(LENGTH_M),
        'camera_yaml': str(route['camera']), 'rate': '5.0', 'start': start,
        'start_lateral_offset_m': '0.2'})


class Watcher:
    """Collects what the closed loop publishes: /odom, /cmd_vel, ~/state, /diagnostics."""

    def __init__(self, ros: RosTestContext) -> None:
        node = ros.node('closed_loop_watcher')
        self.odom = Collector(node, Odometry, '/odom', 10)
        self.commands = Collector(node, TwistStamped, '/cmd_vel', command_qos())
        self.states = Collector(node, String, '/repeat/state', latched_qos())
        self.diagnostics = Collector(node, DiagnosticArray, '/diagnostics', 10)
        self.homing = Collector(node, Vector3Stamped, '/repeat/homing', 10)

    def state(self) -> dict[str, Any]:
        last = self.states.last()
        return {} if last is None else parse_json_message(last)

    def position(self) -> np.ndarray:
        p = self.odom.last().pose.pose.position
        return np.array([p.x, p.y])


def assert_commands_within_limits(commands: list[TwistStamped]) -> None:
    assert commands, 'no command was published'
    linear = np.array([[c.twist.linear.x, c.twist.linear.y, c.twist.linear.z]
                       for c in commands])
    angular = np.array([[c.twist.angular.x, c.twist.angular.y, c.twist.angular.z]
                        for c in commands])
    assert np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))
    assert np.max(np.linalg.norm(linear, axis=1)) <= MAX_LINEAR + 1e-9
    assert np.max(np.linalg.norm(angular, axis=1)) <= MAX_ANGULAR + 1e-9
    assert np.max(linear[:, 0]) > 0.1, 'the robot was never driven forwards'


def drive(route: dict[str, Any], ros: RosTestContext, tmp_path: Path, start: str,
          direction: str) -> tuple[Watcher, dict[str, Any], np.ndarray]:
    watcher = Watcher(ros)
    with NodeProcess('simulate', simulate_arguments(route, start), tmp_path) as simulate, \
            NodeProcess('repeat', repeat_arguments(route, tmp_path, direction=direction),
                        tmp_path) as repeat:
        def logs() -> str:
            return f'{watcher.state()}\n--- repeat\n{repeat.output()}\n--- simulate\n' \
                   f'{simulate.output()}'
        assert watcher.odom.wait(1, START_DEADLINE_S), logs()
        ended = watcher.states.wait_until(
            lambda m: parse_json_message(m)['state'] in ('arrived', 'lost'), RUN_DEADLINE_S)
        assert ended is not None, logs()
        final = parse_json_message(ended)
        assert final['state'] == 'arrived', logs()
        # after arrival the robot is told to stop (the last command is zero), and it does
        count = len(watcher.odom)
        assert watcher.odom.wait(count + 4, START_DEADLINE_S), logs()
        last = watcher.commands.last().twist
        assert (last.linear.x, last.linear.y, last.angular.z) == (0.0, 0.0, 0.0), last
        position = watcher.position()
        assert watcher.odom.wait(len(watcher.odom) + 2, START_DEADLINE_S), logs()
        assert np.linalg.norm(watcher.position() - position) < 1e-6, 'the robot still moves'
        assert repeat.stop() == 0, logs()
    return watcher, final, position


def test_simulate_and_repeat_reach_the_taught_goal(route: dict[str, Any], ros: RosTestContext,
                                                   tmp_path: Path) -> None:
    watcher, final, position = drive(route, ros, tmp_path, 'route_start', 'forward')
    error = float(np.linalg.norm(position - route['goal_xy']))
    print(f'forward: goal error {error:.3f} m after {final["images"]} images')
    assert error <= 0.5, (error, position, route['goal_xy'])
    assert final['goal'] == route['tree'].stats().viewframes - 1
    assert final['target'] == final['goal'] and final['direction'] == 'forward'
    assert final['errors'] == 0 and final['bad_images'] == 0
    assert_commands_within_limits(watcher.commands.messages)
    following = [msg for msg in watcher.states.messages
                 if parse_json_message(msg)['state'] == 'following']
    assert following, 'the repeat node never reported following'
    homing = watcher.homing.messages
    assert homing and all(msg.header.frame_id == 'base_link' for msg in homing)
    vectors = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in homing])
    assert np.all(np.isfinite(vectors)) and np.median(vectors[:, 0]) > 0.0   # mostly ahead


def test_reverse_brings_the_robot_back_to_the_start(route: dict[str, Any], ros: RosTestContext,
                                                    tmp_path: Path) -> None:
    watcher, final, position = drive(route, ros, tmp_path, 'route_end', 'reverse')
    error = float(np.linalg.norm(position - route['start_xy']))
    print(f'reverse: goal error {error:.3f} m after {final["images"]} images')
    assert error <= 0.5, (error, position, route['start_xy'])
    assert final['goal'] == 0 and final['direction'] == 'reverse'
    first = watcher.odom.messages[0].pose.pose.position
    assert math.hypot(first.x - route['goal_xy'][0], first.y - route['goal_xy'][1]) < 1.0
    assert_commands_within_limits(watcher.commands.messages)


def test_bench_ros_matches_each_image_with_the_command_that_answers_it(
        route: dict[str, Any], tmp_path: Path) -> None:
    from ltmap_ros.ros.latency import LatencyRun, measure_command_latency

    figures = measure_command_latency(LatencyRun(
        route['map'], route['camera'], SEED, 'straight', LENGTH_M, rate_hz=5.0, seconds=6.0,
        log_dir=tmp_path, startup_s=START_DEADLINE_S,
        repeat_overrides=tuple({'nav_lookahead': 0, **SMALL}.items())))
    print(f'bench --ros: {figures}')
    assert figures['final_state'] == 'following', figures   # 8 m take longer than 6 s
    assert 20 <= figures['images'] <= 40, figures           # 5 Hz for about 6 s
    # the repeat node keeps up with a half-size camera at 5 Hz: most images are answered
    assert figures['answered'] >= 0.5 * figures['images'], figures
    assert 0.0 < figures['p50_ms'] <= figures['p99_ms'] <= figures['max_ms'] < 5000.0, figures
    assert figures['reception_timestamps'], figures
    # the node's side: every answered image was processed (the first one perhaps before the
    # state the count starts from), and it timed them
    node = figures['node']
    assert figures['answered'] - 1 <= node['processed'] <= node['images'] + 1, figures
    times = node['image_times']
    assert 0.0 < times['processing_p50_ms'] <= times['processing_p99_ms'] < 5000.0, figures
    assert 0.0 <= times['wait_p50_ms'] <= times['wait_p99_ms'] < 5000.0, figures
    assert figures['busy_cores'] == 0 and node['superseded'] <= node['images']


def test_prune_level_from_the_parameter_file_is_what_the_node_follows(
        route: dict[str, Any], ros: RosTestContext, tmp_path: Path) -> None:
    level = 4
    expected = route['tree'].pruned(level).stats()
    full = route['tree'].stats()
    assert expected.entries < full.entries and expected.depth == level
    watcher = Watcher(ros)
    args = repeat_arguments(route, tmp_path, prune_level=level, autostart=False)
    with NodeProcess('repeat', args, tmp_path) as repeat:
        state = watcher.states.wait_until(lambda m: True, START_DEADLINE_S)
        assert state is not None, repeat.output()
        state = parse_json_message(state)
        assert state['prune_level'] == level
        assert (state['viewframes'], state['entries'], state['depth']) == \
            (expected.viewframes, expected.entries, expected.depth)
        assert state['state'] == 'idle' and not state['running']
        diagnostics = watcher.diagnostics.wait_until(lambda m: True, START_DEADLINE_S)
        assert diagnostics is not None, repeat.output()
        values = {kv.key: kv.value for kv in diagnostics.status[0].values}
        assert values['entries'] == str(expected.entries)
        assert values['prune_level'] == str(level)
        assert repeat.stop() == 0
        assert f'{expected.entries} entries' in repeat.output()   # and its log says so
