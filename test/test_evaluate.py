"""Smoke tests of the evaluation runner and ``ltmap evaluate`` (few seeds, a small world).

The full 50-seed evaluation is not a test: docs/evaluation.md records it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from ltmap_ros import cli
from ltmap_ros.cli import evaluate as evaluate_cli
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.paper import evaluate as ev
from ltmap_ros.paper.simulation import Scenario

LEVEL_KEYS = {'prune_level', 'runs', 'success_rate', 'median_goal_error', 'p95_goal_error',
              'mean_path_deviation', 'max_path_deviation', 'median_corner_cut',
              'max_corner_cut', 'viewframes', 'entries', 'edges', 'entries_fraction'}
SMALL = ['--landmarks', '90', '--box', '60', '--waypoints', '3']


def _config(**overrides) -> ev.EvaluationConfig:
    tree, learning, navigator = ev.PaperParameters().configs(2)
    base = {'scenario': Scenario(dim=2, landmarks=90, box=60.0, waypoints=3),
            'learning': learning, 'tree': tree, 'navigator': navigator,
            'prune_levels': (None, 2), 'seeds': 2, 'seed_base': 3}
    base.update(overrides)
    return ev.EvaluationConfig(**base)


def test_summary_has_exactly_the_documented_layout() -> None:
    config = _config()
    results = ev.evaluate(config, jobs=1, in_process=True)
    assert [r.seed for r in results] == [3, 4]
    summary = ev.summarise(config, results)
    assert set(summary) == {'scenario', 'levels', 'flat_baseline'}
    assert [level['prune_level'] for level in summary['levels']] == [None, 2]
    for level in summary['levels']:
        assert set(level) == LEVEL_KEYS
        assert level['runs'] == 2
        assert 0.0 <= level['success_rate'] <= 1.0
        assert level['p95_goal_error'] >= level['median_goal_error'] >= 0.0
        assert all(isinstance(level[key], float) for key in LEVEL_KEYS
                   - {'prune_level', 'runs'})
    for position, level in enumerate(summary['levels']):
        runs = [r.levels[position] for r in results]
        assert level['max_path_deviation'] == max(r.max_path_deviation for r in runs)
        assert level['max_path_deviation'] >= level['mean_path_deviation']
        assert level['max_corner_cut'] == max(r.max_corner_cut for r in runs)
        assert level['max_corner_cut'] >= level['median_corner_cut'] >= 0.0
    full, pruned = summary['levels']
    assert full['entries_fraction'] == 1.0
    assert full['entries'] == pytest.approx(sum(r.full_entries for r in results) / 2)
    assert 0.0 < pruned['entries_fraction'] <= 1.0
    assert pruned['entries'] <= full['entries']
    assert set(summary['flat_baseline']) == {'entries', 'success_rate'}
    assert summary['flat_baseline']['entries'] > full['entries']
    assert summary['scenario']['landmarks'] == 90 and summary['scenario']['seeds'] == 2
    json.dumps(summary)  # JSON-ready
    # The per-level memory curve ends with the full tree.
    for result in results:
        assert result.level_entries[-1] == result.full_entries
        assert list(result.level_entries) == sorted(result.level_entries)


def test_parallel_workers_give_the_same_results_as_one_process() -> None:
    config = _config(prune_levels=(2,), flat_baseline=False)
    serial = ev.evaluate(config, jobs=1, in_process=True)
    parallel = ev.evaluate(config, jobs=2)
    assert [r.seed for r in parallel] == [r.seed for r in serial]
    for a, b in zip(serial, parallel):
        assert a.full_entries == b.full_entries and a.level_entries == b.level_entries
        for x, y in zip(a.levels, b.levels):
            assert (x.success, x.steps, x.entries) == (y.success, y.steps, y.entries)
            assert x.goal_error == y.goal_error


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        _config(seeds=0)
    with pytest.raises(ConfigError):
        _config(prune_levels=(None, None))
    with pytest.raises(ConfigError):
        _config(prune_levels=(0,))
    tree, _, _ = ev.PaperParameters().configs(3)
    with pytest.raises(ConfigError):
        _config(tree=tree)  # a 3D tree for a 2D scenario
    with pytest.raises(ConfigError):
        ev.PaperParameters(arrival_threshold=-1.0).configs(2)
    with pytest.raises(ConfigError):
        list(ev.iterate_seeds(_config(), jobs=0))


def test_prune_level_option_parsing() -> None:
    assert evaluate_cli._levels('full,5,3') == (None, 5, 3)
    assert evaluate_cli._levels(' 2 , FULL ') == (2, None)
    for bad in ('', 'x', '0', 'full,-1'):
        with pytest.raises(argparse.ArgumentTypeError):
            evaluate_cli._levels(bad)


def test_cli_dim3_defaults_switch_to_the_papers_3d_scenario() -> None:
    parser = argparse.ArgumentParser()
    evaluate_cli.add_arguments(parser)
    config = evaluate_cli.build_config(parser.parse_args(['--dim', '3']))
    assert (config.scenario.landmarks, config.scenario.box, config.scenario.waypoints) == \
        (100, 100.0, 8)
    assert config.tree.dimension == 3 and config.seeds == 50
    config = evaluate_cli.build_config(parser.parse_args(['--dim', '3', '--landmarks', '40']))
    assert config.scenario.landmarks == 40
    config = evaluate_cli.build_config(parser.parse_args([]))
    assert (config.scenario.landmarks, config.scenario.box, config.scenario.waypoints) == \
        (500, 200.0, 15)
    assert config.prune_levels == ev.PaperParameters().prune_levels
    config = evaluate_cli.build_config(parser.parse_args(['--tree-max-angle-deg', '7.5']))
    assert config.tree.max_angle == pytest.approx(math.radians(7.5))
    assert config.learning.acquire_at_waypoints == ev.PaperParameters().acquire_at_waypoints
    for text, value in (('false', False), ('True', True), ('0', False), ('on', True)):
        config = evaluate_cli.build_config(parser.parse_args(['--acquire-at-waypoints', text]))
        assert config.learning.acquire_at_waypoints is value
    with pytest.raises(SystemExit):
        parser.parse_args(['--acquire-at-waypoints', 'maybe'])
    assert config.navigator.skip_sparse is ev.PaperParameters().skip_sparse is True
    config = evaluate_cli.build_config(parser.parse_args(['--skip-sparse', 'false']))
    assert config.navigator.skip_sparse is False


def test_ltmap_evaluate_writes_report_pictures_and_json(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / 'eval'
    summary_path = tmp_path / 'summary.json'
    code = cli.main(['evaluate', *SMALL, '--seeds', '1', '--seed-base', '5', '--jobs', '1',
                     '--prune-levels', 'full,2', '--out', str(out), '--json', str(summary_path),
                     '--quiet'])
    assert code == 0
    summary = json.loads(summary_path.read_text())
    assert [level['prune_level'] for level in summary['levels']] == [None, 2]
    assert set(summary['levels'][0]) == LEVEL_KEYS
    report = (out / 'report.md').read_text()
    assert '| full tree |' in report and '| level 2 |' in report
    for name in ('fig5_vector_fields.png', 'fig6_tree.png', 'fig7_runs_2d.png',
                 'fig8_accuracy_memory.png'):
        assert (out / name).stat().st_size > 10_000, name
        assert f'({name})' in report
    assert '| full tree |' in capsys.readouterr().out


def test_ltmap_evaluate_3d_draws_fig9(tmp_path: Path) -> None:
    out = tmp_path / 'eval3d'
    code = cli.main(['evaluate', '--dim', '3', '--landmarks', '40', '--box', '40',
                     '--waypoints', '3', '--seeds', '1', '--jobs', '1', '--no-flat',
                     '--prune-levels', 'full,3', '--out', str(out), '--quiet'])
    assert code == 0
    assert (out / 'fig9_runs_3d.png').stat().st_size > 10_000
    assert not (out / 'fig7_runs_2d.png').exists()


def test_bad_options_are_reported_not_raised(capsys: pytest.CaptureFixture,
                                             tmp_path: Path) -> None:
    code = cli.main(['evaluate', *SMALL, '--seeds', '1', '--huber-b', '-1', '--out',
                     str(tmp_path), '--quiet'])
    assert code == 1
    assert 'huber_b' in capsys.readouterr().err
