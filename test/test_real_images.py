"""Tests on real catadioptric images (../shared/data/catadioptric).

The configured mirror rings, ORB landmarks only inside them, and the visual compass on images
turned by known angles.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ltmap_ros.vision.camera import load_camera, UnifiedCamera
from ltmap_ros.vision.compass import VisualCompass
from ltmap_ros.vision.orb import OrbConfig, OrbLandmarkExtractor

CONFIG = Path(__file__).resolve().parents[1] / 'config'

# camera YAML -> the sample images taken with it
FAMILIES = {
    'kaidan': ['KaidanOmni1', 'KaidanOmni2', 'KaidanOmni3'],
    'miniomni': ['MiniOmni1', 'MiniOmni2'],
    'vmr': ['VMRImage0', 'VMRImage1'],
    'mei': ['imgMei_001'],
}
IMAGES = [(family, name) for family, names in FAMILIES.items() for name in names]
# several angles over 0-360 deg, some > 180, some close to 0 and 360
ANGLES_DEG = [3.0, 47.0, 90.0, 151.0, 181.0, 226.0, 270.0, 333.0, 358.5]


@pytest.fixture(scope='module')
def catadioptric(shared_data: Path) -> Path:
    folder = shared_data / 'catadioptric'
    if not folder.is_dir():
        pytest.skip(f'no catadioptric sample images at {folder}')
    return folder


def load_gray(folder: Path, name: str) -> np.ndarray:
    image = cv2.imread(str(folder / f'{name}.jpg'), cv2.IMREAD_GRAYSCALE)
    assert image is not None, f'cannot read {name}.jpg'
    return image


def camera_of(family: str) -> UnifiedCamera:
    return load_camera(CONFIG / f'camera_{family}.yaml')


def turned(image: np.ndarray, centre: tuple[float, float], angle_deg: float) -> np.ndarray:
    """Return the image turned counter-clockwise on screen by ``angle_deg`` about ``centre``."""
    screen = cv2.getRotationMatrix2D(centre, angle_deg, 1.0)
    return cv2.warpAffine(image, screen, (image.shape[1], image.shape[0]),
                          flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def yaw_error_deg(yaw: float, expected_deg: float) -> float:
    return math.degrees(math.remainder(yaw - math.radians(expected_deg), 2.0 * math.pi))


# -- measuring the rings again --------------------------------------------------------------------

def ray_profiles(gray: np.ndarray, centre: tuple[float, float], radii: np.ndarray,
                 rays: int = 720) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grey levels along rays from ``centre``: (rays, R) profiles and their (rays, R) u, v."""
    angle = np.linspace(0.0, 2.0 * math.pi, rays, endpoint=False)[:, None]
    u = (centre[0] + radii[None, :] * np.cos(angle)).astype(np.float32)
    v = (centre[1] + radii[None, :] * np.sin(angle)).astype(np.float32)
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    profile = cv2.remap(smooth, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=-1.0)
    return profile, u, v


def edge_points(profile: np.ndarray, u: np.ndarray, v: np.ndarray, dark_inside: bool,
                threshold: float, run: int) -> np.ndarray:
    """Return the (K, 2) pixel points of the edges found along the rays.

    Per ray, where it turns dark for ``run`` samples (mirror border) or leaves the dark (camera
    reflection).
    """
    points = []
    for row, us, vs in zip(profile, u, v):
        if np.any(row < 0):  # leaves the image: no evidence on this ray
            continue
        dark = row < threshold
        if dark_inside:
            if not dark[0] or dark.all():
                continue
            index = int(np.argmin(dark))  # first bright sample
        else:
            windows = np.lib.stride_tricks.sliding_window_view(dark, run).all(axis=1)
            if not windows.any():
                continue
            index = int(np.argmax(windows))
        points.append((us[index], vs[index]))
    return np.array(points, dtype=np.float64).reshape(-1, 2)


def fit_circle(points: np.ndarray, near: np.ndarray, max_offset: float = 6.0, seed: int = 0,
               tolerance: float = 1.5) -> tuple[np.ndarray, float, float]:
    """Fit a circle: RANSAC through 3 points, refined by algebraic least squares on the inliers.

    The centre must lie within ``max_offset`` of ``near`` (so a dark object beside the camera's
    reflection cannot win). Returns centre (2,), radius [px], inlier fraction.
    """
    def solve(p: np.ndarray) -> tuple[np.ndarray, float]:
        a = np.c_[p, np.ones(len(p))]
        solution = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)[0]
        centre = solution[:2] / 2.0
        return centre, float(math.sqrt(solution[2] + centre @ centre))

    rng = np.random.default_rng(seed)
    best = np.zeros(len(points), dtype=bool)
    for _ in range(1500):
        centre, radius = solve(points[rng.choice(len(points), 3, replace=False)])
        if not np.linalg.norm(centre - near) <= max_offset:
            continue
        inliers = np.abs(np.linalg.norm(points - centre, axis=1) - radius) < tolerance
        if inliers.sum() > best.sum():
            best = inliers
    centre, radius = solve(points[best])
    return centre, radius, float(best.mean())


# per family: dark level of the rim outside the mirror (None: no rim), dark level of the
# camera's reflection, radius where the reflection's dark region starts [px], and how much
# larger than the measured reflection the configured inner radius may be [px]
RING_EVIDENCE = {
    'kaidan': (45.0, 35.0, 3.0, 12.0),
    'vmr': (40.0, 40.0, 35.0, 12.0),      # a grey lens, then a dark mount around it
    'mei': (50.0, 35.0, 3.0, 12.0),
    'miniomni': (None, 60.0, 3.0, 30.0),  # no dark rim; the dark lens sits on a square board
}


@pytest.mark.parametrize('family, name', IMAGES, ids=[n for _, n in IMAGES])
def test_configured_ring_lies_between_the_camera_reflection_and_the_mirror_border(
        catadioptric, family, name):
    camera = camera_of(family)
    gray = load_gray(catadioptric, name)
    centre = np.array(camera.center)
    rim_level, reflection_level, start, slack = RING_EVIDENCE[family]
    if rim_level is not None:
        radii = np.arange(camera.outer_radius - 30.0, camera.outer_radius + 30.0, 0.25)
        points = edge_points(*ray_profiles(gray, camera.center, radii), dark_inside=False,
                             threshold=rim_level, run=24)
        border_centre, border_radius, support = fit_circle(points, centre)
        offset = float(np.linalg.norm(border_centre - centre))
        assert support > 0.3, f'mirror border not found ({support:.2f} of the rays)'
        assert offset < 3.0, f'ring centre {offset:.1f} px from the mirror border centre'
        # inside the mirror, with a margin, but not far inside
        assert camera.outer_radius + offset <= border_radius - 2.0
        assert border_radius - camera.outer_radius < 12.0
    radii = np.arange(start, camera.inner_radius + 30.0, 0.25)
    points = edge_points(*ray_profiles(gray, camera.center, radii), dark_inside=True,
                         threshold=reflection_level, run=1)
    blob_centre, blob_radius, support = fit_circle(points, centre)
    offset = float(np.linalg.norm(blob_centre - centre))
    assert support > 0.25, f'camera reflection not found ({support:.2f} of the rays)'
    # the camera's own reflection is masked out entirely, without wasting much of the ring
    assert camera.inner_radius >= blob_radius + offset
    assert camera.inner_radius - blob_radius < slack


# -- landmarks ------------------------------------------------------------------------------------

@pytest.mark.parametrize('family, name', IMAGES, ids=[n for _, n in IMAGES])
def test_landmarks_are_found_only_inside_the_configured_ring(catadioptric, family, name):
    camera = camera_of(family)
    config = OrbConfig(n_features=500, border_margin=4)
    gray = load_gray(catadioptric, name)
    viewframe, keypoints = OrbLandmarkExtractor(camera, config).extract_with_keypoints(gray)
    assert len(viewframe) > 300
    radius = np.linalg.norm(keypoints.uv - np.array(camera.center), axis=1)
    assert radius.min() >= camera.inner_radius + config.border_margin - 1.0
    assert radius.max() <= camera.outer_radius - config.border_margin + 1.0
    # texture painted over everything outside the ring changes nothing: the mask holds
    blocks = np.random.default_rng(3).integers(0, 2, (gray.shape[0] // 6 + 1,
                                                      gray.shape[1] // 6 + 1)) * 255
    checker = np.kron(blocks, np.ones((6, 6)))[:gray.shape[0], :gray.shape[1]].astype(np.uint8)
    ring = camera.valid_mask() > 0
    painted = np.where(ring, gray, checker)
    _, again = OrbLandmarkExtractor(camera, config).extract_with_keypoints(painted)
    radius = np.linalg.norm(again.uv - np.array(camera.center), axis=1)
    assert len(again) > 300
    assert radius.min() >= camera.inner_radius + config.border_margin - 1.0
    assert radius.max() <= camera.outer_radius - config.border_margin + 1.0
    # ... whereas the same detector without the mask mostly takes the painted corners
    unmasked = np.array([k.pt for k in cv2.ORB_create(nfeatures=500).detect(painted, None)])
    outside = ~ring[np.rint(unmasked[:, 1]).astype(int), np.rint(unmasked[:, 0]).astype(int)]
    assert outside.mean() > 0.5
    np.testing.assert_allclose(np.linalg.norm(viewframe.bearings, axis=1), 1.0, atol=1e-9)


# -- the visual compass ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def compass() -> VisualCompass:
    return VisualCompass()


@pytest.mark.parametrize('family, name', IMAGES, ids=[n for _, n in IMAGES])
def test_compass_recovers_the_turn_of_a_real_image_within_a_degree(catadioptric, compass,
                                                                   family, name):
    """The compass says +a for an image turned counter-clockwise on screen by a.

    An image turned counter-clockwise on screen by a about the ring centre is, with the
    mirror_up mount, the view after the robot turned left by a: the compass must say +a.
    The turned image is extracted afresh (not its keypoints turned).
    """
    camera = camera_of(family)
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500))
    gray = load_gray(catadioptric, name)
    reference = extractor.extract(gray)
    errors = []
    for angle in ANGLES_DEG:
        result = compass.estimate(reference, extractor.extract(turned(gray, camera.center,
                                                                      angle)))
        assert result.valid, f'{angle} deg: {result.inliers} of {result.matches} inliers'
        errors.append(yaw_error_deg(result.yaw, angle))
    assert max(abs(e) for e in errors) < 1.0, errors


@pytest.mark.parametrize('family, first, second, fixed', [
    ('kaidan', 'KaidanOmni1', 'KaidanOmni2', True),
    ('kaidan', 'KaidanOmni1', 'KaidanOmni3', True),
    ('vmr', 'VMRImage0', 'VMRImage1', True),
    ('miniomni', 'MiniOmni1', 'MiniOmni2', False),  # hand-held: turned between the shots
])
def test_compass_between_two_different_shots(catadioptric, compass, family, first, second,
                                             fixed):
    """Two shots of the same room with the checkerboard moved (its matches are outliers).

    Where the camera stayed put the yaw between the shots is 0; in every case turning the
    second shot by a adds a to the yaw.
    """
    camera = camera_of(family)
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500))
    reference = extractor.extract(load_gray(catadioptric, first))
    other = load_gray(catadioptric, second)
    base = compass.estimate(reference, extractor.extract(other))
    assert base.valid
    if fixed:
        assert abs(yaw_error_deg(base.yaw, 0.0)) < 1.0
    for angle in (64.0, 199.0, 300.0):
        result = compass.estimate(reference, extractor.extract(turned(other, camera.center,
                                                                      angle)))
        assert result.valid
        assert abs(yaw_error_deg(result.yaw - base.yaw, angle)) < 1.0


def test_compass_refuses_noise(catadioptric, compass):
    camera = camera_of('kaidan')
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500))
    noise = np.random.default_rng(5).integers(0, 256, (camera.height, camera.width),
                                              dtype=np.uint8)
    result = compass.estimate(extractor.extract(load_gray(catadioptric, 'KaidanOmni1')),
                              extractor.extract(noise))
    assert not result.valid
