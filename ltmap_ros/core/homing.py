"""Homing from matched landmark bearings, in pure numpy.

The secant vector, the translation direction of two views by their epipolar constraint, the
Pseudo-Huber similarity, and the rotation between two views (the visual compass).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from ltmap_ros.core.errors import ConfigError


def _pairs(reference: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return two (N, 3) float64 arrays of matched bearings, checked for equal shape."""
    reference = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    current = np.asarray(current, dtype=np.float64).reshape(-1, 3)
    if reference.shape != current.shape:
        raise ValueError(f'reference has {reference.shape[0]} bearings but current has '
                         f'{current.shape[0]}: pass matched pairs, row i with row i')
    return reference, current


def secant_homing(reference: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Return the secant homing vector that points from here towards where ``reference`` was taken.

    The vector is the mean over matched pairs of ``current - reference``, i.e.
    ``(1/N) sum(l~_i - l_i)`` with ``l`` the stored (reference) bearing and ``l~`` the measured
    one. This is the difference of the average landmark vectors of the two views (the ALV model
    the paper cites). The paper's eq. (1) prints ``l_i - l~_i``, which points *away* from the
    goal: a robot displaced east of the goal sees every landmark further west than it was from
    the goal (a landmark due north, seen from the east, lies north-west), so ``l~ - l`` has a
    negative x component and leads back west. ``test_homing.py`` proves the sign on random worlds.

    The length is not a distance (there is no metric information in bearings); callers
    normalise it. It shrinks to zero (plus noise) at the reference position.

    :param reference: (N, 3) unit bearings stored in the map (the target viewframe).
    :param current: (N, 3) unit bearings measured now, row ``i`` the same landmark as
        ``reference[i]``, in the same (compass-aligned) frame.
    :returns: (3,) float64 homing vector in that frame; zeros when ``N == 0``.
    :raises ValueError: if the two arrays do not have the same number of rows.
    """
    reference, current = _pairs(reference, current)
    if reference.shape[0] == 0:
        return np.zeros(3)
    mean: np.ndarray = np.mean(current - reference, axis=0)
    return mean


@dataclass(frozen=True, eq=False)
class Translation:
    """The direction from here towards where a reference view was taken, and how well defined.

    :param direction: (3,) unit vector (zeros when undefined), in the views' common frame.
    :param conditioning: smallest over largest eigenvalue of the constraint matrix, in [0, 1]:
        near 0 the direction is well defined (the bearings moved clearly), near 1 it is noise
        (the robot stands at the reference, or too few pairs).
    :param pairs: matched pairs used.
    """

    direction: np.ndarray
    conditioning: float
    pairs: int


def translation_homing(reference: np.ndarray, current: np.ndarray, planar: bool = True,
                       iterations: int = 6) -> Translation:
    """Return the direction towards the reference position by the epipolar constraint.

    With the views aligned (no rotation between them), a landmark's stored bearing ``l``, its
    bearing now ``l~`` and the displacement ``t`` from here to where it was stored lie in one
    plane: ``t . (l x l~) = 0`` for every landmark, whatever its distance. ``t`` is the
    eigenvector of the smallest eigenvalue of ``sum w_i n_i n_i^T`` (``n_i = l_i x l~_i``):
    first with ``w_i = 1 / max(|n_i|^2, median)`` (a mismatch, whose bearings lie far apart,
    does not outweigh the rest), then re-weighted by Cauchy weights
    ``w_i = 1 / (1 + (r_i / (2 median r))^2)`` of the residuals ``r_i = |n_i . t|``. The sign
    is the one the weighted bearing changes agree with (every landmark's ``(l~ - l) . t`` is
    positive: it is the secant vector's rule, vote by vote). Unlike the secant vector
    (:func:`secant_homing`), whose direction leans towards near landmarks (by tens of degrees
    where they crowd on one side), the direction does not depend on the landmark distances.

    :param reference: (N, 3) unit bearings stored in the map.
    :param current: (N, 3) unit bearings measured now, row ``i`` matching ``reference[i]``.
    :param planar: the displacement is horizontal (a ground robot): solve for ``t_z = 0``.
    :param iterations: re-weighting rounds, >= 0.
    :returns: the direction and its conditioning (zeros and 1.0 with fewer than 3 pairs).
    :raises ValueError: if the two arrays do not have the same number of rows.
    """
    reference, current = _pairs(reference, current)
    count = reference.shape[0]
    size = 2 if planar else 3
    if count < 3:
        return Translation(np.zeros(3), 1.0, count)
    normals = np.cross(reference, current)[:, :size]
    squared = np.einsum('ij,ij->i', normals, normals)
    floor = float(np.median(squared))
    if floor <= 0.0:
        return Translation(np.zeros(3), 1.0, count)
    weights = 1.0 / np.maximum(squared, floor)
    direction = np.zeros(size)
    conditioning = 1.0
    for _ in range(iterations + 1):
        values, vectors = np.linalg.eigh((normals * weights[:, None]).T @ normals)
        direction = vectors[:, 0]
        conditioning = float(values[0] / values[-1]) if values[-1] > 0.0 else 1.0
        residual = np.abs(normals @ direction)
        scale = 2.0 * float(np.median(residual))
        if scale <= 0.0:
            break
        weights = 1.0 / (1.0 + (residual / scale) ** 2)
    votes = weights * ((current - reference)[:, :size] @ direction)
    if float(np.sum(votes)) < 0.0:
        direction = -direction
    full = np.zeros(3)
    full[:size] = direction
    return Translation(full, min(max(conditioning, 0.0), 1.0), count)


def pseudo_huber(residual: np.ndarray, huber_b: float) -> np.ndarray:
    """Return the Pseudo-Huber cost ``2 b^2 (sqrt(1 + (r / b)^2) - 1)`` of each residual.

    Quadratic (``r^2``) for ``|r| << b``, linear with slope ``2 b`` for ``|r| >> b``.

    :param residual: (...) residuals, here secant lengths [unit-sphere chord, 0..2].
    :param huber_b: the Pseudo-Huber parameter ``b`` (> 0), same unit as ``residual``.
    :returns: (...) float64 costs, >= 0.
    :raises ConfigError: if ``huber_b`` is not a finite positive number.
    """
    if not (math.isfinite(huber_b) and huber_b > 0.0):
        raise ConfigError(f'huber_b must be a finite number > 0, got {huber_b}')
    ratio = np.asarray(residual, dtype=np.float64) / huber_b
    # 2 b^2 (sqrt(1 + x^2) - 1) == 2 b^2 x^2 / (sqrt(1 + x^2) + 1): no cancellation for small x.
    return 2.0 * huber_b * huber_b * ratio * ratio / (np.sqrt(1.0 + ratio * ratio) + 1.0)


def similarity(reference: np.ndarray, current: np.ndarray, huber_b: float) -> float:
    """Return the paper's "similarity" delta of eq. (2): the mean Pseudo-Huber cost of the pairs.

    Despite its name it is a *cost*: 0 for identical views, growing as the views move apart.
    The residual is the secant length ``r_i = ||l_i - l~_i||`` (the chord between the stored and
    the measured bearing; ``2 sin(angle / 2)``, i.e. the angle for small angles). The printed
    eq. (2) puts ``l_i^T l~_i`` inside the cost instead, but that dot product is 1 when nothing
    moved and falls as the views separate, so the printed formula would be largest for
    identical views; the secant length is the residual whose cost behaves as described.
    With ``b`` small compared with the chord of an outlier (up to 2), mismatches and outliers
    add at most ``2 b`` each instead of dominating quadratically.

    :param reference: (N, 3) unit bearings stored in the map.
    :param current: (N, 3) unit bearings measured now, row-matched to ``reference``.
    :param huber_b: Pseudo-Huber ``b`` [chord length, unit sphere], > 0.
    :returns: delta >= 0; ``math.inf`` when ``N == 0`` (no evidence at all: never "reached",
        never NaN, and compares as worse than any real similarity).
    :raises ConfigError: if ``huber_b`` is not a finite positive number.
    :raises ValueError: if the two arrays do not have the same number of rows.
    """
    reference, current = _pairs(reference, current)
    costs = pseudo_huber(np.linalg.norm(current - reference, axis=1), huber_b)
    if costs.size == 0:
        return math.inf
    return float(np.mean(costs))


@dataclass(frozen=True)
class RotationConfig:
    """Parameters of :func:`estimate_rotation`.

    :param inlier_angle: largest angle between a reference bearing and the rotated current
        bearing for the pair to count as an inlier [rad], in (0, pi/2]. About three times the
        combined bearing noise of the two views: the default (8 deg) suits the paper's noise
        (variance 5 deg^2 per bearing, so about 3.2 deg on the difference of two noisy
        bearings); ORB bearings on a calibrated camera can use less.
    :param iterations: number of RANSAC hypotheses (3D: random two-pair samples; planar: at most
        this many single-pair yaw candidates, all pairs when there are fewer), >= 1.
    :param refinements: least-squares refinement passes on the inliers after the consensus,
        each re-selecting the inliers with the refined rotation, >= 1.
    :param min_pair_angle: smallest angle between the two bearings of a 3D minimal sample
        [rad], in (0, pi/2]; nearly parallel pairs do not fix a rotation and are skipped.
    :param seed: seed of the random sampling (used when no generator is passed in).
    """

    inlier_angle: float = math.radians(8.0)
    iterations: int = 200
    refinements: int = 3
    min_pair_angle: float = math.radians(5.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.inlier_angle) and 0.0 < self.inlier_angle <= math.pi / 2):
            raise ConfigError(
                f'inlier_angle must be in (0, pi/2] rad, got {self.inlier_angle}')
        if not isinstance(self.iterations, (int, np.integer)) or self.iterations < 1:
            raise ConfigError(f'iterations must be an integer >= 1, got {self.iterations}')
        if not isinstance(self.refinements, (int, np.integer)) or self.refinements < 1:
            raise ConfigError(f'refinements must be an integer >= 1, got {self.refinements}')
        if not (math.isfinite(self.min_pair_angle) and
                0.0 < self.min_pair_angle <= math.pi / 2):
            raise ConfigError(
                f'min_pair_angle must be in (0, pi/2] rad, got {self.min_pair_angle}')
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f'seed must be an integer >= 0, got {self.seed}')


@dataclass(frozen=True, eq=False)
class RotationEstimate:
    """The rotation between two views, with the pairs that agree with it.

    :param matrix: (3, 3) rotation with ``reference ~= matrix @ current`` for the inliers.
    :param yaw: rotation about z [rad] in (-pi, pi] (for a 3D rotation: the yaw of its
        z-y-x Euler angles, ``atan2(R[1, 0], R[0, 0])``).
    :param inliers: (N,) bool, the pairs within the inlier angle of the final rotation.
    :param residual: RMS angle between reference and rotated current bearings over the
        inliers [rad]; ``math.inf`` when the rotation is not determined.
    :param valid: False when the pairs do not determine a rotation (planar: no pair with a
        horizontal component; 3D: fewer than two non-parallel pairs). ``matrix`` is then the
        identity, ``yaw`` 0, no inliers and ``residual`` infinite; never NaN.
    """

    matrix: np.ndarray
    yaw: float
    inliers: np.ndarray
    residual: float
    valid: bool = field(default=True)

    @property
    def inlier_count(self) -> int:
        """Return the number of inlier pairs."""
        return int(np.count_nonzero(self.inliers))


def rotation_about_z(yaw: float) -> np.ndarray:
    """Return the (3, 3) rotation by ``yaw`` [rad] about the z axis (counter-clockwise)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(angle: float) -> float:
    """Return ``angle`` [rad] wrapped into (-pi, pi]."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


def _angles(reference: np.ndarray, rotated: np.ndarray) -> np.ndarray:
    """Return the angles [rad] between matching rows of two (..., 3) unit-vector arrays."""
    # atan2(|a x b|, a . b) is accurate for small and large angles alike.
    cross = np.linalg.norm(np.cross(reference, rotated), axis=-1)
    dot = np.sum(reference * rotated, axis=-1)
    angles: np.ndarray = np.arctan2(cross, dot)
    return angles


def _unit_rows(vectors: np.ndarray) -> np.ndarray:
    """Return the rows scaled to unit length (rows of zero length stay zero)."""
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    units: np.ndarray = np.divide(vectors, norms, out=np.zeros_like(vectors), where=norms > 0.0)
    return units


def _kabsch(reference: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Return the rotation ``R`` minimising ``sum ||reference_i - R current_i||^2`` (SVD)."""
    covariance = current.T @ reference
    u, _, vt = np.linalg.svd(covariance)
    sign = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    rotation: np.ndarray = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    return rotation


def _planar_yaw(reference: np.ndarray, current: np.ndarray) -> float | None:
    """Return the yaw minimising ``sum ||reference_i - Rz(yaw) current_i||^2``, or None."""
    sine = float(np.sum(current[:, 0] * reference[:, 1] - current[:, 1] * reference[:, 0]))
    cosine = float(np.sum(current[:, 0] * reference[:, 0] + current[:, 1] * reference[:, 1]))
    if math.hypot(sine, cosine) <= 1e-12:
        return None
    return math.atan2(sine, cosine)


def _msac_cost(angles: np.ndarray, threshold: float) -> np.ndarray:
    """Return the truncated quadratic (MSAC) cost summed over the last axis."""
    cost: np.ndarray = np.sum(np.minimum(angles, threshold) ** 2, axis=-1)
    return cost


def _invalid(count: int) -> RotationEstimate:
    return RotationEstimate(np.eye(3), 0.0, np.zeros(count, dtype=bool), math.inf, valid=False)


def _finish(reference: np.ndarray, current: np.ndarray, matrix: np.ndarray,
            config: RotationConfig, planar: bool) -> RotationEstimate:
    """Refine ``matrix`` by least squares on its inliers and return the estimate."""
    angles = _angles(reference, current @ matrix.T)
    cost = _msac_cost(angles, config.inlier_angle)
    inliers = angles <= config.inlier_angle
    for _ in range(config.refinements):
        if not np.any(inliers):
            break
        if planar:
            yaw = _planar_yaw(reference[inliers], current[inliers])
            if yaw is None:
                break
            refined = rotation_about_z(yaw)
        else:
            if np.count_nonzero(inliers) < 2:
                break
            refined = _kabsch(reference[inliers], current[inliers])
        refined_angles = _angles(reference, current @ refined.T)
        if _msac_cost(refined_angles, config.inlier_angle) > cost:
            break  # the refinement fits the whole set worse: keep what we have
        matrix, cost = refined, _msac_cost(refined_angles, config.inlier_angle)
        refined_inliers = refined_angles <= config.inlier_angle
        if np.array_equal(refined_inliers, inliers):
            break
        inliers = refined_inliers
    angles = _angles(reference, current @ matrix.T)
    inliers = angles <= config.inlier_angle
    residual = float(np.sqrt(np.mean(angles[inliers] ** 2))) if np.any(inliers) else math.inf
    yaw = _wrap(math.atan2(matrix[1, 0], matrix[0, 0]))
    return RotationEstimate(matrix, yaw, inliers, residual, valid=True)


def _planar_consensus(reference: np.ndarray, current: np.ndarray, config: RotationConfig,
                      rng: np.random.Generator) -> np.ndarray | None:
    """Return the best single-pair yaw hypothesis as a matrix, or None if none exists."""
    dot_xy = current[:, 0] * reference[:, 0] + current[:, 1] * reference[:, 1]
    cross_z = current[:, 0] * reference[:, 1] - current[:, 1] * reference[:, 0]
    horizontal = np.hypot(current[:, 0], current[:, 1]) * np.hypot(reference[:, 0],
                                                                   reference[:, 1])
    usable = np.flatnonzero(horizontal > 1e-9)
    if usable.size == 0:
        return None
    if usable.size > config.iterations:
        usable = rng.choice(usable, size=config.iterations, replace=False)
    candidates = np.arctan2(cross_z[usable], dot_xy[usable])          # (K,)
    # cos(angle between reference_i and Rz(yaw_k) current_i), for every hypothesis k and pair i.
    cosines = (np.cos(candidates)[:, None] * dot_xy[None, :] +
               np.sin(candidates)[:, None] * cross_z[None, :] +
               (current[:, 2] * reference[:, 2])[None, :])
    angles = np.arccos(np.clip(cosines, -1.0, 1.0))
    best = int(np.argmin(_msac_cost(angles, config.inlier_angle)))
    return rotation_about_z(float(candidates[best]))


def _triad(reference: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Return the rotations taking two current bearings onto two reference bearings.

    :param reference: (K, 2, 3) reference pairs; :param current: (K, 2, 3) current pairs.
    :returns: (K, 3, 3) rotations ``R`` with ``R current[k, 0] = reference[k, 0]`` exactly and
        the planes of the two pairs aligned.
    """
    def frames(pair: np.ndarray) -> np.ndarray:
        first = pair[:, 0]
        normal = _unit_rows(np.cross(pair[:, 0], pair[:, 1]))
        third = np.cross(first, normal)
        return np.stack([first, normal, third], axis=2)             # columns: (K, 3, 3)
    rotations: np.ndarray = frames(reference) @ np.transpose(frames(current), (0, 2, 1))
    return rotations


def _spatial_consensus(reference: np.ndarray, current: np.ndarray, config: RotationConfig,
                       rng: np.random.Generator) -> np.ndarray | None:
    """Return the best two-pair RANSAC hypothesis as a matrix, or None if none exists."""
    count = reference.shape[0]
    if count < 2:
        return None
    if count * (count - 1) // 2 <= config.iterations:
        first, second = np.triu_indices(count, k=1)
    else:
        first = rng.integers(0, count, size=config.iterations)
        second = (first + rng.integers(1, count, size=config.iterations)) % count
    min_sine = math.sin(config.min_pair_angle)
    spread = np.minimum(np.linalg.norm(np.cross(reference[first], reference[second]), axis=1),
                        np.linalg.norm(np.cross(current[first], current[second]), axis=1))
    keep = spread >= min_sine
    if not np.any(keep):
        return None
    first, second = first[keep], second[keep]
    rotations = _triad(np.stack([reference[first], reference[second]], axis=1),
                       np.stack([current[first], current[second]], axis=1))   # (K, 3, 3)
    rotated = np.einsum('kab,nb->kna', rotations, current)                     # (K, N, 3)
    angles = _angles(reference[None, :, :], rotated)
    best = int(np.argmin(_msac_cost(angles, config.inlier_angle)))
    rotation: np.ndarray = rotations[best]
    return rotation


def estimate_rotation(reference: np.ndarray, current: np.ndarray, planar: bool = True,
                      config: RotationConfig | None = None,
                      rng: np.random.Generator | None = None) -> RotationEstimate:
    """Return the rotation that maps ``current`` bearings onto ``reference`` bearings, robustly.

    Planar (``planar=True``): yaw only, the rotation about z; bearings may have elevation (z),
    which is kept out of the yaw and simply rotates along. Every pair proposes the yaw
    ``azimuth(reference_i) - azimuth(current_i)`` (at most ``config.iterations`` of them, drawn
    at random when there are more); the candidate with the lowest truncated quadratic (MSAC)
    angular cost over all pairs wins; then the yaw is refined by least squares over the inliers
    (``atan2(sum cross_z, sum dot_xy)``, which is the exact 2D Procrustes solution) and the
    inliers re-selected, ``config.refinements`` times at most.

    3D (``planar=False``): RANSAC over two-pair minimal samples (all pairs of pairs when there
    are few, else ``config.iterations`` random ones; nearly parallel samples skipped), each
    solved exactly by the TRIAD construction, scored by MSAC; then Kabsch/SVD refinement on the
    inliers, the same way.

    Used as the visual compass (far, translation-invariant landmarks of the upper tree levels,
    or ORB matches between two images) and to align a viewframe to the map frame when no
    odometry compass exists.

    :param reference: (N, 3) unit bearings in the target (map) frame.
    :param current: (N, 3) unit bearings in the frame to be aligned, row ``i`` matched to
        ``reference[i]``.
    :param planar: estimate a yaw only (ground robots) instead of a full rotation.
    :param config: parameters (default :class:`RotationConfig`).
    :param rng: random generator for the sampling; default ``np.random.default_rng(config.seed)``
        so that equal inputs give equal results.
    :returns: the estimate; ``valid`` is False (identity, no inliers) when the pairs do not
        determine a rotation (0 pairs; 3D with fewer than two non-parallel pairs; planar when
        no pair has a horizontal component).
    :raises ValueError: if the two arrays do not have the same number of rows.
    """
    config = RotationConfig() if config is None else config
    rng = np.random.default_rng(config.seed) if rng is None else rng
    reference, current = _pairs(reference, current)
    reference, current = _unit_rows(reference), _unit_rows(current)
    if planar:
        matrix = _planar_consensus(reference, current, config, rng)
    else:
        matrix = _spatial_consensus(reference, current, config, rng)
    if matrix is None:
        return _invalid(reference.shape[0])
    return _finish(reference, current, matrix, config, planar)
