"""Tests of the secant homing vector, the Pseudo-Huber similarity and the rotation estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.core.homing import (estimate_rotation, pseudo_huber, rotation_about_z,
                                   RotationConfig, secant_homing, similarity,
                                   translation_homing)

NOISE_SIGMA = math.sqrt(math.radians(1.0) ** 2 * 5.0)   # variance 5 deg^2 -> sigma ~2.24 deg
OUTLIER_FRACTION = 0.2


def bearings_from(position: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """Return (N, 3) unit bearings from ``position`` (3,) to every landmark (N, 3)."""
    offsets = landmarks - position
    return offsets / np.linalg.norm(offsets, axis=1, keepdims=True)


def random_world(rng: np.random.Generator, dim: int, count: int = 200,
                 half_width: float = 100.0) -> np.ndarray:
    """Return (count, 3) landmark points in a box (z = 0 when ``dim == 2``)."""
    points = rng.uniform(-half_width, half_width, size=(count, 3))
    if dim == 2:
        points[:, 2] = 0.0
    return points


def random_unit(rng: np.random.Generator, count: int) -> np.ndarray:
    """Return (count, 3) directions uniform on the sphere."""
    vectors = rng.normal(size=(count, 3))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Return a (3, 3) rotation drawn uniformly (from a random unit quaternion)."""
    w, x, y, z = rng.normal(size=4) / 1.0
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def perturb(bearings: np.ndarray, sigma: float, rng: np.random.Generator,
            planar: bool) -> np.ndarray:
    """Return bearings turned by a zero-mean Gaussian angle of std ``sigma`` [rad].

    Planar: the azimuth is perturbed (bearings stay in the plane). 3D: each bearing is turned
    about a random axis perpendicular to it.
    """
    count = bearings.shape[0]
    angles = rng.normal(0.0, sigma, size=count)
    if planar:
        azimuth = np.arctan2(bearings[:, 1], bearings[:, 0]) + angles
        return np.column_stack([np.cos(azimuth), np.sin(azimuth), np.zeros(count)])
    axes = rng.normal(size=(count, 3))
    axes -= np.sum(axes * bearings, axis=1, keepdims=True) * bearings
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    turned = (bearings * np.cos(angles)[:, None] +
              np.cross(axes, bearings) * np.sin(angles)[:, None])
    return turned / np.linalg.norm(turned, axis=1, keepdims=True)


def add_outliers(bearings: np.ndarray, fraction: float, rng: np.random.Generator,
                 planar: bool) -> tuple[np.ndarray, np.ndarray]:
    """Replace a random ``fraction`` of the bearings by uniformly random directions."""
    bearings = bearings.copy()
    chosen = rng.random(bearings.shape[0]) < fraction
    count = int(np.count_nonzero(chosen))
    if planar:
        azimuth = rng.uniform(-math.pi, math.pi, size=count)
        bearings[chosen] = np.column_stack([np.cos(azimuth), np.sin(azimuth), np.zeros(count)])
    else:
        bearings[chosen] = random_unit(rng, count)
    return bearings, chosen


def rotation_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Return the angle [rad] of the rotation ``estimate @ truth.T``."""
    cosine = (np.trace(estimate @ truth.T) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cosine)))


# ---------------------------------------------------------------- secant homing ----------

def test_secant_sign_east_of_goal_points_west_2d() -> None:
    # A single landmark due north of the goal: seen from the east it lies north-west.
    goal, robot = np.zeros(3), np.array([5.0, 0.0, 0.0])
    landmark = np.array([[0.0, 10.0, 0.0]])
    vector = secant_homing(bearings_from(goal, landmark), bearings_from(robot, landmark))
    assert vector[0] < 0.0
    assert vector[2] == 0.0


@pytest.mark.parametrize('dim', [2, 3])
def test_secant_points_towards_goal_in_random_worlds(dim: int) -> None:
    rng = np.random.default_rng(100 + dim)
    for _ in range(100):
        landmarks = random_world(rng, dim)
        goal = np.zeros(3)
        goal[:dim] = rng.uniform(-40.0, 40.0, size=dim)
        east = goal + np.array([rng.uniform(2.0, 30.0), 0.0, 0.0])
        vector = secant_homing(bearings_from(goal, landmarks), bearings_from(east, landmarks))
        assert vector[0] < 0.0, 'displaced east of the goal, the vector must point west'
        # And from any direction: the vector has a positive component towards the goal.
        offset = np.zeros(3)
        offset[:dim] = rng.normal(size=dim)
        robot = goal + offset / np.linalg.norm(offset) * rng.uniform(2.0, 30.0)
        vector = secant_homing(bearings_from(goal, landmarks), bearings_from(robot, landmarks))
        assert np.dot(vector, goal - robot) > 0.0
        if dim == 2:
            assert vector[2] == 0.0


def test_secant_is_mean_of_current_minus_reference() -> None:
    rng = np.random.default_rng(7)
    reference, current = random_unit(rng, 10), random_unit(rng, 10)
    np.testing.assert_allclose(secant_homing(reference, current),
                               (current - reference).sum(axis=0) / 10, rtol=0, atol=1e-15)


def test_secant_degenerate_inputs() -> None:
    empty = np.zeros((0, 3))
    np.testing.assert_array_equal(secant_homing(empty, empty), np.zeros(3))
    one = np.array([[1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(secant_homing(one, one), np.zeros(3))
    with pytest.raises(ValueError, match='matched pairs'):
        secant_homing(np.zeros((2, 3)), np.zeros((3, 3)))


# ---------------------------------------------------------------- similarity -------------

# ---------------------------------------------------------------- translation homing ------

def lopsided_world(rng: np.random.Generator, count: int = 300) -> np.ndarray:
    """Return landmarks at 2-40 m, the near ones crowded on one side (+y), at heights 0-3 m.

    The secant vector leans towards the near landmarks there; the epipolar direction does not.
    """
    far = rng.uniform(-40.0, 40.0, size=(count, 3))
    near = np.column_stack([rng.uniform(-4.0, 4.0, count // 3), rng.uniform(1.5, 4.0, count // 3),
                            np.zeros(count // 3)])
    points = np.vstack([far, near])
    points[:, 2] = rng.uniform(0.0, 3.0, size=len(points))
    return points


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Return the angle [deg] between two vectors."""
    cosine = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, cosine))))


@pytest.mark.parametrize('planar', [True, False])
def test_translation_points_at_the_reference_where_the_secant_leans(planar: bool) -> None:
    rng = np.random.default_rng(31 + planar)
    secant_errors, errors = [], []
    for _ in range(50):
        landmarks = lopsided_world(rng)
        goal = np.array([0.0, 0.0, 1.0])
        offset = rng.normal(size=3)
        if planar:
            offset[2] = 0.0
        robot = goal + offset / np.linalg.norm(offset) * rng.uniform(0.5, 2.0)
        stored = perturb(bearings_from(goal, landmarks), math.radians(0.05), rng, False)
        seen = perturb(bearings_from(robot, landmarks), math.radians(0.05), rng, False)
        seen, _ = add_outliers(seen, 0.1, rng, False)
        result = translation_homing(stored, seen, planar=planar)
        assert result.pairs == len(landmarks) and 0.0 <= result.conditioning < 0.01
        assert np.linalg.norm(result.direction) == pytest.approx(1.0)
        if planar:
            assert result.direction[2] == 0.0
        truth = goal - robot
        errors.append(angle_between(result.direction, truth))
        secant_errors.append(angle_between(secant_homing(stored, seen), truth))
    assert max(errors) < 1.0
    assert np.median(secant_errors) > 10.0 and np.median(secant_errors) > 50 * np.median(errors)


def test_translation_is_ill_conditioned_at_the_reference() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        landmarks = lopsided_world(rng)
        here = bearings_from(np.zeros(3), landmarks)
        noisy = perturb(here, math.radians(0.05), rng, False)
        assert translation_homing(here, noisy).conditioning > 0.1
    few = translation_homing(here[:2], noisy[:2])
    assert few.conditioning == 1.0 and not np.any(few.direction) and few.pairs == 2
    same = translation_homing(here, here)
    assert same.conditioning == 1.0 and not np.any(same.direction)
    with pytest.raises(ValueError, match='matched pairs'):
        translation_homing(np.zeros((4, 3)), np.zeros((3, 3)))


def test_pseudo_huber_shape() -> None:
    b = 0.2
    small, large = np.array([1e-4]), np.array([50.0])
    np.testing.assert_allclose(pseudo_huber(small, b), small ** 2, rtol=1e-6)
    # Linear with slope 2 b far out.
    slope = (pseudo_huber(large + 1.0, b) - pseudo_huber(large, b))[0]
    assert slope == pytest.approx(2.0 * b, rel=1e-3)
    np.testing.assert_allclose(pseudo_huber(np.array([0.3]), b),
                               2 * b * b * (math.sqrt(1 + (0.3 / b) ** 2) - 1), rtol=1e-12)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match='huber_b'):
            pseudo_huber(small, bad)


@pytest.mark.parametrize('dim', [2, 3])
def test_similarity_zero_at_identity(dim: int) -> None:
    rng = np.random.default_rng(11)
    landmarks = random_world(rng, dim)
    view = bearings_from(np.zeros(3), landmarks)
    assert similarity(view, view, huber_b=0.1) == 0.0
    assert similarity(view, bearings_from(np.array([1.0, 0.0, 0.0]), landmarks), 0.1) > 0.0


@pytest.mark.parametrize('dim', [2, 3])
def test_similarity_grows_with_displacement_on_average(dim: int) -> None:
    rng = np.random.default_rng(20 + dim)
    distances = np.array([0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0])
    totals = np.zeros(distances.size)
    worlds = 40
    for _ in range(worlds):
        landmarks = random_world(rng, dim)
        goal = np.zeros(3)
        reference = perturb(bearings_from(goal, landmarks), NOISE_SIGMA, rng, dim == 2)
        direction = np.zeros(3)
        direction[:dim] = rng.normal(size=dim)
        direction /= np.linalg.norm(direction)
        for k, distance in enumerate(distances):
            current = perturb(bearings_from(goal + distance * direction, landmarks),
                              NOISE_SIGMA, rng, dim == 2)
            totals[k] += similarity(reference, current, huber_b=0.1)
    means = totals / worlds
    assert np.all(np.diff(means) > 0.0), f'mean similarity not increasing: {means}'
    # Noise-free: strictly increasing along every single ray, from exactly 0.
    landmarks = random_world(rng, dim)
    reference = bearings_from(np.zeros(3), landmarks)
    values = [similarity(reference, bearings_from(np.array([d, 0.0, 0.0]), landmarks), 0.1)
              for d in distances]
    assert values[0] == 0.0
    assert np.all(np.diff(values) > 0.0)


def test_similarity_outliers_cost_at_most_linear() -> None:
    rng = np.random.default_rng(5)
    reference = random_unit(rng, 100)
    current = reference.copy()
    current[:10] = -reference[:10]        # ten opposite bearings: secant length 2 each
    b = 0.05
    value = similarity(reference, current, huber_b=b)
    assert value <= 10 * 2.0 * b * 2.0 / 100 + 1e-12
    assert value == pytest.approx(10 * 2 * b * b * (math.sqrt(1 + (2 / b) ** 2) - 1) / 100)


def test_similarity_degenerate_inputs() -> None:
    empty = np.zeros((0, 3))
    assert similarity(empty, empty, 0.1) == math.inf
    one = np.array([[0.0, 1.0, 0.0]])
    assert similarity(one, one, 0.1) == 0.0
    with pytest.raises(ConfigError, match='huber_b'):
        similarity(one, one, 0.0)
    with pytest.raises(ValueError, match='matched pairs'):
        similarity(one, np.zeros((0, 3)), 0.1)


# ---------------------------------------------------------------- rotation ---------------

YAWS_DEG = [0.0, 0.01, 37.0, 179.99, 180.0, 250.0, 359.0, 359.99]


@pytest.mark.parametrize('yaw_deg', YAWS_DEG)
def test_planar_rotation_under_noise_and_outliers(yaw_deg: float) -> None:
    for seed in range(4):
        rng = np.random.default_rng(1000 * seed + int(yaw_deg * 100))
        truth = rotation_about_z(math.radians(yaw_deg))
        current_clean = perturb(random_unit(rng, 600), 0.0, rng, planar=True)
        reference = perturb(current_clean @ truth.T, NOISE_SIGMA, rng, planar=True)
        current = perturb(current_clean, NOISE_SIGMA, rng, planar=True)
        current, outliers = add_outliers(current, OUTLIER_FRACTION, rng, planar=True)
        estimate = estimate_rotation(reference, current, planar=True)
        assert estimate.valid
        assert math.degrees(rotation_error(estimate.matrix, truth)) < 0.5
        wrapped = math.degrees(estimate.yaw - math.radians(yaw_deg))
        wrapped = (wrapped + 180.0) % 360.0 - 180.0
        assert abs(wrapped) < 0.5
        assert -math.pi < estimate.yaw <= math.pi
        np.testing.assert_allclose(estimate.matrix, rotation_about_z(estimate.yaw), atol=1e-12)
        # Most outliers are rejected, most good pairs kept.
        assert np.mean(estimate.inliers[~outliers]) > 0.9
        assert np.mean(estimate.inliers[outliers]) < 0.15
        assert 0.0 < estimate.residual < math.radians(8.0)


def test_planar_rotation_with_elevation_keeps_z() -> None:
    # Bearings above and below the horizon (a catadioptric ring): yaw still recovered.
    rng = np.random.default_rng(3)
    truth = rotation_about_z(math.radians(123.0))
    current = random_unit(rng, 400)
    current[:, 2] *= 0.5
    current /= np.linalg.norm(current, axis=1, keepdims=True)
    reference = perturb(current @ truth.T, NOISE_SIGMA, rng, planar=False)
    noisy, _ = add_outliers(perturb(current, NOISE_SIGMA, rng, planar=False), 0.2, rng, False)
    estimate = estimate_rotation(reference, noisy, planar=True)
    assert math.degrees(rotation_error(estimate.matrix, truth)) < 0.5
    np.testing.assert_allclose(estimate.matrix[2], [0.0, 0.0, 1.0], atol=1e-12)


@pytest.mark.parametrize('seed', range(6))
def test_spatial_rotation_under_noise_and_outliers(seed: int) -> None:
    rng = np.random.default_rng(500 + seed)
    truth = random_rotation(rng) if seed else rotation_about_z(math.radians(359.9))
    current_clean = random_unit(rng, 600)
    reference = perturb(current_clean @ truth.T, NOISE_SIGMA, rng, planar=False)
    current = perturb(current_clean, NOISE_SIGMA, rng, planar=False)
    current, outliers = add_outliers(current, OUTLIER_FRACTION, rng, planar=False)
    estimate = estimate_rotation(reference, current, planar=False)
    assert estimate.valid
    assert math.degrees(rotation_error(estimate.matrix, truth)) < 0.5
    np.testing.assert_allclose(estimate.matrix @ estimate.matrix.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(estimate.matrix) == pytest.approx(1.0)
    assert np.mean(estimate.inliers[~outliers]) > 0.9
    assert np.mean(estimate.inliers[outliers]) < 0.05
    assert estimate.yaw == pytest.approx(math.atan2(estimate.matrix[1, 0],
                                                    estimate.matrix[0, 0]))


def test_rotation_is_deterministic_and_takes_a_generator() -> None:
    rng = np.random.default_rng(8)
    truth = random_rotation(rng)
    current = random_unit(rng, 300)
    reference, _ = add_outliers(perturb(current @ truth.T, NOISE_SIGMA, rng, False), 0.2, rng,
                                False)
    config = RotationConfig(iterations=50)
    first = estimate_rotation(reference, current, planar=False, config=config)
    second = estimate_rotation(reference, current, planar=False, config=config)
    np.testing.assert_array_equal(first.matrix, second.matrix)
    third = estimate_rotation(reference, current, planar=False, config=config,
                              rng=np.random.default_rng(99))
    assert math.degrees(rotation_error(third.matrix, truth)) < 1.0


def test_rotation_noise_free_is_exact() -> None:
    rng = np.random.default_rng(4)
    truth = random_rotation(rng)
    current = random_unit(rng, 50)
    estimate = estimate_rotation(current @ truth.T, current, planar=False)
    assert rotation_error(estimate.matrix, truth) < 1e-9
    assert estimate.inliers.all()
    assert estimate.residual < 1e-9


@pytest.mark.parametrize('planar', [True, False])
def test_rotation_degenerate_inputs(planar: bool) -> None:
    truth = rotation_about_z(math.radians(30.0))
    empty = estimate_rotation(np.zeros((0, 3)), np.zeros((0, 3)), planar=planar)
    assert not empty.valid
    np.testing.assert_array_equal(empty.matrix, np.eye(3))
    assert empty.yaw == 0.0 and empty.residual == math.inf and empty.inliers.shape == (0,)
    one_current = np.array([[1.0, 0.0, 0.0]])
    one = estimate_rotation(one_current @ truth.T, one_current, planar=planar)
    two_current = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    two = estimate_rotation(two_current @ truth.T, two_current, planar=planar)
    parallel = estimate_rotation(np.tile(one_current @ truth.T, (2, 1)),
                                 np.tile(one_current, (2, 1)), planar=planar)
    for estimate in (one, two, parallel):
        assert np.all(np.isfinite(estimate.matrix)) and math.isfinite(estimate.yaw)
        assert not math.isnan(estimate.residual)
    # Two non-parallel pairs fix the rotation in 3D; one (or two parallel ones) only the yaw.
    assert two.valid and rotation_error(two.matrix, truth) < 1e-9
    if planar:
        assert one.valid and one.yaw == pytest.approx(math.radians(30.0))
        assert parallel.valid and one.inliers.tolist() == [True]
    else:
        assert not one.valid and not parallel.valid
        np.testing.assert_array_equal(one.matrix, np.eye(3))
        assert one.inliers.tolist() == [False] and one.residual == math.inf
    # Planar, a bearing straight up has no azimuth: nothing to estimate from.
    up = np.array([[0.0, 0.0, 1.0]])
    if planar:
        assert not estimate_rotation(up, up, planar=True).valid


def test_rotation_config_validation() -> None:
    for kwargs, word in [({'inlier_angle': 0.0}, 'inlier_angle'),
                         ({'inlier_angle': 2.0}, 'inlier_angle'),
                         ({'inlier_angle': math.nan}, 'inlier_angle'),
                         ({'iterations': 0}, 'iterations'),
                         ({'iterations': 2.5}, 'iterations'),
                         ({'refinements': 0}, 'refinements'),
                         ({'min_pair_angle': 0.0}, 'min_pair_angle'),
                         ({'seed': -1}, 'seed')]:
        with pytest.raises(ConfigError, match=word):
            RotationConfig(**kwargs)
    with pytest.raises(ValueError, match='matched pairs'):
        estimate_rotation(np.zeros((2, 3)), np.zeros((1, 3)))
