"""Teaching a route: images (+ compass) -> aligned ORB viewframes -> the LT-Map.

:class:`TeachSession` is the one code path behind ``ltmap teach BAG`` and the ``teach`` ROS node,
so a bag taught offline and the same bag replayed into the node give the same map.

Parameters (single source of truth): :class:`TeachParameters` is the parameter table of the
``teach`` node and of ``config/teach.yaml``; its field names ARE the ROS parameter names, and
each field's metadata holds its description, unit and range (see :mod:`ltmap_ros.params`).
:class:`CameraInputParameters` holds the parameters the teach and repeat nodes share (image
input, camera, ORB, compass). The tuning classes the session uses (:class:`TeachConfig`,
``OrbConfig``, ``TreeConfig``, ``RotationConfig``) are built from it by
:meth:`TeachParameters.teach_config` and friends.

Compass (how a view is rotated into the map frame before it is compared or stored):

- ``odometry`` / ``imu``: the caller passes the robot's yaw [rad] in the odometry (or IMU)
  frame; ``map_from_base = Rz(yaw)``. The map frame is that frame.
- ``visual``: the yaw is estimated from ORB matches against a reference already in the map
  frame (teach: the last acquired viewframe; repeat: the target viewframe, else the tree's
  upper nodes) by :class:`ltmap_ros.vision.compass.VisualCompass` (the robust planar rotation
  estimate of :func:`ltmap_ros.core.homing.estimate_rotation`). The map frame is the base
  frame of the first viewframe.
- ``none``: the views are assumed aligned (``map_from_base = I``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ltmap_ros.core.angles import wrap_angle, yaw_rotation
from ltmap_ros.core.errors import ConfigError, LtmapError
from ltmap_ros.core.matching import LandmarkIndex, match_indexed
from ltmap_ros.core.tree import BUDGET_STRATEGIES, LandmarkTree
from ltmap_ros.core.viewframe import check_descriptor_bits, Viewframe
from ltmap_ros.params import parameter, RELIABILITIES, validate_fields, with_runtime

COMPASS_MODES = ('odometry', 'imu', 'visual', 'none')


@dataclass(frozen=True)
class CameraInputParameters:
    """Parameters shared by the teach and repeat nodes: image input, camera, ORB, compass."""

    image_topic: str = parameter(
        '/camera/image_raw', 'Topic of the omnidirectional camera images '
        '(sensor_msgs/Image mono8/bgr8/rgb8, or sensor_msgs/CompressedImage if compressed).',
        runtime='never')
    compressed: bool = parameter(
        False, 'Subscribe to sensor_msgs/CompressedImage instead of sensor_msgs/Image.',
        runtime='never')
    image_reliability: str = parameter(
        'best_effort', 'QoS reliability of the image subscription: best_effort for a live '
        'camera, reliable when no frame may be dropped (replaying a bag to teach a map).',
        choices=RELIABILITIES, runtime='never')
    compass: str = parameter(
        'odometry', 'How views are rotated into the map frame: odometry (yaw of odom_topic), '
        'imu (orientation of imu_topic), visual (ORB rotation estimate against the map), '
        'none (assume aligned).', choices=COMPASS_MODES, runtime='never')
    odom_topic: str = parameter(
        '/odom', 'nav_msgs/Odometry topic whose orientation yaw is the compass '
        '(compass: odometry).', runtime='never')
    imu_topic: str = parameter(
        '/imu', 'sensor_msgs/Imu topic whose orientation yaw is the compass (compass: imu).',
        runtime='never')
    stamp_jump_s: float = parameter(
        2.0, 'Largest step between two stamps of one input (images; compass messages) that '
        'is not a jump. A compass stamp that repeats, goes back or jumps further is counted '
        '(~/state stamp_faults, /diagnostics) and held until the next message confirms it; '
        'a confirmed step back resets the image/compass pairing.', unit='s', low=0.001,
        high=1e6, runtime='never')
    clock_offset_s: float = parameter(
        300.0, 'Largest distance of an image stamp from the newest compass stamp that is not '
        'another clock; an image farther away is counted (clock_mismatch) and paired with no '
        'compass reading. Above the lag of the compass queue behind the images (a bag '
        'replayed fast into teach).', unit='s', low=0.001, high=1e9, runtime='never')
    camera_yaml: str = parameter(
        '', 'Camera model YAML (see config/camera_catadioptric.yaml). Empty: the camera.yaml '
        "beside the bag (ltmap teach), else the package's config/camera_catadioptric.yaml.",
        runtime='never')
    orb_n_features: int = parameter(
        800, 'Largest number of ORB landmarks extracted per image.', low=1, high=100000,
        runtime='restart')
    orb_fast_threshold: int = parameter(
        20, 'FAST corner threshold of the ORB detector.', unit='grey levels', low=1, high=255,
        runtime='restart')
    orb_scale_factor: float = parameter(
        1.2, 'Scale factor between ORB pyramid levels.', low=1.01, high=4.0, runtime='restart')
    orb_n_levels: int = parameter(8, 'Number of ORB pyramid levels.', low=1, high=32,
                                  runtime='restart')
    orb_edge_threshold: int = parameter(
        31, 'ORB border (no features closer to the image edge).', unit='px', low=0, high=256,
        runtime='restart')
    orb_patch_size: int = parameter(
        31, 'ORB descriptor patch size.', unit='px', low=2, high=256, runtime='restart')
    orb_border_margin: int = parameter(
        4, "The camera mask is eroded by this much before detection, so the mirror ring's "
        'own edges give no corners.', unit='px', low=0, high=64, runtime='restart')
    orb_score_harris: bool = parameter(
        True, 'Rank ORB keypoints by the Harris score (else the FAST score).', runtime='restart')
    compass_max_hamming: int = parameter(
        60, 'Largest descriptor distance of a match used by the visual compass.',
        unit='bits', low=0, high=256, runtime='restart')
    compass_min_matches: int = parameter(
        8, 'Fewest matches the visual compass needs; with fewer the last yaw is kept.',
        low=2, high=10000, runtime='restart')
    compass_inlier_angle_deg: float = parameter(
        1.0, 'Visual compass: a match is an inlier if its bearings agree within this angle '
        'after rotation.', unit='deg', low=0.01, high=90.0, runtime='restart')
    compass_iterations: int = parameter(
        200, 'Visual compass: robust (RANSAC) iterations.', low=1, high=100000, runtime='restart')
    compass_seed: int = parameter(
        0, 'Visual compass: seed of its random sampling (results are reproducible).',
        low=0, high=2 ** 31 - 1, runtime='restart')

    def __post_init__(self) -> None:
        validate_fields(self)

    def orb_config(self) -> Any:
        """Return the ``ltmap_ros.vision.orb.OrbConfig`` these parameters describe."""
        from ltmap_ros.vision.orb import OrbConfig

        return OrbConfig(n_features=self.orb_n_features, fast_threshold=self.orb_fast_threshold,
                         scale_factor=self.orb_scale_factor, n_levels=self.orb_n_levels,
                         edge_threshold=self.orb_edge_threshold, patch_size=self.orb_patch_size,
                         border_margin=self.orb_border_margin,
                         score_harris=self.orb_score_harris)

    def compass_config(self) -> CompassConfig:
        """Return the :class:`CompassConfig` these parameters describe."""
        return CompassConfig(mode=self.compass, max_hamming=self.compass_max_hamming,
                             min_matches=self.compass_min_matches,
                             inlier_angle=math.radians(self.compass_inlier_angle_deg),
                             iterations=self.compass_iterations, seed=self.compass_seed)

    def resolve_camera_yaml(self, beside: str | Path | None = None) -> Path:
        """Return the camera YAML to load (see the ``camera_yaml`` parameter).

        :param beside: a bag folder (or file) whose ``camera.yaml`` is used when
            ``camera_yaml`` is empty.
        :raises ConfigError: if no camera YAML can be found.
        """
        if self.camera_yaml:
            return Path(self.camera_yaml)
        if beside is not None:
            folder = Path(beside)
            folder = folder if folder.is_dir() else folder.parent
            if (folder / 'camera.yaml').is_file():
                return folder / 'camera.yaml'
        from ltmap_ros.param_files import default_camera_yaml

        return default_camera_yaml()

    def make_extractor(self, beside: str | Path | None = None) -> Any:
        """Return the ``OrbLandmarkExtractor`` for this camera and these ORB parameters."""
        from ltmap_ros.vision.camera import load_camera
        from ltmap_ros.vision.orb import OrbLandmarkExtractor

        return OrbLandmarkExtractor(load_camera(self.resolve_camera_yaml(beside)),
                                    self.orb_config())


@dataclass(frozen=True)
class CompassConfig:
    """How views are rotated into the map frame (see the module docstring).

    :param mode: ``odometry``, ``imu``, ``visual`` or ``none``.
    :param max_hamming: visual: largest descriptor distance of a match [bits].
    :param min_matches: visual: fewest matches for an estimate (else the last yaw is kept).
    :param inlier_angle: visual: inlier gate of the rotation estimate [rad].
    :param iterations: visual: robust iterations.
    :param seed: visual: seed of the robust sampling.
    """

    mode: str = 'odometry'
    max_hamming: int = 60
    min_matches: int = 8
    inlier_angle: float = math.radians(1.0)
    iterations: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in COMPASS_MODES:
            raise ConfigError(f'compass mode is {self.mode!r}; allowed: {"|".join(COMPASS_MODES)}')
        if not 0 <= self.max_hamming <= 256:
            raise ConfigError(f'compass max_hamming is {self.max_hamming}; allowed [0, 256] bits')
        if self.min_matches < 2:
            raise ConfigError(f'compass min_matches is {self.min_matches}; allowed >= 2')
        if not 0.0 < self.inlier_angle <= math.pi / 2:
            raise ConfigError(f'compass inlier_angle is {self.inlier_angle}; allowed '
                              '(0, pi/2] rad')
        if self.iterations < 1:
            raise ConfigError(f'compass iterations is {self.iterations}; allowed >= 1')


class Compass:
    """Rotates base_link views into the map frame with the configured compass.

    :param config: the compass settings.
    """

    def __init__(self, config: CompassConfig) -> None:
        self.config = config
        self._yaw = 0.0          # last yaw used [rad], map_from_base
        self._offset = 0.0       # odometry/imu: map_from_odom yaw [rad] (see correct)
        self._estimator: Any = None   # the visual compass, made on first use

    @property
    def yaw(self) -> float:
        """Return the last yaw used [rad] (map_from_base = Rz(yaw))."""
        return self._yaw

    @property
    def offset(self) -> float:
        """Return the yaw [rad] added to odometry/IMU yaws (map_from_odom; 0 until corrected)."""
        return self._offset

    def reset(self, yaw: float = 0.0) -> None:
        """Forget the visual compass's state and any correction; start from ``yaw`` [rad]."""
        self._yaw = float(yaw)
        self._offset = 0.0

    def correct(self, delta: float) -> None:
        """Turn the map frame of the following views by ``delta`` [rad] (counter-clockwise).

        The navigator found the views, as this compass aligned them, turned against the map
        (:attr:`ltmap_ros.core.navigator.NavigationStep.heading_correction`): the odometry
        (IMU) frame is not the teach run's. Odometry/IMU: ``delta`` is added to every yaw from
        now on (:attr:`offset`); visual: to the last yaw, which the next estimate (against the
        target viewframe, in the map frame) replaces anyway.
        """
        self._yaw = float(wrap_angle(self._yaw + float(delta)))
        if self.config.mode != 'visual':
            self._offset = float(wrap_angle(self._offset + float(delta)))

    def needs_yaw(self) -> bool:
        """Return True if :meth:`align` needs a yaw from odometry or an IMU."""
        return self.config.mode in ('odometry', 'imu')

    def align(self, view: Viewframe, yaw: float | None,
              references: list[Viewframe] | None = None) -> tuple[Viewframe, float, bool]:
        """Return ``view`` rotated into the map frame, the yaw used [rad] and whether it is new.

        :param view: landmarks in base_link.
        :param yaw: odometry/IMU yaw [rad] (needed for those modes, ignored otherwise).
        :param references: visual mode: viewframes already in the map frame to estimate the
            rotation against, best first; the first that gives ``min_matches`` inlier matches
            is used. None or empty (e.g. the first frame): the last yaw is kept.
        :returns: (aligned view, yaw [rad], True if the yaw was measured this frame).
        :raises LtmapError: if the mode needs a yaw and none is given.
        """
        mode = self.config.mode
        fresh = False
        if mode in ('odometry', 'imu'):
            if yaw is None or not math.isfinite(yaw):
                raise LtmapError(f'compass {mode!r} needs a yaw for every image; none was given '
                                 f'(is the {mode} topic published?)')
            self._yaw = float(yaw) if self._offset == 0.0 else \
                float(wrap_angle(float(yaw) + self._offset))
            fresh = True
        elif mode == 'visual':
            estimate = self._visual_yaw(view, references or [])
            if estimate is not None:
                self._yaw, fresh = estimate, True
        else:
            self._yaw, fresh = self._offset, True
        if self._yaw == 0.0:
            return view, 0.0, fresh
        return view.rotated(yaw_rotation(self._yaw)), self._yaw, fresh

    def _visual_yaw(self, view: Viewframe, references: list[Viewframe]) -> float | None:
        """Return the map_from_base yaw [rad] from the visual compass, or None.

        The yaw comes from the first reference that gives a trusted estimate of
        :class:`ltmap_ros.vision.compass.VisualCompass`.
        """
        if len(view) < self.config.min_matches:
            return None
        compass = self._visual_compass()
        for reference in references:
            if len(reference) < self.config.min_matches:
                continue
            result = compass.estimate(reference, view)
            if result.valid:
                return float(wrap_angle(float(result.yaw)))
        return None

    def _visual_compass(self) -> Any:
        if self._estimator is None:
            from ltmap_ros.core.homing import RotationConfig
            from ltmap_ros.vision.compass import CompassConfig as VisualCompassConfig
            from ltmap_ros.vision.compass import VisualCompass

            rotation = RotationConfig(inlier_angle=self.config.inlier_angle,
                                      iterations=self.config.iterations, seed=self.config.seed)
            self._estimator = VisualCompass(VisualCompassConfig(
                max_hamming=self.config.max_hamming, min_inliers=self.config.min_matches,
                rotation=rotation))
        return self._estimator


@dataclass(frozen=True)
class TeachConfig:
    """When the teach session acquires a viewframe.

    A frame is acquired when it is the first, when its similarity to the last acquired
    viewframe (Pseudo-Huber cost over matched bearings, :func:`ltmap_ros.core.homing.similarity`)
    exceeds ``acquire_threshold``, when fewer than ``min_matches`` landmarks match it, or when
    fewer than ``min_match_fraction`` of the last acquired viewframe's landmarks match (the view
    has changed too much to home on), and as the last frame on :meth:`TeachSession.finish`.

    :param acquire_threshold: similarity above which a new viewframe is acquired [unitless,
        same scale as the navigator's arrival threshold].
    :param huber_b: Pseudo-Huber width b of the similarity [unitless, chord length].
    :param max_hamming: largest descriptor distance of a match [bits].
    :param max_angle: angular gate of a match between the current and the last acquired
        view [rad]: wide enough for the bearing change between two viewframes.
    :param min_matches: fewer matches than this -> acquire.
    :param min_match_fraction: fewer than this fraction of the last viewframe's landmarks
        matched -> acquire, in [0, 1].
    :param max_entries: entry budget kept after every insert with ``fit_budget`` (0: none).
    :param budget_strategy: how the budget is kept: ``'viewframes'`` (forget whole viewframes
        evenly along the route), ``'levels'`` (cut the deepest tree levels, the paper) or
        ``'landmarks'`` (forget landmarks of every leaf).
    :param track_max_angle: landmark tracking through every frame: largest bearing change
        [rad] of the same landmark between two consecutive frames (0: no tracking). A
        tracked landmark keeps the descriptor of its first sighting, so the tree sees one
        identity while its bearing drifts (the paper: a landmark's id "can most simply be its
        descriptor").
    :param track_max_hamming: largest descriptor distance [bits] between two consecutive
        sightings of a tracked landmark.
    :param track_max_gap: a track missed in up to this many consecutive frames goes on when
        its landmark is seen again (0: a track ends at its first miss; see
        :class:`~ltmap_ros.vision.tracking.LandmarkTracker`).
    :param min_track_frames: landmarks seen in fewer frames than this (counted over the whole
        track, up to ``min_track_frames - 1`` frames after the one taught) are not stored:
        they are not repeatable. 1 keeps all. Frames are decided that many frames late
        (:meth:`TeachSession.finish` decides the last ones).
    :param steady_track_angle: a landmark whose bearing has moved less than this [rad] since
        its track began (little parallax: far, or seen too briefly to tell) is stored only if
        its track is at least ``min_steady_track_frames`` long; 0: off. A far landmark whose
        track broke (ORB re-detects a landmark in the next frame about two times in three)
        comes back as a new identity in a later viewframe and is stored in that leaf again.
    :param min_steady_track_frames: frames a steady track (above) must have been seen in,
        counted as ``min_track_frames`` is (up to ``min_track_frames - 1`` frames after the
        one taught, so a far landmark is stored once its track is established), or in every
        frame since the route began (the landmarks in view at its start, the goal of a
        repeat home, are kept).
    :param min_track_keeps_ends: the route's first viewframe and its final one (acquired by
        :meth:`TeachSession.finish`) keep every tracked landmark, however short its track:
        they are the goals of a repeat (home and forward), where a view of only long-tracked
        (mostly far) landmarks changes too little with the position to stop on. Default
        False: ``min_track_frames`` applies to every viewframe.
    :param descriptor_bits: bits of each landmark descriptor the *saved* map keeps: 256
        (whole), 128 or 64 (their first bits; :meth:`LandmarkTree.shortened`). The session's
        tree keeps whole descriptors; :meth:`TeachSession.save` writes the shortened copy.
    """

    acquire_threshold: float = 0.004
    huber_b: float = 0.1
    max_hamming: int = 50
    max_angle: float = math.radians(20.0)
    min_matches: int = 20
    min_match_fraction: float = 0.3
    max_entries: int = 0
    budget_strategy: str = 'mixed'
    track_max_angle: float = 0.0
    track_max_hamming: int = 50
    track_max_gap: int = 0
    min_track_frames: int = 1
    min_track_keeps_ends: bool = False
    descriptor_bits: int = 256
    steady_track_angle: float = 0.0
    min_steady_track_frames: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.track_max_angle) and 0.0 <= self.track_max_angle <= math.pi):
            raise ConfigError(f'track_max_angle is {self.track_max_angle}; allowed [0, pi] rad')
        if not 0 <= self.track_max_hamming <= 256:
            raise ConfigError(f'track_max_hamming is {self.track_max_hamming}; allowed '
                              '[0, 256] bits')
        if self.track_max_gap < 0:
            raise ConfigError(f'track_max_gap is {self.track_max_gap}; allowed >= 0 frames')
        if self.min_track_frames < 1:
            raise ConfigError(f'min_track_frames is {self.min_track_frames}; allowed >= 1')
        if self.min_track_frames > 1 and self.track_max_angle <= 0.0:
            raise ConfigError('min_track_frames > 1 needs tracking (track_max_angle > 0)')
        if not (math.isfinite(self.steady_track_angle) and
                0.0 <= self.steady_track_angle <= math.pi):
            raise ConfigError(f'steady_track_angle is {self.steady_track_angle}; allowed '
                              '[0, pi] rad (0: off)')
        if self.min_steady_track_frames < 1:
            raise ConfigError(f'min_steady_track_frames is {self.min_steady_track_frames}; '
                              'allowed >= 1')
        if self.steady_track_angle > 0.0 and self.track_max_angle <= 0.0:
            raise ConfigError('steady_track_angle > 0 needs tracking (track_max_angle > 0)')
        if not (math.isfinite(self.acquire_threshold) and self.acquire_threshold > 0.0):
            raise ConfigError(f'acquire_threshold is {self.acquire_threshold}; allowed > 0')
        if not (math.isfinite(self.huber_b) and self.huber_b > 0.0):
            raise ConfigError(f'huber_b is {self.huber_b}; allowed > 0')
        if not 0 <= self.max_hamming <= 256:
            raise ConfigError(f'max_hamming is {self.max_hamming}; allowed [0, 256] bits')
        if not 0.0 < self.max_angle <= math.pi:
            raise ConfigError(f'max_angle is {self.max_angle}; allowed (0, pi] rad')
        if self.min_matches < 0:
            raise ConfigError(f'min_matches is {self.min_matches}; allowed >= 0')
        if not 0.0 <= self.min_match_fraction <= 1.0:
            raise ConfigError(f'min_match_fraction is {self.min_match_fraction}; allowed [0, 1]')
        if self.max_entries < 0:
            raise ConfigError(f'max_entries is {self.max_entries}; allowed >= 0 (0: no budget)')
        if self.budget_strategy not in BUDGET_STRATEGIES:
            raise ConfigError(f'budget_strategy is {self.budget_strategy!r}; allowed '
                              f'{", ".join(BUDGET_STRATEGIES)}')
        check_descriptor_bits(self.descriptor_bits)


@dataclass(frozen=True)
class TeachParameters(CameraInputParameters):
    """Every parameter of the ``teach`` node (and of ``ltmap teach --params``)."""

    # the visual compass keeps state (its yaw) built with its settings: fixed while teaching
    compass_max_hamming: int = with_runtime(CameraInputParameters, 'compass_max_hamming',
                                            'never')
    compass_min_matches: int = with_runtime(CameraInputParameters, 'compass_min_matches',
                                            'never')
    compass_inlier_angle_deg: float = with_runtime(CameraInputParameters,
                                                   'compass_inlier_angle_deg', 'never')
    compass_iterations: int = with_runtime(CameraInputParameters, 'compass_iterations', 'never')
    compass_seed: int = with_runtime(CameraInputParameters, 'compass_seed', 'never')

    map_path: str = parameter(
        'route.ltmap', 'Where the map is saved (~/save_map, and on shutdown).')
    map_frame: str = parameter(
        'odom', 'Frame of the viewframe markers (~/viewframes): the frame the compass yaw '
        'and the stored positions are in.')
    prune_level: int = parameter(
        0, 'Keep only tree levels <= this (root is 0); set at run time it prunes at once. '
        '0: no pruning.', low=0, high=1000)
    max_entries: int = parameter(
        0, 'Landmark entry budget kept while teaching (after each insert the map is cut by '
        'budget_strategy until it fits). 0: no budget.', unit='entries', low=0,
        high=2 ** 31 - 1)
    budget_strategy: str = parameter(
        'mixed', 'How max_entries is kept: mixed (forget whole viewframes evenly along the '
        'route until 1.5 times the budget, then landmarks of every leaf), viewframes (forget '
        'whole viewframes evenly, keeping the first and last; kept ones stay intact), levels '
        '(cut the deepest tree levels, the paper; loses whole stretches of a route whose tree '
        'is a deep chain) or landmarks (keep every viewframe, forget landmarks of the '
        'leaves).', choices=BUDGET_STRATEGIES)
    tree_max_hamming: int = parameter(
        50, 'Tree: largest descriptor distance of the same landmark in two viewframes.',
        unit='bits', low=0, high=256, runtime='never')
    tree_max_angle_deg: float = parameter(
        2.0, "Tree: largest bearing change of the same landmark ('same element' gate: "
        'landmarks that move less are shared by consecutive viewframes).', unit='deg',
        low=0.01, high=180.0, runtime='never')
    tree_min_shared_view_fraction: float = parameter(
        0.0, "Tree: a latest child sharing fewer landmarks than this fraction of the view's "
        'remaining ones counts as sharing nothing (a new sibling, keeps the tree wide). 0: '
        'the paper (one shared landmark splits the child).', low=0.0, high=1.0, runtime='never')
    tree_push_down_fraction: float = parameter(
        1.0, 'Tree: a latest inner child of which at least this fraction is shared is not '
        'split; its unshared landmarks move down into its children and the view goes on '
        'into it. 1: the paper (only a contained child is descended into).', low=0.01,
        high=1.0, runtime='never')
    tree_prune_keeps_ends: bool = parameter(
        False, 'Tree: pruning by level (prune_level, budget_strategy: levels) keeps the whole '
        'first and last viewframe (start and goal). Stored in the map, so repeat honours it '
        'too. False: the paper.', runtime='never')
    tree_prune_max_gap_m: float = parameter(
        0.0, 'Tree: pruning by level (prune_level, budget_strategy: levels) keeps the route '
        'continuous: where kept viewframes would lie more than this far apart along the '
        'route, the cut goes deeper there (needs positions on the viewframes). Stored in the '
        'map, so repeat honours it too. 0: off, the paper.', unit='m', low=0.0, high=1000.0,
        runtime='never')
    tree_prune_min_landmarks: int = parameter(
        0, 'Tree: pruning by level keeps every kept viewframe strong enough to follow: one '
        'holding fewer landmarks than this keeps deeper nodes of its own path. Stored in the '
        'map, so repeat honours it too. 0: off, the paper.', low=0, high=2 ** 31 - 1,
        runtime='never')
    tree_identity_max_angle_deg: float = parameter(
        0.0, 'Tree: a second bearing gate for landmarks with (nearly) identical descriptors: '
        'a tracked landmark keeps its first descriptor, so it stays one element of the tree '
        'while its bearing drifts up to this far (used when larger than tree_max_angle_deg). '
        '0: off, the paper.', unit='deg', low=0.0, high=180.0, runtime='never')
    tree_identity_max_hamming: int = parameter(
        0, 'Tree: largest descriptor distance of the identity gate (0: identical '
        'descriptors, what tracking gives). At most tree_max_hamming.', unit='bits', low=0,
        high=256, runtime='never')
    track_max_angle_deg: float = parameter(
        0.0, 'Track landmarks through every frame: largest bearing change of one landmark '
        'between consecutive frames (a tracked landmark keeps the descriptor of its first '
        'sighting). 0: no tracking.', unit='deg', low=0.0, high=180.0, runtime='never')
    track_max_hamming: int = parameter(
        50, 'Largest descriptor distance between consecutive sightings of a tracked '
        'landmark.', unit='bits', low=0, high=256, runtime='never')
    track_max_gap: int = parameter(
        0, 'A tracked landmark missed in up to this many consecutive frames keeps its track '
        'when seen again (0: a track ends at its first miss).', unit='frames', low=0,
        high=100, runtime='never')
    min_track_frames: int = parameter(
        1, 'Store only landmarks tracked through at least this many frames (needs '
        'track_max_angle_deg > 0; frames are decided that many frames late). 1: all.',
        low=1, high=1000, runtime='never')
    min_track_keeps_ends: bool = parameter(
        False, "The route's first and final viewframes keep every tracked landmark, however "
        'short its track (min_track_frames applies to the others): they are the goals of a '
        'repeat, and a view of long-tracked, mostly far landmarks changes too little near '
        'them to stop on. False: min_track_frames applies to every viewframe.',
        runtime='never')
    steady_track_angle_deg: float = parameter(
        0.0, 'A landmark whose bearing has moved less than this since its track began (far, '
        'or seen too briefly to tell) is stored only if tracked through at least '
        'min_steady_track_frames frames: drops far landmarks whose track broke and came back '
        'as a new identity (needs track_max_angle_deg > 0). 0: off.', unit='deg', low=0.0,
        high=180.0, runtime='never')
    min_steady_track_frames: int = parameter(
        1, 'Frames a steady track (steady_track_angle_deg) must have been seen in, counted '
        'as for min_track_frames.', low=1, high=1000, runtime='never')
    acquire_threshold: float = parameter(
        0.004, 'Acquire a new viewframe when the similarity (Pseudo-Huber cost) to the last '
        'one exceeds this.', low=1e-9, high=100.0)
    acquire_huber_b: float = parameter(
        0.1, 'Pseudo-Huber width b of the similarity, in chord length of the bearing change.',
        low=1e-6, high=10.0)
    acquire_max_hamming: int = parameter(
        50, 'Largest descriptor distance of a match between the current and the last '
        'acquired view.', unit='bits', low=0, high=256)
    acquire_max_angle_deg: float = parameter(
        20.0, 'Largest bearing change of a match between the current and the last acquired '
        'view.', unit='deg', low=0.01, high=180.0)
    acquire_min_matches: int = parameter(
        20, 'Acquire a new viewframe when fewer landmarks than this match the last one.',
        low=0, high=100000)
    acquire_min_match_fraction: float = parameter(
        0.3, "Acquire a new viewframe when fewer than this fraction of the last one's "
        'landmarks match.', low=0.0, high=1.0)
    map_descriptor_bits: int = parameter(
        256, 'Bits of each landmark descriptor the saved map keeps: 256 (whole ORB '
        'descriptors), 128 or 64 (their first bits; the map file stores 16 or 8 bytes a '
        'descriptor instead of 32, format 4, and repeat compares those bits with its Hamming '
        'thresholds scaled to them). The map is taught with whole descriptors; the next save '
        'writes the shortened copy.', unit='bits', low=64, high=256)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_descriptor_bits(self.map_descriptor_bits, 'map_descriptor_bits')

    def teach_config(self) -> TeachConfig:
        """Return the :class:`TeachConfig` these parameters describe."""
        return TeachConfig(acquire_threshold=self.acquire_threshold,
                           huber_b=self.acquire_huber_b, max_hamming=self.acquire_max_hamming,
                           max_angle=math.radians(self.acquire_max_angle_deg),
                           min_matches=self.acquire_min_matches,
                           min_match_fraction=self.acquire_min_match_fraction,
                           max_entries=self.max_entries,
                           budget_strategy=self.budget_strategy,
                           track_max_angle=math.radians(self.track_max_angle_deg),
                           track_max_hamming=self.track_max_hamming,
                           track_max_gap=self.track_max_gap,
                           min_track_frames=self.min_track_frames,
                           min_track_keeps_ends=self.min_track_keeps_ends,
                           descriptor_bits=self.map_descriptor_bits,
                           steady_track_angle=math.radians(self.steady_track_angle_deg),
                           min_steady_track_frames=self.min_steady_track_frames)

    def tree_config(self) -> Any:
        """Return the ``TreeConfig`` these parameters describe."""
        from ltmap_ros.core.tree import TreeConfig

        return TreeConfig(max_hamming=self.tree_max_hamming,
                          max_angle=math.radians(self.tree_max_angle_deg),
                          min_shared_view_fraction=self.tree_min_shared_view_fraction,
                          push_down_fraction=self.tree_push_down_fraction,
                          prune_keeps_ends=self.tree_prune_keeps_ends,
                          identity_max_angle=math.radians(self.tree_identity_max_angle_deg),
                          identity_max_hamming=self.tree_identity_max_hamming,
                          prune_max_gap=self.tree_prune_max_gap_m,
                          prune_min_landmarks=self.tree_prune_min_landmarks)


TEACH_NODE_NAME = 'teach'


@dataclass(frozen=True)
class TeachFrame:
    """What the teach session did with one image.

    :param frame: index of the frame in this session (0-based).
    :param stamp: the image time [s].
    :param acquired: True if the frame became a viewframe of the map.
    :param leaf: its leaf index in the map (None if not acquired).
    :param similarity: similarity to the last acquired viewframe (inf for the first frame or
        when nothing matched).
    :param matches: landmarks matched with the last acquired viewframe.
    :param landmarks: landmarks extracted from the image.
    :param yaw: yaw used to align it into the map frame [rad].
    :param reason: why it was acquired (``first``, ``similarity``, ``matches``, ``fraction``,
        ``final``), or ``''``.
    """

    frame: int
    stamp: float
    acquired: bool
    leaf: int | None
    similarity: float
    matches: int
    landmarks: int
    yaw: float
    reason: str = ''


class TeachSession:
    """Builds an LT-Map from a stream of images (or base_link viewframes) and compass yaws.

    :param extractor: turns an image into a base_link :class:`Viewframe`
        (``OrbLandmarkExtractor``); only needed by :meth:`add_image`.
    :param tree_config: the tree's ``TreeConfig``.
    :param config: when to acquire viewframes, and the entry budget.
    :param compass: how views are aligned into the map frame.
    """

    def __init__(self, extractor: Any, tree_config: Any, config: TeachConfig | None = None,
                 compass: CompassConfig | None = None) -> None:
        self.extractor = extractor
        self.config = config or TeachConfig()
        self.compass = Compass(compass or CompassConfig())
        self.tree = LandmarkTree(tree_config)
        self._saved: tuple[int, int, LandmarkTree] | None = None
        self._frames = 0
        self._tracker: Any = None
        if self.config.track_max_angle > 0.0:
            from ltmap_ros.vision.tracking import LandmarkTracker

            self._tracker = LandmarkTracker(self.config.track_max_angle,
                                            self.config.track_max_hamming,
                                            self.config.track_max_gap)
        # tracked frames waiting min_track_frames - 1 frames for their track counts:
        # (aligned view with track descriptors, track ids, frame, yaw, landmarks)
        self._delayed: deque[tuple[Viewframe, np.ndarray, int, float, int]] = deque()
        self._last_acquired: Viewframe | None = None
        # the last frame not acquired: (aligned view, yaw, similarity, matches, landmarks, frame)
        self._pending: tuple[Viewframe, float, float, int, int, int] | None = None
        # min_track_keeps_ends: the pending frame with all its tracked landmarks
        self._pending_whole: Viewframe | None = None
        self._indexed: tuple[Viewframe, LandmarkIndex] | None = None   # the last one's index
        self.on_acquired: Callable[[TeachFrame], None] | None = None

    @classmethod
    def from_parameters(cls, params: TeachParameters,
                        beside: str | Path | None = None) -> TeachSession:
        """Return a session configured by the teach node's parameters.

        :param beside: a bag whose ``camera.yaml`` is used when ``camera_yaml`` is empty.
        """
        return cls(params.make_extractor(beside), params.tree_config(), params.teach_config(),
                   params.compass_config())

    @property
    def frames(self) -> int:
        """Return how many frames were processed."""
        return self._frames

    def add_image(self, image: np.ndarray, stamp: float, yaw: float | None = None,
                  position: np.ndarray | None = None) -> TeachFrame:
        """Process one camera image.

        :param image: (H, W) uint8 grey (or (H, W, 3) uint8) omnidirectional image.
        :param stamp: its time [s].
        :param yaw: robot yaw [rad] from odometry or the IMU (compass odometry/imu).
        :param position: (3,) robot position [m], stored for pictures/evaluation only.
        """
        if self.extractor is None:
            raise LtmapError('this teach session has no landmark extractor (images need one)')
        return self.add_viewframe(self.extractor.extract(image), stamp, yaw, position)

    def add_viewframe(self, view: Viewframe, stamp: float, yaw: float | None = None,
                      position: np.ndarray | None = None) -> TeachFrame:
        """Process the landmarks of one frame, in base_link (see :meth:`add_image`)."""
        aligned, used_yaw, _ = self.compass.align(view, yaw, self._compass_references())
        aligned = aligned.with_pose(stamp, position)
        frame = self._frames
        self._frames += 1
        if self._tracker is None:
            return self._decide(aligned, frame, used_yaw, len(view))
        tracked, ids = self._tracker.add(aligned)
        self._delayed.append((tracked, ids, frame, used_yaw, len(view)))
        result = None
        while len(self._delayed) >= self.config.min_track_frames:
            result = self._decide_delayed()
        if result is None:  # waiting for the track counts of the first frames
            return TeachFrame(frame, float(stamp), False, None, math.inf, 0, len(view),
                              used_yaw)
        return result

    def _decide_delayed(self) -> TeachFrame:
        """Decide the oldest delayed frame, keeping its landmarks of long enough tracks."""
        tracked, ids, frame, used_yaw, landmarks = self._delayed.popleft()
        whole = tracked
        seen = self._tracker.seen(ids)
        keep = seen >= self.config.min_track_frames
        if self.config.steady_track_angle > 0.0:
            # established: seen in min_steady_track_frames frames, or in every frame so far
            # (a landmark in view since the route began, e.g. near its start: the goal home)
            established = seen >= min(self.config.min_steady_track_frames,
                                      self._tracker.frames)
            keep &= (self._tracker.spans(ids) >= self.config.steady_track_angle) | established
        if not np.all(keep):
            tracked = tracked.subset(np.flatnonzero(keep))
        waiting = set()
        for _, other, *_ in self._delayed:
            waiting.update(other.tolist())
        self._tracker.forget(ids, waiting)
        if not self.config.min_track_keeps_ends:
            return self._decide(tracked, frame, used_yaw, landmarks)
        if self._last_acquired is None and len(whole):  # the route's first viewframe
            return self._acquire(whole, frame, used_yaw, math.inf, 0, landmarks, 'first')
        result = self._decide(tracked, frame, used_yaw, landmarks)
        pending = self._pending
        self._pending_whole = whole if pending is not None and pending[5] == frame else None
        return result

    def _decide(self, aligned: Viewframe, frame: int, used_yaw: float,
                landmarks: int) -> TeachFrame:
        """Acquire ``aligned`` as a viewframe or not (the rules of :class:`TeachConfig`)."""
        stamp = float(aligned.stamp or 0.0)
        if len(aligned) == 0:  # nothing repeatable to store (the tree takes no empty view)
            return TeachFrame(frame, stamp, False, None, math.inf, 0, landmarks, used_yaw)
        if self._last_acquired is None:
            return self._acquire(aligned, frame, used_yaw, math.inf, 0, landmarks, 'first')
        last = self._last_acquired
        matches = match_indexed(LandmarkIndex.of(aligned), self._last_index(),
                                self.config.max_hamming, self.config.max_angle)
        n = len(matches)
        similarity = math.inf
        if n:
            from ltmap_ros.core.homing import similarity as cost

            similarity = float(cost(last.bearings[matches.reference],
                                    aligned.bearings[matches.query], self.config.huber_b))
        reason = ''
        if n < self.config.min_matches:
            reason = 'matches'
        elif n < self.config.min_match_fraction * len(last):
            reason = 'fraction'
        elif similarity > self.config.acquire_threshold:
            reason = 'similarity'
        if reason:
            return self._acquire(aligned, frame, used_yaw, similarity, n, landmarks, reason)
        self._pending = (aligned, used_yaw, similarity, n, landmarks, frame)
        return TeachFrame(frame, stamp, False, None, similarity, n, landmarks, used_yaw)

    def _last_index(self) -> LandmarkIndex:
        """Return the match index of the last acquired viewframe, built once per viewframe."""
        last = self._last_acquired
        assert last is not None
        if self._indexed is None or self._indexed[0] is not last:
            self._indexed = (last, LandmarkIndex.of(last))
        return self._indexed[1]

    def _compass_references(self) -> list[Viewframe]:
        """Visual compass reference: the last acquired viewframe (already in the map frame).

        The tree's upper nodes are not used: a shared landmark keeps the bearing it was first
        stored with, up to the tree's angular gate away from where it is seen now, which
        biases the estimate more than the parallax since the last viewframe does.
        """
        if self.compass.config.mode != 'visual' or self._last_acquired is None:
            return []
        return [self._last_acquired]

    def _acquire(self, aligned: Viewframe, frame: int, yaw: float, similarity: float,
                 matches: int, landmarks: int, reason: str) -> TeachFrame:
        leaf = self.tree.insert(aligned)
        if self.config.max_entries:
            self.tree.fit_budget(self.config.max_entries,
                                 strategy=self.config.budget_strategy)
            leaf = self.tree.stats().viewframes - 1
        self._last_acquired = aligned
        self._pending = None
        result = TeachFrame(frame, float(aligned.stamp or 0.0), True, leaf, similarity,
                            matches, landmarks, yaw, reason)
        if self.on_acquired is not None:
            self.on_acquired(result)
        return result

    def finish(self) -> TeachFrame | None:
        """Acquire the last processed frame if it was not acquired (the route's goal).

        Frames still waiting for their track counts are decided first (their tracks end
        here).

        :returns: what was acquired, or None if the last frame already was a viewframe.
        """
        while self._delayed:
            self._decide_delayed()
        if self._pending is None:
            return None
        aligned, yaw, similarity, matches, landmarks, frame = self._pending
        if self._pending_whole is not None:  # min_track_keeps_ends
            aligned = self._pending_whole
        return self._acquire(aligned, frame, yaw, similarity, matches, landmarks, 'final')

    def prune(self, level: int) -> None:
        """Prune the map in place to tree levels <= ``level`` (root 0).

        :raises ConfigError: if ``level`` < 1.
        """
        self.tree.prune(level)
        if self._last_acquired is not None and self.tree.stats().viewframes:
            self._last_acquired = self.tree.viewframe(self.tree.stats().viewframes - 1)

    def saved_tree(self) -> LandmarkTree:
        """Return the tree :meth:`save` writes.

        The map, its descriptors shortened to ``config.descriptor_bits`` (a copy, made again
        after each change; the map itself keeps whole ones).
        """
        bits = self.config.descriptor_bits
        if bits >= self.tree.config.descriptor_bits:
            return self.tree
        cached = self._saved
        if cached is None or cached[:2] != (self.tree.revision, bits):
            cached = self._saved = (self.tree.revision, bits, self.tree.shortened(bits))
        return cached[2]

    def save(self, path: str | Path) -> None:
        """Save the map atomically to ``path`` (``.ltmap``; see :meth:`saved_tree`)."""
        self.saved_tree().save(path)

    def summary(self) -> dict[str, Any]:
        """Return the map's size as a JSON-ready dict.

        Viewframes, entries, edges, depth, bytes, entries by level, frames processed.
        """
        stats = self.tree.stats()
        saved = self.saved_tree().stats()
        return {'frames': self._frames, 'viewframes': int(stats.viewframes),
                'entries': int(stats.entries), 'edges': int(stats.edges),
                'depth': int(stats.depth), 'bytes': int(saved.nbytes),
                'descriptor_bits': int(self.config.descriptor_bits),
                'entries_by_level': [int(n) for n in stats.entries_by_level]}
