"""Camera models that turn pixels into bearings and back.

Mei's unified (catadioptric) model and the equirectangular panorama, their masks, their mount on
the robot, and the camera YAML.

Frames and conventions (shared by every model here):

- Pixels: ``u`` = column, ``v`` = row, pixel centres at integer coordinates (OpenCV's), so the
  image covers ``-0.5 <= u <= width - 0.5`` and ``-0.5 <= v <= height - 0.5``.
- Camera frame, :class:`UnifiedCamera`: Mei's sphere frame as OpenCV's ``cv2.omnidir`` uses it:
  ``x`` along ``+u`` (image right), ``y`` along ``+v`` (image down), ``z`` towards the direction
  seen at the principal point (for a catadioptric camera that is the camera's own reflection).
- Camera frame, :class:`EquirectangularCamera`: REP-103 like ``base_link`` (x forward, y left,
  z up); the centre column looks along ``+x`` and ``u`` grows towards the right (decreasing
  azimuth), ``v`` grows downwards (decreasing elevation).
- ``base_from_camera``: (3, 3) orthogonal matrix with ``bearing_base = base_from_camera @
  bearing_cam``. For a single-mirror catadioptric camera it is an *improper* rotation
  (determinant -1): a mirror reverses handedness, and an image taken through one is a mirror
  image of the world. Modelling that keeps the sense of rotation right: with the ``mirror_up``
  mount, a robot turning left (counter-clockwise seen from above) sees its image turn
  counter-clockwise on the screen, as a real camera under a mirror does. Use
  ``base_from_camera.T`` for the inverse (it is orthogonal).

Named mounts (``mount.preset`` in YAML), before the optional extra roll/pitch/yaw:

- ``mirror_up``: camera below a convex mirror, looking up (the usual mount). Image up (``-v``)
  looks forward (+x base), image right (``+u``) looks left (+y), the principal point looks
  straight down (the camera itself). A landmark straight ahead at the horizon lands above the
  image centre, inside the ring.
- ``mirror_down``: camera above a mirror, looking down. Image up looks forward, image right looks
  right (-y), the principal point looks straight up.
- ``identity``: camera frame = ``base_link`` (the equirectangular default).

Camera YAML (``config/camera_*.yaml``); every key, with its unit; unknown keys are errors::

    model: unified            # 'unified' (Mei / cv2.omnidir) or 'equirectangular'
    name: my_camera           # optional free text
    width: 640                # image width [px]
    height: 640               # image height [px]
    # unified only:
    intrinsics:
      fx: 144.55              # focal length along u [px]
      fy: 144.55              # focal length along v [px]
      cx: 319.5               # principal point column [px]
      cy: 319.5               # principal point row [px]
      skew: 0.0               # skew s [px]: u = fx * x + s * y + cx  (optional, default 0)
      xi: 1.0                 # mirror parameter xi [-] (0 pinhole, 1 parabolic mirror)
    distortion:               # optional; OpenCV's radial k1, k2 and tangential p1, p2 [-]
      k1: 0.0
      k2: 0.0
      p1: 0.0
      p2: 0.0
    mask:                     # the mirror ring, in pixels
      center_u: 319.5         # ring centre column [px] (optional, default cx)
      center_v: 319.5         # ring centre row [px] (optional, default cy)
      inner_radius: 84.0      # radius of the camera's own reflection [px] (optional, default 0)
      outer_radius: 310.0     # radius of the mirror border [px] (optional, default: no limit)
    # equirectangular only:
    min_elevation_deg: -30.0  # elevation of the bottom image edge [deg]
    max_elevation_deg: 40.0   # elevation of the top image edge [deg]
    # both (optional):
    mount:
      preset: mirror_up       # mirror_up | mirror_down | identity (default: mirror_up for
                              # unified, identity for equirectangular)
      matrix: [[...], ...]    # or an explicit 3x3 orthogonal base_from_camera (rows), instead
                              # of a preset
      roll_deg: 0.0           # extra rotation of the mounted camera about base x [deg]
      pitch_deg: 0.0          # ... about base y [deg]
      yaw_deg: 0.0            # ... about base z [deg]; base_from_camera =
                              # Rz(yaw) Ry(pitch) Rx(roll) @ preset

Public API::

    camera = load_camera('config/camera_catadioptric.yaml')   # UnifiedCamera
    bearings = camera.pixel_to_bearing(uv)        # (N, 2) px -> (N, 3) camera frame, NaN if none
    uv, valid = camera.bearing_to_pixel(bearings) # (N, 3) camera frame -> (N, 2) px, (N,) bool
    camera.valid_mask()                           # (H, W) uint8, 255 where the world is seen
    camera.bearing_map()                          # (H, W, 3) per pixel centre, NaN where invalid
    camera.base_from_camera                       # (3, 3)
    camera.scaled(0.25)                           # the same camera at a quarter of the size
    camera_to_dict(camera) / camera_from_dict(d) / save_camera(camera, path)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ltmap_ros.core.errors import CameraModelError

__all__ = [
    'CameraModel', 'EquirectangularCamera', 'MOUNT_PRESETS', 'UnifiedCamera', 'camera_from_dict',
    'camera_to_dict', 'load_camera', 'mount_matrix', 'rotation_from_rpy', 'save_camera',
]

MOUNT_PRESETS: dict[str, np.ndarray] = {
    'mirror_up': np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    'mirror_down': np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    'identity': np.eye(3),
}
for _matrix in MOUNT_PRESETS.values():
    _matrix.setflags(write=False)
del _matrix

# Numerical tolerances of the model itself (not tuning parameters).
_ORTHOGONALITY_TOLERANCE = 1e-9
_NEWTON_ITERATIONS = 40
_NEWTON_TOLERANCE = 1e-14
_ROUND_TRIP_TOLERANCE_PX = 1e-6


@runtime_checkable
class CameraModel(Protocol):
    """What every camera model offers (see the module docstring for frames and pixels)."""

    width: int
    height: int
    base_from_camera: np.ndarray

    def pixel_to_bearing(self, uv: np.ndarray) -> np.ndarray:
        """Return the (N, 3) camera-frame unit bearings of (N, 2) pixels (NaN where none)."""
        ...

    def bearing_to_pixel(self, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (N, 2) pixels of (N, 3) camera-frame bearings and (N,) bool validity."""
        ...

    def valid_mask(self) -> np.ndarray:
        """Return the (H, W) uint8 mask, 255 where the pixel sees the world."""
        ...

    def bearing_map(self) -> np.ndarray:
        """Return the (H, W, 3) camera-frame bearing of every pixel centre, NaN where invalid."""
        ...

    def elevation_range(self) -> tuple[float, float]:
        """Return the lowest and highest elevation [rad] the camera sees."""
        ...

    def scaled(self, factor: float) -> CameraModel:
        """Return the same camera for images scaled by ``factor``."""
        ...


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """Return ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (REP-103 fixed-axis roll, pitch, yaw).

    :param roll: rotation about x [rad].
    :param pitch: rotation about y [rad].
    :param yaw: rotation about z [rad].
    :returns: (3, 3) rotation matrix.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rotation: NDArray[np.float64] = rz @ ry @ rx
    return rotation


def mount_matrix(preset: str = 'mirror_up', roll: float = 0.0, pitch: float = 0.0,
                 yaw: float = 0.0) -> NDArray[np.float64]:
    """Return ``base_from_camera`` for a named mount turned by an extra roll, pitch and yaw.

    :param preset: one of :data:`MOUNT_PRESETS` (``mirror_up``, ``mirror_down``, ``identity``).
    :param roll: extra rotation about base x [rad].
    :param pitch: extra rotation about base y [rad].
    :param yaw: extra rotation about base z [rad].
    :returns: (3, 3) orthogonal matrix.
    :raises CameraModelError: for an unknown preset.
    """
    if preset not in MOUNT_PRESETS:
        raise CameraModelError(
            f'unknown mount preset {preset!r}; expected one of {sorted(MOUNT_PRESETS)}')
    mount: NDArray[np.float64] = rotation_from_rpy(roll, pitch, yaw) @ MOUNT_PRESETS[preset]
    return mount


def _check_orthogonal(values: object) -> NDArray[np.float64]:
    try:
        matrix = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise CameraModelError(f'base_from_camera is not a 3x3 matrix of numbers: {error}') \
            from error
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise CameraModelError(
            f'base_from_camera must be a finite 3x3 matrix, got shape {matrix.shape}')
    deviation = float(np.max(np.abs(matrix @ matrix.T - np.eye(3))))
    if deviation > _ORTHOGONALITY_TOLERANCE:
        raise CameraModelError(
            f'base_from_camera must be orthogonal (R R^T = I within '
            f'{_ORTHOGONALITY_TOLERANCE}), off by {deviation:.3g}')
    matrix.setflags(write=False)
    return matrix


def _as_points(array: np.ndarray, columns: int, what: str) -> np.ndarray:
    points = np.asarray(array, dtype=np.float64)
    if points.ndim == 1 and points.shape[0] == columns:
        points = points.reshape(1, columns)
    if points.ndim != 2 or points.shape[1] != columns:
        raise ValueError(f'{what} must have shape (N, {columns}), got {points.shape}')
    return points


def _pixel_grid(width: int, height: int) -> np.ndarray:
    """Return the (H*W, 2) pixel centres (u, v) in row-major order."""
    v, u = np.mgrid[0:height, 0:width]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)


def _check_size(width: Any, height: Any) -> tuple[int, int]:
    for name, value in (('width', width), ('height', height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise CameraModelError(f'{name} must be a positive integer [px], got {value!r}')
    return int(width), int(height)


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise CameraModelError(f'{name} must be a number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise CameraModelError(f'{name} must be a number, got {value!r}') from error
    if not math.isfinite(number):
        raise CameraModelError(f'{name} must be finite, got {value!r}')
    return number


class UnifiedCamera:
    """Mei's unified projection model (OpenCV ``cv2.omnidir``) with the mirror-ring mask.

    Projection of a camera-frame point ``X``: ``Xs = X / ||X||``; ``(x, y) = (Xs_x, Xs_y) /
    (Xs_z + xi)``; radial (k1, k2) and tangential (p1, p2) distortion gives ``(xd, yd)``;
    ``u = fx * xd + skew * yd + cx``, ``v = fy * yd + cy``. The inverse undistorts by Newton's
    method (to 1e-14 in normalised coordinates) and lifts the point back onto the sphere.

    A bearing can be projected when ``Xs_z > -min(xi, 1/xi)`` (in front of the viewpoint shifted
    by xi; for xi > 1 also before the projection folds back) and its undistorted radius is below
    the first turning point of the radial distortion, where the model stops being one-to-one.

    :param width: image width [px].
    :param height: image height [px].
    :param fx: focal length along u [px], > 0.
    :param fy: focal length along v [px], > 0.
    :param cx: principal point column [px].
    :param cy: principal point row [px].
    :param xi: mirror parameter [-], >= 0.
    :param skew: skew [px].
    :param k1: radial distortion [-].
    :param k2: radial distortion [-].
    :param p1: tangential distortion [-].
    :param p2: tangential distortion [-].
    :param center: (u, v) centre of the mirror ring [px]; default (cx, cy).
    :param inner_radius: radius of the camera's own reflection [px], masked out; >= 0.
    :param outer_radius: radius of the mirror border [px]; ``None`` for no limit.
    :param base_from_camera: (3, 3) orthogonal matrix; default the ``mirror_up`` mount.
    :param name: free text, for messages and files.
    :raises CameraModelError: if a parameter describes an impossible camera.
    """

    model = 'unified'

    def __init__(self, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                 xi: float, skew: float = 0.0, k1: float = 0.0, k2: float = 0.0,
                 p1: float = 0.0, p2: float = 0.0, center: tuple[float, float] | None = None,
                 inner_radius: float = 0.0, outer_radius: float | None = None,
                 base_from_camera: np.ndarray | None = None, name: str = '') -> None:
        self.width, self.height = _check_size(width, height)
        self.fx = _finite('fx', fx)
        self.fy = _finite('fy', fy)
        self.cx = _finite('cx', cx)
        self.cy = _finite('cy', cy)
        self.xi = _finite('xi', xi)
        self.skew = _finite('skew', skew)
        self.k1 = _finite('k1', k1)
        self.k2 = _finite('k2', k2)
        self.p1 = _finite('p1', p1)
        self.p2 = _finite('p2', p2)
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise CameraModelError(f'fx and fy must be > 0 [px], got {self.fx}, {self.fy}')
        if self.xi < 0.0:
            raise CameraModelError(f'xi must be >= 0, got {self.xi}')
        if center is None:
            center = (self.cx, self.cy)
        if len(center) != 2:
            raise CameraModelError(f'center must be (u, v) [px], got {center!r}')
        self.center = (_finite('center_u', center[0]), _finite('center_v', center[1]))
        self.inner_radius = _finite('inner_radius', inner_radius)
        if self.inner_radius < 0.0:
            raise CameraModelError(f'inner_radius must be >= 0 [px], got {self.inner_radius}')
        self.outer_radius = None if outer_radius is None else _finite('outer_radius',
                                                                      outer_radius)
        if self.outer_radius is not None and self.outer_radius <= self.inner_radius:
            raise CameraModelError(
                f'outer_radius ({self.outer_radius}) must be > inner_radius '
                f'({self.inner_radius}) [px]')
        self.base_from_camera = _check_orthogonal(
            MOUNT_PRESETS['mirror_up'] if base_from_camera is None else base_from_camera)
        self.name = str(name)
        self._min_z = -min(self.xi, 1.0 / self.xi) if self.xi > 0.0 else 0.0
        self._max_r2 = self._radial_turning_point()
        self._mask: np.ndarray | None = None
        self._bearing_map: np.ndarray | None = None

    # -- the model --------------------------------------------------------------------------------

    @property
    def has_distortion(self) -> bool:
        """Return whether any of k1, k2, p1, p2 is non-zero."""
        return any((self.k1, self.k2, self.p1, self.p2))

    def _radial_turning_point(self) -> float:
        """Return the squared undistorted radius where d(r (1 + k1 r^2 + k2 r^4))/dr = 0."""
        # a t^2 + b t + 1 = 0 with t = r^2: the smallest positive root, else unlimited.
        a, b = 5.0 * self.k2, 3.0 * self.k1
        if a == 0.0:
            return -1.0 / b if b < 0.0 else math.inf
        discriminant = b * b - 4.0 * a
        if discriminant < 0.0:
            return math.inf  # a > 0 here: the derivative never vanishes
        q = -0.5 * (b + math.copysign(math.sqrt(discriminant), b))  # stable quadratic roots
        roots = [1.0 / q if q != 0.0 else math.inf, q / a]
        positive = [t for t in roots if math.isfinite(t) and t > 0.0]
        return min(positive) if positive else math.inf

    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r2 = x * x + y * y
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return xd, yd

    def _undistort(self, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """Invert the distortion by Newton's method; return x, y and a converged flag."""
        if not self.has_distortion:
            return xd.copy(), yd.copy(), np.ones(xd.shape, dtype=bool)
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2 = self.k1, self.k2, self.p1, self.p2
        with np.errstate(all='ignore'):
            for _ in range(_NEWTON_ITERATIONS):
                fx_, fy_ = self._distort(x, y)
                ex, ey = fx_ - xd, fy_ - yd
                r2 = x * x + y * y
                radial = 1.0 + k1 * r2 + k2 * r2 * r2
                dradial = 2.0 * (k1 + 2.0 * k2 * r2)  # d radial / dx = x * dradial
                j11 = radial + x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
                j12 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
                j21 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
                j22 = radial + y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
                det = j11 * j22 - j12 * j21
                dx = (j22 * ex - j12 * ey) / det
                dy = (j11 * ey - j21 * ex) / det
                x = x - dx
                y = y - dy
                step = np.abs(np.concatenate([dx, dy]))
                finite = np.isfinite(step)
                if not np.any(finite) or np.max(step[finite]) < _NEWTON_TOLERANCE:
                    break
            fx_, fy_ = self._distort(x, y)
            residual = np.hypot(fx_ - xd, fy_ - yd)
        converged = np.isfinite(residual) & (residual < 1e-10) & (x * x + y * y < self._max_r2)
        return x, y, converged

    def pixel_to_bearing(self, uv: np.ndarray) -> np.ndarray:
        """Lift pixels to camera-frame unit bearings (the mask is *not* applied here).

        :param uv: (N, 2) pixel coordinates (u column, v row) [px].
        :returns: (N, 3) float64 unit vectors in the camera frame; NaN rows where the pixel
            has no bearing under the model (outside the projection's domain).
        """
        uv = _as_points(uv, 2, 'uv')
        yd = (uv[:, 1] - self.cy) / self.fy
        xd = (uv[:, 0] - self.cx - self.skew * yd) / self.fx
        x, y, ok = self._undistort(xd, yd)
        r2 = x * x + y * y
        xi = self.xi
        with np.errstate(invalid='ignore'):
            discriminant = 1.0 + (1.0 - xi * xi) * r2
            lam = (xi + np.sqrt(discriminant)) / (1.0 + r2)
            bearings = np.stack([lam * x, lam * y, lam - xi], axis=1)
            ok &= np.isfinite(lam) & (discriminant >= 0.0) & (bearings[:, 2] > self._min_z)
        bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
        bearings[~ok] = np.nan
        return bearings

    def project(self, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame directions without the image bounds or mask test.

        :param bearings: (N, 3) direction vectors in the camera frame (need not be unit).
        :returns: (N, 2) pixels [px] and (N,) bool: the direction is in the model's domain.
        """
        bearings = _as_points(bearings, 3, 'bearings')
        with np.errstate(all='ignore'):
            xs = bearings / np.linalg.norm(bearings, axis=1, keepdims=True)
            denominator = xs[:, 2] + self.xi
            x = xs[:, 0] / denominator
            y = xs[:, 1] / denominator
            xd, yd = self._distort(x, y)
            uv = np.stack([self.fx * xd + self.skew * yd + self.cx, self.fy * yd + self.cy],
                          axis=1)
            domain = (np.isfinite(uv).all(axis=1) & (xs[:, 2] > self._min_z)
                      & (denominator > 0.0) & (x * x + y * y < self._max_r2))
        return uv, domain

    def bearing_to_pixel(self, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame bearings to pixels.

        :param bearings: (N, 3) direction vectors in the camera frame (need not be unit).
        :returns: (N, 2) pixels [px] (may be garbage where invalid) and (N,) bool, True where
            the bearing is in the model's domain, lands inside the image, and the nearest pixel
            is inside :meth:`valid_mask`.
        """
        uv, valid = self.project(bearings)
        return uv, valid & self._in_mask(uv)

    def _in_mask(self, uv: np.ndarray) -> np.ndarray:
        with np.errstate(invalid='ignore'):
            inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5)
                      & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5))
        inside &= np.isfinite(uv).all(axis=1)
        result = np.zeros(uv.shape[0], dtype=bool)
        if np.any(inside):
            cols = np.clip(np.rint(uv[inside, 0]).astype(np.intp), 0, self.width - 1)
            rows = np.clip(np.rint(uv[inside, 1]).astype(np.intp), 0, self.height - 1)
            result[inside] = self.valid_mask()[rows, cols] > 0
        return result

    def ring_mask(self, uv: np.ndarray) -> np.ndarray:
        """Return (N,) bool: the pixels lie in the mirror ring (inner <= radius <= outer)."""
        uv = _as_points(uv, 2, 'uv')
        radius = np.hypot(uv[:, 0] - self.center[0], uv[:, 1] - self.center[1])
        inside = radius >= self.inner_radius
        if self.outer_radius is not None:
            inside &= radius <= self.outer_radius
        return inside

    def _compute_maps(self) -> None:
        uv = _pixel_grid(self.width, self.height)
        bearings = self.pixel_to_bearing(uv)
        ok = np.isfinite(bearings).all(axis=1) & self.ring_mask(uv)
        if np.any(ok):
            back, domain = self.project(bearings[ok])
            error = np.hypot(*(back - uv[ok]).T)
            good = domain & (error < _ROUND_TRIP_TOLERANCE_PX)
            ok[np.flatnonzero(ok)[~good]] = False
        bearings[~ok] = np.nan
        mask = np.where(ok, 255, 0).astype(np.uint8).reshape(self.height, self.width)
        bearing_map = bearings.reshape(self.height, self.width, 3)
        mask.setflags(write=False)
        bearing_map.setflags(write=False)
        self._mask, self._bearing_map = mask, bearing_map

    def valid_mask(self) -> np.ndarray:
        """Return the (H, W) uint8 mask of the valid pixels (read-only, cached).

        255 on pixels whose centre is inside the mirror ring and whose lifted bearing
        re-projects onto the pixel.
        """
        if self._mask is None:
            self._compute_maps()
        assert self._mask is not None
        return self._mask

    def bearing_map(self) -> np.ndarray:
        """Return the (H, W, 3) float64 camera-frame bearing of every pixel centre.

        NaN where :meth:`valid_mask` is 0 (read-only, cached).
        """
        if self._bearing_map is None:
            self._compute_maps()
        assert self._bearing_map is not None
        return self._bearing_map

    # -- helpers ----------------------------------------------------------------------------------

    def elevation_range(self) -> tuple[float, float]:
        """Return the (min, max) base-frame elevation [rad] seen by the valid pixels."""
        bearings = self.bearing_map()[self.valid_mask() > 0] @ self.base_from_camera.T
        elevation = np.arcsin(np.clip(bearings[:, 2], -1.0, 1.0))
        return float(elevation.min()), float(elevation.max())

    def scaled(self, factor: float) -> UnifiedCamera:
        """Return the same camera with the image resized by ``factor`` (e.g. 0.25 for tests).

        :param factor: size ratio, > 0; the new size is ``round(width * factor)`` etc.
        :raises CameraModelError: if the factor is not positive.
        """
        factor = _finite('factor', factor)
        if factor <= 0.0:
            raise CameraModelError(f'scale factor must be > 0, got {factor}')
        width = max(1, int(round(self.width * factor)))
        height = max(1, int(round(self.height * factor)))
        sx, sy = width / self.width, height / self.height

        def shift(value: float, scale: float) -> float:  # pixel centres stay at integers
            return (value + 0.5) * scale - 0.5

        return UnifiedCamera(
            width, height, self.fx * sx, self.fy * sy, shift(self.cx, sx), shift(self.cy, sy),
            self.xi, self.skew * sx, self.k1, self.k2, self.p1, self.p2,
            (shift(self.center[0], sx), shift(self.center[1], sy)), self.inner_radius * sx,
            None if self.outer_radius is None else self.outer_radius * sx,
            self.base_from_camera, self.name)

    def to_dict(self) -> dict[str, Any]:
        """Return the camera as a YAML-ready dict (see the module docstring)."""
        mask: dict[str, Any] = {'center_u': self.center[0], 'center_v': self.center[1],
                                'inner_radius': self.inner_radius}
        if self.outer_radius is not None:
            mask['outer_radius'] = self.outer_radius
        return {
            'model': self.model, 'name': self.name, 'width': self.width, 'height': self.height,
            'intrinsics': {'fx': self.fx, 'fy': self.fy, 'cx': self.cx, 'cy': self.cy,
                           'skew': self.skew, 'xi': self.xi},
            'distortion': {'k1': self.k1, 'k2': self.k2, 'p1': self.p1, 'p2': self.p2},
            'mask': mask, 'mount': _mount_to_dict(self.base_from_camera),
        }

    def __repr__(self) -> str:
        return (f'UnifiedCamera(name={self.name!r}, {self.width}x{self.height}, fx={self.fx:g}, '
                f'fy={self.fy:g}, cx={self.cx:g}, cy={self.cy:g}, xi={self.xi:g})')


class EquirectangularCamera:
    """A cylindrical panorama: u is azimuth over the full circle, v is elevation.

    Camera frame = REP-103 (x forward, y left, z up). Column ``u`` (pixel centres at integers)
    has azimuth ``pi - 2 pi (u + 0.5) / width``: the centre column looks along +x and u grows
    towards the right (decreasing azimuth); row ``v`` has elevation ``max_elevation -
    (max_elevation - min_elevation) (v + 0.5) / height`` (top row highest). Every pixel is valid.

    :param width: image width [px] (covers 360 deg of azimuth).
    :param height: image height [px].
    :param min_elevation: elevation of the bottom image edge [rad], >= -pi/2.
    :param max_elevation: elevation of the top image edge [rad], <= pi/2, > min_elevation.
    :param base_from_camera: (3, 3) orthogonal matrix; default identity.
    :param name: free text.
    :raises CameraModelError: for an impossible camera.
    """

    model = 'equirectangular'

    def __init__(self, width: int, height: int, min_elevation: float, max_elevation: float,
                 base_from_camera: np.ndarray | None = None, name: str = '') -> None:
        self.width, self.height = _check_size(width, height)
        self.min_elevation = _finite('min_elevation', min_elevation)
        self.max_elevation = _finite('max_elevation', max_elevation)
        if not -math.pi / 2 <= self.min_elevation < self.max_elevation <= math.pi / 2:
            raise CameraModelError(
                'elevations must satisfy -90 <= min_elevation < max_elevation <= 90 [deg], got '
                f'{math.degrees(self.min_elevation):g}..{math.degrees(self.max_elevation):g}')
        self.base_from_camera = _check_orthogonal(
            np.eye(3) if base_from_camera is None else base_from_camera)
        self.name = str(name)
        self._bearing_map: np.ndarray | None = None
        self._mask: np.ndarray | None = None

    @property
    def _rad_per_px_v(self) -> float:
        return (self.max_elevation - self.min_elevation) / self.height

    def pixel_to_bearing(self, uv: np.ndarray) -> np.ndarray:
        """Return (N, 3) camera-frame unit bearings of (N, 2) pixels [px].

        Azimuth wraps around for any u; rows outside the image extrapolate the elevation and
        are NaN beyond +-90 deg.
        """
        uv = _as_points(uv, 2, 'uv')
        azimuth = math.pi - 2.0 * math.pi * (uv[:, 0] + 0.5) / self.width
        elevation = self.max_elevation - self._rad_per_px_v * (uv[:, 1] + 0.5)
        ce = np.cos(elevation)
        bearings = np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)],
                            axis=1)
        bearings[np.abs(elevation) > math.pi / 2] = np.nan
        return bearings

    def bearing_to_pixel(self, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) camera-frame directions to (N, 2) pixels and (N,) bool validity.

        Valid where the elevation lies within [min_elevation, max_elevation] (u always lands in
        ``[-0.5, width - 0.5)``).
        """
        bearings = _as_points(bearings, 3, 'bearings')
        with np.errstate(all='ignore'):
            norm = np.linalg.norm(bearings, axis=1)
            azimuth = np.arctan2(bearings[:, 1], bearings[:, 0])
            elevation = np.arcsin(np.clip(bearings[:, 2] / norm, -1.0, 1.0))
            u = (math.pi - azimuth) * self.width / (2.0 * math.pi) - 0.5
            u = np.where(u >= self.width - 0.5, u - self.width, u)
            v = (self.max_elevation - elevation) / self._rad_per_px_v - 0.5
            valid = (np.isfinite(u) & np.isfinite(v) & (norm > 0.0)
                     & (elevation >= self.min_elevation) & (elevation <= self.max_elevation))
        return np.stack([u, v], axis=1), valid

    def valid_mask(self) -> np.ndarray:
        """Return the (H, W) uint8 mask, all 255 (read-only, cached)."""
        if self._mask is None:
            mask = np.full((self.height, self.width), 255, dtype=np.uint8)
            mask.setflags(write=False)
            self._mask = mask
        return self._mask

    def bearing_map(self) -> np.ndarray:
        """Return the (H, W, 3) camera-frame bearing of every pixel centre (read-only, cached)."""
        if self._bearing_map is None:
            bearings = self.pixel_to_bearing(_pixel_grid(self.width, self.height))
            bearing_map = bearings.reshape(self.height, self.width, 3)
            bearing_map.setflags(write=False)
            self._bearing_map = bearing_map
        return self._bearing_map

    def elevation_range(self) -> tuple[float, float]:
        """Return the (min, max) camera-frame elevation [rad] of the image edges."""
        return self.min_elevation, self.max_elevation

    def scaled(self, factor: float) -> EquirectangularCamera:
        """Return the same panorama resized by ``factor`` (> 0)."""
        factor = _finite('factor', factor)
        if factor <= 0.0:
            raise CameraModelError(f'scale factor must be > 0, got {factor}')
        return EquirectangularCamera(max(1, int(round(self.width * factor))),
                                     max(1, int(round(self.height * factor))),
                                     self.min_elevation, self.max_elevation,
                                     self.base_from_camera, self.name)

    def to_dict(self) -> dict[str, Any]:
        """Return the camera as a YAML-ready dict (see the module docstring)."""
        return {'model': self.model, 'name': self.name, 'width': self.width,
                'height': self.height,
                'min_elevation_deg': math.degrees(self.min_elevation),
                'max_elevation_deg': math.degrees(self.max_elevation),
                'mount': _mount_to_dict(self.base_from_camera)}

    def __repr__(self) -> str:
        return (f'EquirectangularCamera(name={self.name!r}, {self.width}x{self.height}, '
                f'elevation {math.degrees(self.min_elevation):g}..'
                f'{math.degrees(self.max_elevation):g} deg)')


# -- YAML -----------------------------------------------------------------------------------------

def _mount_to_dict(matrix: np.ndarray) -> dict[str, Any]:
    for preset, value in MOUNT_PRESETS.items():
        if np.allclose(matrix, value, atol=1e-12):
            return {'preset': preset}
    return {'matrix': [[float(x) for x in row] for row in matrix]}


def _check_keys(section: Mapping[str, Any], allowed: set[str], required: set[str],
                where: str, prefix: str = '') -> None:
    unknown = sorted(set(section) - allowed, key=str)
    if unknown:
        raise CameraModelError(f'{where}unknown key {prefix + str(unknown[0])!r}; allowed: '
                               f'{sorted(allowed)}')
    missing = sorted(required - set(section))
    if missing:
        raise CameraModelError(f'{where}missing key {prefix + missing[0]!r}')


def _section(d: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = d.get(key, {})
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise CameraModelError(f'{where}key {key!r} must be a mapping, got {value!r}')
    return value


def _number(section: Mapping[str, Any], key: str, where: str, prefix: str = '',
            default: float | None = None) -> float:
    if key not in section:
        if default is None:
            raise CameraModelError(f'{where}missing key {prefix + key!r}')
        return default
    try:
        return _finite(prefix + key, section[key])
    except CameraModelError as error:
        raise CameraModelError(f'{where}bad key {prefix + key!r}: {error}') from None


def _mount_from_dict(d: Mapping[str, Any], default_preset: str, where: str) -> np.ndarray:
    mount = _section(d, 'mount', where)
    _check_keys(mount, {'preset', 'matrix', 'roll_deg', 'pitch_deg', 'yaw_deg'}, set(), where,
                'mount.')
    if 'preset' in mount and 'matrix' in mount:
        raise CameraModelError(f"{where}key 'mount': give either 'preset' or 'matrix', not both")
    angles = [math.radians(_number(mount, key, where, 'mount.', 0.0))
              for key in ('roll_deg', 'pitch_deg', 'yaw_deg')]
    try:
        if 'matrix' in mount:
            base = _check_orthogonal(mount['matrix'])
        else:
            preset = mount.get('preset', default_preset)
            if not isinstance(preset, str) or preset not in MOUNT_PRESETS:
                raise CameraModelError(f'unknown mount preset {preset!r}; expected one of '
                                       f'{sorted(MOUNT_PRESETS)}')
            base = MOUNT_PRESETS[preset]
    except CameraModelError as error:
        raise CameraModelError(f"{where}bad key 'mount': {error}") from None
    return rotation_from_rpy(*angles) @ base


def camera_from_dict(d: Mapping[str, Any], source: str = '') -> CameraModel:
    """Build a camera from a YAML-style dict (format in the module docstring).

    :param d: the parsed YAML.
    :param source: where it came from (a file name) for error messages.
    :returns: a :class:`UnifiedCamera` or :class:`EquirectangularCamera`.
    :raises CameraModelError: naming the source and the bad or missing key.
    """
    where = f'{source}: ' if source else ''
    if not isinstance(d, Mapping):
        raise CameraModelError(
            f'{where}a camera must be a mapping of keys, got {type(d).__name__}')
    model = d.get('model')
    size: dict[str, int] = {}
    for key in ('width', 'height'):
        if key not in d:
            raise CameraModelError(f'{where}missing key {key!r}')
        value = d[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise CameraModelError(
                f'{where}bad key {key!r}: must be a positive integer [px], got {value!r}')
        size[key] = value
    width, height = size['width'], size['height']
    name = str(d.get('name', '') or Path(source).stem)
    try:
        if model == 'unified':
            _check_keys(d, {'model', 'name', 'width', 'height', 'intrinsics', 'distortion',
                            'mask', 'mount'}, {'intrinsics'}, where)
            intrinsics = _section(d, 'intrinsics', where)
            _check_keys(intrinsics, {'fx', 'fy', 'cx', 'cy', 'skew', 'xi'},
                        {'fx', 'fy', 'cx', 'cy', 'xi'}, where, 'intrinsics.')
            distortion = _section(d, 'distortion', where)
            _check_keys(distortion, {'k1', 'k2', 'p1', 'p2'}, set(), where, 'distortion.')
            mask = _section(d, 'mask', where)
            _check_keys(mask, {'center_u', 'center_v', 'inner_radius', 'outer_radius'}, set(),
                        where, 'mask.')
            k = {key: _number(intrinsics, key, where, 'intrinsics.')
                 for key in ('fx', 'fy', 'cx', 'cy', 'xi')}
            k['skew'] = _number(intrinsics, 'skew', where, 'intrinsics.', 0.0)
            for key in ('k1', 'k2', 'p1', 'p2'):
                k[key] = _number(distortion, key, where, 'distortion.', 0.0)
            center = (_number(mask, 'center_u', where, 'mask.', k['cx']),
                      _number(mask, 'center_v', where, 'mask.', k['cy']))
            outer = mask.get('outer_radius')
            return UnifiedCamera(
                width, height, k['fx'], k['fy'], k['cx'], k['cy'], k['xi'], k['skew'], k['k1'],
                k['k2'], k['p1'], k['p2'], center,
                _number(mask, 'inner_radius', where, 'mask.', 0.0),
                None if outer is None else _number(mask, 'outer_radius', where, 'mask.'),
                _mount_from_dict(d, 'mirror_up', where), name)
        if model == 'equirectangular':
            _check_keys(d, {'model', 'name', 'width', 'height', 'min_elevation_deg',
                            'max_elevation_deg', 'mount'},
                        {'min_elevation_deg', 'max_elevation_deg'}, where)
            return EquirectangularCamera(
                width, height, math.radians(_number(d, 'min_elevation_deg', where)),
                math.radians(_number(d, 'max_elevation_deg', where)),
                _mount_from_dict(d, 'identity', where), name)
    except CameraModelError as error:
        message = str(error)
        if where and not message.startswith(where):
            message = where + message
        raise CameraModelError(message) from None
    raise CameraModelError(
        f"{where}bad key 'model': expected 'unified' or 'equirectangular', got {model!r}")


def load_camera(path: str | Path) -> CameraModel:
    """Load a camera YAML (format in the module docstring).

    :param path: the YAML file.
    :returns: the camera model.
    :raises CameraModelError: if the file is missing, not YAML, or holds a bad key (the message
        names the file and the key).
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as error:
        raise CameraModelError(f'{path}: cannot read camera file: {error.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise CameraModelError(f'{path}: not valid YAML: {error}') from None
    return camera_from_dict(data, str(path))


def camera_to_dict(camera: CameraModel) -> dict[str, Any]:
    """Return a YAML-ready dict that :func:`camera_from_dict` turns back into ``camera``."""
    to_dict: Callable[[], dict[str, Any]] | None = getattr(camera, 'to_dict', None)
    if to_dict is None:
        raise CameraModelError(f'{type(camera).__name__} cannot be written as a camera YAML')
    return to_dict()


def save_camera(camera: CameraModel, path: str | Path) -> None:
    """Write ``camera`` as a camera YAML file at ``path`` (overwrites).

    :raises CameraModelError: if the file cannot be written.
    """
    import yaml

    text = '# Camera model for ltmap_ros (format: ltmap_ros/vision/camera.py docstring).\n'
    text += yaml.safe_dump(camera_to_dict(camera), sort_keys=False)
    try:
        Path(path).write_text(text, encoding='utf-8')
    except OSError as error:
        raise CameraModelError(f'{path}: cannot write camera file: {error.strerror}') from None
