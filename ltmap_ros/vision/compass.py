"""Visual compass: the yaw of the current view relative to a reference, from ORB matches.

Sign convention (REP-103): ``yaw`` is how far the robot has turned, counter-clockwise seen from
above, between the reference and the current view; ``reference ~= Rz(yaw) @ current`` for the
bearings of the same landmarks. ``current.rotated(result.matrix)`` aligns the current view with
the reference. With the ``mirror_up`` catadioptric mount, an image turned counter-clockwise on
the screen by ``a`` (``cv2.getRotationMatrix2D(centre, a_deg, 1)``) about the principal point is
the view after a yaw of ``+a``.

::

    compass = VisualCompass(CompassConfig(max_hamming=64))
    result = compass.estimate(reference_viewframe, current_viewframe)
    result.yaw, result.valid, result.inliers
    result = compass.estimate_images(extractor, reference_image, current_image)
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Protocol

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.core.homing import estimate_rotation, RotationConfig
from ltmap_ros.core.matching import match_viewframes, Matches
from ltmap_ros.core.viewframe import Viewframe

__all__ = ['CompassConfig', 'CompassResult', 'LandmarkExtractor', 'VisualCompass']


class LandmarkExtractor(Protocol):
    """What :meth:`VisualCompass.estimate_images` needs: ``OrbLandmarkExtractor`` has it."""

    def extract(self, image: np.ndarray) -> Viewframe:
        """Return the landmarks of ``image`` as a viewframe."""
        ...


@dataclass(frozen=True)
class CompassConfig:
    """Parameters of the visual compass.

    :param max_hamming: largest Hamming distance of a descriptor match [bits], in [0, 256].
    :param min_inliers: fewest inlier matches for a trusted estimate, >= 1.
    :param min_inlier_ratio: smallest fraction of the matches that must be inliers for a
        trusted estimate, in [0, 1].
    :param max_elevation_change: matches whose bearings differ in elevation by more than this
        are dropped before the yaw is estimated [rad], in (0, pi]; a pure yaw keeps every
        elevation, so this removes look-alikes cheaply (``pi`` disables it).
    :param planar: estimate a yaw only (ground robots); False for a full 3D rotation.
    :param rotation: parameters of :func:`ltmap_ros.core.homing.estimate_rotation`; the
        default uses a 3 deg inlier angle, which suits ORB bearings from a calibrated camera.
    """

    max_hamming: int = 64
    min_inliers: int = 8
    min_inlier_ratio: float = 0.2
    max_elevation_change: float = math.radians(5.0)
    planar: bool = True
    rotation: RotationConfig = field(
        default_factory=lambda: RotationConfig(inlier_angle=math.radians(3.0), iterations=400))

    def __post_init__(self) -> None:
        if isinstance(self.max_hamming, bool) or not isinstance(self.max_hamming, int) \
                or not 0 <= self.max_hamming <= 256:
            raise ConfigError(
                f'max_hamming must be an integer in [0, 256] bits, got {self.max_hamming!r}')
        if isinstance(self.min_inliers, bool) or not isinstance(self.min_inliers, int) \
                or self.min_inliers < 1:
            raise ConfigError(f'min_inliers must be an integer >= 1, got {self.min_inliers!r}')
        if not (isinstance(self.min_inlier_ratio, (int, float))
                and 0.0 <= self.min_inlier_ratio <= 1.0):
            raise ConfigError(
                f'min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio!r}')
        if not (isinstance(self.max_elevation_change, (int, float))
                and 0.0 < self.max_elevation_change <= math.pi):
            raise ConfigError('max_elevation_change must be in (0, pi] rad, got '
                              f'{self.max_elevation_change!r}')
        if not isinstance(self.planar, bool):
            raise ConfigError(f'planar must be true or false, got {self.planar!r}')
        if not isinstance(self.rotation, RotationConfig):
            raise ConfigError(f'rotation must be a RotationConfig, got {self.rotation!r}')


@dataclass(frozen=True, eq=False)
class CompassResult:
    """Outcome of one compass estimate.

    :param yaw: heading change from the reference to the current view [rad] in (-pi, pi],
        counter-clockwise positive (0 when not valid).
    :param matrix: (3, 3) rotation with ``reference ~= matrix @ current``.
    :param matches: descriptor matches used (after the elevation gate).
    :param inliers: matches consistent with the rotation.
    :param residual: RMS angle of the inliers after the rotation [rad].
    :param valid: enough inliers (``config.min_inliers``, ``config.min_inlier_ratio``) and a
        determined rotation.
    :param pairs: the matches as indices (``query`` = current, ``reference``), for pictures.
    :param inlier_mask: (matches,) bool, which of ``pairs`` are inliers.
    """

    yaw: float
    matrix: np.ndarray
    matches: int
    inliers: int
    residual: float
    valid: bool
    pairs: Matches
    inlier_mask: np.ndarray


class VisualCompass:
    """Estimate the yaw between two views from matched landmark bearings.

    :param config: parameters (default :class:`CompassConfig`).
    """

    def __init__(self, config: CompassConfig | None = None) -> None:
        self.config = CompassConfig() if config is None else config

    def estimate(self, reference: Viewframe, current: Viewframe) -> CompassResult:
        """Return the rotation of ``current`` relative to ``reference``.

        :param reference: viewframe of the reference view (base_link or map frame).
        :param current: viewframe of the current view, in its own base_link.
        :returns: the estimate; ``valid`` says whether to trust it.
        """
        c = self.config
        pairs = match_viewframes(current, reference, c.max_hamming)
        ref = reference.bearings[pairs.reference]
        cur = current.bearings[pairs.query]
        if c.planar and len(pairs):
            change = np.abs(np.arcsin(np.clip(ref[:, 2], -1, 1))
                            - np.arcsin(np.clip(cur[:, 2], -1, 1)))
            keep = change <= c.max_elevation_change
            pairs = Matches(pairs.query[keep], pairs.reference[keep], pairs.distance[keep])
            ref, cur = ref[keep], cur[keep]
        estimate = estimate_rotation(ref, cur, planar=c.planar, config=c.rotation)
        inliers = int(np.count_nonzero(estimate.inliers))
        valid = bool(estimate.valid and inliers >= c.min_inliers
                     and inliers >= c.min_inlier_ratio * max(len(pairs), 1))
        return CompassResult(
            yaw=float(estimate.yaw) if estimate.valid else 0.0,
            matrix=np.asarray(estimate.matrix, dtype=np.float64), matches=len(pairs),
            inliers=inliers, residual=float(estimate.residual), valid=valid, pairs=pairs,
            inlier_mask=np.asarray(estimate.inliers, dtype=bool))

    def estimate_images(self, extractor: LandmarkExtractor, reference_image: np.ndarray,
                        current_image: np.ndarray) -> CompassResult:
        """Extract ORB landmarks from both images and return :meth:`estimate` of them.

        :param extractor: an :class:`ltmap_ros.vision.orb.OrbLandmarkExtractor` (anything
            with ``extract(image) -> Viewframe``).
        :param reference_image: (H, W) or (H, W, 3) uint8.
        :param current_image: (H, W) or (H, W, 3) uint8.
        """
        return self.estimate(extractor.extract(reference_image),
                             extractor.extract(current_image))
