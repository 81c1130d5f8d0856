"""Landmark correspondence: mutual-nearest Hamming matching of descriptors, gated by bearing.

With an angular gate the matcher applies the gate first: both landmark sets are sorted by
azimuth (:class:`LandmarkIndex`) and Hamming distances are computed only between landmarks whose
bearings can lie within the gate (a band of azimuth around each bearing, widened with its
elevation), in cache-sized blocks; pairs beyond ``max_hamming`` or outside the exact gate are
dropped before the mutual-nearest test. The result is the one of computing every pair's distance
and masking the pairs outside the gate (:func:`match_landmarks_dense`), at a fraction of the cost
when the gate admits a small part of the sphere.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from ltmap_ros.core.viewframe import DESCRIPTOR_BYTES, Viewframe

_WORDS = DESCRIPTOR_BYTES // 8
# Queries per block of the blocked distance computation, and the largest block (queries times
# references) computed at once: the temporaries stay in the cache.
_BLOCK_QUERIES = 64
_BLOCK_PAIRS = 1 << 16
# Below this estimated fraction of the reference set per query, candidate pairs are listed one by
# one (an azimuth window per query, then an elevation test) instead of computed in blocks.
_SPARSE_FRACTION = 0.04
# Blocks first compare this many words of each descriptor when max_hamming is below
# _PREFIX_MAX_HAMMING; the last word is compared only for the pairs still within it (about
# 1 % with ORB descriptors and max_hamming 50: unrelated ones differ in about 90 of 192 bits).
_PREFIX_WORDS = 3
_PREFIX_MAX_HAMMING = 72
# Extra angle [rad] added to the candidate band: covers the rounding of azimuth and elevation.
_ANGLE_MARGIN = 1e-6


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


def _words(descriptors: np.ndarray) -> np.ndarray:
    """Return the (N, 4) uint64 words of (N, 32) uint8 descriptors (a view when possible)."""
    descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
    return descriptors.reshape(-1, DESCRIPTOR_BYTES).view(np.uint64)


def _block_distances(query_words: np.ndarray, reference_words: np.ndarray) -> np.ndarray:
    """Return the (n, m) Hamming distances of two word sets given word by word.

    :param query_words: (W, n) uint64, word ``k`` of every query descriptor in row ``k``.
    :param reference_words: (W, m) uint64.
    :returns: the distances over the W words: uint8 for up to 3 words (at most 192 bits
        differ, and the narrower sums are faster), uint16 otherwise.
    """
    words, n, m = query_words.shape[0], query_words.shape[1], reference_words.shape[1]
    total = np.zeros((n, m), dtype=np.uint8 if words <= 3 else np.uint16)
    if words == 0:
        return total
    scratch = np.empty((n, m), dtype=np.uint64)
    np.bitwise_xor(query_words[0][:, None], reference_words[0][None, :], out=scratch)
    np.bitwise_count(scratch, out=total)
    counts = np.empty((n, m), dtype=np.uint8)
    for k in range(1, words):
        np.bitwise_xor(query_words[k][:, None], reference_words[k][None, :], out=scratch)
        np.bitwise_count(scratch, out=counts)
        total += counts
    return total


def hamming_distances(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Return all pairwise Hamming distances between two descriptor sets.

    XOR and popcount over 64-bit words, a block of query rows at a time so that the temporaries
    stay in the cache.

    :param query: (N, B) uint8 descriptors.
    :param reference: (M, B) uint8 descriptors.
    :returns: (N, M) int32 distances [bits].
    """
    query = np.asarray(query, dtype=np.uint8)
    reference = np.asarray(reference, dtype=np.uint8)
    n, m = query.shape[0], reference.shape[0]
    result = np.zeros((n, m), dtype=np.int32)
    if n == 0 or m == 0:
        return result
    if query.shape[1] % 8:
        xor = np.bitwise_xor(query[:, None, :], reference[None, :, :])
        counted: np.ndarray = np.bitwise_count(xor).sum(axis=2, dtype=np.int32)
        return counted
    query_words = np.ascontiguousarray(
        np.ascontiguousarray(query).view(np.uint64).T)
    reference_words = np.ascontiguousarray(
        np.ascontiguousarray(reference).view(np.uint64).T)
    rows = max(1, _BLOCK_PAIRS // m)
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        result[start:stop] = _block_distances(query_words[:, start:stop], reference_words)
    return result


def mutual_nearest(distances: np.ndarray, max_distance: int) -> Matches:
    """Return the mutual nearest neighbours of a distance matrix within ``max_distance``.

    Ties go to the lowest index (the first minimum of a row or a column).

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


def mutual_nearest_pairs(query: np.ndarray, reference: np.ndarray, distance: np.ndarray,
                         max_distance: int) -> Matches:
    """Return the mutual nearest neighbours among listed candidate pairs.

    The result is :func:`mutual_nearest` of the matrix that holds ``distance`` at the listed
    pairs and more than ``max_distance`` everywhere else: a pair (i, j) matches when its
    distance is at most ``max_distance`` and the smallest of row i and of column j among the
    listed pairs, ties going to the lowest index. Pairs beyond ``max_distance`` may be left out
    of the list without changing the result (a pair that matches is below every one of them).

    :param query: (P,) query indices of the pairs (each pair listed once).
    :param reference: (P,) reference indices.
    :param distance: (P,) integer distances.
    :param max_distance: largest accepted distance (inclusive).
    :returns: the matches, ordered by query index.
    """
    query = np.asarray(query, dtype=np.intp)
    reference = np.asarray(reference, dtype=np.intp)
    distance = np.asarray(distance)
    keep = distance <= max_distance
    if not np.all(keep):
        query, reference, distance = query[keep], reference[keep], distance[keep]
    if query.size == 0:
        return _empty_matches()
    n = int(query.max()) + 1
    m = int(reference.max()) + 1
    levels = int(distance.max()) + 1
    if n * m * levels < 2 ** 62:
        return _mutual_by_keys(query, reference, distance.astype(np.int64), n, m, levels)
    # Each row's best pair: sorted by row, then distance, then column; first of each row.
    order = np.lexsort((reference, distance, query))
    rows = query[order]
    first = np.ones(rows.size, dtype=bool)
    first[1:] = rows[1:] != rows[:-1]
    row_best = order[first]
    # Each column's best pair likewise.
    order = np.lexsort((query, distance, reference))
    columns = reference[order]
    first = np.ones(columns.size, dtype=bool)
    first[1:] = columns[1:] != columns[:-1]
    column_best = order[first]
    is_column_best = np.zeros(query.size, dtype=bool)
    is_column_best[column_best] = True
    chosen = row_best[is_column_best[row_best]]          # already in query order
    return Matches(query[chosen], reference[chosen], distance[chosen].astype(np.int32))


def _mutual_by_keys(query: np.ndarray, reference: np.ndarray, distance: np.ndarray, n: int,
                    m: int, levels: int) -> Matches:
    """Return :func:`mutual_nearest_pairs` by sorting one int64 key per pair and side.

    :param n: more than the largest query index; :param m: the same for the references.
    :param levels: more than the largest distance (all >= 0); ``n * m * levels < 2**62``.
    """
    keys = np.sort((query * levels + distance) * m + reference)   # by row, distance, column
    rows = keys // (levels * m)
    first = np.ones(keys.size, dtype=bool)
    first[1:] = rows[1:] != rows[:-1]
    keys, rows = keys[first], rows[first]
    row_column = keys % m
    row_distance = (keys // m) % levels
    keys = np.sort((reference * levels + distance) * n + query)   # by column, distance, row
    columns = keys // (levels * n)
    first = np.ones(keys.size, dtype=bool)
    first[1:] = columns[1:] != columns[:-1]
    column_row = np.full(m, -1, dtype=np.int64)
    column_row[columns[first]] = keys[first] % n
    mutual = column_row[row_column] == rows
    return Matches(rows[mutual].astype(np.intp), row_column[mutual].astype(np.intp),
                   row_distance[mutual].astype(np.int32))


class LandmarkIndex:
    """A landmark set prepared for gated matching: sorted by azimuth, descriptors as words.

    Built once per set and reused for every match of that set (the current view against many
    stored nodes, a window of stored viewframes against every frame). The arrays it is built
    from must not change afterwards.

    :param bearings: (N, 3) bearings (unit vectors up to rounding).
    :param descriptors: (N, 32) uint8 descriptors.
    """

    __slots__ = ('bearings', 'words', 'order', 'azimuth', 'elevation', 'sorted_words',
                 'min_norm', 'max_norm', 'max_elevation')

    def __init__(self, bearings: np.ndarray, descriptors: np.ndarray) -> None:
        bearings = np.asarray(bearings, dtype=np.float64).reshape(-1, 3)
        words = _words(descriptors)
        if words.shape[0] != bearings.shape[0]:
            raise ValueError(f'{bearings.shape[0]} bearings but {words.shape[0]} descriptors')
        horizontal = np.hypot(bearings[:, 0], bearings[:, 1])
        azimuth = np.arctan2(bearings[:, 1], bearings[:, 0])
        order = np.argsort(azimuth, kind='stable')
        self.bearings = bearings
        self.words = words
        self.order = order
        self.azimuth = azimuth[order]
        self.elevation = np.arctan2(bearings[:, 2], horizontal)[order]
        self.sorted_words = np.ascontiguousarray(words[order].T)      # (4, N)
        norms = np.sqrt(np.einsum('ij,ij->i', bearings, bearings))
        self.min_norm = float(norms.min()) if norms.size else 1.0
        self.max_norm = float(norms.max()) if norms.size else 1.0
        self.max_elevation = _max_elevation(self.elevation)

    @classmethod
    def of(cls, viewframe: Viewframe) -> LandmarkIndex:
        """Return the index of a viewframe's landmarks."""
        return cls(viewframe.bearings, viewframe.descriptors)

    def subset(self, keep: np.ndarray) -> LandmarkIndex:
        """Return the index of the landmarks ``keep`` selects, without sorting again.

        Equal to ``LandmarkIndex(bearings[keep], descriptors[keep])``: the kept landmarks are
        numbered 0..K-1 in their original order, and a stable sort of a subset is the subset
        of the stable sort.

        :param keep: (N,) bool, True for the landmarks kept.
        :returns: the new index.
        """
        keep = np.asarray(keep, dtype=bool).reshape(-1)
        if keep.shape[0] != len(self):
            raise ValueError(f'{keep.shape[0]} flags for {len(self)} landmarks')
        sorted_kept = keep[self.order]
        renumber = np.cumsum(keep) - 1
        index = LandmarkIndex.__new__(LandmarkIndex)
        index.bearings = self.bearings[keep]
        index.words = self.words[keep]
        index.order = renumber[self.order[sorted_kept]]
        index.azimuth = self.azimuth[sorted_kept]
        index.elevation = self.elevation[sorted_kept]
        index.sorted_words = np.ascontiguousarray(self.sorted_words[:, sorted_kept])
        norms = np.sqrt(np.einsum('ij,ij->i', index.bearings, index.bearings))
        index.min_norm = float(norms.min()) if norms.size else 1.0
        index.max_norm = float(norms.max()) if norms.size else 1.0
        index.max_elevation = _max_elevation(index.elevation)
        return index

    def __len__(self) -> int:
        """Return the number of landmarks N."""
        return int(self.order.shape[0])


def _max_elevation(elevation: np.ndarray) -> float:
    """Return the largest absolute elevation [rad] of a set (0 for an empty one)."""
    return float(np.max(np.abs(elevation))) if elevation.size else 0.0


def _candidate_gate(query: LandmarkIndex, reference: LandmarkIndex, max_angle: float) -> float:
    """Return an angle [rad] that bounds every pair the exact gate can accept.

    The exact gate accepts a pair when the dot product of its bearings is at least
    ``cos(max_angle)``; with bearings a little off unit length the angle between their
    directions can exceed ``max_angle`` slightly, which this bound covers.
    """
    low = min(query.min_norm, reference.min_norm)
    high = max(query.max_norm, reference.max_norm)
    if low <= 0.0:
        return math.pi
    threshold = _cos_gate(max_angle)
    scale = high * high if threshold >= 0.0 else low * low
    return min(math.pi, math.acos(min(1.0, max(-1.0, threshold / scale))) + _ANGLE_MARGIN)


def _azimuth_half_width(elevation: np.ndarray, gate: float,
                        other_elevation: float = math.pi / 2.0) -> np.ndarray:
    """Return the largest azimuth difference [rad] of a bearing within ``gate`` of each one.

    From the haversine formula, ``hav(angle) >= cos(e1) cos(e2) hav(azimuth difference)``, and
    the other bearing's elevation is at most ``|e1| + gate`` in magnitude, and at most
    ``other_elevation`` (the largest magnitude in the other set). ``pi`` where every azimuth can
    be within the gate (near the poles).

    :param elevation: (N,) elevations of one set [rad].
    :param gate: angular gate [rad].
    :param other_elevation: largest absolute elevation in the other set [rad].
    """
    half = math.sin(gate / 2.0)
    bound = min(other_elevation + _ANGLE_MARGIN, math.pi / 2.0)
    lowest = np.cos(np.minimum(np.abs(elevation) + gate, bound))
    product = np.cos(elevation) * lowest
    ratio = np.divide(half, np.sqrt(np.maximum(product, 0.0)),
                      out=np.full(elevation.shape, 2.0), where=product > 0.0)
    return np.where(ratio < 1.0, 2.0 * np.arcsin(np.minimum(ratio, 1.0)), math.pi) \
        + _ANGLE_MARGIN


def _azimuth_ranges(azimuth: np.ndarray, low: np.ndarray, high: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Return the [start, stop) positions in ``azimuth`` (sorted, in [-pi, pi]) of intervals.

    :param low: (K,) interval starts [rad], >= -3 pi.
    :param high: (K,) interval ends [rad], ``high - low < 2 pi``, <= 3 pi.
    :returns: (2, K) starts and (2, K) stops: the interval itself clipped to [-pi, pi] and its
        part that wraps around (empty when none does).
    """
    two_pi = 2.0 * math.pi
    main_low, main_high = np.maximum(low, -math.pi), np.minimum(high, math.pi)
    wrap_low = np.where(low < -math.pi, low + two_pi, np.where(high > math.pi, -math.pi, 1.0))
    wrap_high = np.where(low < -math.pi, math.pi,
                         np.where(high > math.pi, high - two_pi, 0.0))
    starts = np.searchsorted(azimuth, np.stack([main_low, wrap_low]), side='left')
    stops = np.searchsorted(azimuth, np.stack([main_high, wrap_high]), side='right')
    return starts, np.maximum(stops, starts)


def _row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the dot products of matching rows of two (P, 3) arrays.

    Summed as ``(x x' + y y') + z z'`` with every product and sum rounded on its own, the same
    as :func:`match_landmarks_dense` does it for the whole matrix, so both gates agree to the bit.
    """
    dots: np.ndarray = a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]
    return dots


def _cos_gate(max_angle: float) -> float:
    """Return the smallest dot product of a pair inside the gate ``max_angle`` [rad]."""
    return float(np.cos(max_angle))


def _gate_pairs(query: LandmarkIndex, reference: LandmarkIndex, query_rows: np.ndarray,
                reference_rows: np.ndarray, distance: np.ndarray, max_angle: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the pairs (sorted positions) within the exact gate, as original indices."""
    q = query.order[query_rows]
    r = reference.order[reference_rows]
    inside = _row_dots(query.bearings[q], reference.bearings[r]) >= _cos_gate(max_angle)
    return q[inside], r[inside], distance[inside]


def gated_pairs(query: LandmarkIndex, reference: LandmarkIndex, max_hamming: int,
                max_angle: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return every pair within ``max_hamming`` bits and (if given) within the angular gate.

    A pair is inside the gate when the dot product of its bearings is at least
    ``cos(max_angle)``. Distances are only computed for pairs whose azimuth and elevation
    differences allow them to be inside it.

    :param query: the query landmarks.
    :param reference: the reference landmarks.
    :param max_hamming: largest distance kept [bits].
    :param max_angle: angular gate [rad], ``None`` for none.
    :returns: ``(query_indices, reference_indices, distances)``, (P,) each, in no set order.
    """
    n, m = len(query), len(reference)
    empty = np.zeros(0, dtype=np.intp)
    if n == 0 or m == 0:
        return empty, empty.copy(), np.zeros(0, dtype=np.int32)
    gate = math.pi if max_angle is None else _candidate_gate(query, reference, max_angle)
    if gate >= math.pi:
        distances = hamming_distances(query.words.view(np.uint8), reference.words.view(np.uint8))
        flat = np.flatnonzero(distances <= max_hamming)
        q, r = np.divmod(flat, m)
        d = distances.reshape(-1)[flat]
        if max_angle is None:
            return q.astype(np.intp), r.astype(np.intp), d
        inside = _row_dots(query.bearings[q], reference.bearings[r]) >= _cos_gate(max_angle)
        return q[inside].astype(np.intp), r[inside].astype(np.intp), d[inside]
    half_width = _azimuth_half_width(query.elevation, gate, reference.max_elevation)
    fraction = float(np.mean(np.minimum(half_width / math.pi, 1.0)))
    if fraction * m < 4.0 or fraction < _SPARSE_FRACTION:
        rows, columns, distances = _listed_candidates(query, reference, half_width, gate,
                                                      max_hamming)
    else:
        rows, columns, distances = _blocked_candidates(query, reference, half_width,
                                                       max_hamming)
    assert max_angle is not None   # no gate: answered above (gate = pi)
    return _gate_pairs(query, reference, rows, columns, distances, max_angle)


def _listed_candidates(query: LandmarkIndex, reference: LandmarkIndex, half_width: np.ndarray,
                       gate: float, max_hamming: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return candidate pairs (sorted positions) listed one by one, and their distances."""
    starts, stops = _azimuth_ranges(reference.azimuth, query.azimuth - half_width,
                                    query.azimuth + half_width)
    full = half_width >= math.pi
    starts[0, full], stops[0, full], starts[1, full], stops[1, full] = 0, len(reference), 0, 0
    counts = (stops - starts).reshape(-1)
    total = int(counts.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy(), np.zeros(0, dtype=np.uint16)
    rows = np.repeat(np.tile(np.arange(len(query)), 2), counts)
    offsets = np.repeat(np.cumsum(counts) - counts, counts)
    columns = np.arange(total) - offsets + np.repeat(starts.reshape(-1), counts)
    near = np.abs(query.elevation[rows] - reference.elevation[columns]) <= gate
    rows, columns = rows[near], columns[near]
    distances = np.zeros(rows.size, dtype=np.uint16)
    for k in range(_WORDS):
        distances += np.bitwise_count(query.sorted_words[k][rows] ^
                                      reference.sorted_words[k][columns])
    keep = distances <= max_hamming
    return rows[keep], columns[keep], distances[keep]


def _blocked_candidates(query: LandmarkIndex, reference: LandmarkIndex, half_width: np.ndarray,
                        max_hamming: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return candidate pairs (sorted positions) computed in blocks, and their distances.

    Consecutive queries (by azimuth) form a block; its candidates are the references in the
    union of their azimuth windows, a contiguous run (or two, across +-pi) of the sorted set.
    """
    n, m = len(query), len(reference)
    block = max(1, min(_BLOCK_QUERIES, _BLOCK_PAIRS // max(1, m // 4)))
    starts_q = np.arange(0, n, block)
    stops_q = np.minimum(starts_q + block, n)
    widest = np.maximum.reduceat(half_width, starts_q)
    low = query.azimuth[starts_q] - widest
    high = query.azimuth[stops_q - 1] + widest
    starts, stops = _azimuth_ranges(reference.azimuth, low, high)
    whole = (widest >= math.pi) | (high - low >= 2.0 * math.pi)
    starts[0, whole], stops[0, whole], starts[1, whole], stops[1, whole] = 0, m, 0, 0
    # The distance over the first words is a lower bound of the whole: with a tight
    # max_hamming, the pairs it already rejects (nearly all unrelated ones) skip the rest.
    prefix = _PREFIX_WORDS if max_hamming < _PREFIX_MAX_HAMMING else _WORDS
    rows_found, columns_found, distances_found = [], [], []
    for b in range(starts_q.size):
        q0, q1 = int(starts_q[b]), int(stops_q[b])
        for part in range(2):
            r0, r1 = int(starts[part, b]), int(stops[part, b])
            if r1 <= r0:
                continue
            distances = _block_distances(query.sorted_words[:prefix, q0:q1],
                                         reference.sorted_words[:prefix, r0:r1])
            flat = np.flatnonzero(distances <= max_hamming)
            if flat.size:
                rows, columns = np.divmod(flat, r1 - r0)
                rows_found.append(rows + q0)
                columns_found.append(columns + r0)
                distances_found.append(distances.reshape(-1)[flat].astype(np.uint16))
    if not rows_found:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy(), np.zeros(0, dtype=np.uint16)
    rows, columns = np.concatenate(rows_found), np.concatenate(columns_found)
    distances = np.concatenate(distances_found)
    if prefix < _WORDS:
        for k in range(prefix, _WORDS):
            distances += np.bitwise_count(query.sorted_words[k][rows] ^
                                          reference.sorted_words[k][columns])
        keep = distances <= max_hamming
        rows, columns, distances = rows[keep], columns[keep], distances[keep]
    return rows, columns, distances


def match_indexed(query: LandmarkIndex, reference: LandmarkIndex, max_hamming: int,
                  max_angle: float | None = None) -> Matches:
    """Match two indexed landmark sets (see :func:`match_landmarks`)."""
    q, r, d = gated_pairs(query, reference, max_hamming, max_angle)
    return mutual_nearest_pairs(q, r, d, max_hamming)


def match_landmarks(query_bearings: np.ndarray, query_descriptors: np.ndarray,
                    reference_bearings: np.ndarray, reference_descriptors: np.ndarray,
                    max_hamming: int, max_angle: float | None = None) -> Matches:
    """Match two landmark sets by descriptor, optionally gated by the angle between bearings.

    With a gate, pairs whose bearings differ by more than ``max_angle`` (dot product below
    ``cos(max_angle)``) are excluded *before* the mutual-nearest test, so a far-away look-alike
    cannot shadow a true match. The result equals :func:`match_landmarks_dense`; the gate is
    applied first, so only pairs that can be inside it are compared by descriptor.

    :param query_bearings: (N, 3) unit vectors.
    :param query_descriptors: (N, 32) uint8.
    :param reference_bearings: (M, 3) unit vectors, in the same frame as the query.
    :param reference_descriptors: (M, 32) uint8.
    :param max_hamming: largest accepted Hamming distance [bits].
    :param max_angle: largest accepted angle between paired bearings [rad]; ``None`` for no gate.
    :returns: the accepted pairs, ordered by query index.
    """
    return match_indexed(LandmarkIndex(query_bearings, query_descriptors),
                         LandmarkIndex(reference_bearings, reference_descriptors),
                         max_hamming, max_angle)


def match_landmarks_dense(query_bearings: np.ndarray, query_descriptors: np.ndarray,
                          reference_bearings: np.ndarray, reference_descriptors: np.ndarray,
                          max_hamming: int, max_angle: float | None = None) -> Matches:
    """Return :func:`match_landmarks` the direct way: every pair's distance, then the gate.

    The reference the gate-first matcher is tested against; it costs N x M distances.
    """
    distances = hamming_distances(query_descriptors, reference_descriptors)
    if max_angle is not None and distances.size:
        query_bearings = np.asarray(query_bearings, dtype=np.float64)
        reference_bearings = np.asarray(reference_bearings, dtype=np.float64)
        q, r = query_bearings, reference_bearings
        cosines = (q[:, None, 0] * r[None, :, 0] + q[:, None, 1] * r[None, :, 1] +
                   q[:, None, 2] * r[None, :, 2])
        distances[cosines < _cos_gate(max_angle)] = np.iinfo(np.int32).max
    return mutual_nearest(distances, max_hamming)


def match_viewframes(query: Viewframe, reference: Viewframe, max_hamming: int,
                     max_angle: float | None = None) -> Matches:
    """Match the landmarks of two viewframes (see :func:`match_landmarks`)."""
    return match_landmarks(query.bearings, query.descriptors, reference.bearings,
                           reference.descriptors, max_hamming, max_angle)
