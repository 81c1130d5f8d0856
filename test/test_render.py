"""The renderer: geometry and sign conventions, ground truth, options, and ORB accuracy."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.kinematics import Pose
from ltmap_ros.synth.render import (feature_accuracy, LABEL_GROUND, LABEL_INVALID, LABEL_OCCLUDER,
                                    LABEL_SKY, Renderer, RenderOptions)
from ltmap_ros.synth.world import SKY, World

CONFIG = Path(__file__).resolve().parents[1] / 'config'
CLEAN = RenderOptions(noise_std=0.0, blur_sigma_px=0.0)


@pytest.fixture(scope='module')
def camera():
    from ltmap_ros.vision.camera import load_camera
    return load_camera(CONFIG / 'camera_catadioptric.yaml')


@pytest.fixture(scope='module')
def world() -> World:
    return World.from_seed(3)


@pytest.fixture(scope='module')
def clean(world: World, camera) -> Renderer:
    return Renderer(world, camera, CLEAN)


def test_image_and_labels(clean: Renderer, world: World, camera) -> None:
    result = clean.render(world.route.pose_at(30.0))
    image, labels = result.image, result.labels
    assert image.shape == (camera.height, camera.width) and image.dtype == np.uint8
    valid = camera.valid_mask() > 0
    assert np.all(image[~valid] == 0) and np.all(labels[~valid] == LABEL_INVALID)
    assert np.all(labels[valid] != LABEL_INVALID)
    # above the horizon sky or boards, below ground or boards
    base = camera.bearing_map()[valid] @ camera.base_from_camera.T
    assert not np.any(labels[valid][base[:, 2] > 0.01] == LABEL_GROUND)
    assert not np.any(labels[valid][base[:, 2] < -0.01] == LABEL_SKY)
    assert len(result.landmark_ids) > 20
    assert set(np.unique(labels[labels >= 0])) == set(result.landmark_ids)
    np.testing.assert_allclose(np.linalg.norm(result.landmark_bearings, axis=1), 1.0)


def test_turning_left_turns_the_image_counter_clockwise(clean: Renderer, world: World) -> None:
    # mirror_up: a yaw of +90 deg is the image rotated by +90 deg (np.rot90) about its centre
    x, y = world.route.xy_at(40.0)
    before = clean.render(Pose.planar(x, y, 0.3)).image.astype(int)
    after = clean.render(Pose.planar(x, y, 0.3 + math.pi / 2)).image.astype(int)
    matching = np.mean(np.abs(after - np.rot90(before, 1)) > 20)
    other_way = np.mean(np.abs(after - np.rot90(before, -1)) > 20)
    assert matching < 0.01 < 0.05 < other_way


def test_ground_truth_pixels_and_bearings_agree_with_the_camera(clean: Renderer, world: World,
                                                                camera) -> None:
    result = clean.render(world.route.pose_at(55.0))
    assert len(result.feature_ids) > 300
    lifted = camera.pixel_to_bearing(result.feature_pixels) @ camera.base_from_camera.T
    cosine = np.einsum('ij,ij->i', lifted, result.feature_bearings)
    assert np.degrees(np.arccos(np.clip(cosine, -1, 1))).max() < 1e-5
    # each visible corner's pixel shows its own board (or the sky for skyline corners)
    rows = np.rint(result.feature_pixels[:, 1]).astype(int)
    cols = np.rint(result.feature_pixels[:, 0]).astype(int)
    near = np.zeros(len(rows), dtype=bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near |= result.labels[rows + dr, cols + dc] == result.feature_landmark
    assert near.all()
    assert set(result.feature_landmark[result.feature_landmark >= 0]) <= set(result.landmark_ids)


def test_skyline_is_translation_invariant(clean: Renderer, world: World) -> None:
    a = clean.render(Pose.planar(0.0, 0.0, 1.0))
    b = clean.render(Pose.planar(30.0, -20.0, 1.0))
    sky_a = a.feature_ids[a.feature_landmark == SKY]
    sky_b = b.feature_ids[b.feature_landmark == SKY]
    both, ia, ib = np.intersect1d(sky_a, sky_b, return_indices=True)
    assert len(both) > 20
    bearings_a = a.feature_bearings[a.feature_landmark == SKY][ia]
    bearings_b = b.feature_bearings[b.feature_landmark == SKY][ib]
    np.testing.assert_allclose(bearings_a, bearings_b, atol=1e-12)


def test_boards_get_closer_as_the_robot_approaches(clean: Renderer, world: World) -> None:
    board = world.boards[0]
    start = board.center[:2] + 10.0 * board.normal[:2]
    far = clean.render(Pose.planar(*start, 0.0))
    near = clean.render(Pose.planar(*(board.center[:2] + 3.0 * board.normal[:2]), 0.0))
    assert np.sum(near.labels == board.id) > 3 * max(np.sum(far.labels == board.id), 1)
    index = list(near.landmark_ids).index(board.id)
    assert near.landmark_distances[index] == pytest.approx(
        math.hypot(3.0, board.center[2] - 0.8), rel=1e-6)


def test_tilted_pose_uses_the_general_path_consistently(clean: Renderer, world: World) -> None:
    level = Pose.planar(*world.route.xy_at(20.0), 0.5)
    tilted = Pose.from_rpy(level.x, level.y, 0.0, 1e-4, 0.0, 0.5)
    a = clean.render(level).image.astype(int)
    b = clean.render(tilted).image.astype(int)
    assert np.mean(np.abs(a - b) > 10) < 0.01
    steep = clean.render(Pose.from_rpy(level.x, level.y, 2.0, 0.4, -0.6, 0.5))
    assert steep.image.shape == a.shape and len(steep.landmark_ids) > 0


def test_options_noise_blur_brightness_occluders(world: World, camera) -> None:
    pose = world.route.pose_at(10.0)
    base = Renderer(world, camera, CLEAN).render(pose)
    valid = camera.valid_mask() > 0
    noisy = Renderer(world, camera, RenderOptions(noise_std=4.0, blur_sigma_px=0.0)).render(pose)
    difference = noisy.image[valid].astype(float) - base.image[valid]
    assert 3.0 < difference.std() < 5.0 and abs(difference.mean()) < 0.5
    blurred = Renderer(world, camera, RenderOptions(noise_std=0.0, blur_sigma_px=2.0)).render(pose)
    assert np.abs(np.diff(blurred.image.astype(float), axis=1)[valid[:, 1:]]).mean() < \
        np.abs(np.diff(base.image.astype(float), axis=1)[valid[:, 1:]]).mean()
    dim = Renderer(world, camera, RenderOptions(noise_std=0.0, blur_sigma_px=0.0,
                                                brightness_gain=0.5)).render(pose)
    assert dim.image[valid].mean() == pytest.approx(0.5 * base.image[valid].mean(), rel=0.02)
    occluded = Renderer(world, camera, RenderOptions(noise_std=0.0, blur_sigma_px=0.0,
                                                     occluders=3, seed=1)).render(pose)
    hidden = occluded.labels == LABEL_OCCLUDER
    assert hidden.sum() > 0.03 * valid.sum()
    assert len(occluded.feature_ids) < len(base.feature_ids)
    rows = np.rint(occluded.feature_pixels[:, 1]).astype(int)
    cols = np.rint(occluded.feature_pixels[:, 0]).astype(int)
    centres = occluded.feature_ids[np.isin(occluded.feature_ids,
                                           np.flatnonzero(world.feature_side != 0))]
    assert len(centres) > 100
    at_centres = np.isin(occluded.feature_ids, centres)
    assert not hidden[rows[at_centres], cols[at_centres]].any()
    with pytest.raises(ConfigError, match='occluders'):
        RenderOptions(occluders=-1)
    with pytest.raises(ConfigError, match='brightness_gain'):
        RenderOptions(brightness_gain=0.0)


def test_any_camera_model_equirectangular(world: World) -> None:
    from ltmap_ros.vision.camera import load_camera
    equirect = load_camera(CONFIG / 'camera_equirect.yaml')
    result = Renderer(world, equirect, CLEAN).render(world.route.pose_at(50.0))
    assert result.image.shape == (equirect.height, equirect.width)
    assert len(result.landmark_ids) > 20 and len(result.feature_ids) > 100
    lifted = equirect.pixel_to_bearing(result.feature_pixels) @ equirect.base_from_camera.T
    cosine = np.einsum('ij,ij->i', lifted, result.feature_bearings)
    assert np.degrees(np.arccos(np.clip(cosine, -1, 1))).max() < 1e-5


def test_orb_bearings_match_ground_truth_within_half_a_degree(world: World, camera) -> None:
    # the accuracy target, on the default catadioptric camera and default ORB
    from ltmap_ros.vision.orb import OrbConfig, OrbLandmarkExtractor
    renderer = Renderer(world, camera)  # default options: noise and blur on
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500))
    errors, keypoints, matched = [], 0, 0
    for pose in world.route.poses_along(20.0):
        result = renderer.render(pose)
        viewframe, points = extractor.extract_with_keypoints(result.image)
        accuracy = feature_accuracy(result, points.uv, viewframe.bearings, gate_px=3.0)
        errors.append(accuracy.errors)
        keypoints += accuracy.keypoints
        matched += accuracy.matched
    error = np.degrees(np.concatenate(errors))
    assert keypoints > 2000
    assert matched / keypoints > 0.6
    assert np.median(error) <= 0.5


def test_feature_accuracy_on_exact_and_shifted_points(clean: Renderer, world: World) -> None:
    result = clean.render(world.route.pose_at(70.0))
    exact = feature_accuracy(result, result.feature_pixels, result.feature_bearings)
    assert exact.matched == exact.keypoints and exact.median_error == pytest.approx(0.0,
                                                                                    abs=1e-9)
    far = feature_accuracy(result, result.feature_pixels + 100.0, result.feature_bearings,
                           gate_px=1.0)
    assert far.matched_fraction < 0.2
    empty = feature_accuracy(result, np.zeros((0, 2)), np.zeros((0, 3)))
    assert empty.keypoints == 0 and math.isnan(empty.median_error)
