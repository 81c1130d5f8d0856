"""The paper's Section III simulation.

A bearing-only world, its sensor, the learning walk, the discrete-step navigation of a point
robot and the flat snapshot-list baseline.

Everything is seeded by a :class:`numpy.random.Generator` passed in (no global RNG). Positions
are in the paper's unit-less length unit; a planar world is the case ``z = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from ltmap_ros.core.errors import ConfigError, ViewframeError
from ltmap_ros.core.homing import secant_homing, similarity, translation_homing
from ltmap_ros.core.matching import hamming_distances, match_viewframes
from ltmap_ros.core.navigator import Navigator, NavigatorConfig
from ltmap_ros.core.tree import LandmarkTree, TreeConfig
from ltmap_ros.core.viewframe import DESCRIPTOR_BYTES, Viewframe

# Robot-to-landmark distances below this are treated as "standing on the landmark" and the
# landmark is not seen (its bearing is undefined). A numerical guard, not a tuning parameter.
_MIN_LANDMARK_DISTANCE = 1e-9

# The tree and navigator settings of the paper's simulation, every field written out: the
# core defaults are the camera robot's (the teach/repeat node parameters) and must never
# change what ``ltmap evaluate`` computes. Dimension-specific values are set by the callers.
# arrival_threshold 0.0025 (just above the similarity noise floor at a viewframe, about 0.0022:
# a target counts as reached 3-4 units before it; 0.01 was reached 35-40 units before, so the
# robot homed on a viewframe that far ahead and cut every corner) and skip_margin 0.5 (skip only
# to a viewframe that matches clearly better: at a hairpin the next viewframe, on the way back,
# looks as near as the tip) make the robot follow the taught path (docs/evaluation.md).
PAPER_TREE = TreeConfig(max_hamming=50, max_angle=math.radians(5.0), dimension=2)
PAPER_NAVIGATOR = NavigatorConfig(
    max_hamming=40, homing_max_angle=math.radians(30.0), huber_b=0.05, arrival_threshold=0.0025,
    goal_threshold=0.002, goal_settle_frames=0, goal_settle_seconds=0.0,
    arrival_min_match_fraction=0.0, advance_patience=3, goal_patience=5,
    goal_stall_needs_circling=False, min_improvement=0.02, circling_resultant=0.5,
    goal_own_entries=True, min_matches=8, max_weak_frames=10, lookahead=3, recover_patience=0,
    recover_window=8, recover_advances=False, skip_margin=0.5, skip_sparse=True,
    advance_when_passed=False, passed_own_entries=False,
    home_on_own_entries=False, localise_max_angle=math.radians(20.0),
    localise_min_fraction=0.3, localise_beam_width=8, localise_heading=False,
    relocalise_frames=0, relocalise_continuity=0.0, relocalise_fraction=0.15, relocalise_drop=0.5)


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


# --------------------------------------------------------------------------------------------
# World and sensor
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """A world and sensor of the paper's simulation.

    :param dim: 2 (planar, ``z = 0``) or 3.
    :param landmarks: number of random landmark points N.
    :param box: half width H of the box ``[-H, H]^dim`` holding landmarks and waypoints.
    :param waypoints: number of route waypoints W (>= 2).
    :param waypoint_margin: fraction of ``box`` kept free between the waypoints and the box
        border, in [0, 1).
    :param noise_var_deg2: variance of the zero-mean Gaussian angular noise [deg^2] (the
        paper's "sigma^2 = 5.0": sigma ~ 2.24 deg). In 3D the bearing is turned by a tangent
        vector with this variance per axis.
    :param outliers: probability that a bearing is replaced by a uniformly random direction
        (the descriptor is kept, so the outlier still matches by descriptor), in [0, 1].
    :param max_range: landmarks farther than this are not seen; ``None`` (the paper) sees all.
    """

    dim: int = 2
    landmarks: int = 500
    box: float = 200.0
    waypoints: int = 15
    waypoint_margin: float = 0.1
    noise_var_deg2: float = 5.0
    outliers: float = 0.05
    max_range: float | None = None

    def __post_init__(self) -> None:
        _check(self.dim in (2, 3), f'dim must be 2 or 3, got {self.dim}')
        _check(self.landmarks >= 1, f'landmarks must be >= 1, got {self.landmarks}')
        _check(math.isfinite(self.box) and self.box > 0.0,
               f'box (half width) must be > 0, got {self.box}')
        _check(self.waypoints >= 2, f'waypoints must be >= 2, got {self.waypoints}')
        _check(0.0 <= self.waypoint_margin < 1.0,
               f'waypoint_margin must be in [0, 1), got {self.waypoint_margin}')
        _check(math.isfinite(self.noise_var_deg2) and self.noise_var_deg2 >= 0.0,
               f'noise_var_deg2 must be >= 0 [deg^2], got {self.noise_var_deg2}')
        _check(0.0 <= self.outliers <= 1.0, f'outliers must be in [0, 1], got {self.outliers}')
        _check(self.max_range is None or (math.isfinite(self.max_range) and self.max_range > 0),
               f'max_range must be None or > 0, got {self.max_range}')

    @classmethod
    def paper(cls, dim: int = 2, **overrides: object) -> Scenario:
        """Return the paper's realistic scenario for ``dim`` (overridable field by field).

        2D: 500 landmarks in ``[-200, 200]^2``, 15 waypoints; 3D: 100 landmarks in
        ``[-100, 100]^3``, 8 waypoints; both with noise variance 5 deg^2 and 5 % outliers.
        """
        base: dict[str, object]
        if dim == 3:
            base = {'dim': 3, 'landmarks': 100, 'box': 100.0, 'waypoints': 8}
        else:
            base = {'dim': dim, 'landmarks': 500, 'box': 200.0, 'waypoints': 15}
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)  # type: ignore[arg-type]

    @property
    def noise_sigma(self) -> float:
        """Standard deviation of the angular noise [rad]."""
        return math.radians(math.sqrt(self.noise_var_deg2))


@dataclass(frozen=True, eq=False)
class World:
    """Landmark points with distinct random descriptors, and the route's waypoints.

    :param landmarks: (N, 3) landmark positions (``z = 0`` in 2D).
    :param descriptors: (N, 32) uint8, pairwise distinct.
    :param waypoints: (W, 3) route waypoints, start first, goal last.
    :param dim: 2 or 3.
    """

    landmarks: np.ndarray
    descriptors: np.ndarray
    waypoints: np.ndarray
    dim: int

    @property
    def start(self) -> np.ndarray:
        """(3,) the route's start."""
        return self.waypoints[0]

    @property
    def goal(self) -> np.ndarray:
        """(3,) the route's goal."""
        return self.waypoints[-1]

    def route_length(self) -> float:
        """Return the length of the waypoint polyline."""
        return polyline_length(self.waypoints)

    def min_descriptor_distance(self) -> int:
        """Return the smallest Hamming distance between two landmarks' descriptors [bits]."""
        if self.descriptors.shape[0] < 2:
            return 8 * DESCRIPTOR_BYTES
        distances = hamming_distances(self.descriptors, self.descriptors)
        np.fill_diagonal(distances, 8 * DESCRIPTOR_BYTES)
        return int(distances.min())


def random_descriptors(count: int, rng: np.random.Generator) -> np.ndarray:
    """Return ``count`` pairwise distinct random 32-byte descriptors.

    :returns: (count, 32) uint8.
    """
    descriptors = rng.integers(0, 256, size=(count, DESCRIPTOR_BYTES), dtype=np.uint8)
    while True:
        _, first = np.unique(descriptors, axis=0, return_index=True)
        if first.size == count:
            return descriptors
        duplicate = np.setdiff1d(np.arange(count), first)
        descriptors[duplicate] = rng.integers(
            0, 256, size=(duplicate.size, DESCRIPTOR_BYTES), dtype=np.uint8)


def make_world(scenario: Scenario, rng: np.random.Generator) -> World:
    """Draw a random world: landmarks uniform in the box, waypoints uniform a margin inside.

    :param scenario: sizes and dimension.
    :param rng: the only source of randomness.
    """
    dim = scenario.dim
    landmarks = np.zeros((scenario.landmarks, 3))
    landmarks[:, :dim] = rng.uniform(-scenario.box, scenario.box, size=(scenario.landmarks, dim))
    descriptors = random_descriptors(scenario.landmarks, rng)
    inner = scenario.box * (1.0 - scenario.waypoint_margin)
    waypoints = np.zeros((scenario.waypoints, 3))
    waypoints[:, :dim] = rng.uniform(-inner, inner, size=(scenario.waypoints, dim))
    return World(landmarks, descriptors, waypoints, dim)


def random_directions(count: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    """Return ``count`` uniformly random unit vectors (on the circle ``z = 0`` in 2D).

    :returns: (count, 3) unit vectors.
    """
    out = np.zeros((count, 3))
    if dim == 2:
        angle = rng.uniform(0.0, 2.0 * math.pi, size=count)
        out[:, 0] = np.cos(angle)
        out[:, 1] = np.sin(angle)
        return out
    vectors = rng.normal(size=(count, 3))
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    while np.any(norms < 1e-12):  # practically never
        bad = norms[:, 0] < 1e-12
        vectors[bad] = rng.normal(size=(int(bad.sum()), 3))
        norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    return vectors / norms


def perturb_bearings(bearings: np.ndarray, sigma: float, dim: int,
                     rng: np.random.Generator) -> np.ndarray:
    """Return bearings turned by zero-mean Gaussian angles.

    In 2D each bearing is turned about ``z`` by an angle ``~ N(0, sigma^2)``. In 3D it is moved
    along the great circle towards a random tangent vector whose two components are
    ``~ N(0, sigma^2)`` (exponential map): the same per-axis sigma as in 2D.

    :param bearings: (N, 3) unit vectors (``z = 0`` in 2D).
    :param sigma: standard deviation [rad].
    :param dim: 2 or 3.
    :returns: (N, 3) unit vectors.
    """
    count = bearings.shape[0]
    if sigma == 0.0 or count == 0:
        return bearings.copy()
    if dim == 2:
        angle = np.arctan2(bearings[:, 1], bearings[:, 0]) + rng.normal(0.0, sigma, size=count)
        out = np.zeros_like(bearings)
        out[:, 0] = np.cos(angle)
        out[:, 1] = np.sin(angle)
        return out
    # Tangent basis: e1 perpendicular to the bearing, e2 = bearing x e1.
    helper = np.where(np.abs(bearings[:, [2]]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(bearings, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(bearings, e1)
    tangent = rng.normal(0.0, sigma, size=(count, 2))
    angle = np.linalg.norm(tangent, axis=1, keepdims=True)
    direction = tangent[:, [0]] * e1 + tangent[:, [1]] * e2
    safe = np.where(angle > 0.0, angle, 1.0)
    out = np.cos(angle) * bearings + np.sin(angle) * direction / safe
    return out / np.linalg.norm(out, axis=1, keepdims=True)


class BearingSensor:
    """The omnidirectional bearing-only sensor of Section III (views already compass-aligned).

    :param world: the landmarks and their descriptors.
    :param noise_var_deg2: angular noise variance [deg^2].
    :param outliers: probability of a bearing replaced by a uniformly random direction.
    :param max_range: landmarks farther than this are not seen (``None``: all are seen).
    """

    def __init__(self, world: World, noise_var_deg2: float, outliers: float,
                 max_range: float | None = None) -> None:
        _check(noise_var_deg2 >= 0.0, f'noise_var_deg2 must be >= 0, got {noise_var_deg2}')
        _check(0.0 <= outliers <= 1.0, f'outliers must be in [0, 1], got {outliers}')
        _check(max_range is None or max_range > 0.0, f'max_range must be > 0, got {max_range}')
        self.world = world
        self.sigma = math.radians(math.sqrt(noise_var_deg2))
        self.outliers = float(outliers)
        self.max_range = max_range

    @classmethod
    def for_scenario(cls, world: World, scenario: Scenario, noise_free: bool = False
                     ) -> BearingSensor:
        """Return the sensor of ``scenario`` (or an error-free one) looking at ``world``."""
        if noise_free:
            return cls(world, 0.0, 0.0, scenario.max_range)
        return cls(world, scenario.noise_var_deg2, scenario.outliers, scenario.max_range)

    def visible(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the indices of the landmarks seen from ``position`` and their true bearings.

        :param position: (3,) robot position.
        :returns: ((M,) landmark indices, (M, 3) noise-free unit bearings).
        """
        offsets = self.world.landmarks - np.asarray(position, dtype=np.float64).reshape(1, 3)
        distances = np.linalg.norm(offsets, axis=1)
        seen = distances > _MIN_LANDMARK_DISTANCE
        if self.max_range is not None:
            seen &= distances <= self.max_range
        index = np.flatnonzero(seen)
        return index, offsets[index] / distances[index, None]

    def observe(self, position: np.ndarray, rng: np.random.Generator,
                stamp: float | None = None) -> Viewframe:
        """Return a noisy viewframe taken at ``position`` (which it carries for evaluation).

        :param position: (3,) robot position.
        :param rng: randomness of the noise and the outliers.
        :param stamp: optional stamp stored in the viewframe.
        """
        return self.observe_indexed(position, rng, stamp)[0]

    def observe_indexed(self, position: np.ndarray, rng: np.random.Generator,
                        stamp: float | None = None) -> tuple[Viewframe, np.ndarray]:
        """Return :meth:`observe`'s viewframe and the world index of each of its landmarks.

        :returns: ``(viewframe, (M,) increasing landmark indices)``.
        """
        position = np.asarray(position, dtype=np.float64).reshape(3)
        index, bearings = self.visible(position)
        bearings = perturb_bearings(bearings, self.sigma, self.world.dim, rng)
        if self.outliers > 0.0 and index.size:
            swap = rng.random(index.size) < self.outliers
            if np.any(swap):
                bearings[swap] = random_directions(int(swap.sum()), self.world.dim, rng)
        return Viewframe(bearings, self.world.descriptors[index], stamp, position), index


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------

def polyline_length(points: np.ndarray) -> float:
    """Return the length of the polyline through ``points`` ((K, 3))."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def sample_polyline(points: np.ndarray, step: float) -> np.ndarray:
    """Return positions along the polyline every ``step`` of arc length, its end included.

    :param points: (K, 3) vertices.
    :param step: arc-length spacing (> 0).
    :returns: (M, 3) positions, first = ``points[0]``, last = ``points[-1]``.
    """
    _check(step > 0.0, f'step must be > 0, got {step}')
    points = np.asarray(points, dtype=np.float64)
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    total = cumulative[-1]
    s = np.arange(0.0, total, step)
    if total - s[-1] > 1e-9 * max(1.0, total):
        s = np.append(s, total)
    else:
        s[-1] = total
    segment = np.clip(np.searchsorted(cumulative, s, side='right') - 1, 0, len(lengths) - 1)
    seg_len = np.where(lengths[segment] > 0.0, lengths[segment], 1.0)
    t = np.clip((s - cumulative[segment]) / seg_len, 0.0, 1.0)[:, None]
    out = points[segment] * (1.0 - t) + points[segment + 1] * t
    out[-1] = points[-1]
    return out


def nearest_segments(positions: np.ndarray, points: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Return the distance of every position to the polyline and the segment nearest to it.

    :param positions: (T, 3).
    :param points: (K, 3) polyline vertices, K >= 1.
    :returns: ((T,) distances, (T,) index of the nearest segment ``points[i] -> points[i+1]``,
        the first on a tie; 0 when ``K == 1``).
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 1:
        return (np.linalg.norm(positions - points[0], axis=1),
                np.zeros(positions.shape[0], dtype=np.intp))
    a = points[:-1][None, :, :]
    ab = np.diff(points, axis=0)[None, :, :]
    ap = positions[:, None, :] - a
    denominator = np.maximum((ab * ab).sum(axis=2), 1e-300)
    t = np.clip((ap * ab).sum(axis=2) / denominator, 0.0, 1.0)
    closest = a + t[:, :, None] * ab
    distances = np.linalg.norm(positions[:, None, :] - closest, axis=2)
    segment = np.argmin(distances, axis=1)
    return distances[np.arange(positions.shape[0]), segment], segment


def distances_to_polyline(positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Return the distance of every position to the polyline through ``points``.

    :param positions: (T, 3).
    :param points: (K, 3) polyline vertices, K >= 1.
    :returns: (T,) distances.
    """
    return nearest_segments(positions, points)[0]


def corner_cuts(positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Return by how much a repeated path cuts (or overshoots) each corner of the taught one.

    The cut at an inner vertex ``points[k]`` (a corner, where segments ``k - 1`` and ``k``
    meet) is the distance from the vertex to the nearest repeated position among those whose
    nearest taught segment is one of these two: a path that turns early passes inside the
    corner at this distance, one that follows the corner passes through it (0 up to the noise
    and the step). Positions nearer to another part of the route (where it crosses itself)
    are not counted; when no position belongs to the corner's two segments, every position
    is.

    :param positions: (T, 3) repeated positions, T >= 1.
    :param points: (K, 3) taught polyline vertices.
    :returns: (max(K - 2, 0),) cuts, in route order.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] < 3 or positions.shape[0] == 0:
        return np.zeros(max(points.shape[0] - 2, 0))
    _, segment = nearest_segments(positions, points)
    cuts = np.zeros(points.shape[0] - 2)
    for k in range(1, points.shape[0] - 1):
        near = (segment == k - 1) | (segment == k)
        chosen = positions[near] if np.any(near) else positions
        cuts[k - 1] = float(np.linalg.norm(chosen - points[k], axis=1).min())
    return cuts


# --------------------------------------------------------------------------------------------
# Learning walk
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LearningConfig:
    """Parameters of the learning (teaching) walk.

    :param step: distance between two sensor readings along the route (> 0).
    :param acquisition_threshold: a reading becomes a new viewframe when its similarity (a
        cost, 0 for identical views) to the last acquired one exceeds this (> 0).
    :param huber_b: Pseudo-Huber width b of the similarity (> 0), on the secant length.
    :param max_hamming: descriptor distance limit for matching the two views [bits].
    :param max_angle: angular gate of those matches [rad] in (0, pi], or ``None``: pairs whose
        bearings differ by more are left out of the similarity (they are outliers or
        mismatches; without the gate the outliers set a noise floor that hides displacement).
    :param acquire_at_waypoints: also acquire a viewframe at the reading nearest to every
        inner waypoint (where the taught route turns), as a teacher that knows where it turned
        would. By similarity alone the nearest viewframe can lie half an acquisition spacing
        (5-10 units) from the turn, and a robot homing from viewframe to viewframe then cuts
        the corner by that much however well it follows them.
    """

    step: float = 1.0
    acquisition_threshold: float = 0.004
    huber_b: float = 0.05
    max_hamming: int = 40
    max_angle: float | None = math.radians(30.0)
    acquire_at_waypoints: bool = False

    def __post_init__(self) -> None:
        _check(math.isfinite(self.step) and self.step > 0.0, f'step must be > 0, got {self.step}')
        _check(math.isfinite(self.acquisition_threshold) and self.acquisition_threshold > 0.0,
               f'acquisition_threshold must be > 0, got {self.acquisition_threshold}')
        _check(math.isfinite(self.huber_b) and self.huber_b > 0.0,
               f'huber_b must be > 0, got {self.huber_b}')
        _check(0 <= self.max_hamming <= 8 * DESCRIPTOR_BYTES,
               f'max_hamming must be in [0, {8 * DESCRIPTOR_BYTES}], got {self.max_hamming}')
        _check(self.max_angle is None or 0.0 < self.max_angle <= math.pi,
               f'max_angle must be None or in (0, pi] rad, got {self.max_angle}')
        _check(isinstance(self.acquire_at_waypoints, bool),
               f'acquire_at_waypoints must be True or False, got {self.acquire_at_waypoints!r}')


def view_similarity(reference: Viewframe, current: Viewframe, max_hamming: int,
                    huber_b: float, max_angle: float | None = None) -> float:
    """Return the Pseudo-Huber similarity (a cost) of two views matched by descriptor.

    :param max_angle: optional angular gate of the matches [rad].
    :returns: >= 0; ``inf`` when nothing matches.
    """
    matches = match_viewframes(current, reference, max_hamming, max_angle)
    if len(matches) == 0:
        return math.inf
    return float(similarity(reference.bearings[matches.reference],
                            current.bearings[matches.query], huber_b))


def indexed_similarity(reference: Viewframe, reference_index: np.ndarray, current: Viewframe,
                       current_index: np.ndarray, huber_b: float,
                       max_angle: float | None = None) -> float:
    """Return :func:`view_similarity` with landmarks paired by their world index.

    The simulation's sensor knows which landmark each bearing belongs to; pairing by that
    identity gives the same pairs as descriptor matching whenever the world's descriptors are
    further apart than the matching limit (see :meth:`World.min_descriptor_distance`), at a
    fraction of the cost.

    :param reference_index: (N,) increasing world indices of ``reference``'s landmarks.
    :param current_index: (M,) increasing world indices of ``current``'s landmarks.
    :returns: >= 0; ``inf`` when nothing is paired.
    """
    _, ref, cur = np.intersect1d(reference_index, current_index, assume_unique=True,
                                 return_indices=True)
    stored, seen = reference.bearings[ref], current.bearings[cur]
    if max_angle is not None:
        keep = np.sum(stored * seen, axis=1) >= math.cos(max_angle)
        stored, seen = stored[keep], seen[keep]
    if stored.shape[0] == 0:
        return math.inf
    return float(similarity(stored, seen, huber_b))


@dataclass(frozen=True, eq=False)
class Teaching:
    """The result of a learning walk.

    :param tree: the LT-Map built from the acquired viewframes.
    :param viewframes: the acquired viewframes as measured (the flat baseline's list).
    :param positions: (V, 3) where each viewframe was acquired.
    :param route: (M, 3) every position the walk visited (every ``step`` along the path).
    :param path: (W, 3) the taught path's vertices (the waypoints): the polyline a repeated
        run is compared with.
    """

    tree: LandmarkTree
    viewframes: list[Viewframe]
    positions: np.ndarray
    route: np.ndarray
    path: np.ndarray

    @property
    def goal(self) -> np.ndarray:
        """(3,) where the last viewframe (the taught goal) was acquired."""
        return self.positions[-1]

    def path_length(self) -> float:
        """Return the length of the taught path."""
        return polyline_length(self.path)


def learning_walk(world: World, sensor: BearingSensor, tree_config: TreeConfig,
                  learning: LearningConfig, rng: np.random.Generator) -> Teaching:
    """Walk the route, acquire viewframes by similarity and insert them into a new tree.

    A viewframe is acquired at the start, whenever the similarity of the current reading to the
    last acquired viewframe exceeds ``learning.acquisition_threshold``, at the goal and, with
    ``learning.acquire_at_waypoints``, at the reading nearest to each inner waypoint.

    :param world: landmarks and waypoints.
    :param sensor: the sensor (its noise applies while teaching too).
    :param tree_config: gates of the tree.
    :param learning: step and acquisition rule.
    :param rng: randomness of the sensor.
    """
    route = sample_polyline(world.waypoints, learning.step)
    turns: set[int] = set()
    if learning.acquire_at_waypoints and world.waypoints.shape[0] > 2:
        # The readings are every ``step`` of arc length: the one nearest to each inner vertex.
        arc = np.cumsum(np.linalg.norm(np.diff(world.waypoints, axis=0), axis=1))[:-1]
        turns = {int(i) for i in np.clip(np.rint(arc / learning.step), 0, route.shape[0] - 1)}
    tree = LandmarkTree(tree_config)
    acquired: list[Viewframe] = []
    # Pair landmarks by identity (cheap) when that is what descriptor matching would do.
    by_identity = world.min_descriptor_distance() > learning.max_hamming
    last_index = np.zeros(0, dtype=np.intp)
    for step, position in enumerate(route):
        view, index = sensor.observe_indexed(position, rng, stamp=float(step))
        last = step == route.shape[0] - 1
        if acquired and not last and step not in turns:
            if by_identity:
                cost = indexed_similarity(acquired[-1], last_index, view, index,
                                          learning.huber_b, learning.max_angle)
            else:
                cost = view_similarity(acquired[-1], view, learning.max_hamming,
                                       learning.huber_b, learning.max_angle)
            if cost <= learning.acquisition_threshold:
                continue
        if len(view) == 0:
            continue  # nothing to remember here (only possible with a max range)
        tree.insert(view)
        acquired.append(view)
        last_index = index
    if not acquired:
        raise ViewframeError('the learning walk saw no landmark anywhere on the route')
    positions = np.array([vf.position for vf in acquired])
    return Teaching(tree, acquired, positions, route, world.waypoints.copy())


def flat_map(viewframes: list[Viewframe], config: TreeConfig) -> LandmarkTree:
    """Return the flat snapshot-list baseline: every viewframe stored whole, nothing shared.

    It is the degenerate tree whose root has one leaf per viewframe, so the same
    :class:`Navigator` follows it (localisation then scans every viewframe, as a snapshot list
    must).

    :param viewframes: the acquired viewframes, in route order (none empty).
    :param config: stored with the map (its gates are not used: nothing is inserted).
    """
    if not viewframes or any(len(vf) == 0 for vf in viewframes):
        raise ViewframeError('the flat baseline needs at least one viewframe, none empty')
    count = len(viewframes)
    stamps = np.array([np.nan if vf.stamp is None else vf.stamp for vf in viewframes])
    positions = np.array([np.full(3, np.nan) if vf.position is None else vf.position
                          for vf in viewframes])
    return LandmarkTree.from_arrays(
        config,
        node_parent=np.array([-1] + [0] * count, dtype=np.int32),
        node_count=np.array([0] + [len(vf) for vf in viewframes], dtype=np.int32),
        bearings=np.concatenate([vf.bearings for vf in viewframes]).astype(np.float32),
        descriptors=np.concatenate([vf.descriptors for vf in viewframes]),
        leaf_stamp=stamps, leaf_position=positions)


# --------------------------------------------------------------------------------------------
# Navigation
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunConfig:
    """How a navigation run is driven and judged (the issue's rules).

    :param step: length of each discrete move along the normalised homing vector (> 0).
    :param step_budget_factor: the run stops after ``factor * taught length / step`` moves.
    :param success_radius: a run succeeds when it ends within this distance of the taught goal.
    :param steering: ``secant``: move along the navigator's secant homing vector (the paper);
        ``epipolar``: along the translation direction of the matched bearings
        (:func:`~ltmap_ros.core.homing.translation_homing`), the secant vector where that is
        ill-conditioned (conditioning above 0.1), as the camera robot's controller does.
    """

    step: float = 1.0
    step_budget_factor: float = 3.0
    success_radius: float = 5.0
    steering: str = 'secant'

    def __post_init__(self) -> None:
        _check(math.isfinite(self.step) and self.step > 0.0, f'step must be > 0, got {self.step}')
        _check(self.step_budget_factor > 0.0,
               f'step_budget_factor must be > 0, got {self.step_budget_factor}')
        _check(self.success_radius > 0.0,
               f'success_radius must be > 0, got {self.success_radius}')
        _check(self.steering in ('secant', 'epipolar'),
               f'steering must be secant or epipolar, got {self.steering!r}')


@dataclass(frozen=True, eq=False)
class NavigationRun:
    """One navigation run of the point robot.

    :param trajectory: (T + 1, 3) positions, start first.
    :param final_state: the navigator's last state ('arrived', 'lost', 'following', ...).
    :param steps: moves made.
    :param goal_error: distance from the final position to the taught goal.
    :param success: ended within the success radius of the taught goal.
    :param mean_path_deviation: mean distance of the trajectory's positions to the taught path.
    :param max_path_deviation: largest distance of a trajectory position to the taught path.
    :param max_corner_cut: largest of the taught path's :func:`corner_cuts` (0 without a
        corner).
    """

    trajectory: np.ndarray
    final_state: str
    steps: int
    goal_error: float
    success: bool
    mean_path_deviation: float
    max_path_deviation: float = 0.0
    max_corner_cut: float = 0.0


def navigate(tree: LandmarkTree, navigator_config: NavigatorConfig, sensor: BearingSensor,
             run: RunConfig, rng: np.random.Generator, start_position: np.ndarray,
             goal_position: np.ndarray, taught_path: np.ndarray,
             start_index: int | None = 0) -> NavigationRun:
    """Drive the point robot along the normalised homing vector until arrival, lost or budget.

    :param tree: the (possibly pruned) map.
    :param navigator_config: the navigator's thresholds.
    :param sensor: what the robot sees.
    :param run: step length, budget and success radius.
    :param rng: randomness of the sensor.
    :param start_position: (3,) where the robot starts.
    :param goal_position: (3,) the taught goal (for judging only).
    :param taught_path: (M, 3) the taught polyline (for judging only).
    :param start_index: the start viewframe, or ``None`` to let the navigator localise.
    """
    navigator = Navigator(tree, navigator_config, start=start_index)
    budget = max(1, int(math.ceil(run.step_budget_factor * polyline_length(taught_path)
                                  / run.step)))
    position = np.asarray(start_position, dtype=np.float64).reshape(3).copy()
    trajectory = [position.copy()]
    state = 'idle'
    steps = 0
    dim = sensor.world.dim
    while steps < budget:
        result = navigator.step(sensor.observe(position, rng))
        state = result.state
        if state in ('arrived', 'lost'):
            break
        direction = np.asarray(result.homing, dtype=np.float64).reshape(3).copy()
        if run.steering == 'epipolar' and result.pairs is not None and np.any(direction):
            translation = translation_homing(result.pairs[0], result.pairs[1],
                                             planar=dim == 2)
            if translation.conditioning <= 0.1:
                direction = translation.direction.copy()
        if dim == 2:
            direction[2] = 0.0
        norm = float(np.linalg.norm(direction))
        steps += 1
        if norm > 0.0 and math.isfinite(norm):
            position = position + run.step * direction / norm
        trajectory.append(position.copy())
    path = np.array(trajectory)
    goal_error = float(np.linalg.norm(position - np.asarray(goal_position).reshape(3)))
    deviation = distances_to_polyline(path, taught_path)
    cuts = corner_cuts(path, taught_path)
    return NavigationRun(path, state, steps, goal_error, goal_error <= run.success_radius,
                         float(deviation.mean()), float(deviation.max()),
                         float(cuts.max()) if cuts.size else 0.0)


# --------------------------------------------------------------------------------------------
# Homing vector field (Fig. 5)
# --------------------------------------------------------------------------------------------

def homing_vector(reference: Viewframe, current: Viewframe, max_hamming: int) -> np.ndarray:
    """Return the secant homing vector from ``current`` towards where ``reference`` was taken.

    Landmarks are paired by descriptor (no angular gate: displaced bearings move).

    :returns: (3,) vector (zero when nothing matches).
    """
    matches = match_viewframes(current, reference, max_hamming)
    if len(matches) == 0:
        return np.zeros(3)
    return np.asarray(secant_homing(reference.bearings[matches.reference],
                                    current.bearings[matches.query]), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class HomingField:
    """Unit homing vectors on a grid and streamlines from the border (the paper's Fig. 5).

    :param landmarks: (N, 3) landmark positions.
    :param goal: (3,) where the reference view was taken.
    :param grid_x: (G,) x coordinates of the grid columns.
    :param grid_y: (G,) y coordinates of the grid rows.
    :param vectors: (G, G, 2) unit homing vectors (x, y) at ``(grid_y[i], grid_x[j])``.
    :param streamlines: list of (K, 2) positions, each starting at the border.
    :param final_errors: (S,) distance of each streamline's end to the goal.
    """

    landmarks: np.ndarray
    goal: np.ndarray
    grid_x: np.ndarray
    grid_y: np.ndarray
    vectors: np.ndarray
    streamlines: list[np.ndarray] = field(default_factory=list)
    final_errors: np.ndarray = field(default_factory=lambda: np.zeros(0))


def homing_field(scenario: Scenario, rng: np.random.Generator, noise_free: bool,
                 size: float = 50.0, landmarks: int = 30, grid: int = 25,
                 streamline_step: float = 0.5, streamline_steps: int = 300,
                 max_hamming: int = 40) -> HomingField:
    """Compute the paper's Fig. 5: a 2D ``size x size`` environment, a goal, homing vectors.

    :param scenario: provides the noise variance and outlier rate (ignored if ``noise_free``).
    :param rng: randomness of the world and the noise.
    :param noise_free: the error-free panel (a) instead of the realistic one (b).
    :param size: side length of the square environment.
    :param landmarks: number of random landmarks in it.
    :param grid: number of grid points per side.
    :param streamline_step: length of each streamline step.
    :param streamline_steps: number of steps per streamline.
    :param max_hamming: descriptor matching limit [bits].
    """
    half = 0.5 * size
    points = np.zeros((landmarks, 3))
    points[:, :2] = rng.uniform(-half, half, size=(landmarks, 2))
    goal = np.zeros(3)
    goal[:2] = rng.uniform(-0.3 * half, 0.3 * half, size=2)
    world = World(points, random_descriptors(landmarks, rng), np.array([goal, goal]), 2)
    sensor = BearingSensor(world, 0.0 if noise_free else scenario.noise_var_deg2,
                           0.0 if noise_free else scenario.outliers)
    reference = sensor.observe(goal, rng)
    axis = np.linspace(-half, half, grid)
    vectors = np.zeros((grid, grid, 2))
    for i, y in enumerate(axis):
        for j, x in enumerate(axis):
            vector = homing_vector(reference, sensor.observe(np.array([x, y, 0.0]), rng),
                                   max_hamming)[:2]
            norm = np.linalg.norm(vector)
            vectors[i, j] = vector / norm if norm > 0.0 else 0.0
    border = np.linspace(-half, half, 7)[:-1]
    starts = np.concatenate([
        np.stack([border, np.full_like(border, -half)], axis=1),
        np.stack([np.full_like(border, half), border], axis=1),
        np.stack([-border, np.full_like(border, half)], axis=1),
        np.stack([np.full_like(border, -half), -border], axis=1)])
    lines = []
    errors = []
    for start in starts:
        position = np.array([start[0], start[1], 0.0])
        line = [position[:2].copy()]
        for _ in range(streamline_steps):
            vector = homing_vector(reference, sensor.observe(position, rng), max_hamming)
            vector[2] = 0.0
            norm = np.linalg.norm(vector)
            if norm == 0.0:
                break
            position = position + streamline_step * vector / norm
            line.append(position[:2].copy())
        lines.append(np.array(line))
        errors.append(float(np.linalg.norm(position - goal)))
    return HomingField(points, goal, axis, axis, vectors, lines, np.array(errors))
