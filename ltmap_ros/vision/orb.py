"""ORB landmarks: keypoints found inside the camera's mask, turned into a base_link viewframe.

::

    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=800))
    viewframe = extractor.extract(image)                    # bearings in base_link
    viewframe, keypoints = extractor.extract_with_keypoints(image)
    keypoints.uv                                            # (N, 2) px, row i <-> landmark i
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import cast

import cv2
import numpy as np

from ltmap_ros.core.errors import ConfigError, ImageError
from ltmap_ros.core.viewframe import DESCRIPTOR_BYTES, normalize_bearings, Viewframe
from ltmap_ros.vision.camera import CameraModel, UnifiedCamera

__all__ = ['draw_landmarks', 'Keypoints', 'OrbConfig', 'OrbLandmarkExtractor', 'to_gray']


def _check_int(name: str, value: object, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not low <= value <= high:
        raise ConfigError(f'{name} must be an integer in [{low}, {high}], got {value!r}')


@dataclass(frozen=True)
class OrbConfig:
    """Parameters of the ORB detector and of the landmark selection.

    :param n_features: most keypoints kept per image, in [1, 100000].
    :param fast_threshold: FAST intensity threshold [grey levels], in [1, 255].
    :param scale_factor: pyramid decimation ratio between levels, in (1, 4].
    :param n_levels: number of pyramid levels, in [1, 32].
    :param edge_threshold: image border where no keypoint is taken [px], in [0, 256]; should be
        about ``patch_size``.
    :param patch_size: size of the patch the descriptor samples [px], in [2, 256].
    :param border_margin: the camera mask is eroded by this many pixels before detection [px],
        in [0, 64], so that the ring's own edges (mirror border, camera reflection) give no
        corners.
    :param score_harris: rank keypoints by the Harris score (OpenCV's default) instead of the
        FAST score.
    :param azimuth_sectors: spread the landmarks around the robot: with S > 1 sectors of
        base-frame azimuth, ORB proposes ``candidate_factor * n_features`` keypoints and each
        sector keeps its best ``n_features / S`` (by response; unused quota goes to the best
        of the rest), so one strongly textured object cannot take every landmark; in
        [1, 360], 1 = OpenCV's global ranking.
    :param candidate_factor: how many more candidates than ``n_features`` ORB proposes when
        ``azimuth_sectors > 1``, in [1, 20]. The candidates are still ORB's global best, so a
        faintly textured sector only gets landmarks if the factor is large enough (about 10
        where one side of the view is much richer than the rest).
    """

    n_features: int = 800   # the teach/repeat node parameter orb_n_features
    fast_threshold: int = 20
    scale_factor: float = 1.2
    n_levels: int = 8
    edge_threshold: int = 31
    patch_size: int = 31
    border_margin: int = 4
    score_harris: bool = True
    azimuth_sectors: int = 1
    candidate_factor: int = 4

    def __post_init__(self) -> None:
        _check_int('n_features', self.n_features, 1, 100000)
        _check_int('fast_threshold', self.fast_threshold, 1, 255)
        _check_int('n_levels', self.n_levels, 1, 32)
        _check_int('edge_threshold', self.edge_threshold, 0, 256)
        _check_int('patch_size', self.patch_size, 2, 256)
        _check_int('border_margin', self.border_margin, 0, 64)
        _check_int('azimuth_sectors', self.azimuth_sectors, 1, 360)
        _check_int('candidate_factor', self.candidate_factor, 1, 20)
        if isinstance(self.scale_factor, bool) or not isinstance(
                self.scale_factor, (int, float)) or not (
                math.isfinite(self.scale_factor) and 1.0 < self.scale_factor <= 4.0):
            raise ConfigError(f'scale_factor must be in (1, 4], got {self.scale_factor!r}')
        if not isinstance(self.score_harris, bool):
            raise ConfigError(f'score_harris must be true or false, got {self.score_harris!r}')


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Image-side record of the landmarks of one extraction, row ``i`` = landmark ``i``.

    :param uv: (N, 2) keypoint positions [px] (u column, v row, pixel centres at integers),
        corrected for the sub-pixel shift of OpenCV's pyramid levels.
    :param octave: (N,) pyramid level of each keypoint (0 = full resolution).
    :param size: (N,) diameter of the described patch [px, full resolution].
    :param angle: (N,) keypoint orientation [rad], OpenCV's image convention.
    :param response: (N,) detector score.
    :param bearings_camera: (N, 3) unit bearings in the camera frame.
    """

    uv: np.ndarray
    octave: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    bearings_camera: np.ndarray

    def __len__(self) -> int:
        """Return the number of keypoints N."""
        return int(self.uv.shape[0])


def to_gray(image: np.ndarray, width: int | None = None, height: int | None = None,
            ) -> np.ndarray:
    """Return an 8-bit single-channel view of ``image``.

    :param image: (H, W) uint8, (H, W, 1) uint8, or (H, W, 3) uint8 in OpenCV's BGR order
        (an RGB image gives slightly different grey levels, which ORB does not mind).
    :param width: expected width [px], or None.
    :param height: expected height [px], or None.
    :returns: (H, W) uint8 contiguous array.
    :raises ImageError: for another type, channel count, or an unexpected size.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ImageError(f'images must be uint8, got {image.dtype}')
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ImageError(f'images must be (H, W) or (H, W, 3), got shape {image.shape}')
    if (width is not None and image.shape[1] != width) or \
            (height is not None and image.shape[0] != height):
        raise ImageError(f'image is {image.shape[1]}x{image.shape[0]} px but the camera is '
                         f'{width}x{height} px')
    return np.ascontiguousarray(image)


class OrbLandmarkExtractor:
    """Turn camera images into viewframes of ORB landmarks (bearings in ``base_link``).

    Keypoints are searched only inside the camera's :meth:`valid_mask` (eroded by
    ``config.border_margin``); any whose (sub-pixel, level-corrected) position has no valid
    bearing is dropped as well.

    :param camera: the camera model the images come from.
    :param config: ORB parameters (default :class:`OrbConfig`).
    """

    def __init__(self, camera: CameraModel, config: OrbConfig | None = None) -> None:
        self.camera = camera
        self.config = OrbConfig() if config is None else config
        c = self.config
        candidates = c.n_features * (c.candidate_factor if c.azimuth_sectors > 1 else 1)
        self._orb = cv2.ORB.create(
            nfeatures=candidates, scaleFactor=float(c.scale_factor), nlevels=c.n_levels,
            edgeThreshold=c.edge_threshold, firstLevel=0, WTA_K=2,
            scoreType=cv2.ORB_HARRIS_SCORE if c.score_harris else cv2.ORB_FAST_SCORE,
            patchSize=c.patch_size, fastThreshold=c.fast_threshold)
        mask: np.ndarray = np.ascontiguousarray(camera.valid_mask(), dtype=np.uint8)
        if c.border_margin > 0:
            size = 2 * c.border_margin + 1
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
            # Pixels outside the image count as invalid, so the image border is eroded too.
            mask = cv2.erode(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        mask.setflags(write=False)
        self._mask = mask

    @property
    def detection_mask(self) -> np.ndarray:
        """Return the (H, W) uint8 mask handed to ORB (the eroded camera mask, read-only)."""
        return self._mask

    def extract(self, image: np.ndarray, stamp: float | None = None,
                position: np.ndarray | None = None) -> Viewframe:
        """Return the viewframe of the ORB landmarks of ``image``.

        :param image: (H, W) or (H, W, 3) uint8 image of the camera's size.
        :param stamp: acquisition time [s], stored in the viewframe.
        :param position: (3,) position [m] stored in the viewframe (evaluation only).
        :returns: viewframe with (N, 3) ``base_link`` bearings and (N, 32) uint8 descriptors.
        :raises ImageError: if the image has the wrong type or size.
        """
        return self._extract(image, stamp, position, False)[0]

    def extract_with_keypoints(self, image: np.ndarray, stamp: float | None = None,
                               position: np.ndarray | None = None,
                               ) -> tuple[Viewframe, Keypoints]:
        """Return the viewframe and the image-side record of its keypoints (same order).

        :param image: (H, W) or (H, W, 3) uint8 image of the camera's size.
        :param stamp: acquisition time [s].
        :param position: (3,) position [m] (evaluation only).
        :returns: ``(viewframe, keypoints)``.
        :raises ImageError: if the image has the wrong type or size.
        """
        viewframe, keypoints = self._extract(image, stamp, position, True)
        return viewframe, cast(Keypoints, keypoints)

    def _extract(self, image: np.ndarray, stamp: float | None, position: np.ndarray | None,
                 record: bool) -> tuple[Viewframe, Keypoints | None]:
        """Return the viewframe and, if ``record``, its keypoints (see the public methods)."""
        gray = to_gray(image, self.camera.width, self.camera.height)
        found, descriptors = self._orb.detectAndCompute(gray, self._mask)
        n = len(found)
        if n == 0 or descriptors is None:
            return self._empty(stamp, position)
        # the keypoints' float32 positions, exactly (faster than reading k.pt one by one)
        pt = np.asarray(cv2.KeyPoint.convert(found), dtype=np.float64).reshape(n, 2)
        octave = np.fromiter((k.octave for k in found), dtype=np.int32, count=n) & 0xFF
        uv = self._full_resolution(pt, octave, gray.shape[1], gray.shape[0])
        bearings = self.camera.pixel_to_bearing(uv)
        keep = np.isfinite(bearings).all(axis=1) & self._in_mask(uv)
        if not np.any(keep):
            return self._empty(stamp, position)
        response = np.fromiter((k.response for k in found), dtype=np.float64, count=n)
        base = np.full_like(bearings, np.nan)
        base[keep] = normalize_bearings(bearings[keep]
                                        @ np.asarray(self.camera.base_from_camera).T)
        if self.config.azimuth_sectors > 1:
            keep = self._spread(base, response, keep)
        elif np.count_nonzero(keep) > self.config.n_features:
            # OpenCV's per-level quotas can add up to a few more than asked for
            candidates = np.flatnonzero(keep)
            best = candidates[np.argsort(-response[candidates], kind='stable')]
            keep = np.zeros_like(keep)
            keep[best[:self.config.n_features]] = True
        viewframe = Viewframe(base[keep],
                              np.ascontiguousarray(descriptors[keep], dtype=np.uint8),
                              stamp, position)
        if not record:
            return viewframe, None
        keypoints = Keypoints(
            uv=uv[keep], octave=octave[keep],
            size=np.array([k.size for k in found], dtype=np.float64)[keep],
            angle=np.radians(np.array([k.angle for k in found], dtype=np.float64))[keep],
            response=response[keep], bearings_camera=bearings[keep])
        return viewframe, keypoints

    def _spread(self, base: np.ndarray, response: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """Return the selection of at most n_features candidates spread over azimuth."""
        c = self.config
        candidates = np.flatnonzero(keep)
        azimuth = np.arctan2(base[candidates, 1], base[candidates, 0])
        sector = np.minimum(((azimuth + math.pi) / (2.0 * math.pi) * c.azimuth_sectors)
                            .astype(np.intp), c.azimuth_sectors - 1)
        order = np.lexsort((-response[candidates], sector))  # by sector, best first
        rank = np.empty(len(order), dtype=np.intp)
        sorted_sector = sector[order]
        starts = np.searchsorted(sorted_sector, sorted_sector, side='left')
        rank[order] = np.arange(len(order)) - starts
        quota = c.n_features // c.azimuth_sectors
        chosen = rank < quota
        spare = c.n_features - int(chosen.sum())
        if spare > 0:
            rest = np.flatnonzero(~chosen)
            rest = rest[np.argsort(-response[candidates[rest]], kind='stable')[:spare]]
            chosen[rest] = True
        selection = np.zeros_like(keep)
        selection[candidates[chosen]] = True
        return selection

    def _full_resolution(self, pt: np.ndarray, octave: np.ndarray, width: int,
                         height: int) -> np.ndarray:
        """Return the full-resolution pixel positions of OpenCV's ORB keypoints.

        OpenCV reports a level-k keypoint at (its level pixel) * s^k, s = scale_factor, but
        level k is the image resized to ``round(width / s^k)`` columns (and likewise rows), and
        resizing maps the level pixel centre ``i`` to ``(i + 0.5) * width / width_k - 0.5``.
        Without this correction keypoints of the upper levels sit up to about a pixel off
        (towards the top left); with it, the keypoints of an image rotated by 180 deg land
        exactly on those of the original.
        """
        scale = np.power(np.float32(self.config.scale_factor),
                         octave.astype(np.float32)).astype(np.float32)
        size = np.stack([np.rint(np.float32(width) / scale), np.rint(np.float32(height) / scale)],
                        axis=1).astype(np.float64)
        level_pt = pt / scale.astype(np.float64)[:, None]
        return (level_pt + 0.5) * (np.array([width, height], dtype=np.float64) / size) - 0.5

    def _in_mask(self, uv: np.ndarray) -> np.ndarray:
        height, width = self._mask.shape
        cols = np.rint(uv[:, 0]).astype(np.intp)
        rows = np.rint(uv[:, 1]).astype(np.intp)
        inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
        result = np.zeros(uv.shape[0], dtype=bool)
        result[inside] = self.camera.valid_mask()[rows[inside], cols[inside]] > 0
        return result

    @staticmethod
    def _empty(stamp: float | None, position: np.ndarray | None) -> tuple[Viewframe, Keypoints]:
        empty = np.zeros(0)
        return (Viewframe(np.zeros((0, 3)), np.zeros((0, DESCRIPTOR_BYTES), dtype=np.uint8),
                          stamp, position),
                Keypoints(np.zeros((0, 2)), np.zeros(0, dtype=np.int32), empty, empty.copy(),
                          empty.copy(), np.zeros((0, 3))))


def draw_landmarks(image: np.ndarray, keypoints: Keypoints, camera: CameraModel | None = None,
                   ) -> np.ndarray:
    """Return a BGR picture of ``image`` with its keypoints (and the camera's ring) drawn.

    :param image: (H, W) or (H, W, 3) uint8.
    :param keypoints: from :meth:`OrbLandmarkExtractor.extract_with_keypoints`.
    :param camera: when given and it has a mirror ring, the ring is drawn in blue.
    :returns: (H, W, 3) uint8 BGR image.
    """
    gray = to_gray(image)
    picture = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if isinstance(camera, UnifiedCamera):  # the camera with a mirror ring
        centre = camera.center
        shift = 4  # draw with sub-pixel precision
        c = (int(round(centre[0] * 16)), int(round(centre[1] * 16)))
        for radius in (camera.inner_radius, camera.outer_radius):
            if radius:
                cv2.circle(picture, c, int(round(radius * 16)), (255, 128, 0), 1, cv2.LINE_AA,
                           shift)
    for (u, v), size in zip(keypoints.uv, keypoints.size):
        cv2.circle(picture, (int(round(u * 16)), int(round(v * 16))),
                   int(round(max(size / 2.0, 2.0) * 16)), (0, 255, 0), 1, cv2.LINE_AA, 4)
    return picture
