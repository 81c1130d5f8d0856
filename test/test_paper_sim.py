"""Tests of the paper's bearing-only simulation: world, sensor, learning walk, navigation."""

from __future__ import annotations

from dataclasses import replace
import math

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError, ViewframeError
from ltmap_ros.paper import simulation as paper
from ltmap_ros.paper.evaluate import PaperParameters


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


def _small(dim: int = 2, **overrides) -> paper.Scenario:
    base = {'dim': dim, 'landmarks': 80, 'box': 60.0, 'waypoints': 3}
    base.update(overrides)
    return paper.Scenario(**base)


# ------------------------------------------------------------------ scenario and world

def test_paper_defaults_follow_the_paper() -> None:
    two = paper.Scenario.paper(2)
    assert (two.landmarks, two.box, two.waypoints) == (500, 200.0, 15)
    assert (two.noise_var_deg2, two.outliers) == (5.0, 0.05)
    three = paper.Scenario.paper(3)
    assert (three.dim, three.landmarks, three.box, three.waypoints) == (3, 100, 100.0, 8)
    assert paper.Scenario.paper(3, landmarks=40, box=None).landmarks == 40
    assert three.noise_sigma == pytest.approx(math.radians(math.sqrt(5.0)))


@pytest.mark.parametrize('overrides', [
    {'dim': 4}, {'landmarks': 0}, {'box': -1.0}, {'waypoints': 1}, {'waypoint_margin': 1.0},
    {'noise_var_deg2': -0.1}, {'outliers': 1.5}, {'max_range': 0.0}])
def test_scenario_rejects_values_out_of_range(overrides: dict) -> None:
    with pytest.raises(ConfigError):
        paper.Scenario(**overrides)


@pytest.mark.parametrize('dim', [2, 3])
def test_world_is_seeded_inside_the_box_with_distinct_descriptors(dim: int) -> None:
    scenario = _small(dim, landmarks=2000, waypoints=6)
    world = paper.make_world(scenario, np.random.default_rng(3))
    again = paper.make_world(scenario, np.random.default_rng(3))
    other = paper.make_world(scenario, np.random.default_rng(4))
    np.testing.assert_array_equal(world.landmarks, again.landmarks)
    np.testing.assert_array_equal(world.descriptors, again.descriptors)
    assert not np.array_equal(world.landmarks, other.landmarks)
    assert world.landmarks.shape == (2000, 3) and world.waypoints.shape == (6, 3)
    assert np.all(np.abs(world.landmarks) <= scenario.box)
    inner = scenario.box * (1.0 - scenario.waypoint_margin)
    assert np.all(np.abs(world.waypoints) <= inner)
    if dim == 2:
        assert np.all(world.landmarks[:, 2] == 0.0) and np.all(world.waypoints[:, 2] == 0.0)
    else:
        assert np.ptp(world.landmarks[:, 2]) > scenario.box
    assert np.unique(world.descriptors, axis=0).shape[0] == 2000
    assert world.descriptors.dtype == np.uint8 and world.descriptors.shape == (2000, 32)


def test_random_descriptors_redraws_duplicates() -> None:
    class Repeating:
        """A generator whose first draw holds duplicates (the rest come from a real one)."""

        def __init__(self) -> None:
            self.real = np.random.default_rng(0)
            self.calls = 0

        def integers(self, low, high, size, dtype):
            self.calls += 1
            if self.calls == 1:
                return np.zeros(size, dtype=dtype)
            return self.real.integers(low, high, size=size, dtype=dtype)

    rng = Repeating()
    descriptors = paper.random_descriptors(50, rng)  # type: ignore[arg-type]
    assert rng.calls >= 2
    assert np.unique(descriptors, axis=0).shape[0] == 50


# ------------------------------------------------------------------ sensor

def test_noise_free_sensor_sees_the_true_bearings() -> None:
    world = paper.make_world(_small(3), np.random.default_rng(1))
    sensor = paper.BearingSensor(world, 0.0, 0.0)
    position = np.array([3.0, -2.0, 5.0])
    view = sensor.observe(position, np.random.default_rng(2), stamp=4.0)
    offsets = world.landmarks - position
    np.testing.assert_allclose(view.bearings,
                               offsets / np.linalg.norm(offsets, axis=1, keepdims=True),
                               atol=1e-12)
    np.testing.assert_array_equal(view.descriptors, world.descriptors)
    assert view.stamp == 4.0
    np.testing.assert_array_equal(view.position, position)


@pytest.mark.parametrize('dim', [2, 3])
def test_noise_has_the_given_variance_per_axis(dim: int) -> None:
    world = paper.make_world(_small(dim, landmarks=4000), np.random.default_rng(5))
    sensor = paper.BearingSensor(world, 5.0, 0.0)
    rng = np.random.default_rng(6)
    _, truth = sensor.visible(np.zeros(3))
    errors = _angles_deg(sensor.observe(np.zeros(3), rng).bearings, truth)
    # 2D: the angle is N(0, 5 deg^2); 3D: a tangent vector with 5 deg^2 on each of two axes.
    per_axis = np.mean(errors ** 2) / (1 if dim == 2 else 2)
    assert per_axis == pytest.approx(5.0, rel=0.08)
    view = sensor.observe(np.zeros(3), rng)
    np.testing.assert_allclose(np.linalg.norm(view.bearings, axis=1), 1.0, atol=1e-12)
    if dim == 2:
        assert np.all(view.bearings[:, 2] == 0.0)


@pytest.mark.parametrize('dim', [2, 3])
def test_outliers_are_random_directions_with_the_descriptor_kept(dim: int) -> None:
    world = paper.make_world(_small(dim, landmarks=4000), np.random.default_rng(7))
    sensor = paper.BearingSensor(world, 0.0, 0.2)
    _, truth = sensor.visible(np.zeros(3))
    view = sensor.observe(np.zeros(3), np.random.default_rng(8))
    errors = _angles_deg(view.bearings, truth)
    moved = errors > 1e-3
    assert np.mean(moved) == pytest.approx(0.2, abs=0.03)
    # Uniform directions: in 2D the error is uniform on [0, 180] deg; in 3D its cosine is
    # uniform on [-1, 1].
    if dim == 2:
        assert np.mean(errors[moved]) == pytest.approx(90.0, abs=6.0)
    else:
        assert np.mean(np.cos(np.radians(errors[moved]))) == pytest.approx(0.0, abs=0.06)
    np.testing.assert_array_equal(view.descriptors, world.descriptors)


def test_max_range_hides_far_landmarks_and_empty_views_are_allowed() -> None:
    world = paper.make_world(_small(2), np.random.default_rng(9))
    sensor = paper.BearingSensor(world, 0.0, 0.0, max_range=30.0)
    index, _ = sensor.visible(np.zeros(3))
    distances = np.linalg.norm(world.landmarks, axis=1)
    np.testing.assert_array_equal(index, np.flatnonzero(distances <= 30.0))
    far = paper.BearingSensor(world, 0.0, 0.0, max_range=1e-3)
    assert len(far.observe(np.array([500.0, 0.0, 0.0]), np.random.default_rng(0))) == 0


def test_a_landmark_under_the_robot_is_not_seen() -> None:
    world = paper.make_world(_small(2), np.random.default_rng(10))
    sensor = paper.BearingSensor(world, 0.0, 0.0)
    index, _ = sensor.visible(world.landmarks[4])
    assert 4 not in index and index.size == world.landmarks.shape[0] - 1


# ------------------------------------------------------------------ geometry helpers

def test_sample_polyline_spacing_and_ends() -> None:
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 5.5, 0.0]])
    samples = paper.sample_polyline(points, 1.0)
    np.testing.assert_array_equal(samples[0], points[0])
    np.testing.assert_array_equal(samples[-1], points[-1])
    assert samples.shape[0] == 17  # 0, 1, ..., 15 and the end at 15.5
    steps = np.linalg.norm(np.diff(samples[:-1], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, atol=1e-12)
    assert paper.polyline_length(points) == pytest.approx(15.5)
    np.testing.assert_allclose(samples[10], [10.0, 0.0, 0.0])
    with pytest.raises(ConfigError):
        paper.sample_polyline(points, 0.0)


def test_distances_to_polyline() -> None:
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])
    positions = np.array([[5.0, 2.0, 0.0], [-3.0, 4.0, 0.0], [12.0, 5.0, 0.0],
                          [10.0, 10.0, 1.0]])
    np.testing.assert_allclose(paper.distances_to_polyline(positions, points),
                               [2.0, 5.0, 2.0, 1.0])
    np.testing.assert_allclose(paper.distances_to_polyline(positions[:1], points[:1]),
                               [math.hypot(5.0, 2.0)])


def test_nearest_segments_name_the_segment_of_the_nearest_point() -> None:
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])
    positions = np.array([[5.0, 2.0, 0.0], [12.0, 5.0, 0.0], [-1.0, 0.0, 0.0]])
    distances, segment = paper.nearest_segments(positions, points)
    np.testing.assert_allclose(distances, [2.0, 2.0, 1.0])
    np.testing.assert_array_equal(segment, [0, 1, 0])


def test_corner_cuts_measure_how_far_the_path_stays_from_each_corner() -> None:
    # An L with its corner at (10, 0), then a second corner at (10, 10).
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0],
                       [20.0, 10.0, 0.0]])
    through = paper.sample_polyline(points, 0.5)
    np.testing.assert_allclose(paper.corner_cuts(through, points), [0.0, 0.0], atol=1e-9)
    # Turning 5 units early at the first corner: the nearest position is the chord's middle.
    early = paper.sample_polyline(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0],
                                            [10.0, 5.0, 0.0], [10.0, 10.0, 0.0],
                                            [20.0, 10.0, 0.0]]), 0.01)
    cuts = paper.corner_cuts(early, points)
    assert cuts[0] == pytest.approx(math.hypot(2.5, 2.5), abs=0.02)
    assert cuts[1] == pytest.approx(0.0, abs=0.02)
    # A leg that crosses near the corner does not hide the cut: positions nearer to another
    # segment than to the corner's two are not counted.
    crossing = np.concatenate([early, [[10.5, 0.0, 0.0]]])
    far = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [10.5, -20.0, 0.0],
                    [10.5, 20.0, 0.0]])
    assert paper.corner_cuts(crossing, far)[0] == pytest.approx(math.hypot(2.5, 2.5),
                                                                abs=0.02)
    assert paper.corner_cuts(early, points[:2]).shape == (0,)


def test_a_hairpin_turned_short_is_cut_by_the_missed_tip() -> None:
    # Turning back 4 units before a hairpin's tip misses the tip by 4, although the path never
    # strays more than 0.4 from the taught one: the cut is not the path deviation.
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    short = paper.sample_polyline(np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0],
                                            [0.0, 1.0, 0.0]]), 0.01)
    assert paper.corner_cuts(short, points)[0] == pytest.approx(4.0, abs=0.01)
    assert paper.distances_to_polyline(short, points).max() < 0.45


# ------------------------------------------------------------------ learning walk

def _teach(dim: int = 2, seed: int = 11, noise: bool = True,
           learning: paper.LearningConfig | None = None):
    scenario = _small(dim, noise_var_deg2=5.0 if noise else 0.0, outliers=0.05 if noise else 0.0)
    rng = np.random.default_rng(seed)
    world = paper.make_world(scenario, rng)
    sensor = paper.BearingSensor.for_scenario(world, scenario)
    learning = learning or paper.LearningConfig()
    tree = replace(paper.PAPER_TREE, dimension=dim)
    teaching = paper.learning_walk(world, sensor, tree, learning, rng)
    return scenario, world, sensor, teaching


def test_learning_walk_acquires_at_start_goal_and_by_similarity() -> None:
    learning = paper.LearningConfig(acquisition_threshold=0.004)
    _, world, _, teaching = _teach(learning=learning)
    np.testing.assert_array_equal(teaching.positions[0], world.start)
    np.testing.assert_array_equal(teaching.positions[-1], world.goal)
    np.testing.assert_array_equal(teaching.goal, world.goal)
    assert len(teaching.tree) == len(teaching.viewframes) == teaching.positions.shape[0]
    assert 3 <= len(teaching.viewframes) < teaching.route.shape[0]
    # Each acquisition (but the forced last one) was over the threshold w.r.t. the previous.
    for previous, current in zip(teaching.viewframes[:-2], teaching.viewframes[1:-1]):
        cost = paper.view_similarity(previous, current, learning.max_hamming, learning.huber_b,
                                     learning.max_angle)
        assert cost > learning.acquisition_threshold
    # Leaves keep the acquisition positions, in teach order.
    leaf_positions = np.array([leaf.position for leaf in teaching.tree.leaves()])
    np.testing.assert_allclose(leaf_positions, teaching.positions)
    assert teaching.path_length() == pytest.approx(world.route_length())


def test_a_lower_acquisition_threshold_acquires_more_viewframes() -> None:
    counts = [len(_teach(learning=paper.LearningConfig(acquisition_threshold=t))[3].viewframes)
              for t in (0.003, 0.006)]
    assert counts[0] > counts[1]


def test_acquire_at_waypoints_puts_a_viewframe_on_every_turn() -> None:
    by_similarity = _teach(learning=paper.LearningConfig(), seed=21)[3]
    at_turns = _teach(learning=paper.LearningConfig(acquire_at_waypoints=True), seed=21)[3]
    inner = at_turns.path[1:-1]
    assert inner.shape[0] == 1

    def nearest(teaching) -> np.ndarray:
        return np.linalg.norm(teaching.positions[None, :, :] - teaching.path[1:-1, None, :],
                              axis=2).min(axis=1)
    assert np.all(nearest(at_turns) <= 0.5 + 1e-9)     # the reading nearest to the turn
    assert nearest(by_similarity).max() > 0.5          # similarity alone misses a turn
    assert len(at_turns.viewframes) <= len(by_similarity.viewframes) + inner.shape[0]


def test_learning_config_validation() -> None:
    for bad in ({'step': 0.0}, {'acquisition_threshold': 0.0}, {'huber_b': -1.0},
                {'max_hamming': 300}, {'max_angle': 4.0}, {'acquire_at_waypoints': 1}):
        with pytest.raises(ConfigError):
            paper.LearningConfig(**bad)
    for bad in ({'step': -1.0}, {'step_budget_factor': 0.0}, {'success_radius': 0.0},
                {'steering': 'compass'}):
        with pytest.raises(ConfigError):
            paper.RunConfig(**bad)


def test_learning_walk_that_sees_nothing_fails_clearly() -> None:
    world = paper.make_world(_small(2), np.random.default_rng(12))
    sensor = paper.BearingSensor(world, 0.0, 0.0, max_range=1e-6)
    with pytest.raises(ViewframeError):
        paper.learning_walk(world, sensor, paper.PAPER_TREE, paper.LearningConfig(),
                            np.random.default_rng(0))


# ------------------------------------------------------------------ flat baseline

def test_flat_map_stores_every_viewframe_whole() -> None:
    _, _, _, teaching = _teach()
    flat = paper.flat_map(teaching.viewframes, teaching.tree.config)
    stats = flat.stats()
    assert stats.viewframes == len(teaching.viewframes)
    assert stats.entries == sum(len(vf) for vf in teaching.viewframes)
    assert stats.depth == 1 and stats.edges == len(teaching.viewframes)
    assert stats.entries > teaching.tree.stats().entries
    for stored, original in zip(flat.viewframes(), teaching.viewframes):
        np.testing.assert_array_equal(stored.descriptors, original.descriptors)
        np.testing.assert_allclose(stored.bearings, original.bearings, atol=1e-6)
        np.testing.assert_allclose(stored.position, original.position)
    with pytest.raises(ViewframeError):
        paper.flat_map([], teaching.tree.config)


# ------------------------------------------------------------------ navigation

@pytest.mark.parametrize('dim, steering', [(2, 'secant'), (3, 'secant'), (2, 'epipolar'),
                                           (3, 'epipolar')])
def test_navigation_repeats_the_route_to_the_goal(dim: int, steering: str) -> None:
    scenario, world, sensor, teaching = _teach(dim, seed=13)
    run = paper.RunConfig(steering=steering)
    result = paper.navigate(teaching.tree, paper.PAPER_NAVIGATOR, sensor, run,
                            np.random.default_rng(14), world.start, teaching.goal,
                            teaching.path)
    np.testing.assert_array_equal(result.trajectory[0], world.start)
    assert result.trajectory.shape == (result.steps + 1, 3)
    assert result.goal_error == pytest.approx(
        float(np.linalg.norm(result.trajectory[-1] - teaching.goal)))
    assert result.success and result.goal_error <= run.success_radius
    assert result.final_state == 'arrived'
    budget = math.ceil(run.step_budget_factor * teaching.path_length() / run.step)
    assert result.steps <= budget
    steps = np.linalg.norm(np.diff(result.trajectory, axis=0), axis=1)
    assert np.all(steps <= run.step + 1e-9)
    if dim == 2:
        assert np.all(result.trajectory[:, 2] == 0.0)
    assert result.mean_path_deviation < 5.0


def test_the_paper_settings_follow_a_sharp_corner_the_old_ones_cut() -> None:
    # A 40 deg corner at (50, -40). The old settings (arrival_threshold 0.01, skip_margin 1.0,
    # viewframes by similarity only) counted a viewframe as reached 35-40 units before it and
    # turned that early; the paper settings now reach each viewframe and keep one at the turn.
    rng = np.random.default_rng(22)
    landmarks = np.zeros((300, 3))
    landmarks[:, :2] = rng.uniform(-80.0, 80.0, size=(300, 2))
    waypoints = np.array([[-60.0, -40.0, 0.0], [50.0, -40.0, 0.0], [-20.0, 20.0, 0.0]])
    world = paper.World(landmarks, paper.random_descriptors(300, rng), waypoints, 2)
    sensor = paper.BearingSensor(world, 5.0, 0.05)
    runs = {}
    for name, params in (('new', PaperParameters()),
                         ('old', PaperParameters(arrival_threshold=0.01, skip_margin=1.0,
                                                 acquire_at_waypoints=False))):
        tree, learning, navigator = params.configs(2)
        teaching = paper.learning_walk(world, sensor, tree, learning, np.random.default_rng(23))
        runs[name] = paper.navigate(teaching.tree, navigator, sensor, paper.RunConfig(),
                                    np.random.default_rng(24), world.start, teaching.goal,
                                    teaching.path)
        assert runs[name].success
    assert runs['new'].max_corner_cut < 2.0 < 10.0 < runs['old'].max_corner_cut
    assert runs['new'].mean_path_deviation < 0.5 * runs['old'].mean_path_deviation
    assert runs['new'].max_path_deviation < runs['old'].max_path_deviation


def test_a_run_that_never_arrives_stops_at_the_budget_and_fails() -> None:
    _, world, sensor, teaching = _teach(seed=15)
    # Far away and without a step budget to come back: the run ends where it stopped.
    start = world.goal + np.array([40.0, 0.0, 0.0])
    run = paper.RunConfig(step_budget_factor=1e-6)
    result = paper.navigate(teaching.tree, paper.PAPER_NAVIGATOR, sensor, run,
                            np.random.default_rng(0), start, teaching.goal, teaching.path)
    assert result.steps == 1 and not result.success
    assert result.goal_error > run.success_radius


def test_navigation_on_the_flat_baseline_and_a_pruned_tree() -> None:
    scenario = _small(2, landmarks=200, box=80.0)
    rng = np.random.default_rng(16)
    world = paper.make_world(scenario, rng)
    sensor = paper.BearingSensor.for_scenario(world, scenario)
    tree_config, learning, navigator = PaperParameters().configs(2)
    teaching = paper.learning_walk(world, sensor, tree_config, learning, rng)
    depth = teaching.tree.stats().depth
    assert depth > 3
    for tree in (paper.flat_map(teaching.viewframes, teaching.tree.config),
                 teaching.tree.pruned(depth - 2)):
        result = paper.navigate(tree, navigator, sensor, paper.RunConfig(),
                                np.random.default_rng(17), world.start, teaching.goal,
                                teaching.path)
        assert result.success, (tree.stats(), result.final_state, result.goal_error)


# ------------------------------------------------------------------ Fig. 5 field

def test_error_free_homing_field_leads_every_streamline_home() -> None:
    field = paper.homing_field(paper.Scenario.paper(2), np.random.default_rng(18), True,
                               grid=9, streamline_steps=160)
    assert field.vectors.shape == (9, 9, 2)
    norms = np.linalg.norm(field.vectors, axis=2)
    assert np.all((np.abs(norms - 1.0) < 1e-9) | (norms == 0.0))
    assert len(field.streamlines) == 24
    assert np.all(field.final_errors < 1.0)
    # A grid vector points towards the goal (positive dot product with the goal direction).
    gx, gy = np.meshgrid(field.grid_x, field.grid_y)
    towards = np.stack([field.goal[0] - gx, field.goal[1] - gy], axis=2)
    dots = np.sum(towards * field.vectors, axis=2)
    assert np.mean(dots > 0.0) > 0.95


def test_identity_pairing_equals_descriptor_matching() -> None:
    scenario = _small(2, landmarks=300, max_range=45.0)
    world = paper.make_world(scenario, np.random.default_rng(19))
    assert world.min_descriptor_distance() > 40
    sensor = paper.BearingSensor.for_scenario(world, scenario)
    rng = np.random.default_rng(20)
    for shift in (0.0, 3.0, 12.0, 30.0):
        a, ia = sensor.observe_indexed(np.zeros(3), rng)
        b, ib = sensor.observe_indexed(np.array([shift, -shift / 2, 0.0]), rng)
        for gate in (None, math.radians(30.0)):
            assert paper.indexed_similarity(a, ia, b, ib, 0.05, gate) == pytest.approx(
                paper.view_similarity(a, b, 40, 0.05, gate), rel=1e-12)
