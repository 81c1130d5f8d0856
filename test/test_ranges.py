"""True landmark ranges: rays cast into the synthetic world agree with what the renderer drew."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.synth.ranges import (LABEL_GROUND, map_landmark_ranges, range_histogram,
                                    range_summary, ray_ranges)
from ltmap_ros.synth.route import RouteConfig
from ltmap_ros.synth.world import SKY, World, world_config


def test_rays_meet_the_ground_a_board_or_nothing() -> None:
    world = World.from_seed(3, route_config=RouteConfig(kind='straight', length_m=20.0))
    board = world.boards[0]
    camera = board.center + 3.0 * board.normal
    camera[2] = 0.8
    towards = board.center - camera
    ranges, labels = ray_ranges(world, camera, np.array([
        [0.0, 0.0, -1.0],                  # straight down: the ground, 0.8 m below
        [0.0, 0.0, 1.0],                   # straight up: the sky
        towards]))                         # the board's centre (or a board in front of it)
    assert ranges[0] == pytest.approx(0.8) and labels[0] == LABEL_GROUND
    assert math.isinf(ranges[1]) and labels[1] == SKY
    assert ranges[2] <= np.linalg.norm(towards) + 1e-9 and labels[2] >= 0
    if labels[2] == board.id:
        assert ranges[2] == pytest.approx(np.linalg.norm(towards))


@pytest.mark.parametrize('kind, seed', [('street', 3), ('indoor', 1)])
def test_ray_ranges_of_orb_keypoints_agree_with_the_rendered_labels(kind: str,
                                                                    seed: int) -> None:
    from ltmap_ros.param_files import default_camera_yaml
    from ltmap_ros.synth.render import Renderer
    from ltmap_ros.vision.camera import load_camera
    from ltmap_ros.vision.orb import OrbConfig, OrbLandmarkExtractor

    world = World.from_seed(seed, world_config(kind), RouteConfig(length_m=30.0))
    camera = load_camera(str(default_camera_yaml()))
    renderer = Renderer(world, camera)
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=400))
    agree = total = 0
    for s in (3.0, 15.0, 27.0):
        pose = world.route.pose_at(s)
        result = renderer.render(pose)
        viewframe, keypoints = extractor.extract_with_keypoints(result.image)
        origin = pose.position + pose.rotation @ np.array(renderer.options.camera_offset_m)
        _, labels = ray_ranges(world, origin, viewframe.bearings @ pose.rotation.T)
        u = np.clip(np.rint(keypoints.uv[:, 0]).astype(int), 0, camera.width - 1)
        v = np.clip(np.rint(keypoints.uv[:, 1]).astype(int), 0, camera.height - 1)
        drawn = result.labels[v, u]
        agree += int(np.sum(drawn == labels))
        total += len(labels)
    assert total > 600
    assert agree / total >= 0.95  # keypoints on an outline may see either side of it


def test_range_summary_and_histogram() -> None:
    ranges = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, np.inf, np.inf])
    labels = np.array([LABEL_GROUND] + [0] * 9 + [SKY, SKY])
    summary = range_summary(ranges, labels)
    assert summary['count'] == 12
    assert summary['p50'] == pytest.approx(5.5)
    assert summary['p10'] == pytest.approx(1.9) and summary['p90'] == pytest.approx(9.1)
    assert summary['sky_fraction'] == pytest.approx(2 / 12, abs=1e-4)
    assert summary['ground_fraction'] == pytest.approx(1 / 12, abs=1e-4)
    assert range_summary(np.array([np.inf]))['p50'] is None
    histogram = range_histogram(ranges, (0.0, 4.0, 8.0))
    assert histogram == {'0-4': 0.25, '4-8': 0.3333, '>8': 0.25, 'inf': 0.1667}


def test_map_landmark_ranges_cast_each_viewframe_from_its_position() -> None:
    from ltmap_ros.core.viewframe import Viewframe

    world = World.from_seed(3, route_config=RouteConfig(kind='straight', length_m=20.0))
    tree = LandmarkTree()
    down = np.array([[0.0, 0.0, -1.0], [0.0, 0.6, -0.8]])
    descriptors = np.zeros((2, 32), dtype=np.uint8)
    descriptors[1, 0] = 255
    tree.insert(Viewframe(down, descriptors, 0.0, np.array([1.0, 0.0, 0.0])))
    tree.insert(Viewframe(down[:1], descriptors[:1], 1.0, None))  # no position: skipped
    ranges, labels = map_landmark_ranges(tree, world, camera_height_m=0.8)
    np.testing.assert_allclose(ranges, [0.8, 1.0])
    assert list(labels) == [LABEL_GROUND, LABEL_GROUND]
