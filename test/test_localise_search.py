"""Localisation is a search: it finds what a scan over every viewframe finds, comparing far less.

On synthetic corridor routes (:class:`ltmap_ros.benchmarks.CorridorWorld`) whose upper tree
nodes hold one or two far landmarks each, as ORB maps of long routes do.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltmap_ros.benchmarks import CorridorWorld, linear_scan
from ltmap_ros.core.navigator import Navigator, NavigatorConfig
from ltmap_ros.core.tree import LandmarkTree, TreeConfig

TREE = TreeConfig(max_hamming=50, max_angle=math.radians(2.0))
NAV = NavigatorConfig(max_hamming=50, huber_b=0.1, min_matches=12,
                      localise_max_angle=math.radians(20.0))


@pytest.fixture(scope='module')
def corridor() -> tuple[CorridorWorld, LandmarkTree]:
    world = CorridorWorld(1200, seed=7)
    return world, world.taught(TREE, seed=8)


def test_exhaustive_pick_is_the_linear_scan_pick() -> None:
    world = CorridorWorld(120, seed=2)
    tree = world.taught(TREE, seed=3)
    navigator = Navigator(tree, NAV)
    stored = tree.viewframes()
    rng = np.random.default_rng(4)
    for _ in range(4):
        view = world.view(float(rng.uniform(0.0, world.length - 1.0)), rng, (0.1, -0.2))
        assert navigator.localise_exhaustive(view)[0] == linear_scan(view, stored, NAV)


def test_top_down_finds_the_exhaustive_pick_comparing_a_small_part_of_the_map(
        corridor: tuple[CorridorWorld, LandmarkTree]) -> None:
    world, tree = corridor
    navigator = Navigator(tree, NAV)
    rng = np.random.default_rng(9)
    agree, compared = 0, []
    trials = 20
    for _ in range(trials):
        s = float(rng.uniform(0.0, world.length - world.config.spacing_m))
        view = world.view(s, rng, (float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.3, 0.3))))
        found, value = navigator.localise(view)
        compared.append(navigator.localised_nodes)
        exhaustive, _ = navigator.localise_exhaustive(view)
        assert exhaustive is not None and abs(exhaustive - s / world.config.spacing_m) <= 3
        agree += found == exhaustive
        assert found is None or math.isfinite(value)
    assert agree >= 0.95 * trials
    assert max(compared) < 0.2 * len(tree.nodes())
