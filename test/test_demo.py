"""Tests of ``ltmap demo``.

Its plain pieces, the process manager's stop escalation, and one short smoke run of the whole
story through the installed nodes (a 4 m route, 160x160 images).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
import sys

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.demo import (choose_prune_level, DemoConfig, format_report, format_summary,
                            level_table, path_deviation)
from ltmap_ros.ros.processes import NodeProcess, ProcessGroup, ros_args, yaml_value


def _table(fractions: list[float]) -> list[dict]:
    return [{'level': k + 1, 'viewframes': k + 1, 'entries': int(1000 * f),
             'bytes': int(44000 * f), 'entries_fraction': f, 'entries_at_level': 0}
            for k, f in enumerate(fractions)]


# ------------------------------------------------------------------------- plain pieces

@pytest.mark.parametrize('requested, keep, expected', [
    (0, 0.8, 0),     # no pruning asked
    (2, 0.8, 2),     # a level inside the tree
    (4, 0.8, 0),     # the depth itself keeps everything: no pruning
    (9, 0.8, 0),     # deeper than the tree
    (-1, 0.5, 2),    # shallowest level keeping >= 50 %
    (-1, 0.3, 1),
    (-1, 0.95, 0),   # only the whole map keeps 95 %
])
def test_choose_prune_level(requested: int, keep: float, expected: int) -> None:
    table = _table([0.3, 0.6, 0.9, 1.0])
    assert choose_prune_level(table, requested, keep) == expected


def test_level_table_rows_are_the_levels_also_when_pruning_keeps_the_ends() -> None:
    from ltmap_ros.core.tree import LandmarkTree, TreeConfig

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from teach_repeat_support import PointWorld

    world = PointWorld(4)
    tree = LandmarkTree(TreeConfig(max_hamming=50, max_angle=math.radians(2.0),
                                   prune_keeps_ends=True))
    for i in range(30):
        tree.insert(world.view(-8.0 + 0.5 * i, 0.0, 0.0))
    depth = tree.stats().depth
    table = level_table(tree)
    assert [row['level'] for row in table] == list(range(1, depth + 1))
    for row in table:
        pruned = tree.pruned(row['level']).stats()
        assert (row['viewframes'], row['entries']) == (pruned.viewframes, pruned.entries)
        assert row['entries_at_level'] == tree.stats().entries_by_level[row['level']]
    # the case of the rule: a kept end reaches below the level it was pruned at
    assert any(tree.pruned(k).stats().depth > k for k in range(1, depth))


def test_paths_panel_marks_the_kept_and_the_dropped_viewframes() -> None:
    from matplotlib.figure import Figure

    from ltmap_ros.viz.demo_plots import draw_paths

    taught = np.stack([np.linspace(0.0, 10.0, 101), np.zeros(101)], axis=1)
    full = np.stack([np.arange(0.0, 11.0, 1.0), np.zeros(11)], axis=1)
    kept = full[[0, 2, 3, 7, 10]]
    ax = Figure().add_subplot()
    draw_paths(ax, taught, {'forward': taught[::5] + [0.0, 0.1]}, full, kept,
               kept_label='kept at level 3', title='level run')
    labels = ax.get_legend_handles_labels()[1]
    assert 'viewframes (11)' in labels and 'kept at level 3 (5)' in labels
    assert 'dropped (6)' in labels and ax.get_title() == 'level run'
    dropped = next(c for c in ax.collections if c.get_label() == 'dropped (6)').get_offsets()
    np.testing.assert_array_equal(np.asarray(dropped)[:, 0], [1, 4, 5, 6, 8, 9])
    ax = Figure().add_subplot()
    draw_paths(ax, taught, {}, full, full)                  # nothing cut: nothing marked
    assert not any(label.startswith(('kept', 'dropped'))
                   for label in ax.get_legend_handles_labels()[1])


def test_path_deviation_is_the_mean_distance_to_the_reference() -> None:
    reference = np.stack([np.linspace(0.0, 10.0, 1001), np.zeros(1001)], axis=1)
    path = np.array([[1.0, 0.5], [5.0, -1.5], [9.0, 0.0]])
    assert path_deviation(path, reference) == pytest.approx((0.5 + 1.5 + 0.0) / 3, abs=1e-9)
    assert math.isnan(path_deviation(np.zeros((0, 2)), reference))


@pytest.mark.parametrize('field, value', [
    ('length_m', 1.0), ('camera_scale', 0.0), ('camera_scale', 1.5), ('rate_hz', 0.5),
    ('prune_level', -2), ('keep_fraction', 0.0), ('goal_tolerance_m', -1.0),
    ('domain_id', 233), ('time_factor', math.nan), ('seed', -1), ('budget_fraction', 1.5),
    ('budget_fraction', -0.1), ('world', 'cave'),
])
def test_config_refuses_values_out_of_range(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        DemoConfig(**{field: value})


def test_quick_config_is_smaller_and_overridable() -> None:
    quick = DemoConfig.quick(seed=4)
    full = DemoConfig()
    assert quick.length_m < full.length_m and quick.leg_timeout_s() < full.leg_timeout_s()
    assert quick.seed == 4
    assert quick.leg_timeout_s() == pytest.approx(
        quick.time_factor * quick.length_m / quick.repeat_speed_m_s + quick.turn_allowance_s)


def test_ros_args_keep_parameter_types() -> None:
    assert yaml_value(2.0) == '2.0' and yaml_value(3) == '3' and yaml_value(True) == 'true'
    assert yaml_value(1e-9) == '1e-09'
    assert yaml_value(['/a', '/b']) == "['/a', '/b']"
    assert ros_args(None, {'rate': 5.0, 'bag': '/x y'}) == [
        '--ros-args', '-p', 'rate:=5.0', '-p', 'bag:=/x y']
    assert ros_args() == []
    # several parameter files, in order (a later file wins): teach.yaml, then an overlay
    assert ros_args([Path('/c/teach.yaml'), Path('/c/demo_pruned.yaml')], {'rate': 1.0}) == [
        '--ros-args', '--params-file', '/c/teach.yaml', '--params-file', '/c/demo_pruned.yaml',
        '-p', 'rate:=1.0']


def test_summary_and_report_text() -> None:
    leg = {'name': 'forward', 'direction': 'forward', 'start': 0, 'goal': 3,
           'state': 'arrived', 'goal_error_m': 0.21, 'arrived': True, 'images': 40,
           'odom_messages': 40, 'wall_s': 8.0, 'mean_path_deviation_m': 0.1,
           'final_target': 3, 'timed_out': False, 'final_xy': [1.0, 2.0]}
    home = dict(leg, name='home', direction='reverse', start=3, goal=0, state='lost',
                goal_error_m=None, arrived=False, timed_out=True)
    table = _table([0.3, 1.0])
    summary = {
        'config': DemoConfig().__dict__, 'success': False, 'wall_s': 100.0,
        'phases_s': {'teach': 20.0},
        'bag': {'frames': 50, 'route_length_m': 15.0, 'duration_s': 30.0},
        'teach': {'images_received': 50, 'images_sent': 50},
        'prune': {'level': 1, 'viewframes': 1, 'entries': 300, 'bytes': 13200,
                  'entries_fraction': 0.3, 'levels': table,
                  'full': {'viewframes': 2, 'entries': 1000, 'depth': 2, 'nbytes': 44000}},
        'forward': leg, 'home': home}
    text = format_summary(summary)
    assert 'forward:  arrived, goal error 0.21 m' in text and '-> OK' in text
    assert 'home:     lost (deadline), goal error n/a' in text and '-> FAILED' in text
    assert 'result:   FAILURE' in text and 'repeated: level 1' in text
    report = format_report(summary)
    assert '| 1 **(repeated)** | 1 | 300 | 13200 | 30.0 % |' in report
    assert '![the tree](tree.png)' in report
    assert 'level run' not in text and 'tree_levels.png' not in report
    # with the level run: its cut, its legs, and the legs that failed named in the result
    summary['level'] = {
        'params_file': '/share/config/demo_pruned.yaml', 'prune_level': 3,
        'teach_options': {'min_track_frames': 3}, 'what': 'prune_level 3 (budget_strategy '
        'levels)', 'cut_applies': True, 'viewframes': 17, 'entries': 6378,
        'entries_fraction': 0.682, 'bytes': 281416, 'levels': _table([0.13, 0.26, 0.682, 1.0]),
        'full': {'viewframes': 21, 'entries': 9352, 'depth': 4, 'nbytes': 412464},
        'teach': {'images_received': 50, 'images_sent': 50},
        'forward': dict(leg, name='level_forward', lateral_max_m=0.25),
        'home': dict(home, name='level_home', lateral_max_m=None)}
    summary['failed_legs'] = ['home', 'level_home']
    text = format_summary(summary)
    assert 'level run: demo_pruned.yaml (teach: min_track_frames 3)' in text
    assert ('  cut:    prune_level 3 (budget_strategy levels): 17 of 21 viewframes kept, 6378 '
            'entries (68.2 %), 281416 bytes') in text
    assert '  forward: arrived, goal error 0.21 m' in text and '(max 0.25 m) -> OK' in text
    assert '  home:   lost (deadline), goal error n/a' in text
    assert 'result:   FAILURE (did not arrive: home, level_home)' in text
    report = format_report(summary)
    assert "## The level run: the paper's pruning" in report
    assert '| 3 **(repeated)** | 3 | 682 |' in report
    assert '| level home | reverse | 3 -> 0 | lost (deadline) |' in report
    assert "![the level run's tree](tree_levels.png)" in report


# ---------------------------------------------------------------- the process manager

_STUBBORN = ('import signal, sys, time\n'
             "signal.signal(signal.SIGINT, lambda *a: print('ignoring SIGINT', flush=True))\n"
             "print('ready', flush=True)\n"
             'time.sleep(60)\n')


def test_stop_escalates_from_sigint_to_sigterm(tmp_path: Path) -> None:
    process = NodeProcess('stubborn', [], tmp_path,
                          program=[sys.executable, '-c', _STUBBORN])
    assert _wait_output(process, 'ready')
    code = process.stop(timeout_s=0.5, kill_timeout_s=5.0)
    assert code == -15                      # SIGINT ignored, SIGTERM ended it
    assert 'ignoring SIGINT' in process.log_path.read_text().splitlines()


def test_group_stops_every_child_once(tmp_path: Path) -> None:
    polite = ("import time\nprint('ready', flush=True)\ntry:\n    time.sleep(60)\n"
              'except KeyboardInterrupt:\n    pass\n')
    with ProcessGroup(tmp_path) as group:
        a = group.start('polite', [], program=[sys.executable, '-c', polite])
        b = group.start('stubborn', [], program=[sys.executable, '-c', _STUBBORN])
        assert _wait_output(a, 'ready') and _wait_output(b, 'ready')
        codes = group.stop_all(timeout_s=1.0)
    assert codes == {'stubborn': -15, 'polite': 0}
    assert group.exit_codes == codes
    commands = (tmp_path / 'commands.txt').read_text().splitlines()
    assert [line.split(' ')[0] for line in commands] == ['polite', 'stubborn']
    assert not a.running() and not b.running()
    assert b.log_path.read_text().splitlines().count('ignoring SIGINT') == 1


def _wait_output(process: NodeProcess, text: str, timeout_s: float = 20.0) -> bool:
    from ltmap_ros.ros.processes import wait_for
    return wait_for(lambda: text in process.output().splitlines(), timeout_s)


# ------------------------------------------------------------------ the whole story, short

@pytest.mark.timeout(400)
def test_demo_smoke_run(tmp_path: Path) -> None:
    pytest.importorskip('rclpy')
    from ament_index_python.packages import PackageNotFoundError

    from ltmap_ros.demo import run_demo
    try:
        from ltmap_ros.ros.processes import package_prefix
        package_prefix()
    except PackageNotFoundError:
        pytest.skip('ltmap_ros is not installed (source install/setup.bash)')
    config = DemoConfig(seed=3, length_m=4.0, camera_scale=0.25, rate_hz=5.0,
                        replay_rate=2.0, prune_level=-1, keep_fraction=0.8,
                        budget_fraction=0.5, time_factor=1.0,
                        turn_allowance_s=8.0, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    lines: list[str] = []
    summary = run_demo(config, tmp_path / 'demo', lines.append)
    on_disk = json.loads((tmp_path / 'demo' / 'summary.json').read_text())
    assert on_disk['teach'] == summary['teach']
    teach = summary['teach']
    # replay -> teach over DDS with reliable QoS: every image arrived and was taught
    assert teach['images_sent'] == summary['bag']['frames'] > 10
    assert teach['images_received'] == teach['images_sent']
    assert teach['frames'] >= teach['images_sent'] - 1      # the first may lack a compass yet
    prune = summary['prune']
    full = prune['full']
    assert full['viewframes'] >= 2 and teach['viewframes'] == full['viewframes']
    assert [row['level'] for row in prune['levels']] == list(range(1, full['depth'] + 1))
    assert prune['levels'][-1]['entries'] == full['entries']
    # pruned to the shallowest level keeping >= 80 %, then cut to 50 % (mixed budget)
    by_level = prune['levels'][(prune['level'] or full['depth']) - 1]
    assert by_level['entries_fraction'] >= 0.8
    assert prune['entries'] <= math.floor(0.5 * full['entries'])
    assert prune['budget_cut'] and 2 <= prune['viewframes'] < by_level['viewframes']
    assert 'whole viewframes evenly' in prune['what']
    for name in ('forward', 'home'):
        leg = on_disk[name]
        assert leg['state'] in ('following', 'localising', 'arrived', 'lost'), leg
        assert leg['images'] > 0 and leg['odom_messages'] > 0, leg   # the loop was closed
        assert leg['goal_error_m'] is not None
    assert on_disk['home']['direction'] == 'reverse'
    # the level run: taught again with the overlay, the repeat node cut the map itself by the
    # overlay's prune_level, to exactly the map the demo computed (and drew)
    level = on_disk['level']
    assert Path(level['params_file']).name == 'demo_pruned.yaml'
    assert level['teach']['images_received'] == level['teach']['images_sent'] == \
        teach['images_sent']
    assert level['teach_options']['tree_prune_keeps_ends'] is True
    assert level['prune_level'] == 3 and level['budget_strategy'] == 'levels'
    assert level['full']['viewframes'] == level['teach']['viewframes'] >= 2
    assert [row['level'] for row in level['levels']] == \
        list(range(1, level['full']['depth'] + 1))
    kept = level['levels'][min(level['prune_level'], level['full']['depth']) - 1]
    assert (level['viewframes'], level['entries']) == (kept['viewframes'], kept['entries'])
    assert level['cut_applies'] == (level['full']['depth'] > level['prune_level'])
    for name in ('forward', 'home'):
        leg = level[name]
        assert leg['name'] == f'level_{name}'
        assert leg['images'] > 0 and leg['odom_messages'] > 0, leg
        assert (leg['map_viewframes'], leg['map_entries']) == \
            (level['viewframes'], level['entries']), leg
        assert leg['lateral_max_m'] >= leg['mean_path_deviation_m'] >= 0.0
    assert summary['success'] == (not summary['failed_legs'])
    assert set(summary['failed_legs']) <= {'forward', 'home', 'level_forward', 'level_home'}
    # every node was stopped cleanly by SIGINT
    nodes = ('replay', 'teach', 'replay_levels', 'teach_levels', 'repeat_forward',
             'repeat_home', 'repeat_level_forward', 'repeat_level_home', 'simulate')
    assert on_disk['exit_codes'] == dict.fromkeys(nodes, 0)
    for log in nodes:
        assert (tmp_path / 'demo' / 'logs' / f'{log}.log').stat().st_size > 0
    assert [Path(png).name for png in summary['plots']] == ['demo.png', 'tree.png',
                                                            'tree_levels.png']
    for png in summary['plots']:
        assert Path(png).stat().st_size > 10_000
    assert any('prune: ' in line for line in lines)
    assert 'map by level' in format_summary(summary)
    assert (tmp_path / 'demo' / 'report.md').read_text().startswith('# ltmap demo report')
