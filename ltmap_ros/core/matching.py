"""Landmark correspondence: mutual-nearest Hamming matching of descriptors, gated by bearing."""

from __future__ import annotations

from dataclasses import dataclass
import os

import numpy as np

from ltmap_ros.core.viewframe import Viewframe


@dataclass(frozen=True)
class Matches:
    """Index pairs of corresponding landmarks between a query and a reference set.

    :param query: (M,) indices into the query landmarks.
    :param reference: (M,) indices into the reference landmarks.
    :param distance: (M,) Hamming distances [bits] of the pairs.
    """

    query: np.ndarray
    reference: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        """Return the number of pairs M."""
        return int(self.query.shape[0])


def _empty_matches() -> Matches:
    empty = np.zeros(0, dtype=np.intp)
    return Matches(empty, empty.copy(), np.zeros(0, dtype=np.int32))


def _blas_single_threaded() -> bool:
    """Return whether the process asked OpenBLAS for one thread (as evaluation workers do)."""
    value = os.environ.get('OPENBLAS_NUM_THREADS') or os.environ.get('OMP_NUM_THREADS')
    return value == '1'


def hamming_distances(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Return all pairwise Hamming distances between two descriptor sets.

    :param query: (N, B) uint8 descriptors.
    :param reference: (M, B) uint8 descriptors.
    :returns: (N, M) int32 distances [bits].
    """
    query = np.asarray(query, dtype=np.uint8)
    reference = np.asarray(reference, dtype=np.uint8)
    if query.shape[0] == 0 or reference.shape[0] == 0:
        return np.zeros((query.shape[0], reference.shape[0]), dtype=np.int32)
    if query.shape[0] * reference.shape[0] >= 4096 and _blas_single_threaded():
        # Views of hundreds of landmarks: a matrix product of the bits in +-1 form,
        # d = (bits - a . b) / 2, exact in float32 (integers of magnitude <= 8 * B < 2**24),
        # several times faster than popcounting an (N, M, B / 8) temporary -- but only with a
        # single-threaded BLAS: on a busy machine a multi-threaded one makes these small
        # products ten times slower than the popcount below.
        a = np.unpackbits(query, axis=1).astype(np.float32) * 2.0 - 1.0
        b = np.unpackbits(reference, axis=1).astype(np.float32) * 2.0 - 1.0
        distances: np.ndarray = ((a.shape[1] - a @ b.T) * 0.5).astype(np.int32)
        return distances
    # XOR + popcount over 64-bit words (a quarter of the work of byte-wise counting).
    if query.shape[1] % 8 == 0:
        q = np.ascontiguousarray(query).view(np.uint64)
        r = np.ascontiguousarray(reference).view(np.uint64)
    else:
        q, r = query, reference
    xor = np.bitwise_xor(q[:, None, :], r[None, :, :])
    counted: np.ndarray = np.bitwise_count(xor).sum(axis=2, dtype=np.int32)
    return counted


def mutual_nearest(distances: np.ndarray, max_distance: int) -> Matches:
    """Return the mutual nearest neighbours of a distance matrix within ``max_distance``.

    :param distances: (N, M) integer distances; entries above ``max_distance`` never match.
    :param max_distance: largest accepted distance (inclusive).
    """
    n_query, n_reference = distances.shape
    if n_query == 0 or n_reference == 0:
        return _empty_matches()
    best_reference = np.argmin(distances, axis=1)
    best_query = np.argmin(distances, axis=0)
    query = np.arange(n_query)
    mutual = best_query[best_reference] == query
    best_distance = distances[query, best_reference]
    keep = mutual & (best_distance <= max_distance)
    return Matches(query[keep].astype(np.intp), best_reference[keep].astype(np.intp),
                   best_distance[keep].astype(np.int32))


def match_landmarks(query_bearings: np.ndarray, query_descriptors: np.ndarray,
                    reference_bearings: np.ndarray, reference_descriptors: np.ndarray,
                    max_hamming: int, max_angle: float | None = None) -> Matches:
    """Match two landmark sets by descriptor, optionally gated by the angle between bearings.

    With a gate, pairs whose bearings differ by more than ``max_angle`` are excluded *before*
    the mutual-nearest test, so a far-away look-alike cannot shadow a true match.

    :param query_bearings: (N, 3) unit vectors.
    :param query_descriptors: (N, 32) uint8.
    :param reference_bearings: (M, 3) unit vectors, in the same frame as the query.
    :param reference_descriptors: (M, 32) uint8.
    :param max_hamming: largest accepted Hamming distance [bits].
    :param max_angle: largest accepted angle between paired bearings [rad]; ``None`` for no gate.
    :returns: the accepted pairs.
    """
    distances = hamming_distances(query_descriptors, reference_descriptors)
    if max_angle is not None and distances.size:
        cosines = np.asarray(query_bearings) @ np.asarray(reference_bearings).T
        too_far = cosines < np.cos(max_angle)
        distances = np.where(too_far, np.iinfo(np.int32).max, distances)
    return mutual_nearest(distances, max_hamming)


def match_viewframes(query: Viewframe, reference: Viewframe, max_hamming: int,
                     max_angle: float | None = None) -> Matches:
    """Match the landmarks of two viewframes (see :func:`match_landmarks`)."""
    return match_landmarks(query.bearings, query.descriptors, reference.bearings,
                           reference.descriptors, max_hamming, max_angle)
