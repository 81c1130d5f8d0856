"""The LT-Map itself, in pure numpy: viewframes, the landmark tree, homing and navigation."""

from ltmap_ros.core.budget import BUDGET_STRATEGIES, MIXED_THIN_FACTOR
from ltmap_ros.core.errors import (BagError, CameraModelError, ConfigError, LtmapError,
                                   MapFormatError, NavigationError, ViewframeError)
from ltmap_ros.core.homing import (estimate_rotation, RotationConfig, RotationEstimate,
                                   secant_homing, similarity)
from ltmap_ros.core.matching import match_landmarks, match_viewframes, Matches
from ltmap_ros.core.navigator import NavigationStep, Navigator, NavigatorConfig
from ltmap_ros.core.tree import LandmarkTree, TreeConfig, TreeNode, TreeStats
from ltmap_ros.core.viewframe import normalize_bearings, Viewframe

__all__ = [
    'BUDGET_STRATEGIES', 'MIXED_THIN_FACTOR',
    'BagError', 'CameraModelError', 'ConfigError', 'LtmapError', 'MapFormatError',
    'NavigationError', 'ViewframeError',
    'estimate_rotation', 'RotationConfig', 'RotationEstimate', 'secant_homing', 'similarity',
    'match_landmarks', 'match_viewframes', 'Matches',
    'NavigationStep', 'Navigator', 'NavigatorConfig',
    'LandmarkTree', 'TreeConfig', 'TreeNode', 'TreeStats',
    'normalize_bearings', 'Viewframe',
]
