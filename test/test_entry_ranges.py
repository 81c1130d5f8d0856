"""Ground-truth range of stored entries per tree depth (ltmap_ros/synth/entry_ranges.py)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ltmap_ros.core import LandmarkTree, TreeConfig, Viewframe
from ltmap_ros.synth.entry_ranges import depth_range_report, node_entry_ranges, ray_ranges


def board(center, axis_u, width: float, height: float) -> SimpleNamespace:
    """Return an upright board as the world has them (normal = up x axis_u)."""
    axis = np.asarray(axis_u, dtype=float)
    normal = np.cross([0.0, 0.0, 1.0], axis)
    return SimpleNamespace(center=np.asarray(center, dtype=float), axis_u=axis, width=width,
                           height=height, normal=normal,
                           frame=np.vstack([axis, [0.0, 0.0, 1.0], normal]))


#: a wall 10 m ahead (x = 10) 4 m wide, 2 m high around z = 1; a post 3 m ahead, 0.2 m wide
WORLD = SimpleNamespace(boards=[board([10.0, 0.0, 1.0], [0.0, 1.0, 0.0], 4.0, 2.0),
                                board([3.0, 0.0, 1.0], [0.0, 1.0, 0.0], 0.2, 2.0)])


def unit(*vector: float) -> np.ndarray:
    v = np.asarray(vector, dtype=float)
    return v / np.linalg.norm(v)


def test_rays_hit_the_nearest_board_the_ground_or_the_sky():
    origins = np.tile([0.0, 0.0, 1.0], (6, 1))
    directions = np.array([
        [1.0, 0.0, 0.0],            # the post in front of the wall: 3 m
        unit(1.0, 0.1, 0.0),        # beside the post (y = 0.3 at x = 3), the wall at x = 10
        [0.0, 0.0, -1.0],           # straight down: the ground, 1 m
        unit(1.0, 0.0, 1.0),        # over both boards: the sky
        unit(-1.0, 0.0, 0.0),       # behind the camera: nothing there
        unit(1.0, 0.2, -0.2),       # beside the post, down to the ground at x = 5
    ])
    ranges = ray_ranges(WORLD, origins, directions * 3.0)  # lengths do not matter
    np.testing.assert_allclose(ranges[:3], [3.0, 10.0 / unit(1.0, 0.1, 0.0)[0], 1.0])
    assert np.isposinf(ranges[3]) and np.isposinf(ranges[4])
    assert ranges[5] == pytest.approx(-1.0 / unit(1.0, 0.2, -0.2)[2])
    # from behind the wall (x = 12) looking back: the wall's other side, 2 m
    assert ray_ranges(WORLD, [[12.0, 0.0, 1.0]], [[-1.0, 0.0, 0.0]])[0] == pytest.approx(2.0)


def test_far_shared_high_and_near_in_the_leaves_gives_the_ratio():
    """Two viewframes share the wall (depth 1); each keeps its own post ray (the leaves)."""
    rng = np.random.default_rng(1)
    # 6 rays on the wall (beside the post: y = 0.15 k at x = 3)
    wall = np.array([unit(1.0, 0.05 * k, 0.0) for k in (-3, -2, -1, 1, 2, 3)])
    post = np.array([unit(1.0, 0.0, 0.0)])                              # 1 ray on the post
    sky = np.array([unit(0.0, 1.0, 1.0)])
    descriptors = rng.integers(0, 256, (10, 32), dtype=np.uint8)
    first = Viewframe(np.concatenate([wall, post, sky]), descriptors[:8], position=[0, 0, 0])
    second = Viewframe(np.concatenate([wall, post * 0 + unit(1.0, -0.02, 0.0), sky]),
                       np.concatenate([descriptors[:6], descriptors[9:], descriptors[7:8]]),
                       position=[0.5, 0.0, 0.0])
    tree = LandmarkTree(TreeConfig(max_angle=math.radians(2.0)))
    tree.insert(first)
    tree.insert(second)
    assert [len(node) for node in tree.nodes()] == [0, 7, 1, 1]  # shared: wall + sky
    report = depth_range_report(tree, WORLD, camera_height=1.0)
    ranges = node_entry_ranges(tree, WORLD, camera_height=1.0)
    wall_ranges = 10.0 / wall[:, 0]
    np.testing.assert_allclose(np.sort(ranges[1][np.isfinite(ranges[1])]), np.sort(wall_ranges))
    assert ranges[2][0] == pytest.approx(3.0)                     # from x = 0
    assert ranges[3][0] == pytest.approx(2.5 / unit(1.0, -0.02, 0.0)[0])   # from x = 0.5
    assert report['range_entries_by_depth'] == [7, 2]
    assert report['range_sky_fraction_by_depth'] == [pytest.approx(1 / 7), 0.0]
    # sky counted as infinitely far: the median of the 7 upper entries is the 4th wall ray
    upper = np.sort(np.concatenate([wall_ranges, [np.inf]]))
    assert report['range_median_upper_m'] == pytest.approx(np.median(upper))
    assert report['range_median_leaves_m'] == pytest.approx(np.median(
        [3.0, 2.5 / unit(1.0, -0.02, 0.0)[0]]))
    assert report['range_ratio'] == pytest.approx(report['range_median_upper_m'] /
                                                  report['range_median_leaves_m'])
    assert report['level_entries_fraction'] == [pytest.approx(7 / 9), 1.0]
    assert report['level_viewframes'] == [1, 2]


def test_a_sky_median_is_reported_as_infinite_and_no_ratio():
    sky = Viewframe(np.array([unit(0.0, 1.0, 1.0), unit(1.0, 1.0, 1.0)]),
                    np.zeros((2, 32), dtype=np.uint8) + np.arange(2, dtype=np.uint8)[:, None],
                    position=[0.0, 0.0, 0.0])
    tree = LandmarkTree()
    tree.insert(sky)
    report = depth_range_report(tree, WORLD, camera_height=1.0)
    assert report['range_median_by_depth_m'] == [None]
    assert report['range_sky_fraction_by_depth'] == [1.0]
    assert report['range_ratio'] is None and report['range_median_finite_by_depth_m'] == [None]
