"""Tests of ORB landmark extraction and of the visual compass on synthetic images."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError, ImageError
from ltmap_ros.core.homing import RotationConfig
from ltmap_ros.core.viewframe import Viewframe
from ltmap_ros.vision.camera import EquirectangularCamera, load_camera, UnifiedCamera
from ltmap_ros.vision.compass import CompassConfig, VisualCompass
from ltmap_ros.vision.orb import draw_landmarks, OrbConfig, OrbLandmarkExtractor, to_gray

DEFAULT = Path(__file__).resolve().parents[1] / 'config' / 'camera_catadioptric.yaml'
ORB_500 = OrbConfig(n_features=500)   # what these tests were measured with


@pytest.fixture(scope='module')
def camera() -> UnifiedCamera:
    return load_camera(DEFAULT)


def textured(shape: tuple[int, int], seed: int, count: int = 900) -> np.ndarray:
    """Return a seeded image of random grey rectangles (plenty of corners everywhere)."""
    rng = np.random.default_rng(seed)
    height, width = shape
    image = np.full(shape, 128, dtype=np.uint8)
    for _ in range(count):
        x, y = rng.integers(0, width - 4), rng.integers(0, height - 4)
        w, h = rng.integers(4, 40, 2)
        image[y:y + h, x:x + w] = rng.integers(0, 256)
    return cv2.GaussianBlur(image, (0, 0), 0.8)


@pytest.fixture(scope='module')
def image(camera) -> np.ndarray:
    return textured((camera.height, camera.width), seed=1)


# -- configuration --------------------------------------------------------------------------------

@pytest.mark.parametrize('bad, name', [
    ({'n_features': 0}, 'n_features'), ({'n_features': 2.5}, 'n_features'),
    ({'fast_threshold': 0}, 'fast_threshold'), ({'fast_threshold': 300}, 'fast_threshold'),
    ({'scale_factor': 1.0}, 'scale_factor'), ({'scale_factor': float('nan')}, 'scale_factor'),
    ({'n_levels': 0}, 'n_levels'), ({'edge_threshold': -1}, 'edge_threshold'),
    ({'patch_size': 1}, 'patch_size'), ({'border_margin': -2}, 'border_margin'),
    ({'score_harris': 'yes'}, 'score_harris'), ({'n_levels': True}, 'n_levels'),
])
def test_orb_config_refuses_out_of_range_values(bad, name):
    with pytest.raises(ConfigError, match=name):
        OrbConfig(**bad)


@pytest.mark.parametrize('bad, name', [
    ({'max_hamming': -1}, 'max_hamming'), ({'min_inliers': 0}, 'min_inliers'),
    ({'min_inlier_ratio': 1.5}, 'min_inlier_ratio'),
    ({'max_elevation_change': 0.0}, 'max_elevation_change'),
    ({'planar': 1}, 'planar'), ({'rotation': None}, 'rotation'),
])
def test_compass_config_refuses_out_of_range_values(bad, name):
    with pytest.raises(ConfigError, match=name):
        CompassConfig(**bad)


# -- extraction -----------------------------------------------------------------------------------

def test_landmarks_only_inside_the_eroded_ring_with_base_frame_bearings(camera, image):
    config = OrbConfig(n_features=800, border_margin=4)
    extractor = OrbLandmarkExtractor(camera, config)
    viewframe, keypoints = extractor.extract_with_keypoints(image, stamp=2.5,
                                                            position=[1.0, 2.0, 0.0])
    assert isinstance(viewframe, Viewframe)
    assert len(viewframe) == len(keypoints) > 400
    assert viewframe.descriptors.shape == (len(viewframe), 32)
    assert viewframe.stamp == 2.5
    np.testing.assert_array_equal(viewframe.position, [1.0, 2.0, 0.0])
    radius = np.hypot(*(keypoints.uv - np.array(camera.center)).T)
    # the image is textured everywhere, yet nothing outside the ring (less the margin)
    assert radius.min() >= camera.inner_radius + config.border_margin - 1.0
    assert radius.max() <= camera.outer_radius - config.border_margin + 1.0
    # ... and the ring is used, not just a part of it
    assert radius.min() < camera.inner_radius + 30 and radius.max() > camera.outer_radius - 40
    expected = camera.pixel_to_bearing(keypoints.uv) @ camera.base_from_camera.T
    np.testing.assert_allclose(viewframe.bearings, expected, atol=1e-12)
    np.testing.assert_allclose(keypoints.bearings_camera @ camera.base_from_camera.T,
                               viewframe.bearings, atol=1e-12)
    assert len(viewframe) <= config.n_features
    assert set(np.unique(keypoints.octave)) <= set(range(config.n_levels))
    assert len(np.unique(keypoints.octave)) > 3


def test_detection_mask_is_the_camera_mask_eroded(camera):
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500, border_margin=6))
    mask = extractor.detection_mask
    assert mask.shape == camera.valid_mask().shape
    assert np.all(camera.valid_mask()[mask > 0] > 0)
    rows, cols = np.nonzero(mask)
    radius = np.hypot(cols - camera.center[0], rows - camera.center[1])
    assert radius.min() >= camera.inner_radius + 5.0
    assert radius.max() <= camera.outer_radius - 5.0
    none = OrbLandmarkExtractor(camera, OrbConfig(n_features=500, border_margin=0)).detection_mask
    np.testing.assert_array_equal(none, camera.valid_mask())


def test_keypoints_of_a_half_turned_image_land_exactly_on_the_originals(camera, image):
    """The pyramid-level correction: without it, upper-level keypoints are off by up to ~1 px.

    The default camera's ring is centred on the image, so turning the image by 180 deg
    (``image[::-1, ::-1]``) maps the ring onto itself; a keypoint at (u, v) must reappear at
    (W - 1 - u, H - 1 - v), at every pyramid level.
    """
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=3000, fast_threshold=12))
    _, original = extractor.extract_with_keypoints(image)
    _, turned = extractor.extract_with_keypoints(np.ascontiguousarray(image[::-1, ::-1]))
    back = np.array([camera.width - 1.0, camera.height - 1.0]) - turned.uv
    checked = 0
    for level in range(extractor.config.n_levels):
        a = original.uv[original.octave == level]
        b = back[turned.octave == level]
        if len(a) < 20 or len(b) < 20:
            continue
        distance = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
        nearest = distance.min(axis=1)
        # OpenCV keeps keypoints as float32: exact to ~1e-5 px
        assert np.mean(nearest < 1e-3) > 0.9, f'level {level}: {np.median(nearest):.4f} px'
        checked += 1
    assert checked >= 5


def test_uncorrected_opencv_positions_would_fail_that_test(camera, image):
    """Guard for the test above: OpenCV's raw upper-level positions are not half-turn exact."""
    orb = cv2.ORB_create(nfeatures=3000, fastThreshold=12)
    mask = OrbLandmarkExtractor(camera, ORB_500).detection_mask
    found = orb.detect(image, mask)
    turned = orb.detect(np.ascontiguousarray(image[::-1, ::-1]), mask)
    a = np.array([k.pt for k in found if k.octave == 5])
    b = np.array([camera.width - 1.0, camera.height - 1.0]) - np.array(
        [k.pt for k in turned if k.octave == 5])
    nearest = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1)
    assert np.median(nearest) > 0.3


def test_equirectangular_camera_gives_bearings_of_its_own_convention():
    camera = EquirectangularCamera(720, 140, math.radians(-30), math.radians(40))
    image = textured((140, 720), seed=2, count=700)
    viewframe, keypoints = OrbLandmarkExtractor(camera, ORB_500).extract_with_keypoints(image)
    assert len(viewframe) > 100
    azimuth = np.arctan2(viewframe.bearings[:, 1], viewframe.bearings[:, 0])
    expected = math.pi - 2 * math.pi * (keypoints.uv[:, 0] + 0.5) / 720
    np.testing.assert_allclose(np.angle(np.exp(1j * (azimuth - expected))), 0, atol=1e-9)


def test_colour_and_grey_inputs_give_the_same_landmarks(camera, image):
    extractor = OrbLandmarkExtractor(camera, ORB_500)
    grey = extractor.extract(image)
    colour = extractor.extract(np.dstack([image, image, image]))
    single = extractor.extract(image[:, :, None])
    np.testing.assert_array_equal(grey.descriptors, colour.descriptors)
    np.testing.assert_array_equal(grey.bearings, colour.bearings)
    np.testing.assert_array_equal(grey.bearings, single.bearings)


def test_bad_images_are_refused(camera):
    extractor = OrbLandmarkExtractor(camera, ORB_500)
    with pytest.raises(ImageError, match='640x640'):
        extractor.extract(np.zeros((480, 640), dtype=np.uint8))
    with pytest.raises(ImageError, match='uint8'):
        extractor.extract(np.zeros((640, 640), dtype=np.float32))
    with pytest.raises(ImageError, match='shape'):
        extractor.extract(np.zeros((640, 640, 4), dtype=np.uint8))


def test_a_blank_image_gives_an_empty_viewframe(camera):
    viewframe, keypoints = OrbLandmarkExtractor(camera, ORB_500).extract_with_keypoints(
        np.full((640, 640), 90, dtype=np.uint8), stamp=1.0)
    assert len(viewframe) == 0 and len(keypoints) == 0
    assert viewframe.bearings.shape == (0, 3) and viewframe.descriptors.shape == (0, 32)
    assert viewframe.stamp == 1.0


def test_extraction_is_deterministic(camera, image):
    extractor = OrbLandmarkExtractor(camera, ORB_500)
    a, b = extractor.extract(image), extractor.extract(image)
    np.testing.assert_array_equal(a.bearings, b.bearings)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)


def test_draw_landmarks_marks_keypoints_and_ring(camera, image):
    _, keypoints = OrbLandmarkExtractor(camera, ORB_500).extract_with_keypoints(image)
    picture = draw_landmarks(image, keypoints, camera)
    assert picture.shape == (640, 640, 3) and picture.dtype == np.uint8
    green = (picture[:, :, 1] == 255) & (picture[:, :, 0] == 0) & (picture[:, :, 2] == 0)
    assert green.sum() > 1000
    assert np.array_equal(to_gray(image), image)


# -- visual compass -------------------------------------------------------------------------------

def random_viewframe(rng: np.random.Generator, count: int) -> Viewframe:
    azimuth = rng.uniform(-math.pi, math.pi, count)
    elevation = rng.uniform(-0.5, 0.6, count)
    bearings = np.stack([np.cos(elevation) * np.cos(azimuth),
                         np.cos(elevation) * np.sin(azimuth), np.sin(elevation)], axis=1)
    return Viewframe(bearings, rng.integers(0, 256, (count, 32), dtype=np.uint8))


def rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize('yaw_deg', [0.0, 1.0, 95.0, 180.0, 241.0, 359.5])
def test_compass_on_viewframes_recovers_the_yaw_sign_and_size(yaw_deg, rng):
    reference = random_viewframe(rng, 300)
    # the robot turned left by yaw: every landmark is seen at Rz(-yaw) of its old bearing;
    # a quarter of the current landmarks are replaced by unrelated ones
    current = reference.rotated(rz(-math.radians(yaw_deg)))
    clutter = random_viewframe(rng, 75)
    bearings = np.vstack([current.bearings[75:], clutter.bearings])
    descriptors = np.vstack([current.descriptors[75:], clutter.descriptors])
    current = Viewframe(bearings, descriptors)
    result = VisualCompass().estimate(reference, current)
    assert result.valid
    error = math.degrees(math.remainder(result.yaw - math.radians(yaw_deg), 2 * math.pi))
    assert abs(error) < 1e-6
    assert result.inliers >= 225
    aligned = current.rotated(result.matrix)
    np.testing.assert_allclose(aligned.bearings[:225], reference.bearings[75:], atol=1e-9)


def test_compass_reports_unrelated_views_as_invalid(rng):
    result = VisualCompass().estimate(random_viewframe(rng, 200), random_viewframe(rng, 200))
    assert not result.valid
    empty = VisualCompass().estimate(random_viewframe(rng, 50), Viewframe.empty())
    assert not empty.valid and empty.matches == 0 and empty.yaw == 0.0


@pytest.mark.parametrize('angle_deg', [4.0, 120.0, 200.0, 315.0])
def test_compass_on_a_turned_synthetic_catadioptric_image(camera, image, angle_deg):
    """Turning the image counter-clockwise on screen about the principal point = yaw left."""
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=600))
    screen = cv2.getRotationMatrix2D(camera.center, angle_deg, 1.0)
    turned = cv2.warpAffine(image, screen, (camera.width, camera.height),
                            flags=cv2.INTER_LINEAR)
    compass = VisualCompass(CompassConfig(rotation=RotationConfig(
        inlier_angle=math.radians(2.0), iterations=300)))
    result = compass.estimate_images(extractor, image, turned)
    assert result.valid
    error = math.degrees(math.remainder(result.yaw - math.radians(angle_deg), 2 * math.pi))
    assert abs(error) < 0.5


def test_azimuth_sectors_spread_the_landmarks_around_the_robot(camera):
    # strong texture on the right of the image, faint texture everywhere else
    strong = textured((640, 640), seed=4)
    faint = (128 + (textured((640, 640), seed=5).astype(np.int16) - 128) // 3).astype(np.uint8)
    image = faint.copy()
    image[:, 400:] = strong[:, 400:]

    def sectors_used(config: OrbConfig) -> tuple[int, int]:
        viewframe = OrbLandmarkExtractor(camera, config).extract(image)
        azimuth = np.arctan2(viewframe.bearings[:, 1], viewframe.bearings[:, 0])
        counts = np.histogram(azimuth, bins=8, range=(-math.pi, math.pi))[0]
        return int(np.count_nonzero(counts >= 10)), len(viewframe)

    plain_sectors, plain_count = sectors_used(OrbConfig(n_features=400))
    spread_sectors, spread_count = sectors_used(OrbConfig(n_features=400, azimuth_sectors=8,
                                                          candidate_factor=10))
    assert plain_count == 400 and spread_count == 400
    assert plain_sectors <= 4
    assert spread_sectors == 8
    # too few candidates: the faint sectors get none among ORB's global best
    few_sectors, _ = sectors_used(OrbConfig(n_features=400, azimuth_sectors=8,
                                            candidate_factor=4))
    assert few_sectors < 8
