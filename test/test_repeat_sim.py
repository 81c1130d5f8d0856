"""Closed-loop repeat in the rendered synthetic world, and the ``ltmap repeat-sim`` command.

Small on purpose: an 8 m straight route, a 320 x 320 camera, a few hundred frames in all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ltmap_ros.cli import main
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.repeat import controller_from_parameters, RepeatParameters
from ltmap_ros.synth.batch import (BatchConfig, DEFAULT_REPEAT, kidnap_handled, map_table,
                                   parse_seeds, run_batch, simulate_options, start_fraction,
                                   table, variants)
from ltmap_ros.synth.repeat_sim import (LateralError, plot_run, RepeatSimConfig,
                                        RepeatSimulation, start_pose)
from ltmap_ros.synth.route import Route
from ltmap_ros.teach import TeachParameters, TeachSession

REPO = Path(__file__).resolve().parents[1]
SEED = 4
LENGTH = 8.0
SMALL = {'orb_n_features': 300, 'orb_edge_threshold': 15, 'orb_patch_size': 15}


def taught_world(folder: Path, kind: str = 'street') -> dict:
    """Return a straight 8 m route, a half-size copy of the default camera, and a taught map."""
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World, world_config
    from ltmap_ros.vision.camera import load_camera

    camera = load_camera(REPO / 'config' / 'camera_catadioptric.yaml').scaled(0.5)
    camera_yaml = folder / 'camera.yaml'
    camera_yaml.write_text(yaml.safe_dump(camera.to_dict()))
    world = World.from_seed(SEED, world_config(kind),
                            RouteConfig(kind='straight', length_m=LENGTH))
    renderer = Renderer(world, camera, RenderOptions())
    teach = TeachParameters(camera_yaml=str(camera_yaml), **SMALL)
    session = TeachSession.from_parameters(teach)
    for pose in world.route.poses_along(0.2):
        session.add_image(renderer.render(pose).image, 0.0, pose.yaw, pose.position)
    session.finish()
    session.save(folder / 'route.ltmap')
    from ltmap_ros.core.mapfile import save_tree

    save_tree(session.tree, folder / 'route_v1.ltmap', version=1)   # bearings not quantised
    return {'folder': folder, 'world': world, 'renderer': renderer,
            'camera_yaml': camera_yaml, 'map': folder / 'route.ltmap',
            'map_v1': folder / 'route_v1.ltmap', 'extractor': session.extractor}


@pytest.fixture(scope='module')
def small_world(tmp_path_factory):
    """Return the street's straight 8 m route, a small camera and a taught map."""
    return taught_world(tmp_path_factory.mktemp('repeat_sim'))


def run_once(small_world, reverse: bool, **overrides):
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits

    params = RepeatParameters(camera_yaml=str(small_world['camera_yaml']),
                              direction='reverse' if reverse else 'forward', **SMALL,
                              **overrides)
    tree = params.load_map(str(small_world['map']))
    controller = controller_from_parameters(params, tree, small_world['extractor'])
    route = small_world['world'].route
    config = RepeatSimConfig(rate=5.0, start_offset=0.3)
    robot = DifferentialDrive(start_pose(route, reverse, config),
                              DriveLimits(params.max_linear_speed, params.max_angular_speed))
    goal = route.xy_at(0.0 if reverse else route.length)
    simulation = RepeatSimulation(lambda pose: small_world['renderer'].render(pose).image,
                                  controller, robot, route, goal, config)
    return simulation.run(), tree


@pytest.mark.parametrize('reverse', [False, True])
def test_closed_loop_reaches_the_taught_goal(small_world, reverse):
    result, tree = run_once(small_world, reverse)
    assert result.state == 'arrived', result.summary()
    assert result.arrived and result.goal_error_m <= 0.5, result.summary()
    assert result.mean_path_deviation_m < 0.6
    assert result.path.shape == (result.frames, 3) or result.path.shape[0] <= result.frames + 1
    start = result.path[0, :2]
    expected_start = small_world['world'].route.xy_at(LENGTH if reverse else 0.0)
    assert np.linalg.norm(start - expected_start) == pytest.approx(0.3, abs=1e-9)
    assert np.all(np.isfinite(result.path))


def test_summary_png_and_frame_limit(small_world, tmp_path):
    result, tree = run_once(small_world, False)
    summary = result.summary()
    for key, kind in (('arrived', bool), ('goal_error_m', float),
                      ('mean_path_deviation_m', float), ('frames', int),
                      ('lost_frames', int), ('lateral_rms_m', float), ('lateral_max_m', float),
                      ('lateral_p95_m', float)):
        assert isinstance(summary[key], kind)
    assert summary['lateral_max_m'] >= summary['lateral_p95_m'] >= 0.0
    assert summary['lateral_max_m'] >= summary['lateral_rms_m'] > 0.0   # started 0.3 m aside
    assert summary['mean_path_deviation_m'] == pytest.approx(np.mean(result.lateral.errors))
    assert summary['recovered_after_m'] is None or summary['recovered_after_m'] > 0.0
    json.dumps(summary, allow_nan=False)
    png = tmp_path / 'run.png'
    plot_run(small_world['world'].route, result, png, 'test',
             np.array([leaf.position[:2] for leaf in tree.leaves()]))
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with pytest.raises(ConfigError):
        RepeatSimConfig(rate=0.0)


def test_repeat_sim_command_writes_json_and_png(small_world, tmp_path):
    out_json, out_png = tmp_path / 'r.json', tmp_path / 'r.png'
    code = main(['repeat-sim', '--map', str(small_world['map']), '--seed', str(SEED),
                 '--route', 'straight', '--length-m', str(LENGTH), '--json', str(out_json),
                 '--out', str(out_png), '--quiet',
                 *[f'-p{name}:={value}' for name, value in SMALL.items()]])
    summary = json.loads(out_json.read_text())
    assert code == (0 if summary['arrived'] else 3)
    assert summary['arrived'] and summary['goal_error_m'] <= 0.5
    assert set(summary) >= {'arrived', 'goal_error_m', 'mean_path_deviation_m', 'frames',
                            'lost_frames', 'lateral_rms_m', 'lateral_max_m', 'lateral_p95_m',
                            'recovered_after_m', 'first_recovered_m'}
    assert out_png.stat().st_size > 10000
    tree = LandmarkTree.load(small_world['map'])
    stats = tree.stats()
    assert summary['prune_level'] == 0 and summary['depth'] == stats.depth
    assert summary['map_bytes'] == stats.nbytes
    assert summary['flat_entries'] == sum(len(view) for view in tree.viewframes())
    # The map's viewframes lie along the 8 m straight route, every 0.2 m from 0 to 8 m.
    assert summary['route_length_m'] == pytest.approx(LENGTH, abs=0.25)
    assert summary['bytes_per_100m'] == pytest.approx(
        100.0 * stats.nbytes / summary['route_length_m'])
    ranges = summary['landmark_range_m']
    assert summary['world'] == 'street' and ranges['count'] == summary['flat_entries']
    assert 0.0 < ranges['p10'] <= ranges['p50'] <= ranges['p90']
    assert 0.0 < ranges['sky_fraction'] < 1.0   # the street's skyline is at infinity
    # where the map stores far and near landmarks (ground truth of the world)
    ranges = summary['map_ranges']
    assert sum(ranges['range_entries_by_depth']) == stats.entries
    assert len(ranges['range_median_by_depth_m']) == stats.depth
    assert ranges['level_entries_fraction'][-1] == 1.0
    assert ranges['level_entries_fraction'] == sorted(ranges['level_entries_fraction'])
    assert all(0.0 <= f <= 1.0 for f in ranges['range_sky_fraction_by_depth'])
    finite = [m for m in ranges['range_median_finite_by_depth_m'] if m is not None]
    assert finite and all(0.5 < m < 200.0 for m in finite)  # boards around an 8 m route


def test_repeat_sim_in_the_indoor_world(tmp_path):
    indoor = taught_world(tmp_path, 'indoor')
    out_json = tmp_path / 'indoor.json'
    # indoors the similarity to a viewframe 0.2 m on seldom drops below the arrival threshold
    # (the walls are close): the robot moves on by the circling rule, at about 0.1 m/s on this
    # map, and needs some 84 s of the 8 m route (the default give-up limit, 3 x 16 s + 30 s,
    # is 78 s; with the packages of 2026-12-22 it arrives after 84 s, 0.05 m from the goal)
    argv = ['repeat-sim', '--map', str(indoor['map']), '--seed', str(SEED), '--route',
            'straight', '--length-m', str(LENGTH), '--json', str(out_json), '--quiet',
            '--give-up-factor', '5', *[f'-p{name}:={value}' for name, value in SMALL.items()]]
    assert main(argv + ['--world', 'indoor']) == 0
    summary = json.loads(out_json.read_text())
    assert summary['world'] == 'indoor' and summary['arrived']
    ranges = summary['landmark_range_m']
    assert ranges['sky_fraction'] < 0.02 and ranges['p90'] < 8.0   # walls close all round
    # the same rays cast into the street of the same seed meet other surroundings
    from ltmap_ros.synth.ranges import map_landmark_ranges, range_summary
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World

    street = World.from_seed(SEED, route_config=RouteConfig(kind='straight', length_m=LENGTH))
    elsewhere = range_summary(*map_landmark_ranges(LandmarkTree.load(indoor['map']), street))
    assert elsewhere['count'] == ranges['count']
    assert elsewhere['sky_fraction'] > 0.1 or elsewhere['p90'] > 2 * ranges['p90']


def test_pruned_run_reports_the_map_fraction(small_world, tmp_path):
    out_json = tmp_path / 'p.json'
    main(['repeat-sim', '--map', str(small_world['map']), '--seed', str(SEED),
          '--route', 'straight', '--length-m', str(LENGTH), '--json', str(out_json),
          '--entries-fraction', '0.35', '--quiet',
          '--time-factor', '1.0', *[f'-p{name}:={value}' for name, value in SMALL.items()]])
    summary = json.loads(out_json.read_text())
    full = LandmarkTree.load(small_world['map']).stats().entries
    assert summary['entries'] <= 0.35 * full
    assert summary['entries_fraction'] == pytest.approx(summary['entries'] / full)


def test_lateral_error_is_the_distance_to_the_taught_polyline():
    route = Route(np.array([[0.0, 0.0], [20.0, 0.0]]))
    # 0.5 m to the left, closing linearly to the path over the first 4 m, then on it
    x = np.linspace(0.0, 10.0, 101)
    y = np.clip(0.5 - 0.125 * x, 0.0, None)
    path = np.column_stack([x, y])
    lateral = LateralError.of(route, path)
    np.testing.assert_allclose(lateral.errors, y, atol=1e-9)
    assert lateral.rms == pytest.approx(float(np.sqrt(np.mean(y ** 2))))
    assert lateral.peak == pytest.approx(0.5)
    assert lateral.p95 == pytest.approx(float(np.percentile(y, 95)))
    assert lateral.travelled[-1] == pytest.approx(np.sum(np.hypot(np.diff(x), np.diff(y))))
    # within 0.15 m from x = 2.8 m on (0.5 - 0.125 x <= 0.15)
    recovered = lateral.recovered_after(0.15)
    assert recovered == pytest.approx(float(lateral.travelled[np.argmax(y <= 0.15)]))
    assert 2.7 < recovered < 2.9
    assert LateralError.of(route, np.column_stack([x, np.zeros_like(x)])).recovered_after() == 0.0
    drifting = np.column_stack([x, 0.02 * x])         # leaves the path for good
    assert LateralError.of(route, drifting).recovered_after(0.15) is None
    # the first return into the band; on the path from the start: 0
    assert lateral.first_recovered(0.15) == pytest.approx(recovered)
    assert LateralError.of(route, drifting).first_recovered(0.15) == 0.0
    assert LateralError.of(route, np.array([[0.0, 1.0], [1.0, 1.0]])).first_recovered() is None
    # back in the band at x = 2.8 m, out again from x = 6 m to 8 m, back from x = 8 m on
    excursion = np.where((x > 6.0) & (x < 8.0), 0.3, y)
    wandering = LateralError.of(route, np.column_stack([x, excursion]))
    assert wandering.first_recovered(0.15) == pytest.approx(recovered)
    assert wandering.recovered_after(0.15) == pytest.approx(
        float(wandering.travelled[np.flatnonzero(x >= 8.0)[0]]))
    # beyond the end of the taught path: the distance to its end point
    assert LateralError.of(route, np.array([[23.0, 4.0]])).errors[0] == pytest.approx(5.0)


def test_batch_table_has_the_lateral_columns():
    runs = [{'variant': 'forward', 'seed': seed, 'arrived': True, 'goal_error_m': 0.1,
             'mean_path_deviation_m': 0.05, 'entries_fraction': 1.0, 'viewframes': 40,
             'lost_frames': 0, 'state': 'arrived', 'lateral_rms_m': rms, 'lateral_max_m': peak,
             'lateral_p95_m': 0.1} for seed, rms, peak in ((0, 0.05, 0.2), (1, 0.2, 0.3),
                                                           (2, 0.1, 0.6))]
    text = table(runs, 0.5)
    assert 'lateral RMS [m]' in text.splitlines()[0]
    row = [line for line in text.splitlines() if line.startswith('| forward |')][0]
    assert '| 0.10 / 0.20 | 0.30 / 0.60 | 0.10 | 1/3 | 0/3 |  |  |' in row
    for run, recovered, frames, error in zip(runs, (1.0, 6.0, None), (1, 4, None),
                                             (0.3, 0.2, None)):
        run.update({'recovered_after_m': recovered, 'start_at': 0.5, 'localised_frames': frames,
                    'localise_error_m': error})
    row = [line for line in table(runs, 0.5).splitlines() if line.startswith('| forward |')][0]
    assert row.endswith('| 1/3 | 1/3 | 1/3 |  |')
    for run, kidnap in zip(runs, (
            {'said_lost_frames': 2, 'relocalised_frames': 3, 'blind_frames': 0},
            {'said_lost_frames': None, 'relocalised_frames': 5, 'blind_frames': 0},
            {'said_lost_frames': 1, 'relocalised_frames': 2, 'blind_frames': 1})):
        run['kidnap'] = kidnap
    assert [kidnap_handled(r['kidnap']) for r in runs] == [True, False, False]
    text = table(runs, 0.5)
    row = [line for line in text.splitlines() if line.startswith('| forward |')][0]
    assert row.endswith('| 1/3 | 1/3 | 1/3 | 1/3 |')
    # the scenario line: start at 0.5 localised and arrived in 1/3, kidnap handled 1/3
    line = [line for line in text.splitlines() if line.startswith('- forward:')][0]
    assert 'arrived 3/3' in line and 'localised within 1 m in <= 3 frames and arrived 1/3' \
        in line
    assert 'no blind frame 1/3, and arrived 1/3 (blind frames max 1)' in line


def test_batch_random_starts_and_map_choice():
    fractions = {(seed, reverse): start_fraction(seed, reverse) for seed in range(20)
                 for reverse in (False, True)}
    assert all(0.0 <= f < 1.0 for f in fractions.values())
    assert len(set(fractions.values())) == 40                  # per seed and direction
    assert start_fraction(3, True) == fractions[(3, True)]      # from the seed: repeatable
    assert min(fractions.values()) < 0.25 and max(fractions.values()) > 0.75
    names = [v[0] for v in variants(BatchConfig(maps='whole'))]
    assert names == ['forward', 'reverse']
    assert [v[0] for v in variants(BatchConfig(maps='pruned', prune_levels=(2,)))] == [
        'forward, pruned', 'reverse, pruned', 'forward, level 2', 'reverse, level 2']
    assert len(variants(BatchConfig())) == 4
    with pytest.raises(ConfigError):
        BatchConfig(maps='some')
    with pytest.raises(ConfigError):
        BatchConfig(random_start=True, repeat=RepeatSimConfig(rate=5.0, start_at=0.5))
    with pytest.raises(ConfigError):   # simulate takes no success radius: not silently kept
        BatchConfig(repeat=RepeatSimConfig(rate=5.0, success_radius=1.0))


def test_start_anywhere_and_a_kidnap_report_in_the_rendered_world(small_world, tmp_path):
    out_json = tmp_path / 's.json'
    common = ['repeat-sim', '--map', str(small_world['map']), '--seed', str(SEED), '--route',
              'straight', '--length-m', str(LENGTH), '--json', str(out_json), '--quiet',
              *[f'-p{name}:={value}' for name, value in SMALL.items()]]
    main(common + ['--start-at', '0.4'])
    summary = json.loads(out_json.read_text())
    assert summary['start_at'] == 0.4 and summary['arrived'], summary
    assert summary['localised_frames'] is not None and summary['localised_frames'] <= 3
    assert summary['localise_error_m'] <= 1.0
    assert summary['kidnap'] is None
    assert summary['heading_corrections'] == 0 and summary['compass_offset_deg'] == 0.0
    assert summary['jumps'] == 0 and summary['steady_frames'] == 0    # a straight route
    # the repeat's odometry frame turned by 90 deg: the localisation turns the compass back
    main(common + ['--start-at', '0.4', '--odom-yaw-offset-deg', '90'])
    summary = json.loads(out_json.read_text())
    assert summary['arrived'] and summary['localised_frames'] <= 3, summary
    assert summary['localise_error_m'] <= 1.0
    assert summary['heading_corrections'] == 1
    assert abs(summary['compass_offset_deg'] + 90.0) < 2.0
    # a kidnap is reported (here 4 m along an 8 m route: 28 % of the entries still match,
    # so it is not "stray"; the 10 m kidnap of the camera world is measured in the notes)
    main(common + ['--kidnap-at-m', '1.0', '--kidnap-by-m', '4.0'])
    kidnap = json.loads(out_json.read_text())['kidnap']
    assert kidnap is not None and kidnap['at_m'] >= 1.0 and kidnap['frame'] > 1
    assert set(kidnap) == {'frame', 'at_m', 'said_lost_frames', 'relocalised_frames',
                           'relocalise_error_m', 'blind_frames'}
    with pytest.raises(ConfigError):
        RepeatSimConfig(start_at=1.5)
    with pytest.raises(ConfigError):
        RepeatSimConfig(kidnap_at=-1.0)


def test_seed_lists():
    assert parse_seeds('0-3') == [0, 1, 2, 3]
    assert parse_seeds('1,5,7-9') == [1, 5, 7, 8, 9]
    with pytest.raises(ConfigError):
        parse_seeds('a-b')
    assert main(['repeat-sim']) == 1   # neither --map nor --seeds: an error, not a crash


def test_batch_runs_the_level_pruned_variants(small_world, tmp_path):
    # The seed's bag and map are already in the work folder, so the batch only repeats.
    tree = LandmarkTree.load(small_world['map'])
    level = 1
    pruned = tree.pruned(level).stats()
    assert pruned.entries < tree.stats().entries   # level 1 does cut this map
    (tmp_path / f'bag_{SEED}').mkdir()
    (tmp_path / f'route_{SEED}.ltmap').write_bytes(small_world['map'].read_bytes())
    config = BatchConfig(length_m=LENGTH, route='straight', overrides=dict(SMALL),
                         camera=str(small_world['camera_yaml']), prune_levels=(level,),
                         entries_fraction=0.5,
                         repeat=RepeatSimConfig(rate=5.0, time_factor=1.0))
    assert run_batch([SEED], tmp_path, config) == 0
    results = json.loads((tmp_path / 'results.json').read_text())
    by_name = {r['variant']: r for r in results}
    assert set(by_name) == {'forward', 'forward, pruned', 'reverse', 'reverse, pruned',
                            'forward, level 1', 'reverse, level 1'}
    for way in ('forward', 'reverse'):
        run = by_name[f'{way}, level 1']
        assert run['prune_level'] == level and run['reverse'] == (way == 'reverse')
        assert run['entries'] == pruned.entries and run['map_bytes'] == pruned.nbytes
        assert run['entries_fraction'] == pytest.approx(pruned.entries / tree.stats().entries)
        assert by_name[way]['prune_level'] == 0 and by_name[way]['entries_fraction'] == 1.0
        assert by_name[f'{way}, pruned']['entries'] <= 0.5 * tree.stats().entries
        assert run['route_length_m'] == by_name[way]['route_length_m']
    rows = [line.split(' | ')[0].lstrip('| ') for line in
            (tmp_path / 'table.md').read_text().splitlines()[2:8]]
    assert rows == ['forward', 'forward, pruned', 'forward, level 1', 'reverse',
                    'reverse, pruned', 'reverse, level 1']
    assert (tmp_path / f'run_{SEED}_reverse_level1.png').exists()
    text = (tmp_path / 'table.md').read_text()
    maps = text[text.index('Whole maps'):].splitlines()
    row = [line for line in maps if line.startswith(f'| {SEED} |')]
    assert len(row) == 1 and f'| {tree.stats().depth} | {len(tree)} |' in row[0]


def test_batch_prune_level_alone_repeats_the_level_cut(small_world, tmp_path):
    # --prune-level K in batch mode: the pruned variants are level K, not level K cut further
    # to the default 35 % of the entries (it was both, the docstring said "instead").
    from ltmap_ros.cli import build_parser
    from ltmap_ros.cli.repeat_sim import batch_config

    def parsed(*options: str) -> BatchConfig:
        return batch_config(build_parser().parse_args(['repeat-sim', '--seeds', '0', *options]))

    assert parsed('--prune-level', '1') == BatchConfig(prune_level=1, entries_fraction=None)
    assert parsed('--prune-level', '1', '--entries-fraction', '0.5') == \
        BatchConfig(prune_level=1, entries_fraction=0.5)
    assert parsed('--entries-fraction', '0.2') == BatchConfig(entries_fraction=0.2)
    with pytest.raises(ConfigError, match='prune_level or entries_fraction'):
        BatchConfig(entries_fraction=None)
    assert BatchConfig(entries_fraction=None, maps='whole').maps == 'whole'
    tree = LandmarkTree.load(small_world['map'])
    whole = tree.stats().entries
    # the shallowest level that keeps more than 40 % (more than a 35 % cut would)
    level = next(k for k, stats in enumerate(tree.level_stats(), 1) if stats.entries > 0.4 * whole)
    pruned = tree.pruned(level).stats()
    assert pruned.entries < whole
    (tmp_path / f'bag_{SEED}').mkdir()
    (tmp_path / f'route_{SEED}.ltmap').write_bytes(small_world['map'].read_bytes())
    config = BatchConfig(length_m=LENGTH, route='straight', overrides=dict(SMALL),
                         camera=str(small_world['camera_yaml']), prune_level=level,
                         entries_fraction=None, maps='pruned',
                         repeat=RepeatSimConfig(rate=5.0, time_factor=1.0))
    assert run_batch([SEED], tmp_path, config) == 0
    results = json.loads((tmp_path / 'results.json').read_text())
    assert sorted(r['variant'] for r in results) == ['forward, pruned', 'reverse, pruned']
    for run in results:
        assert run['prune_level'] == level and run['entries'] == pruned.entries
        assert run['map_bytes'] == pruned.nbytes


def test_batch_table_orders_levels_numerically():
    runs = [{'seed': 0, 'variant': name, 'arrived': True, 'goal_error_m': 0.1, 'state': 'arrived',
             'mean_path_deviation_m': 0.2, 'entries_fraction': fraction, 'viewframes': 3,
             'lost_frames': 0}
            for name, fraction in (('reverse, level 10', 0.9), ('forward, level 2', 0.4),
                                   ('forward', 1.0), ('forward, level 10', 0.9))]
    lines = table(runs, 0.5).splitlines()[2:]
    assert [line.split(' | ')[0] for line in lines] == [
        '| forward', '| forward, level 2', '| forward, level 10', '| reverse, level 10']
    assert '| 40 % |' in lines[1]


def test_prune_levels_is_batch_only_and_checked(small_world):
    assert main(['repeat-sim', '--map', str(small_world['map']), '--prune-levels', '2']) == 1
    assert main(['repeat-sim', '--seeds', '0', '--prune-levels', '0,2']) == 1


# -- real time (--real-time): the controller's cost charged in the simulated clock ------------

class FixedSpeedController:
    """Drives straight ahead at ``speed`` while following; arrives at ``goal_x`` [m].

    The image is the robot's x [m] (a fake renderer), so the controller knows where it is.
    It records the stamp of every image it is handed.
    """

    def __init__(self, speed: float = 0.5, timeout: float = 0.5, goal_x: float = np.inf):
        from types import SimpleNamespace

        self.config = SimpleNamespace(max_linear_speed=speed, image_timeout=timeout)
        self.navigator_config = SimpleNamespace(min_matches=1)
        self.speed, self.timeout, self.goal_x = speed, timeout, goal_x
        self.stamps: list[float] = []

    def start(self):
        self.running, self.last = True, None

    def add_image(self, image, stamp, yaw):
        from types import SimpleNamespace

        self.stamps.append(stamp)
        self.last = stamp
        state = 'arrived' if image[0] >= self.goal_x else 'following'
        self.running = state == 'following'
        return SimpleNamespace(state=state, target=0, matches=5)

    def command_at(self, now):
        from ltmap_ros.repeat import VelocityCommand

        if not self.running or self.last is None or now - self.last > self.timeout:
            return VelocityCommand.zero()
        return VelocityCommand(linear=(self.speed, 0.0, 0.0))


def fake_run(cost, length=4.0, goal_x=np.inf, **options):
    """Run a :class:`FixedSpeedController` on a straight route at 10 Hz (real time)."""
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits, Pose

    controller = FixedSpeedController(goal_x=goal_x, **{k: options.pop(k) for k in
                                                        ('speed', 'timeout') if k in options})
    route = Route(np.array([[0.0, 0.0], [length, 0.0]]))
    robot = DifferentialDrive(Pose.planar(0.0, 0.0, 0.0), DriveLimits(1.0, 1.0))
    options.setdefault('real_time', True)
    config = RepeatSimConfig(rate=10.0, time_factor=1.0, min_time=0.0, **options)
    simulation = RepeatSimulation(lambda pose: np.array([pose.x]), controller, robot, route,
                                  np.array([length, 0.0]), config, cost=cost)
    return simulation.run(), controller


def test_real_time_drops_the_frames_that_arrive_while_the_controller_is_busy():
    # 0.25 s per frame at 10 Hz: frame 1 (0.1 s) keeps the controller busy until 0.35 s, the
    # frames of 0.2 and 0.3 s are dropped, the next one processed is 0.4 s, and so on.
    result, controller = fake_run(lambda measured: 0.25)
    assert result.frames == 80                      # 4 m at 0.5 m/s, give-up factor 1
    expected = 0.1 + 0.3 * np.arange(len(controller.stamps))
    assert controller.stamps == pytest.approx(expected.tolist())
    assert len(controller.stamps) == 27             # 0.1, 0.4, ..., 7.9 s
    assert result.frames_dropped == 80 - 27
    # the answer to 7.9 s would come at 8.15 s, after the run ended
    assert result.latencies_s == pytest.approx([0.25] * 26)
    summary = result.summary()
    assert summary['real_time'] is True and summary['frames_dropped'] == 53
    assert summary['answered_fraction'] == pytest.approx(26 / 80)
    assert summary['latency_p50_ms'] == pytest.approx(250.0)
    assert summary['latency_p99_ms'] == pytest.approx(250.0)
    json.dumps(summary, allow_nan=False)


def test_real_time_latency_delays_the_command_in_the_simulated_clock():
    result, _ = fake_run(lambda measured: 0.25)
    # path[j] is the pose at (j + 1) / 10 s; the first command acts from 0.1 + 0.25 s on,
    # and the later ones keep it (each answer comes before the last one goes stale).
    times = 0.1 * (np.arange(len(result.path)) + 1.0)
    assert result.path[:, 0] == pytest.approx(0.5 * np.maximum(0.0, times - 0.35), abs=1e-9)
    # without real time the robot moves from the first frame on
    at_once, _ = fake_run(lambda measured: 0.25, real_time=False)
    assert at_once.path[1:, 0] == pytest.approx(0.05 * np.arange(1, len(at_once.path)))
    assert at_once.frames_dropped == 0 and at_once.latencies_s == pytest.approx(
        [0.0] * at_once.frames)


def test_real_time_arrival_takes_effect_after_the_cost():
    # arrived is decided on the image of the first frame at x >= 1 m; the robot drives on
    # at 0.5 m/s until that answer takes effect 0.25 s later
    result, controller = fake_run(lambda measured: 0.25, goal_x=1.0)
    assert result.state == 'arrived'
    arrived_at = controller.stamps[-1]
    assert result.duration_s == pytest.approx(arrived_at + 0.25)
    assert result.path[-1, 0] == pytest.approx(0.5 * (arrived_at + 0.25 - 0.35))
    assert result.path[-1, 0] - 1.0 >= 0.5 * 0.25 - 1e-9


def test_real_time_stale_answers_stop_the_robot():
    # an answer that comes more than image_timeout after its image started is stale: zero
    result, controller = fake_run(lambda measured: 0.6)
    assert len(controller.stamps) > 5 and np.all(result.path[:, 0] == 0.0)
    moving, _ = fake_run(lambda measured: 0.6, timeout=1.0)
    assert moving.path[-1, 0] > 1.0


def test_real_time_latest_policy_processes_the_newest_waiting_image():
    result, controller = fake_run(lambda measured: 0.25, busy_policy='latest')
    # the controller is never idle: it starts every 0.25 s, on the newest frame
    assert np.diff(controller.stamps) == pytest.approx([0.25] * (len(controller.stamps) - 1))
    assert np.all(result.latencies_s >= 0.25 - 1e-9)
    assert np.all(result.latencies_s <= 0.35 + 1e-9)
    assert result.latencies_s.size >= len(controller.stamps) - 1
    processed = len(controller.stamps)
    assert result.frames_dropped == result.frames - processed
    with pytest.raises(ConfigError):
        RepeatSimConfig(busy_policy='queue')
    with pytest.raises(ConfigError):
        RepeatSimConfig(cpu_slowdown=0.0)


def test_real_time_cost_is_the_measured_cpu_time_times_the_slowdown():
    seen: list[float] = []

    def cost(measured):
        seen.append(measured)
        return 0.0

    result, _ = fake_run(cost)
    assert len(seen) == result.frames and min(seen) >= 0.0
    assert result.cpu_costs_s == pytest.approx(seen)
    slowed, _ = fake_run(None, cpu_slowdown=1e6)   # any CPU time > 0.6 us is > 0.6 s
    assert slowed.frames_dropped > 0.5 * slowed.frames


def fresh_renderer(small_world):
    """Return a new renderer of the small world (its image noise starts from its seed again)."""
    from ltmap_ros.synth.render import Renderer, RenderOptions

    return Renderer(small_world['world'], small_world['renderer'].camera, RenderOptions())


def test_non_real_time_run_is_unchanged(small_world):
    # The recording's float math: rendering, ORB and numpy's float64 functions differ in the
    # last bit between CPUs (numpy uses SVML on AVX-512), and a closed loop amplifies that.
    # The street world of seed 0 tells the two apart (test_world_kinds).
    from test_world_kinds import _digest
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World

    probe = _digest(World.from_seed(0, route_config=RouteConfig(length_m=100.0)))
    if probe != 'ca5bff675d7c3a22':
        pytest.skip(f'float64 math of this CPU differs from that of the recording machine '
                    f'(street world digest {probe}); '
                    'test_real_time_at_zero_cost_drives_the_same_path checks the same property '
                    'here')
    # Recorded with the code before real time existed (main at 5de8d71): the same paths. The
    # map is the format 1 copy: format 2 quantises bearings (< 0.0025 deg), and that alone
    # moves a closed-loop path (by 2 frames here). The advance gate and homing on the
    # target's own entries (issue 11) and settling at the goal (issue 10) are switched off:
    # they change the path on purpose.
    import hashlib

    for reverse, frames, digest in (
            (False, 95, '72640f50b1c7d1860946bc1006dc6e41e49f891cd5e85a7b202e681e423039d2'),
            (True, 107, '7b50ec6a430fe975494e754a883874b81ffd632e05f96b2bc7833100911d5554')):
        result, _ = run_once(dict(small_world, renderer=fresh_renderer(small_world),
                                  map=small_world['map_v1']), reverse,
                             nav_advance_when_passed=False, nav_home_on_own_entries=False,
                             nav_goal_settle_frames=0, nav_goal_settle_seconds=0.0)
        assert result.frames == frames and result.state == 'arrived'
        assert hashlib.sha256(np.round(result.path, 9).tobytes()).hexdigest() == digest


def test_real_time_at_zero_cost_drives_the_same_path(small_world):
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits

    params = RepeatParameters(camera_yaml=str(small_world['camera_yaml']), **SMALL)
    route = small_world['world'].route
    paths = []
    for real_time in (False, True):
        renderer = fresh_renderer(small_world)
        tree = params.load_map(str(small_world['map']))
        controller = controller_from_parameters(params, tree, small_world['extractor'])
        config = RepeatSimConfig(rate=5.0, start_offset=0.3, real_time=real_time)
        robot = DifferentialDrive(start_pose(route, False, config),
                                  DriveLimits(params.max_linear_speed, params.max_angular_speed))
        simulation = RepeatSimulation(lambda pose: renderer.render(pose).image, controller,
                                      robot, route, route.xy_at(route.length), config,
                                      cost=lambda measured: 0.0)
        paths.append(simulation.run())
    at_once, timed = paths
    assert timed.frames == at_once.frames and timed.state == at_once.state == 'arrived'
    assert np.array_equal(timed.path, at_once.path)
    assert timed.frames_dropped == 0 and np.all(timed.latencies_s == 0.0)


def test_repeat_sim_real_time_json_and_batch_pass_through(small_world, tmp_path, monkeypatch):
    out_json = tmp_path / 'rt.json'
    main(['repeat-sim', '--map', str(small_world['map']), '--seed', str(SEED), '--route',
          'straight', '--length-m', str(LENGTH), '--json', str(out_json), '--quiet',
          '--rate', '10', '--real-time', '--give-up-factor', '2',
          *[f'-p{name}:={value}' for name, value in SMALL.items()]])
    summary = json.loads(out_json.read_text())
    assert summary['real_time'] is True and summary['cpu_slowdown'] == 1.0
    for key in ('frames_dropped', 'answered_fraction', 'latency_p50_ms', 'latency_p99_ms',
                'controller_cpu_p50_ms', 'controller_cpu_p99_ms'):
        assert summary[key] is not None, key
    assert 0.0 < summary['answered_fraction'] <= 1.0
    assert summary['latency_p99_ms'] >= summary['latency_p50_ms'] > 0.0
    # the batch hands the options to every run, and adds a real-time table
    import ltmap_ros.synth.repeat_sim as repeat_sim

    calls = []

    def fake_simulate(*args, **kwargs):
        calls.append(kwargs)
        return {'arrived': True, 'goal_error_m': 0.1, 'mean_path_deviation_m': 0.0,
                'lateral_rms_m': 0.0, 'lateral_max_m': 0.0, 'lateral_p95_m': 0.0,
                'seed': args[1], 'frames': 30, 'lost_frames': 0, 'state': 'arrived',
                'entries_fraction': 1.0,
                'viewframes': 3, 'real_time': True, 'frames_dropped': 20,
                'answered_fraction': 0.3, 'latency_p50_ms': 250.0, 'latency_p99_ms': 260.0,
                'controller_cpu_p50_ms': 50.0, 'controller_cpu_p99_ms': 60.0,
                'cpu_slowdown': 5.0}

    monkeypatch.setattr(repeat_sim, 'simulate', fake_simulate)
    (tmp_path / f'bag_{SEED}').mkdir()
    (tmp_path / f'route_{SEED}.ltmap').write_bytes(b'')
    run_batch([SEED], tmp_path, BatchConfig(repeat=RepeatSimConfig(
        rate=5.0, real_time=True, cpu_slowdown=5.0, busy_policy='latest')))
    assert len(calls) == 4 and all(c['real_time'] and c['cpu_slowdown'] == 5.0 and
                                   c['busy_policy'] == 'latest' for c in calls)
    text = (tmp_path / 'table.md').read_text()
    assert 'Real time (simulated clock)' in text
    assert '| forward | 1 | 20.0 | 30 % / 30 % | 250 | 260 / 260 | 50 | 5 |' in text
    assert main(['repeat-sim', '--seeds', '0', '--whole-only', '--prune-levels', '2']) == 1


def test_map_table_summarises_map_sizes_and_landmark_ranges():
    def run(seed, variant, entries, p50, sky):
        return {'seed': seed, 'variant': variant, 'viewframes': 10, 'entries': entries,
                'flat_entries': 1000, 'depth': seed + 3, 'bytes_per_100m': 2.0e6,
                'landmark_range_m': {'p10': 1.0, 'p50': p50, 'p90': 9.0, 'sky_fraction': sky}}

    runs = [run(0, 'forward', 900, 3.0, 0.1), run(1, 'forward', 700, 5.0, 0.3),
            run(0, 'reverse', 900, 3.0, 0.1)]
    lines = map_table(runs).splitlines()
    assert lines[2] == ('| forward | 2 | 10 | 800 | 80.0 % | 4 / 4 | 2000 | 1.0 / 4.0 / 9.0 '
                        '| 20.0 % |')
    assert lines[3].startswith('| reverse | 1 | 10 | 900 | 90.0 % | 3 / 3 |')
    assert map_table([{'seed': 0, 'variant': 'forward'}]).splitlines()[2] == \
        '| forward | 1 |  |  |  |  |  |  |  |'


def test_whole_only_batches_repeat_the_whole_map_both_ways():
    assert [name for name, _, _ in variants(BatchConfig(maps='whole'))] == [
        'forward', 'reverse']
    assert len(variants(BatchConfig(prune_levels=(2,)))) == 6


def test_start_at_option():
    from ltmap_ros.cli.repeat_sim import start_at

    assert start_at(None) is None and start_at('0.3') == 0.3
    assert start_at('random', batch=True) is None
    with pytest.raises(ConfigError, match='random is for --seeds'):
        start_at('random')
    with pytest.raises(ConfigError):
        start_at('half', batch=True)


def test_a_single_run_and_every_batch_run_get_the_same_per_run_options():
    import dataclasses
    import inspect

    from ltmap_ros.cli import build_parser
    from ltmap_ros.cli.repeat_sim import batch_config, repeat_config
    from ltmap_ros.synth.repeat_sim import simulate

    options = ['--rate', '2.5', '--give-up-factor', '2', '--start-offset', '0.5',
               '--start-yaw-deg', '30', '--start-at', '0.25', '--odom-yaw-offset-deg', '90',
               '--kidnap-at-m', '3', '--kidnap-by-m', '-4', '--real-time', '--cpu-slowdown',
               '2', '--busy-policy', 'latest']
    args = build_parser().parse_args(['repeat-sim', '--seeds', '0', *options])
    repeat = repeat_config(args)
    assert batch_config(args).repeat == repeat
    # every option set above differs from the batch's default, and each reached the config
    changed = {f.name for f in dataclasses.fields(repeat)
               if getattr(repeat, f.name) != getattr(DEFAULT_REPEAT, f.name)}
    kept = {'min_time', 'success_radius'}        # simulate takes neither
    assert changed == {f.name for f in dataclasses.fields(repeat)} - kept
    assert repeat.start_yaw_offset == pytest.approx(np.radians(30.0))
    # simulate takes every one of them, under its own name for the start yaw
    passed = simulate_options(repeat)
    assert set(passed) <= set(inspect.signature(simulate).parameters)
    assert passed['start_yaw'] == repeat.start_yaw_offset and passed['rate'] == 2.5
    assert len(passed) == len(changed)
    # the default batch runs at simulate's default rate, as the CLI does
    assert DEFAULT_REPEAT.rate == inspect.signature(simulate).parameters['rate'].default == \
        build_parser().parse_args(['repeat-sim']).rate
    assert batch_config(build_parser().parse_args(['repeat-sim', '--seeds', '0'])) == \
        BatchConfig(entries_fraction=0.35)
