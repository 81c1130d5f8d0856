"""Ground-truth range of the entries a map stores, per tree depth (issue 9: far high, near deep).

The paper's map is ordered from far (landmarks shared by many viewframes, near the root) to near
(in the leaves). In the synthetic world the true range of every stored entry is known: its
bearing, cast from the camera of the viewframe that measured it, hits a board, the ground or
nothing (the skyline, infinitely far). :func:`depth_range_report` gives the median range per
depth, the ratio ``median(depth <= 2) / median(leaves)`` of issue 9 and the share of the entries
each prune level keeps; ``ltmap repeat-sim --json`` reports it for the map it repeats.

The range distribution of the landmarks ORB *extracts* (every keypoint of every frame) is a
different figure and lives elsewhere; this module only looks at what the tree stores.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ltmap_ros.synth.ranges import ray_ranges as cast_rays

#: Depths up to this count as "high in the tree" for the ratio of issue 9.
UPPER_DEPTH = 2

#: Rays tested against all boards at once (memory: chunk x boards floats).
_CHUNK = 4096


def ray_ranges(world: Any, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Return the distance from each origin along its direction to the first surface it hits.

    The ranges of :func:`ltmap_ros.synth.ranges.ray_ranges` (boards and the ground plane; the
    sky at infinity), without what each ray hit.

    :param world: a :class:`~ltmap_ros.synth.world.World`.
    :param origins: (N, 3) ray origins [m], world frame (the camera centres).
    :param directions: (N, 3) directions, world frame (need not be unit length).
    :returns: (N,) float64 ranges [m] along the unit direction; ``inf`` for the sky.
    """
    ranges, _ = cast_rays(world, origins, directions, chunk=_CHUNK)
    return ranges


def node_entry_ranges(tree: Any, world: Any, camera_height: float) -> list[np.ndarray]:
    """Return the true range of every entry of every node of ``tree``, in node pre-order.

    A node's entries were measured in the viewframe of its first (leftmost) leaf: the ray starts
    at that leaf's position raised by ``camera_height`` (the map frame is the world frame: the
    synthetic teach run's odometry is the ground truth). Entries that
    :attr:`~ltmap_ros.core.tree.TreeConfig.push_down_fraction` copied into a later child were
    measured a little earlier than that child's first leaf; their rays start there anyway.

    :param tree: a :class:`~ltmap_ros.core.tree.LandmarkTree` whose leaves carry positions.
    :param world: the world the map was taught in.
    :param camera_height: camera centre above the stored (base_link) position [m].
    :returns: one (k,) array [m] per node (the root's is empty); ``inf`` for the sky, ``nan``
        where the first leaf has no position.
    """
    nodes = tree.nodes()
    origins, directions, sizes = [], [], []
    for node in nodes:
        sizes.append(len(node))
        if not len(node):
            continue
        leaf = node._first_leaf() if node.children else node
        position = leaf.position
        if position is None:
            origin = np.full(3, np.nan)
        else:
            origin = np.asarray(position, dtype=np.float64) + np.array([0.0, 0.0, camera_height])
        origins.append(np.broadcast_to(origin, (len(node), 3)))
        directions.append(node.bearings)
    if not origins:
        return [np.zeros(0) for _ in nodes]
    origin_array = np.concatenate(origins)
    ranges = np.full(len(origin_array), np.nan)
    known = np.all(np.isfinite(origin_array), axis=1)
    ranges[known] = ray_ranges(world, origin_array[known], np.concatenate(directions)[known])
    return np.split(ranges, np.cumsum(sizes)[:-1])


def _median(values: np.ndarray) -> float | None:
    """Return the median [m] counting ``inf`` as infinitely far; None if empty or infinite."""
    values = values[~np.isnan(values)]
    if not len(values):
        return None
    median = float(np.median(values))  # inf sorts last, so the sky counts as farthest
    return median if math.isfinite(median) else None


def depth_range_report(tree: Any, world: Any, camera_height: float) -> dict[str, Any]:
    """Return where the tree stores far and near landmarks, and what each prune level keeps.

    :param tree: the map (a :class:`~ltmap_ros.core.tree.LandmarkTree` with positions).
    :param world: the world it was taught in.
    :param camera_height: camera centre above the stored position [m] (make-bag: 0.8).
    :returns: a JSON-ready dict; index ``k`` of every per-depth list is depth ``k + 1``:

        - ``range_entries_by_depth``: entries stored at each depth;
        - ``range_median_by_depth_m``: median true range [m], the sky counted as infinitely
          far (None: the median is the sky, or no entries);
        - ``range_median_finite_by_depth_m``: median over the entries that hit a surface;
        - ``range_sky_fraction_by_depth``: fraction of the entries that see the sky;
        - ``range_median_upper_m``, ``range_median_leaves_m``: medians (sky infinite) of the
          entries at depth <= :data:`UPPER_DEPTH` and of the entries stored in leaves;
        - ``range_ratio``: ``range_median_upper_m / range_median_leaves_m`` (None when the
          upper median is the sky, i.e. infinite; nan-free);
        - ``level_entries_fraction``: for prune level ``k + 1``, the fraction of the entries
          :meth:`~ltmap_ros.core.tree.LandmarkTree.pruned` keeps;
        - ``level_viewframes``: the viewframes it keeps.
    """
    nodes = tree.nodes()
    stats = tree.stats()
    ranges = node_entry_ranges(tree, world, camera_height)
    depth = int(stats.depth)
    by_depth: list[list[np.ndarray]] = [[] for _ in range(depth)]
    upper, leaves = [], []
    for node, values in zip(nodes[1:], ranges[1:]):
        node_depth = node.depth
        by_depth[node_depth - 1].append(values)
        if node_depth <= UPPER_DEPTH:
            upper.append(values)
        if not node.children:
            leaves.append(values)

    def joined(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0)

    medians, finite_medians, sky, counts = [], [], [], []
    for parts in by_depth:
        values = joined(parts)
        counts.append(int(len(values)))
        medians.append(_median(values))
        finite = values[np.isfinite(values)]
        finite_medians.append(float(np.median(finite)) if len(finite) else None)
        sky.append(float(np.mean(np.isposinf(values))) if len(values) else 0.0)
    upper_values, leaf_values = joined(upper), joined(leaves)
    upper_median = _median(upper_values)
    leaf_median = _median(leaf_values)
    ratio = None
    if upper_median is not None and leaf_median:
        ratio = upper_median / leaf_median
    levels = tree.level_stats()
    entries = max(int(stats.entries), 1)
    return {'range_entries_by_depth': counts, 'range_median_by_depth_m': medians,
            'range_median_finite_by_depth_m': finite_medians,
            'range_sky_fraction_by_depth': sky,
            'range_median_upper_m': upper_median, 'range_median_leaves_m': leaf_median,
            'range_upper_sky_fraction': float(np.mean(np.isposinf(upper_values)))
            if len(upper_values) else 0.0,
            'range_ratio': ratio,
            'level_entries_fraction': [level.entries / entries for level in levels],
            'level_viewframes': [int(level.viewframes) for level in levels]}
