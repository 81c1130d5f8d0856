"""Tests of the camera models: projection formulas, round trips, masks, mounts and the YAML."""

from __future__ import annotations

import math
from pathlib import Path

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from ltmap_ros.core.errors import CameraModelError
from ltmap_ros.vision.camera import (camera_from_dict, camera_to_dict, CameraModel,
                                     EquirectangularCamera, load_camera, mount_matrix,
                                     MOUNT_PRESETS, rotation_from_rpy, save_camera, UnifiedCamera)

CONFIG = Path(__file__).resolve().parents[1] / 'config'
DEFAULT = CONFIG / 'camera_catadioptric.yaml'


def rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def valid_pixels(camera: CameraModel, rng: np.random.Generator,
                 jitter: bool = True) -> np.ndarray:
    """Return every valid pixel centre, moved by up to +-0.49 px.

    The moved point still rounds to the same pixel. With jitter, only pixels whose eight
    neighbours are valid too (the moved point stays inside the model's domain).
    """
    mask = camera.valid_mask() > 0
    if jitter:
        padded = np.pad(mask, 1)
        mask = np.logical_and.reduce([padded[1 + dv:1 + dv + mask.shape[0],
                                             1 + du:1 + du + mask.shape[1]]
                                      for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    rows, cols = np.nonzero(mask)
    uv = np.stack([cols, rows], axis=1).astype(np.float64)
    if jitter:
        uv += rng.uniform(-0.49, 0.49, uv.shape)
    return uv


def reference_projection(camera: UnifiedCamera, bearing: np.ndarray) -> np.ndarray:
    """Mei's projection written out term by term, independently of the implementation."""
    xs = bearing / np.linalg.norm(bearing)
    x, y = xs[0] / (xs[2] + camera.xi), xs[1] / (xs[2] + camera.xi)
    r2 = x * x + y * y
    radial = 1 + camera.k1 * r2 + camera.k2 * r2 ** 2
    xd = x * radial + 2 * camera.p1 * x * y + camera.p2 * (r2 + 2 * x * x)
    yd = y * radial + camera.p1 * (r2 + 2 * y * y) + 2 * camera.p2 * x * y
    return np.array([camera.fx * xd + camera.skew * yd + camera.cx, camera.fy * yd + camera.cy])


DISTORTED = {'width': 400, 'height': 300, 'fx': 110.0, 'fy': 112.0, 'cx': 201.3, 'cy': 148.7,
             'xi': 0.9, 'skew': 0.4, 'k1': -0.08, 'k2': 0.01, 'p1': 0.002, 'p2': -0.0015,
             'inner_radius': 20.0, 'outer_radius': 140.0}


# -- the unified model ----------------------------------------------------------------------------

def test_default_camera_is_the_documented_catadioptric():
    camera = load_camera(DEFAULT)
    assert isinstance(camera, UnifiedCamera)
    assert isinstance(camera, CameraModel)
    assert (camera.width, camera.height) == (640, 640)
    low, high = camera.elevation_range()
    # "the horizon band, elevation roughly -30..+40 deg"
    assert -32.0 < math.degrees(low) < -28.0
    assert 38.0 < math.degrees(high) < 41.0


def test_forward_landmark_at_the_horizon_lands_in_the_ring_above_the_centre():
    camera = load_camera(DEFAULT)
    directions = {'forward': [1.0, 0, 0], 'left': [0, 1.0, 0], 'back': [-1.0, 0, 0],
                  'right': [0, -1.0, 0]}
    pixels = {}
    for name, base in directions.items():
        cam = camera.base_from_camera.T @ np.array(base)
        uv, valid = camera.bearing_to_pixel(cam[None])
        assert valid[0], name
        pixels[name] = uv[0]
    centre = np.array(camera.center)
    # the horizon is at radius fx (xi = 1: r = fx tan(pi/4 + e/2)); forward is image up,
    # left is image right (a mirror image, as a camera under a mirror sees it)
    np.testing.assert_allclose(pixels['forward'], centre + [0, -camera.fx], atol=1e-9)
    np.testing.assert_allclose(pixels['left'], centre + [camera.fx, 0], atol=1e-9)
    np.testing.assert_allclose(pixels['back'], centre + [0, camera.fx], atol=1e-9)
    np.testing.assert_allclose(pixels['right'], centre + [-camera.fx, 0], atol=1e-9)
    # straight down is the camera's own reflection: projects to the centre, masked out
    uv, valid = camera.bearing_to_pixel((camera.base_from_camera.T @ [0, 0, -1.0])[None])
    np.testing.assert_allclose(uv[0], centre, atol=1e-9)
    assert not valid[0]


def test_mirror_mounts_are_reflections_and_presets_are_orthogonal():
    for name, matrix in MOUNT_PRESETS.items():
        np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(matrix) == pytest.approx(-1.0 if 'mirror' in name else 1.0)
    up = mount_matrix('mirror_up')
    np.testing.assert_allclose(up @ [0, 0, 1.0], [0, 0, -1.0])   # principal point looks down
    down = mount_matrix('mirror_down')
    np.testing.assert_allclose(down @ [0, 0, 1.0], [0, 0, 1.0])  # ... looks up
    np.testing.assert_allclose(down @ [1.0, 0, 0], [0, -1.0, 0])  # image right = robot right
    turned = mount_matrix('mirror_up', yaw=math.pi / 2)
    np.testing.assert_allclose(turned, rz(math.pi / 2) @ up, atol=1e-15)
    with pytest.raises(CameraModelError, match='unknown mount preset'):
        mount_matrix('sideways')


def test_rotation_from_rpy_is_rep103_fixed_axis():
    np.testing.assert_allclose(rotation_from_rpy(0, 0, 0.3), rz(0.3), atol=1e-15)
    r = rotation_from_rpy(0.1, -0.2, 0.3)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)
    # roll about x first: the y axis tilts towards +z for a positive roll
    assert rotation_from_rpy(0.5, 0, 0)[2, 1] == pytest.approx(math.sin(0.5))


@pytest.mark.parametrize('yaw_deg', [3.0, 90.0, 181.0, 300.0])
def test_robot_yaw_left_turns_the_image_counter_clockwise_on_screen(yaw_deg):
    """The sign the visual compass relies on: derived here from the model, pixel by pixel."""
    import cv2

    camera = load_camera(DEFAULT)
    rng = np.random.default_rng(7)
    azimuth = rng.uniform(-math.pi, math.pi, 200)
    elevation = rng.uniform(-0.4, 0.6, 200)
    base = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                     np.sin(elevation)], axis=1)
    before, ok_before = camera.bearing_to_pixel(base @ camera.base_from_camera)
    # after the robot turns left by yaw, a fixed world direction is seen at Rz(-yaw) base
    after, ok_after = camera.bearing_to_pixel(
        base @ rz(-math.radians(yaw_deg)).T @ camera.base_from_camera)
    assert ok_before.all() and ok_after.all()
    screen = cv2.getRotationMatrix2D(camera.center, yaw_deg, 1.0)  # + = counter-clockwise
    rotated = np.c_[before, np.ones(len(before))] @ screen.T
    np.testing.assert_allclose(after, rotated, atol=1e-9)


@pytest.mark.parametrize('xi', [0.0, 0.4, 1.0, 1.6])
def test_projection_matches_meis_formula(xi):
    params = dict(DISTORTED, xi=xi, inner_radius=0.0, outer_radius=None)
    camera = UnifiedCamera(**params, base_from_camera=np.eye(3))
    rng = np.random.default_rng(3)
    bearings = rng.normal(size=(300, 3))
    bearings[:, 2] = np.abs(bearings[:, 2]) + 0.3  # well inside every model's domain
    uv, domain = camera.project(bearings)
    assert domain.all()
    expected = np.array([reference_projection(camera, b) for b in bearings])
    np.testing.assert_allclose(uv, expected, rtol=0, atol=1e-9)


def test_round_trip_without_distortion_is_exact_over_the_valid_image(rng):
    camera = load_camera(DEFAULT)
    uv = valid_pixels(camera, rng)
    bearings = camera.pixel_to_bearing(uv)
    np.testing.assert_allclose(np.linalg.norm(bearings, axis=1), 1.0, atol=1e-12)
    back, valid = camera.bearing_to_pixel(bearings)
    assert valid.all()
    assert np.max(np.abs(back - uv)) < 1e-9


def test_round_trip_with_distortion_over_the_valid_image(rng):
    camera = UnifiedCamera(**DISTORTED)
    uv = valid_pixels(camera, rng)
    assert len(uv) > 30000
    back, valid = camera.bearing_to_pixel(camera.pixel_to_bearing(uv))
    assert valid.all()
    assert np.max(np.abs(back - uv)) < 1e-3
    assert np.max(np.abs(back - uv)) < 1e-8  # what Newton's method actually reaches


@settings(max_examples=40, deadline=None)
@given(xi=st.floats(0.0, 1.8), fx=st.floats(60.0, 400.0), aspect=st.floats(0.8, 1.25),
       skew=st.floats(-2.0, 2.0), k1=st.floats(-0.2, 0.2), k2=st.floats(-0.05, 0.05),
       p1=st.floats(-0.005, 0.005), p2=st.floats(-0.005, 0.005),
       seed=st.integers(0, 2 ** 31))
def test_bearing_pixel_bearing_round_trip_for_random_cameras(xi, fx, aspect, skew, k1, k2, p1,
                                                             p2, seed):
    camera = UnifiedCamera(320, 240, fx, fx * aspect, 160.2, 119.6, xi, skew, k1, k2, p1, p2)
    rng = np.random.default_rng(seed)
    uv = valid_pixels(camera, rng)
    assert len(uv) > 1000
    uv = uv[rng.integers(0, len(uv), 200)]
    bearings = camera.pixel_to_bearing(uv)
    assert np.isfinite(bearings).all()
    back, valid = camera.bearing_to_pixel(bearings)
    assert valid.all()
    assert np.max(np.abs(back - uv)) < 1e-3
    again = camera.pixel_to_bearing(back)
    cosine = np.clip(np.sum(again * bearings, axis=1), -1, 1)
    assert np.max(np.arccos(cosine)) < 1e-6


def test_mask_is_the_ring_inside_the_image():
    camera = load_camera(DEFAULT)
    mask = camera.valid_mask()
    assert mask.shape == (640, 640) and mask.dtype == np.uint8
    assert set(np.unique(mask)) == {0, 255}
    rows, cols = np.mgrid[0:640, 0:640]
    radius = np.hypot(cols - 319.5, rows - 319.5)
    ring = (radius >= camera.inner_radius) & (radius <= camera.outer_radius)
    np.testing.assert_array_equal(mask > 0, ring)
    bearing_map = camera.bearing_map()
    assert bearing_map.shape == (640, 640, 3)
    np.testing.assert_array_equal(np.isfinite(bearing_map).all(axis=2), mask > 0)
    assert np.isnan(bearing_map[mask == 0]).all()
    with pytest.raises(ValueError):
        mask[0, 0] = 1  # cached and read-only: a caller cannot corrupt it
    assert camera.bearing_map() is bearing_map


def test_ring_off_centre_and_clipped_by_the_image():
    camera = UnifiedCamera(200, 100, 60.0, 60.0, 90.0, 55.0, 1.0, center=(95.0, 52.0),
                           inner_radius=10.0, outer_radius=80.0)
    mask = camera.valid_mask()
    rows, cols = np.mgrid[0:100, 0:200]
    radius = np.hypot(cols - 95.0, rows - 52.0)
    np.testing.assert_array_equal(mask > 0, (radius >= 10.0) & (radius <= 80.0))
    assert mask[0].any()  # the ring leaves the image at the top: clipped, not wrapped


def test_bearing_to_pixel_validity():
    camera = load_camera(DEFAULT)
    base = np.array([
        [1.0, 0.0, 0.0],                                  # horizon: in the ring
        [0.0, 0.0, -1.0],                                 # nadir: camera reflection
        [1.0, 0.0, math.tan(math.radians(60.0))],         # 60 deg up: beyond the mirror border
        [0.0, 0.0, 1.0],                                  # zenith: outside xi's domain
        [1.0, 0.0, math.tan(math.radians(-45.0))],        # 45 deg down: inside the inner disc
        [0.0, 1.0, math.tan(math.radians(35.0))],         # 35 deg up: still in the ring
    ])
    _, valid = camera.bearing_to_pixel(base @ camera.base_from_camera)
    np.testing.assert_array_equal(valid, [True, False, False, False, False, True])
    _, valid = camera.bearing_to_pixel(np.array([[np.nan, 0, 1.0], [0.0, 0.0, 0.0]]))
    assert not valid.any()


def test_pixels_beyond_the_distortion_turning_point_are_invalid():
    # k1 < 0 folds the radial distortion back at r^2 = 1 / (3 |k1|): the model is not
    # one-to-one beyond, so those pixels must not be claimed valid
    camera = UnifiedCamera(300, 300, 100.0, 100.0, 149.5, 149.5, 0.0, k1=-0.3)
    turning_r2 = 1.0 / (3 * 0.3)
    uv, domain = camera.project(np.array([[math.sqrt(turning_r2) * 1.01, 0, 1.0],
                                          [math.sqrt(turning_r2) * 0.99, 0, 1.0]]))
    np.testing.assert_array_equal(domain, [False, True])
    mask = camera.valid_mask()
    assert mask.any() and not mask.all()
    uv = valid_pixels(camera, np.random.default_rng(0), jitter=False)
    back, valid = camera.bearing_to_pixel(camera.pixel_to_bearing(uv))
    assert valid.all() and np.max(np.abs(back - uv)) < 1e-6


def test_scaled_camera_sees_the_same_bearings_at_scaled_pixels():
    camera = UnifiedCamera(**DISTORTED)
    small = camera.scaled(0.5)
    assert (small.width, small.height) == (200, 150)
    rng = np.random.default_rng(11)
    uv = valid_pixels(small, rng)[::7]
    bearings = small.pixel_to_bearing(uv)
    full, _ = camera.bearing_to_pixel(bearings)
    np.testing.assert_allclose(full, (uv + 0.5) * 2.0 - 0.5, atol=1e-8)
    assert small.outer_radius == pytest.approx(70.0)
    with pytest.raises(CameraModelError):
        camera.scaled(0.0)


@pytest.mark.parametrize('bad, message', [
    ({'fx': -1.0}, 'fx and fy must be > 0'),
    ({'xi': -0.1}, 'xi must be >= 0'),
    ({'inner_radius': 150.0}, 'outer_radius .* must be > inner_radius'),
    ({'width': 0}, 'width must be a positive integer'),
    ({'cx': float('nan')}, 'cx must be finite'),
    ({'base_from_camera': np.ones((3, 3))}, 'must be orthogonal'),
])
def test_impossible_unified_cameras_are_refused(bad, message):
    with pytest.raises(CameraModelError, match=message):
        UnifiedCamera(**dict(DISTORTED, **bad))


# -- the equirectangular model --------------------------------------------------------------------

def test_equirectangular_pixel_convention():
    camera = load_camera(CONFIG / 'camera_equirect.yaml')
    assert isinstance(camera, EquirectangularCamera) and isinstance(camera, CameraModel)
    w, h = camera.width, camera.height
    cases = {  # base direction -> expected pixel
        (1.0, 0.0, 0.0): ((w - 1) / 2, None),            # forward: centre column
        (0.0, 1.0, 0.0): (w / 4 - 0.5, None),            # left: a quarter from the left edge
        (0.0, -1.0, 0.0): (3 * w / 4 - 0.5, None),       # right: three quarters
    }
    for direction, (u_expected, _) in cases.items():
        uv, valid = camera.bearing_to_pixel(np.array([direction]))
        assert valid[0]
        assert uv[0, 0] == pytest.approx(u_expected, abs=1e-9)
    # the horizon row: elevation 0 is 40 deg below the top edge of a -30..40 deg image
    uv, _ = camera.bearing_to_pixel(np.array([[1.0, 0.0, 0.0]]))
    assert uv[0, 1] == pytest.approx(40.0 / 70.0 * h - 0.5, abs=1e-9)
    # top row looks up, bottom row down
    top, bottom = camera.pixel_to_bearing(np.array([[0.0, 0.0], [0.0, h - 1.0]]))
    assert top[2] > 0 > bottom[2]
    assert np.all(camera.valid_mask() == 255)
    np.testing.assert_allclose(camera.base_from_camera, np.eye(3))


def test_equirectangular_round_trip_and_wrap(rng):
    camera = EquirectangularCamera(360, 90, math.radians(-45), math.radians(45))
    uv = valid_pixels(camera, rng)
    back, valid = camera.bearing_to_pixel(camera.pixel_to_bearing(uv))
    assert valid.all()
    assert np.max(np.abs(back - uv)) < 1e-9
    # azimuth pi (straight back) sits on the left edge, u = -0.5, and wraps consistently
    uv, valid = camera.bearing_to_pixel(np.array([[-1.0, 1e-12, 0.0], [-1.0, -1e-12, 0.0]]))
    assert valid.all()
    assert uv[0, 0] == pytest.approx(-0.5, abs=1e-6)
    assert uv[1, 0] == pytest.approx(359.5, abs=1e-6)
    _, valid = camera.bearing_to_pixel(np.array([[1.0, 0.0, 1.5], [1.0, 0.0, -1.5]]))
    assert not valid.any()  # above / below the elevation range
    with pytest.raises(CameraModelError, match='elevations'):
        EquirectangularCamera(10, 10, 0.5, 0.2)


# -- YAML -----------------------------------------------------------------------------------------

@pytest.mark.parametrize('path', sorted(CONFIG.glob('camera_*.yaml')), ids=lambda p: p.name)
def test_every_camera_yaml_loads_and_round_trips(path, tmp_path):
    camera = load_camera(path)
    assert camera.valid_mask().any()
    again = camera_from_dict(camera_to_dict(camera))
    assert camera_to_dict(again) == camera_to_dict(camera)
    save_camera(camera, tmp_path / 'camera.yaml')
    loaded = load_camera(tmp_path / 'camera.yaml')
    assert camera_to_dict(loaded) == camera_to_dict(camera)
    np.testing.assert_array_equal(loaded.valid_mask(), camera.valid_mask())


def test_yaml_with_an_explicit_mount_matrix_and_extra_yaw(tmp_path):
    d = camera_to_dict(load_camera(DEFAULT))
    d['mount'] = {'matrix': MOUNT_PRESETS['mirror_down'].tolist(), 'yaw_deg': 90.0}
    camera = camera_from_dict(d)
    np.testing.assert_allclose(camera.base_from_camera,
                               rz(math.pi / 2) @ MOUNT_PRESETS['mirror_down'], atol=1e-12)
    assert camera_to_dict(camera)['mount'] == {'matrix': camera.base_from_camera.tolist()}


def write_yaml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'camera_bad.yaml'
    path.write_text(text)
    return path


GOOD = """model: unified
width: 64
height: 64
intrinsics: {fx: 20.0, fy: 20.0, cx: 31.5, cy: 31.5, xi: 1.0}
mask: {inner_radius: 5.0, outer_radius: 30.0}
"""


def test_minimal_yaml_uses_defaults(tmp_path):
    camera = load_camera(write_yaml(tmp_path, GOOD))
    assert camera.name == 'camera_bad'  # from the file name
    assert camera.center == (31.5, 31.5) and camera.skew == 0.0 and camera.k1 == 0.0
    np.testing.assert_array_equal(camera.base_from_camera, MOUNT_PRESETS['mirror_up'])


@pytest.mark.parametrize('text, key', [
    (GOOD.replace('model: unified', 'model: fisheye'), "'model'"),
    (GOOD.replace('fx: 20.0, ', ''), "'intrinsics.fx'"),
    (GOOD.replace('fx: 20.0', 'fx: twenty'), "'intrinsics.fx'"),
    (GOOD.replace('xi: 1.0', 'xi: 1.0, zeta: 2'), "'intrinsics.zeta'"),
    (GOOD.replace('width: 64', 'width: -3'), "'width'"),
    (GOOD.replace('height: 64\n', ''), "'height'"),
    (GOOD + 'lens: wide\n', "'lens'"),
    (GOOD + 'mount: {preset: sideways}\n', "'mount'"),
    (GOOD + 'mount: {matrix: [[1, 0, 0], [0, 2, 0], [0, 0, 1]]}\n', "'mount'"),
    (GOOD + 'mount: {roll_deg: abc}\n', "'mount.roll_deg'"),
    (GOOD.replace('outer_radius: 30.0', 'outer_radius: 2.0'), 'outer_radius'),
    (GOOD + 'distortion: 3\n', "'distortion'"),
    ('model: equirectangular\nwidth: 10\nheight: 5\nmin_elevation_deg: -10\n',
     "'max_elevation_deg'"),
    ('- just\n- a list\n', 'mapping'),
    ('model: [unclosed\n', 'not valid YAML'),
])
def test_bad_yaml_names_the_file_and_the_key(tmp_path, text, key):
    path = write_yaml(tmp_path, text)
    with pytest.raises(CameraModelError) as info:
        load_camera(path)
    assert str(path) in str(info.value)
    assert key in str(info.value)


def test_missing_file_is_a_camera_model_error(tmp_path):
    with pytest.raises(CameraModelError, match='cannot read camera file'):
        load_camera(tmp_path / 'nope.yaml')
