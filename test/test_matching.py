"""The gate-first matcher against the direct one: the same matches, for every gate and input.

``match_landmarks`` computes Hamming distances only for pairs that can lie inside the angular
gate; ``match_landmarks_dense`` and ``today`` (the implementation it replaced, BLAS cosines and a
full distance matrix) compute every pair. They must agree pair for pair, distance for distance,
ties included, on random sets (uniform on the sphere and in a band of elevations like a
catadioptric camera's, with repeated bearings and near-identical descriptors) and on ORB
landmarks of rendered and real images.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ltmap_ros.core.matching import (gated_pairs, hamming_distances, LandmarkIndex,
                                     match_indexed, match_landmarks, match_landmarks_dense,
                                     match_viewframes, Matches, mutual_nearest,
                                     mutual_nearest_pairs)
from ltmap_ros.core.viewframe import Viewframe
from ltmap_ros.vision.camera import load_camera
from ltmap_ros.vision.orb import OrbConfig, OrbLandmarkExtractor

CONFIG = Path(__file__).resolve().parents[1] / 'config'
GATES_DEG = [None, 0.5, 2.0, 5.0, 20.0, 30.0, 60.0, 120.0, 180.0]
MAX_HAMMING = [0, 10, 50, 60, 256]


def today(query_bearings: np.ndarray, query_descriptors: np.ndarray,
          reference_bearings: np.ndarray, reference_descriptors: np.ndarray,
          max_hamming: int, max_angle: float | None) -> Matches:
    """Return the matches the way the package computed them before the gate-first matcher."""
    q = np.ascontiguousarray(query_descriptors).view(np.uint64)
    r = np.ascontiguousarray(reference_descriptors).view(np.uint64)
    distances = np.bitwise_count(q[:, None, :] ^ r[None, :, :]).sum(axis=2, dtype=np.int32)
    if max_angle is not None and distances.size:
        cosines = np.asarray(query_bearings) @ np.asarray(reference_bearings).T
        distances = np.where(cosines < np.cos(max_angle), np.iinfo(np.int32).max, distances)
    return mutual_nearest(distances, max_hamming)


def assert_same(expected: Matches, actual: Matches) -> None:
    np.testing.assert_array_equal(actual.query, expected.query)
    np.testing.assert_array_equal(actual.reference, expected.reference)
    np.testing.assert_array_equal(actual.distance, expected.distance)
    assert actual.query.dtype == np.intp and actual.distance.dtype == np.int32


def directions(rng: np.random.Generator, count: int, band_deg: tuple[float, float] | None
               ) -> np.ndarray:
    vectors = rng.normal(size=(count, 3))
    if band_deg is not None:
        elevation = np.radians(rng.uniform(*band_deg, count))
        vectors[:, 2] = np.tan(elevation) * np.hypot(vectors[:, 0], vectors[:, 1])
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def descriptors(rng: np.random.Generator, count: int, ties: bool) -> np.ndarray:
    if not ties:
        return rng.integers(0, 256, (count, 32), dtype=np.uint8)
    # three prototypes with one or two bits flipped: many equal distances, many within 10 bits
    result = rng.integers(0, 256, (3, 32), dtype=np.uint8)[rng.integers(0, 3, count)]
    for _ in range(2):
        byte = rng.integers(0, 32, count)
        result[np.arange(count), byte] ^= (1 << rng.integers(0, 8, count)).astype(np.uint8)
    return result


def random_case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n, m = (int(v) for v in rng.integers(0, 250, 2))
    band = None if seed % 3 == 0 else (-10.0, 35.0)
    query, reference = directions(rng, n, band), directions(rng, m, band)
    query_descriptors = descriptors(rng, n, ties=seed % 2 == 0)
    reference_descriptors = descriptors(rng, m, ties=seed % 2 == 0)
    shared = min(n, m) // 2
    if seed % 4 == 1:       # the same bearings in both sets: pairs at angle 0
        reference[:shared] = query[:shared]
    if seed % 5 == 2:       # the same descriptors: pairs at distance 0
        reference_descriptors[:shared] = query_descriptors[:shared]
    if seed % 7 == 3:       # rounded like map entries (float32), a little off unit length
        reference = reference.astype(np.float32).astype(np.float64)
    return query, query_descriptors, reference, reference_descriptors


@pytest.mark.parametrize('seed', range(40))
def test_gate_first_matches_equal_the_dense_ones_on_random_sets(seed: int) -> None:
    query, query_descriptors, reference, reference_descriptors = random_case(seed)
    for gate_deg in GATES_DEG:
        gate = None if gate_deg is None else math.radians(gate_deg)
        for max_hamming in MAX_HAMMING:
            expected = today(query, query_descriptors, reference, reference_descriptors,
                             max_hamming, gate)
            assert_same(expected, match_landmarks_dense(query, query_descriptors, reference,
                                                        reference_descriptors, max_hamming,
                                                        gate))
            assert_same(expected, match_landmarks(query, query_descriptors, reference,
                                                  reference_descriptors, max_hamming, gate))


@pytest.mark.parametrize('seed', range(12))
def test_an_index_subset_equals_the_index_of_the_subset(seed: int) -> None:
    query, query_descriptors, reference, reference_descriptors = random_case(seed)
    rng = np.random.default_rng(100 + seed)
    if seed % 4 == 0:     # repeated azimuths: the stable order of ties must carry over
        query[1::2] = query[::2][:len(query[1::2])]
    keep = rng.random(len(query)) < (0.0 if seed == 5 else 0.6)
    full = LandmarkIndex(query, query_descriptors)
    subset, fresh = full.subset(keep), LandmarkIndex(query[keep], query_descriptors[keep])
    for name in ('bearings', 'words', 'order', 'azimuth', 'elevation', 'sorted_words'):
        np.testing.assert_array_equal(getattr(subset, name), getattr(fresh, name), name)
    assert (subset.min_norm, subset.max_norm, subset.max_elevation) == \
        (fresh.min_norm, fresh.max_norm, fresh.max_elevation)
    reference_index = LandmarkIndex(reference, reference_descriptors)
    for gate in (None, 2.0, 20.0):
        angle = None if gate is None else math.radians(gate)
        assert_same(match_indexed(fresh, reference_index, 50, angle),
                    match_indexed(subset, reference_index, 50, angle))
    with pytest.raises(ValueError):
        full.subset(keep[:-1] if len(keep) else np.ones(1, dtype=bool))


def test_empty_sets_give_no_matches() -> None:
    rng = np.random.default_rng(3)
    some = directions(rng, 5, None)
    some_descriptors = descriptors(rng, 5, ties=False)
    none = np.zeros((0, 3))
    none_descriptors = np.zeros((0, 32), dtype=np.uint8)
    for gate in (None, math.radians(2.0), math.radians(30.0)):
        for pair in ((none, none_descriptors, some, some_descriptors),
                     (some, some_descriptors, none, none_descriptors),
                     (none, none_descriptors, none, none_descriptors)):
            matches = match_landmarks(*pair, 50, gate)
            assert len(matches) == 0 and matches.query.dtype == np.intp


def test_ties_go_to_the_lowest_index_like_argmin() -> None:
    # Two identical references for one query, two identical queries for one reference.
    bearings = np.array([[1.0, 0.0, 0.0]] * 3)
    same = np.zeros((3, 32), dtype=np.uint8)
    matches = match_landmarks(bearings[:1], same[:1], bearings[:2], same[:2], 0,
                              math.radians(2.0))
    assert matches.query.tolist() == [0] and matches.reference.tolist() == [0]
    matches = match_landmarks(bearings[:2], same[:2], bearings[:1], same[:1], 0,
                              math.radians(2.0))
    assert matches.query.tolist() == [0] and matches.reference.tolist() == [0]


def test_a_pair_just_outside_the_gate_is_not_compared_and_one_just_inside_is() -> None:
    gate = math.radians(2.0)
    query = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    inside, outside = gate * (1.0 - 1e-9), gate * (1.0 + 1e-9)
    reference = np.array([[math.cos(inside), math.sin(inside), 0.0],
                          [math.sin(outside), 0.0, math.cos(outside)]])
    codes = np.arange(2 * 32, dtype=np.uint8).reshape(2, 32)
    matches = match_landmarks(query, codes, reference, codes, 0, gate)
    assert matches.query.tolist() == [0] and matches.reference.tolist() == [0]


def test_gated_pairs_lists_every_pair_inside_the_gate_and_within_the_distance() -> None:
    rng = np.random.default_rng(11)
    query, query_descriptors = directions(rng, 300, (-10.0, 35.0)), descriptors(rng, 300, True)
    reference = directions(rng, 400, (-10.0, 35.0))
    reference_descriptors = descriptors(rng, 400, True)
    distances = hamming_distances(query_descriptors, reference_descriptors)
    cosines = query @ reference.T
    for gate_deg in (2.0, 20.0, 30.0):
        for max_hamming in (10, 50):
            q, r, d = gated_pairs(LandmarkIndex(query, query_descriptors),
                                  LandmarkIndex(reference, reference_descriptors),
                                  max_hamming, math.radians(gate_deg))
            expected = np.argwhere((distances <= max_hamming) &
                                   (cosines >= np.cos(math.radians(gate_deg))))
            listed = np.column_stack([q, r])
            assert len(set(map(tuple, listed.tolist()))) == len(listed)   # each pair once
            assert sorted(map(tuple, listed.tolist())) == sorted(map(tuple, expected.tolist()))
            np.testing.assert_array_equal(d, distances[q, r])


def test_mutual_nearest_pairs_equals_mutual_nearest_of_the_masked_matrix() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        n, m = (int(v) for v in rng.integers(1, 40, 2))
        distances = rng.integers(0, 8, (n, m))
        listed = rng.random((n, m)) < 0.4
        masked = np.where(listed, distances, 1000)
        q, r = np.nonzero(listed)
        expected = mutual_nearest(masked, 5)
        assert_same(expected, mutual_nearest_pairs(q, r, distances[q, r], 5))


def test_hamming_distances_count_the_differing_bits() -> None:
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (37, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (1001, 32), dtype=np.uint8)
    bits = np.unpackbits(a, axis=1)[:, None, :] != np.unpackbits(b, axis=1)[None, :, :]
    np.testing.assert_array_equal(hamming_distances(a, b), bits.sum(axis=2))
    assert hamming_distances(a[:0], b).shape == (0, 1001)


def rendered_views() -> list[Viewframe]:
    from ltmap_ros.synth.render import Renderer
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World

    camera = load_camera(CONFIG / 'camera_catadioptric.yaml')
    world = World.from_seed(4, route_config=RouteConfig(length_m=20.0))
    renderer = Renderer(world, camera)
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=800))
    return [extractor.extract(renderer.render(world.route.pose_at(s)).image)
            for s in (0.0, 0.4, 1.5, 6.0)]


def test_gate_first_matches_equal_the_dense_ones_on_rendered_orb_views() -> None:
    views = rendered_views()
    assert min(len(view) for view in views) > 300
    for query in views[:2]:
        for reference in views[1:]:
            indexed = (LandmarkIndex.of(query), LandmarkIndex.of(reference))
            for gate_deg in (None, 2.0, 5.0, 20.0, 30.0):
                gate = None if gate_deg is None else math.radians(gate_deg)
                for max_hamming in (40, 50, 60):
                    expected = today(query.bearings, query.descriptors, reference.bearings,
                                     reference.descriptors, max_hamming, gate)
                    assert_same(expected, match_viewframes(query, reference, max_hamming,
                                                           gate))
                    assert_same(expected, match_indexed(*indexed, max_hamming, gate))
                    if gate_deg == 20.0 and query is not reference:
                        assert len(expected) > 20       # a real test: views do match


def test_gate_first_matches_equal_the_dense_ones_on_real_images(shared_data: Path) -> None:
    folder = shared_data / 'catadioptric'
    if not folder.is_dir():
        pytest.skip(f'no catadioptric sample images at {folder}')
    camera = load_camera(CONFIG / 'camera_kaidan.yaml')
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=800))
    views = []
    for name in ('KaidanOmni1', 'KaidanOmni2', 'KaidanOmni3'):
        image = cv2.imread(str(folder / f'{name}.jpg'), cv2.IMREAD_GRAYSCALE)
        assert image is not None
        views.append(extractor.extract(image))
    for query in views:
        for reference in views:
            for gate_deg in (None, 2.0, 20.0, 30.0):
                gate = None if gate_deg is None else math.radians(gate_deg)
                expected = today(query.bearings, query.descriptors, reference.bearings,
                                 reference.descriptors, 50, gate)
                assert_same(expected, match_viewframes(query, reference, 50, gate))
