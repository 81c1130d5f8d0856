"""Teach session, node parameter tables and parameter files (config/teach.yaml)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import sys

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from ltmap_ros.core.angles import wrap_angle
from ltmap_ros.core.errors import ConfigError, LtmapError
from ltmap_ros.core.tree import LandmarkTree, TreeConfig
from ltmap_ros.node_params import ReplayParameters, SimulateParameters
from ltmap_ros.params import (from_mapping, load_parameters, parameter_specs,
                              read_parameter_file, render_parameter_file)
from ltmap_ros.repeat import RepeatParameters
from ltmap_ros.teach import (CompassConfig, TEACH_NODE_NAME, TeachConfig, TeachParameters,
                             TeachSession)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from teach_repeat_support import PointWorld  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TREE = TreeConfig(max_hamming=50, max_angle=math.radians(2.0))


def teach_line(world: PointWorld, mode: str = 'odometry', frames: int = 81,
               yaw_of=lambda i: 0.0, config: TeachConfig | None = None) -> TeachSession:
    """Teach a straight 16 m route along x, the robot's heading wobbling by ``yaw_of(i)``."""
    session = TeachSession(None, TREE, config or TeachConfig(), CompassConfig(mode=mode))
    for i in range(frames):
        x, yaw = -8.0 + 0.2 * i, yaw_of(i)
        session.add_viewframe(world.view(x, 0.0, yaw), 0.1 * i, yaw, np.array([x, 0.0, 0.0]))
    session.finish()
    return session


# ------------------------------------------------------------------ parameter tables and files

@pytest.mark.parametrize('cls, node, name', [(TeachParameters, 'teach', 'teach.yaml'),
                                             (RepeatParameters, 'repeat', 'repeat.yaml'),
                                             (SimulateParameters, 'simulate', 'simulate.yaml'),
                                             (ReplayParameters, 'replay', 'replay.yaml')])
def test_config_file_holds_every_parameter_with_its_default(cls, node, name):
    path = REPO / 'config' / name
    values = read_parameter_file(path, node)
    names = [spec.name for spec in parameter_specs(cls)]
    assert sorted(values) == sorted(names)
    for spec in parameter_specs(cls):
        value = values[spec.name]
        if spec.kind is tuple:   # a YAML list
            assert isinstance(value, list), spec.name
            value = tuple(value)
        assert value == spec.default, spec.name
        assert type(value) is spec.kind, spec.name
    text = path.read_text()
    for spec in parameter_specs(cls):   # each parameter has a comment line right above it
        lines = text.splitlines()
        at = next(i for i, line in enumerate(lines) if line.strip().startswith(spec.name + ':'))
        assert lines[at - 1].strip().startswith('#'), spec.name


def test_parameter_table_documents_units_and_ranges():
    specs = {spec.name: spec for spec in parameter_specs(RepeatParameters)}
    assert specs['max_linear_speed'].unit == 'm/s'
    assert specs['max_angular_speed'].unit == 'rad/s'
    assert specs['image_timeout'].unit == 's'
    assert specs['drive'].choices == ('differential', 'holonomic')
    assert specs['direction'].choices == ('forward', 'reverse')
    assert specs['compass'].choices == ('odometry', 'imu', 'visual', 'none')
    for spec in specs.values():
        assert spec.description and spec.runtime in ('live', 'restart', 'never')
        if spec.unit:
            assert f'[{spec.unit}]' in spec.full_description()
    assert {'image_topic', 'compressed', 'image_reliability', 'compass', 'map_path',
            'camera_yaml', 'prune_level', 'max_entries', 'direction', 'goal', 'drive',
            'max_linear_speed', 'max_angular_speed', 'stamped_cmd_vel',
            'image_timeout'} <= set(specs)
    teach = {spec.name for spec in parameter_specs(TeachParameters)}
    assert {'image_topic', 'compressed', 'image_reliability', 'compass', 'map_path',
            'camera_yaml', 'prune_level', 'max_entries'} <= teach


def test_render_then_read_round_trips(tmp_path):
    values = {'tree_max_angle_deg': 3.5, 'compass': 'visual', 'max_entries': 1000,
              'camera_yaml': 'my: camera.yaml', 'map_frame': 'true'}
    path = tmp_path / 'teach.yaml'
    path.write_text(render_parameter_file(TeachParameters, 'teach', 'a header', values))
    params = load_parameters(TeachParameters, path, TEACH_NODE_NAME)
    for name, value in values.items():
        assert getattr(params, name) == value


def test_wildcard_section_nested_names_and_node_priority(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n    max_entries: 7\n'
                    '/teach:\n  ros__parameters:\n    max_entries: 9\n'
                    '    nested:\n      value: 1\n')
    assert read_parameter_file(path, 'teach') == {'use_sim_time': True, 'max_entries': 9,
                                                  'nested.value': 1}
    only_wildcard = tmp_path / 'w.yaml'
    only_wildcard.write_text('/**:\n  ros__parameters:\n    max_entries: 7\n    foo: 1\n')
    assert load_parameters(TeachParameters, only_wildcard, 'teach').max_entries == 7
    with pytest.raises(ConfigError, match='unknown parameter'):
        load_parameters(TeachParameters, path, 'teach')   # nested.value is no teach parameter


@pytest.mark.parametrize('text, match', [
    ('teach:\n  ros__parameters:\n    tree_max_angle_deg: 500.0\n', r'tree_max_angle_deg.*180'),
    ('teach:\n  ros__parameters:\n    compass: magnetic\n', r'compass.*odometry\|imu'),
    ('teach:\n  ros__parameters:\n    compressed: 1\n', r'compressed.*bool'),
    ('teach:\n  ros__parameters:\n    max_entries: 2.5\n', r'max_entries.*integer'),
    ('teach:\n  ros__parameters:\n    orb_n_features: "800"\n', r'orb_n_features.*number'),
    ('teach:\n  ros__parameters:\n    tree_max_angel_deg: 2.0\n', r'unknown.*tree_max_angel'),
    ('repeat:\n  ros__parameters:\n    max_linear_speed: 1.0\n', r'no section for node'),
    ('teach: [1, 2]\n', r'ros__parameters'),
    ('teach:\n  ros__parameters: {a: [\n', r'not valid YAML'),
])
def test_bad_parameter_files_are_refused_with_a_reason(tmp_path, text, match):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_parameters(TeachParameters, path, 'teach')


def test_missing_file_and_cross_field_checks(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_parameters(TeachParameters, tmp_path / 'none.yaml', 'teach')
    with pytest.raises(ConfigError, match='goal_threshold'):
        from_mapping(RepeatParameters, {'nav_goal_threshold': 0.1,
                                        'nav_arrival_threshold': 0.01})
    params = from_mapping(RepeatParameters, {'max_linear_speed': 1})   # int for float
    assert params.max_linear_speed == 1.0 and isinstance(params.max_linear_speed, float)
    assert params.repeat_config().max_linear_speed == 1.0


def test_parameters_build_the_component_configs():
    params = TeachParameters(tree_max_angle_deg=4.0, acquire_max_angle_deg=10.0,
                             max_entries=500, compass='visual',
                             compass_inlier_angle_deg=2.0)
    assert params.tree_config().max_angle == pytest.approx(math.radians(4.0))
    assert params.teach_config().max_angle == pytest.approx(math.radians(10.0))
    assert params.teach_config().max_entries == 500
    compass = params.compass_config()
    assert compass.mode == 'visual' and compass.inlier_angle == pytest.approx(math.radians(2))
    nav = RepeatParameters(nav_homing_max_angle_deg=0.0).navigator_config()
    assert nav.homing_max_angle is None
    with pytest.raises(ConfigError):
        TeachConfig(min_match_fraction=1.5)
    with pytest.raises(ConfigError):
        CompassConfig(mode='magnetic')


# ------------------------------------------------------------------ the teach session

def test_first_and_last_frames_are_acquired_and_leaves_follow_the_route():
    session = teach_line(PointWorld(1))
    stats = session.tree.stats()
    assert 5 <= stats.viewframes <= 60
    xs = [leaf.position[0] for leaf in session.tree.leaves()]
    assert xs[0] == pytest.approx(-8.0) and xs[-1] == pytest.approx(8.0)
    assert np.all(np.diff(xs) > 0)
    assert session.summary()['frames'] == 81
    assert session.finish() is None   # the last frame already is a viewframe


def test_acquisition_follows_the_similarity_threshold():
    world = PointWorld(2)
    coarse = teach_line(world, config=TeachConfig(acquire_threshold=0.01))
    fine = teach_line(world, config=TeachConfig(acquire_threshold=0.001))
    assert fine.tree.stats().viewframes > coarse.tree.stats().viewframes + 3
    session = TeachSession(None, TREE, TeachConfig(acquire_threshold=0.004),
                           CompassConfig(mode='none'))
    results = [session.add_viewframe(world.view(-8.0 + 0.2 * i, 0.0, 0.0), 0.1 * i)
               for i in range(40)]
    assert results[0].acquired and results[0].reason == 'first'
    for result in results[1:]:
        if result.reason == 'similarity':
            assert result.similarity > 0.004
        if not result.acquired:
            assert result.similarity <= 0.004 and result.leaf is None


def test_unrelated_view_is_acquired_for_lack_of_matches():
    session = TeachSession(None, TREE, TeachConfig(), CompassConfig(mode='none'))
    session.add_viewframe(PointWorld(3).view(0.0, 0.0, 0.0), 0.0)
    result = session.add_viewframe(PointWorld(4).view(0.0, 0.0, 0.0), 0.1)
    assert result.acquired and result.reason == 'matches' and result.matches < 20


def test_odometry_compass_makes_the_map_independent_of_the_heading():
    world = PointWorld(5)
    straight = teach_line(world, 'odometry')
    wobbly = teach_line(world, 'odometry', yaw_of=lambda i: 0.6 * math.sin(i / 7.0))
    a, b = straight.tree.stats(), wobbly.tree.stats()
    assert (a.viewframes, a.entries, a.depth) == (b.viewframes, b.entries, b.depth)
    for va, vb in zip(straight.tree.viewframes(), wobbly.tree.viewframes()):
        np.testing.assert_allclose(va.bearings, vb.bearings, atol=1e-6)
    unaligned = teach_line(world, 'none', yaw_of=lambda i: 0.6 * math.sin(i / 7.0))
    assert unaligned.tree.stats().viewframes > a.viewframes


def test_visual_compass_tracks_the_heading_from_far_landmarks():
    world = PointWorld(6)
    yaw_of = lambda i: 0.5 + 0.8 * math.sin(i / 15.0)   # noqa: E731
    session = TeachSession(None, TREE, TeachConfig(), CompassConfig(mode='visual'))
    errors = []
    for i in range(81):
        x = -8.0 + 0.2 * i
        result = session.add_viewframe(world.view(x, 0.0, yaw_of(i)), 0.1 * i)
        # map frame = base frame of the first view, so the yaw is relative to yaw_of(0)
        errors.append(abs(wrap_angle(result.yaw - (yaw_of(i) - yaw_of(0)))))
    assert max(errors) < math.radians(1.0)


def test_compass_odometry_needs_a_yaw():
    session = TeachSession(None, TREE, TeachConfig(), CompassConfig(mode='odometry'))
    with pytest.raises(LtmapError, match='needs a yaw'):
        session.add_viewframe(PointWorld(7).view(0.0, 0.0, 0.0), 0.0, None)
    with pytest.raises(LtmapError, match='extractor'):
        session.add_image(np.zeros((8, 8), np.uint8), 0.0, 0.0)


def test_budget_is_kept_while_teaching_and_prune_on_request():
    world = PointWorld(8)
    full = teach_line(world)
    budget = full.tree.stats().entries // 3
    session = TeachSession(None, TREE, TeachConfig(max_entries=budget),
                           CompassConfig(mode='odometry'))
    level_one = []
    for i in range(81):
        x = -8.0 + 0.2 * i
        result = session.add_viewframe(world.view(x, 0.0, 0.0), 0.1 * i, 0.0,
                                       np.array([x, 0.0, 0.0]))
        stats = session.tree.stats()
        level_one.append(stats.entries_by_level[1] if len(stats.entries_by_level) > 1 else 0)
        if level_one[-1] <= budget:
            assert stats.entries <= budget
        if result.acquired:
            assert result.leaf == stats.viewframes - 1
    assert session.tree.stats().entries < full.tree.stats().entries
    depth = full.tree.stats().depth
    full.prune(3)
    assert full.tree.stats().depth <= 3 < depth
    with pytest.raises(ConfigError):
        full.prune(0)


def test_same_input_gives_the_same_map(tmp_path):
    from ltmap_ros.core.tree import LandmarkTree

    world = PointWorld(9)
    first, second = teach_line(world, 'visual'), teach_line(world, 'visual')
    first.save(tmp_path / 'a.ltmap')
    second.save(tmp_path / 'b.ltmap')
    a, b = LandmarkTree.load(tmp_path / 'a.ltmap'), LandmarkTree.load(tmp_path / 'b.ltmap')
    assert a.stats() == b.stats() == first.tree.stats()
    for va, vb in zip(a.viewframes(), b.viewframes()):
        np.testing.assert_array_equal(va.descriptors, vb.descriptors)
        np.testing.assert_array_equal(va.bearings, vb.bearings)


def test_config_files_are_generated_from_the_tables(tmp_path):
    from ltmap_ros.param_files import write_config_files

    for path in write_config_files(tmp_path):
        assert path.read_text() == (REPO / 'config' / path.name).read_text(), (
            f'config/{path.name} is stale: run python -m ltmap_ros.param_files')


@pytest.mark.parametrize('cls, node', [(TeachParameters, 'teach'), (RepeatParameters, 'repeat')])
def test_default_files_say_which_budget_strategy_they_use_and_why(cls, node):
    from ltmap_ros.param_files import STRATEGY_WHY, strategy_note

    default = {spec.name: spec.default for spec in parameter_specs(cls)}['budget_strategy']
    note = strategy_note(cls)
    assert note.startswith(f'Budget strategy: {default}.')
    assert ' '.join(STRATEGY_WHY[default].split()) in ' '.join(note.split())
    path = REPO / 'config' / f'{node}.yaml'
    header = [line[2:] for line in path.read_text().splitlines() if line.startswith('# ')]
    assert ' '.join(note.split()) in ' '.join(header)
    # the file's budget_strategy line is the strategy its header names
    assert read_parameter_file(path, node)['budget_strategy'] == default


def test_level_pruning_overlay_sets_the_paper_pruning_and_the_tree_options(tmp_path):
    from ltmap_ros.param_files import LEVEL_PRUNING, LEVEL_PRUNING_FILE

    path = REPO / 'config' / LEVEL_PRUNING_FILE
    sections = dict(LEVEL_PRUNING)
    assert read_parameter_file(path, 'teach') == sections['teach']
    assert read_parameter_file(path, 'repeat') == sections['repeat']
    teach = load_parameters(TeachParameters, path, 'teach')
    tree = teach.tree_config()
    assert (tree.min_shared_view_fraction, tree.push_down_fraction, tree.prune_keeps_ends) == \
        (0.1, 0.7, True)
    assert teach.teach_config().min_track_frames == 3
    assert teach.budget_strategy == 'levels' and teach.prune_level == 0
    repeat = load_parameters(RepeatParameters, path, 'repeat')
    assert (repeat.prune_level, repeat.budget_strategy, repeat.max_entries) == (3, 'levels', 0)
    # layered after the full file (as the nodes and the demo give them), it wins
    merged = {**read_parameter_file(REPO / 'config' / 'repeat.yaml', 'repeat'),
              **read_parameter_file(path, 'repeat')}
    assert from_mapping(RepeatParameters, merged).prune_level == 3


def test_compact_map_overlay_sets_the_tracking_and_tree_options():
    from ltmap_ros.param_files import COMPACT_MAP, COMPACT_MAP_FILE

    path = REPO / 'config' / COMPACT_MAP_FILE
    sections = dict(COMPACT_MAP)
    assert set(sections) == {'teach'}
    assert read_parameter_file(path, 'teach') == sections['teach']
    teach = load_parameters(TeachParameters, path, 'teach')
    assert teach.teach_config().track_max_angle > 0.0
    assert not teach.tree_config().uses_identity_gate  # levels.yaml has the gate
    # layered after teach.yaml, it wins; what it does not set keeps teach.yaml's value
    merged = {**read_parameter_file(REPO / 'config' / 'teach.yaml', 'teach'),
              **read_parameter_file(path, 'teach')}
    params = from_mapping(TeachParameters, merged)
    assert params.min_track_frames == sections['teach']['min_track_frames']
    assert params.budget_strategy == TeachParameters().budget_strategy


def test_level_map_overlay_sets_the_identity_gate_and_prune_level_2():
    from ltmap_ros.param_files import LEVEL_MAP, LEVEL_MAP_FILE

    path = REPO / 'config' / LEVEL_MAP_FILE
    sections = dict(LEVEL_MAP)
    assert set(sections) == {'teach', 'repeat'}
    assert read_parameter_file(path, 'teach') == sections['teach']
    teach = load_parameters(TeachParameters, path, 'teach')
    assert teach.teach_config().track_max_angle > 0.0
    assert teach.tree_config().uses_identity_gate
    assert teach.tree_config().prune_keeps_ends
    repeat = load_parameters(RepeatParameters, path, 'repeat')
    assert (repeat.prune_level, repeat.budget_strategy) == (2, 'levels')
    # the navigator rule these maps need on the way home is the repeat default
    assert repeat.navigator_config().passed_own_entries


def test_fine_level_overlay_is_levels_yaml_with_denser_viewframes_and_a_smaller_share():
    from ltmap_ros.param_files import FINE_LEVEL_MAP_FILE, LEVEL_MAP_FILE

    fine = load_parameters(TeachParameters, REPO / 'config' / FINE_LEVEL_MAP_FILE, 'teach')
    levels = load_parameters(TeachParameters, REPO / 'config' / LEVEL_MAP_FILE, 'teach')
    changed = {name for name in _fields(fine) if getattr(fine, name) != getattr(levels, name)}
    assert changed == {'acquire_threshold', 'tree_min_shared_view_fraction'}
    assert fine.acquire_threshold < levels.acquire_threshold
    assert fine.tree_min_shared_view_fraction < levels.tree_min_shared_view_fraction
    assert fine.map_descriptor_bits == levels.map_descriptor_bits == 64
    repeat = load_parameters(RepeatParameters, REPO / 'config' / FINE_LEVEL_MAP_FILE, 'repeat')
    assert (repeat.prune_level, repeat.budget_strategy) == (2, 'levels')


def test_overlay_renders_only_its_rows_and_refuses_unknown_ones(tmp_path):
    from ltmap_ros.params import render_parameter_overlay

    text = render_parameter_overlay([(TeachParameters, 'teach', {'max_entries': 12}),
                                     (RepeatParameters, 'repeat', {'prune_level': 2})], 'hi')
    path = tmp_path / 'overlay.yaml'
    path.write_text(text)
    assert text.startswith('# hi\n')
    assert read_parameter_file(path, 'teach') == {'max_entries': 12}
    assert read_parameter_file(path, 'repeat') == {'prune_level': 2}
    with pytest.raises(ConfigError, match='unknown parameter'):
        render_parameter_overlay([(TeachParameters, 'teach', {'prune_levle': 2})])
    with pytest.raises(ConfigError, match='prune_level'):
        render_parameter_overlay([(RepeatParameters, 'repeat', {'prune_level': -1})])


# ------------------------------------------------------------------ ltmap teach on a bag

@pytest.fixture(scope='module')
def tiny_bag(tmp_path_factory):
    """Return a bag of a 4 m straight route, 160 x 160 px camera, 2 Hz: a handful of frames."""
    from ltmap_ros.cli import main

    bag = tmp_path_factory.mktemp('teach_bag') / 'bag'
    assert main(['make-bag', '--out', str(bag), '--seed', '3', '--route', 'straight',
                 '--length-m', '4', '--rate', '2', '--speed', '0.5', '--scale', '0.25',
                 '--quiet']) == 0
    return bag


SMALL_ORB = ['-p', 'orb_n_features:=200', '-p', 'orb_edge_threshold:=9',
             '-p', 'orb_patch_size:=9']


def test_teach_command_gives_the_same_map_as_the_session(tiny_bag, tmp_path):
    import json

    from ltmap_ros.bag.reader import BagReader
    from ltmap_ros.cli import main
    from ltmap_ros.core import mapfile
    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.bag.frames import bag_frames

    out, summary = tmp_path / 'route.ltmap', tmp_path / 'route.json'
    assert main(['teach', str(tiny_bag), '--out', str(out), '--json', str(summary),
                 '--quiet', *SMALL_ORB]) == 0
    taught = LandmarkTree.load(out)
    report = json.loads(summary.read_text())
    assert report['viewframes'] == taught.stats().viewframes >= 2
    assert report['entries'] == taught.stats().entries
    with BagReader(tiny_bag) as bag:
        frames = list(bag_frames(bag, '/camera/image_raw', 'odometry', '/odom', '/imu'))
        assert len(frames) == bag.topics['/camera/image_raw'].count == report['frames']
    params = TeachParameters(camera_yaml=str(tiny_bag / 'camera.yaml'), orb_n_features=200,
                             orb_edge_threshold=9, orb_patch_size=9)
    session = TeachSession.from_parameters(params)
    for image, stamp, yaw, position in frames:
        assert yaw is not None and position is not None
        session.add_image(image, stamp, yaw, position)
    session.finish()
    assert session.tree.stats() == taught.stats()
    # the file holds exactly the session's tree, its bearings octahedral-coded (format 2)
    with np.load(out, allow_pickle=False) as npz:
        for name, array in mapfile.file_arrays(session.tree).items():
            np.testing.assert_array_equal(npz[name], array)
    for a, b in zip(session.tree.viewframes(), taught.viewframes()):
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        chord = np.linalg.norm(a.bearings - b.bearings, axis=1)
        assert np.degrees(2.0 * np.arcsin(chord / 2.0)).max() <= mapfile.BEARING_MAX_ERROR_DEG
    first = taught.leaves()[0].position
    last = taught.leaves()[-1].position
    assert np.linalg.norm(first[:2]) < 0.3 and np.linalg.norm(last[:2] - [4.0, 0.0]) < 0.3


def test_teach_command_refuses_to_overwrite_and_bad_options(tiny_bag, tmp_path):
    from ltmap_ros.cli import main

    out = tmp_path / 'route.ltmap'
    out.write_bytes(b'keep me')
    assert main(['teach', str(tiny_bag), '--out', str(out), '--quiet', *SMALL_ORB]) == 1
    assert out.read_bytes() == b'keep me'
    assert main(['teach', str(tiny_bag), '--out', str(tmp_path / 'x.ltmap'), '--quiet',
                 '-p', 'tree_max_angle_deg:=999.0']) == 1
    assert main(['teach', str(tiny_bag), '--out', str(tmp_path / 'y.ltmap'), '--quiet',
                 '-p', 'image_topic:=/nope']) == 1
    assert not (tmp_path / 'x.ltmap').exists() and not (tmp_path / 'y.ltmap').exists()


# ------------------------------------------------------------------ core defaults = parameters

def test_a_session_saves_its_map_with_shortened_descriptors_and_keeps_them_whole(tmp_path):
    from ltmap_ros.core import mapfile
    from ltmap_ros.core.tree import LandmarkTree

    whole = teach_line(PointWorld(9))
    params = TeachParameters(map_descriptor_bits=128)
    session = teach_line(PointWorld(9), config=params.teach_config())
    assert session.config.descriptor_bits == 128
    assert session.tree.config.descriptor_bits == 256   # taught with whole descriptors
    session.save(tmp_path / 'short.ltmap')
    whole.save(tmp_path / 'whole.ltmap')
    assert mapfile.read_header(tmp_path / 'short.ltmap')['version'] == 4
    short = LandmarkTree.load(tmp_path / 'short.ltmap')
    assert short.config.descriptor_bits == 128
    assert short.stats().entries == whole.tree.stats().entries
    summary = session.summary()
    assert summary['descriptor_bits'] == 128 and whole.summary()['descriptor_bits'] == 256
    assert summary['bytes'] == short.stats().nbytes < whole.summary()['bytes']
    for va, vb in zip(short.viewframes(), whole.tree.viewframes()):
        np.testing.assert_array_equal(va.descriptors[:, :16], vb.descriptors[:, :16])
        assert not va.descriptors[:, 16:].any()
    with pytest.raises(ConfigError, match='map_descriptor_bits'):
        TeachParameters(map_descriptor_bits=100)
    with pytest.raises(ConfigError, match='descriptor_bits'):
        TeachConfig(descriptor_bits=32)


def _fields(config) -> dict:
    return {item.name: getattr(config, item.name) for item in dataclasses.fields(config)}


def test_core_config_defaults_are_the_parameter_defaults():
    # a core config built with no arguments behaves as the nodes do with their default
    # parameters (the paper simulation writes its own settings out: paper.simulation.PAPER_*)
    from ltmap_ros.core.navigator import NavigatorConfig
    from ltmap_ros.repeat import RepeatConfig
    from ltmap_ros.synth.closed_loop import ClosedLoopConfig
    from ltmap_ros.vision.orb import OrbConfig

    teach, repeat = TeachParameters(), RepeatParameters()
    pairs = [(teach.tree_config(), TreeConfig()), (teach.orb_config(), OrbConfig()),
             (teach.compass_config(), CompassConfig()), (teach.teach_config(), TeachConfig()),
             (repeat.navigator_config(), NavigatorConfig()),
             (repeat.repeat_config(), RepeatConfig()),
             (SimulateParameters().motion(), ClosedLoopConfig())]
    for from_parameters, default in pairs:
        assert type(from_parameters) is type(default)
        assert _fields(from_parameters) == _fields(default), type(default).__name__


def test_a_shared_row_can_take_another_run_time_rule_in_a_subclass_table():
    from ltmap_ros.params import with_runtime
    from ltmap_ros.teach import CameraInputParameters

    teach = {spec.name: spec for spec in parameter_specs(TeachParameters)}
    repeat = {spec.name: spec for spec in parameter_specs(RepeatParameters)}
    assert list(teach)[:20] == list(repeat)[:20]   # the shared rows keep their place
    for name in ('compass_seed', 'compass_inlier_angle_deg'):
        assert (teach[name].runtime, repeat[name].runtime) == ('never', 'restart')
        assert dataclasses.replace(teach[name], runtime='restart') == repeat[name]
    with pytest.raises(ConfigError, match='no parameter'):
        with_runtime(CameraInputParameters, 'nope', 'live')
    with pytest.raises(ConfigError, match='run-time rule'):
        with_runtime(CameraInputParameters, 'compass_seed', 'sometimes')


# ------------------------------------------------------------------ landmark tracking

def _tracked_views(count: int, seed: int = 3):
    """Return views of 30 landmarks drifting 0.5 deg a frame, descriptors changing slowly.

    Landmarks 0-19 are seen in every frame; 20-29 flicker (each seen in one frame only);
    every frame flips 2 new bits of each persistent descriptor (after 20 frames the first and
    the last sighting are 40 bits apart: far for one match, near for consecutive frames).
    """
    from ltmap_ros.core.viewframe import Viewframe

    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    angles = np.arange(20) * 0.3
    views = []
    for k in range(count):
        descriptors = base.copy()
        for bit in range(2 * k):  # the same bits stay flipped: a slow drift
            descriptors[:, (bit * 7) % 32] ^= np.uint8(1 << (bit % 8))
        turned = angles + math.radians(0.5) * k
        flicker = rng.uniform(0, 2 * math.pi, 1)
        azimuths = np.concatenate([turned, flicker])
        bearings = np.stack([np.cos(azimuths), np.sin(azimuths), np.zeros(len(azimuths))], 1)
        views.append(Viewframe(bearings, np.concatenate(
            [descriptors, rng.integers(0, 256, (1, 32), dtype=np.uint8)])))
    return views, base


def _teach_views(views, **config) -> tuple[TeachSession, list]:
    session = TeachSession(None, TREE, TeachConfig(min_matches=0, min_match_fraction=0.0,
                                                   acquire_threshold=100.0, **config),
                           CompassConfig(mode='none'))
    results = [session.add_viewframe(view, 0.1 * k) for k, view in enumerate(views)]
    results.append(session.finish())
    return session, results


def test_a_tracked_landmark_keeps_the_descriptor_of_its_first_sighting():
    views, base = _tracked_views(12)
    session, _ = _teach_views(views, track_max_angle=math.radians(2.0))
    last = session.tree.viewframe(-1)  # the final frame, acquired by finish()
    kept = {bytes(d) for d in last.descriptors}
    assert all(bytes(d) in kept for d in base)  # 12 frames later: still the first sighting's
    untracked, _ = _teach_views(views)
    assert not any(bytes(d) in {bytes(x) for x in untracked.tree.viewframe(-1).descriptors}
                   for d in base)


def test_landmarks_seen_in_too_few_frames_are_not_stored_and_frames_are_decided_late():
    views, _ = _tracked_views(8)
    session, results = _teach_views(views, track_max_angle=math.radians(2.0),
                                    min_track_frames=3)
    # the first two frames wait for their tracks' counts; the first is acquired on the third
    assert [r.acquired for r in results[:2]] == [False, False]
    assert results[2].acquired and results[2].frame == 0 and results[2].reason == 'first'
    final = results[-1]
    assert final is not None and final.acquired and final.frame == 7
    for k in range(len(session.tree)):
        assert len(session.tree.viewframe(k)) == 20  # the flickering landmark is dropped
    everything, _ = _teach_views(views, track_max_angle=math.radians(2.0))
    assert len(everything.tree.viewframe(0)) == 21


def test_the_ends_keep_their_short_tracks_with_min_track_keeps_ends():
    views, _ = _tracked_views(8)
    session, results = _teach_views(views, track_max_angle=math.radians(2.0),
                                    min_track_frames=3, min_track_keeps_ends=True)
    assert [r.reason for r in results if r is not None and r.acquired] == ['first', 'final']
    # the first and the final viewframe keep the flickering landmark, as without the filter
    assert [len(session.tree.viewframe(k)) for k in range(len(session.tree))] == [21, 21]
    plain, _ = _teach_views(views, track_max_angle=math.radians(2.0), min_track_frames=3)
    assert [len(plain.tree.viewframe(k)) for k in range(len(plain.tree))] == [20, 20]
    # every frame acquired (for lack of matches): only the first keeps everything, the last
    # is acquired by the rules (no final frame is left for finish)
    every = TeachSession(None, TREE, TeachConfig(min_matches=25, track_max_angle=math.radians(
        2.0), min_track_frames=3, min_track_keeps_ends=True), CompassConfig(mode='none'))
    for k, view in enumerate(views):
        every.add_viewframe(view, 0.1 * k)
    assert every.finish() is None
    assert [len(every.tree.viewframe(k)) for k in range(len(every.tree))] == [21] + [20] * 7
    assert TeachParameters(track_max_angle_deg=8.0, min_track_frames=3,
                           min_track_keeps_ends=True).teach_config().min_track_keeps_ends


def test_tracking_configuration_is_checked():
    with pytest.raises(ConfigError, match='min_track_frames'):
        TeachConfig(min_track_frames=3)  # needs tracking
    with pytest.raises(ConfigError, match='track_max_angle'):
        TeachConfig(track_max_angle=-0.1)
    params = TeachParameters(track_max_angle_deg=8.0, min_track_frames=3,
                             tree_min_shared_view_fraction=0.1, tree_push_down_fraction=0.7,
                             tree_prune_keeps_ends=True)
    assert params.teach_config().track_max_angle == pytest.approx(math.radians(8.0))
    assert params.teach_config().min_track_frames == 3
    tree = params.tree_config()
    assert (tree.min_shared_view_fraction, tree.push_down_fraction, tree.prune_keeps_ends) == \
        (0.1, 0.7, True)


def _gappy_views(seen: list[list[bool]], seed: int = 4):
    """Return views of 20 landmarks drifting 0.5 deg a frame; ``seen[k][i]``: in frame k."""
    from ltmap_ros.core.viewframe import Viewframe

    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    views = []
    for k, mask in enumerate(seen):
        azimuths = np.arange(20)[mask] * 0.3 + math.radians(0.5) * k
        bearings = np.stack([np.cos(azimuths), np.sin(azimuths), np.zeros(len(azimuths))], 1)
        views.append(Viewframe(bearings, base[mask]))
    return views


def test_a_track_missed_in_a_few_frames_keeps_its_identity_with_a_gap():
    from ltmap_ros.vision.tracking import LandmarkTracker

    seen = [[True] * 20 for _ in range(8)]
    for k in (2, 3):          # landmark 0 missed in frames 2-3 (a gap of 2)
        seen[k][0] = False
    for k in (2, 3, 4):       # landmark 1 missed in frames 2-4 (a gap of 3)
        seen[k][1] = False
    views = _gappy_views(seen)
    first_ids = {}
    for gap in (0, 2, 3):
        tracker = LandmarkTracker(math.radians(3.0), 50, gap)
        ids = [tracker.add(view)[1] for view in views]
        first_ids[gap] = ids[0]
        last = ids[-1]
        assert len(set(last.tolist())) == 20
        assert last[0] == ids[0][0] if gap >= 2 else last[0] != ids[0][0]
        assert last[1] == ids[0][1] if gap >= 3 else last[1] != ids[0][1]
        np.testing.assert_array_equal(last[2:], ids[0][2:])  # never missed: one track each
        assert tracker.seen(last[:1])[0] == (6 if gap >= 2 else 4)
    with pytest.raises(ValueError, match='max_gap'):
        LandmarkTracker(0.1, 50, -1)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2 ** 16), st.integers(0, 3),
       st.lists(st.lists(st.booleans(), min_size=20, max_size=20), min_size=2, max_size=10))
def test_bridged_tracks_never_swap_identities(seed, gap, seen):
    """Whatever is missed, a track is one landmark, and gaps up to max_gap keep it one track.

    Landmarks drift 0.5 deg a frame, so a track's span is 0.5 deg per frame since it began.
    """
    from ltmap_ros.vision.tracking import LandmarkTracker

    views = _gappy_views(seen, seed)
    tracker = LandmarkTracker(math.radians(3.0), 50, gap)
    owner: dict[int, int] = {}
    tracks_of: dict[int, set[int]] = {}
    began: dict[int, int] = {}
    last: dict[int, int] = {}
    for k, view in enumerate(views):
        _, ids = tracker.add(view)
        for landmark, track in zip(np.flatnonzero(seen[k]).tolist(), ids.tolist()):
            assert owner.setdefault(track, landmark) == landmark
            tracks_of.setdefault(landmark, set()).add(track)
            began.setdefault(track, k)
            last[track] = k
    for landmark, tracks in tracks_of.items():
        frames = [k for k in range(len(seen)) if seen[k][landmark]]
        breaks = sum(1 for a, b in zip(frames, frames[1:]) if b - a - 1 > gap)
        assert len(tracks) == breaks + 1
    assert tracker.frames == len(views)
    tracks = np.array(sorted(last), dtype=np.int64)
    expected = [0.5 * (last[t] - began[t]) for t in tracks.tolist()]
    np.testing.assert_allclose(np.degrees(tracker.spans(tracks)), expected, atol=1e-4)


def test_a_track_span_is_how_far_its_bearing_moved_since_its_first_sighting():
    from ltmap_ros.vision.tracking import LandmarkTracker

    seen = [[True] * 20 for _ in range(8)]
    for k in (2, 3):          # landmark 0 missed in frames 2-3
        seen[k][0] = False
    views = _gappy_views(seen)  # every landmark drifts 0.5 deg a frame
    for gap, first_frame in ((2, 0), (0, 4)):
        tracker = LandmarkTracker(math.radians(3.0), 50, gap)
        ids = [tracker.add(view)[1] for view in views]
        spans = np.degrees(tracker.spans(ids[-1]))
        # bridged, landmark 0 keeps its first sighting's bearing; else its track began anew
        assert spans[0] == pytest.approx(0.5 * (7 - first_frame), abs=1e-4)
        np.testing.assert_allclose(spans[1:], 3.5, atol=1e-4)
        assert tracker.spans(np.array([10 ** 6]))[0] == 0.0      # an unknown track
        old = ids[0][:1] if gap == 0 else np.zeros(0, dtype=np.int64)
        tracker.forget(old, set())
        if len(old):          # an ended track's span goes with its count
            assert tracker.spans(old)[0] == 0.0 and tracker.seen(old)[0] == 0


def _two_speed_views(count: int, seed: int = 5):
    """Return views of far landmarks (0.2 deg a frame) and near ones (10-19, 3 deg a frame).

    Far landmarks 0-4 are in view from the first frame, 5-9 from frame 3 on (new tracks).
    Also returns the (20, 32) descriptors, landmark by landmark.
    """
    from ltmap_ros.core.viewframe import Viewframe

    rng = np.random.default_rng(seed)
    descriptors = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    drift = np.radians(np.where(np.arange(20) < 10, 0.2, 3.0))
    views = []
    for k in range(count):
        ids = np.array([i for i in range(20) if not (5 <= i < 10 and k < 3)])
        azimuths = ids * 0.3 + drift[ids] * k
        bearings = np.stack([np.cos(azimuths), np.sin(azimuths), np.zeros(len(ids))], 1)
        views.append(Viewframe(bearings, descriptors[ids]))
    return views, descriptors


def _every_frame(views, **config) -> LandmarkTree:
    """Teach with every frame acquired (too few matches for the rules) and return the map."""
    session = TeachSession(None, TREE, TeachConfig(min_matches=25, **config),
                           CompassConfig(mode='none'))
    for k, view in enumerate(views):
        session.add_viewframe(view, 0.1 * k)
    session.finish()
    return session.tree


def test_steady_landmarks_are_stored_once_their_track_is_established():
    views, descriptors = _two_speed_views(10)
    rules = {'track_max_angle': math.radians(5.0), 'min_track_frames': 3}
    tree = _every_frame(views, steady_track_angle=math.radians(2.0),
                        min_steady_track_frames=6, **rules)
    assert [leaf.stamp for leaf in tree.leaves()] == pytest.approx([0.1 * k for k in range(10)])
    # far 5-9, new at frame 3: frame f is decided at f + 2, their track is f frames long then,
    # established (6) from frame 6 on; far 0-4 have been in view since the route began
    assert [len(tree.viewframe(k)) for k in range(10)] == [15] * 6 + [20] * 4
    plain = _every_frame(views, **rules)
    assert [len(plain.viewframe(k)) for k in range(10)] == [15] * 3 + [20] * 7
    # frame 4 keeps the far landmarks in view since the start and the near ones (moving, never
    # steady), not the far ones whose tracks began at frame 3
    kept = {bytes(d) for d in tree.viewframe(4).descriptors}
    assert kept == {bytes(descriptors[i]) for i in [*range(5), *range(10, 20)]}


def test_the_steady_track_rule_is_checked_and_taken_from_the_parameters():
    with pytest.raises(ConfigError, match='steady_track_angle'):
        TeachConfig(steady_track_angle=math.radians(2.0))   # needs tracking
    with pytest.raises(ConfigError, match='steady_track_angle'):
        TeachConfig(track_max_angle=0.1, steady_track_angle=-0.1)
    with pytest.raises(ConfigError, match='min_steady_track_frames'):
        TeachConfig(track_max_angle=0.1, min_steady_track_frames=0)
    config = TeachParameters(track_max_angle_deg=8.0, min_track_frames=3,
                             steady_track_angle_deg=3.0, min_steady_track_frames=6).teach_config()
    assert config.steady_track_angle == pytest.approx(math.radians(3.0))
    assert config.min_steady_track_frames == 6
    assert TeachParameters().teach_config().steady_track_angle == 0.0      # off by default
