"""The LT-Map itself, in pure numpy: viewframes, the landmark tree, homing and navigation."""

from ltmap_ros.core.errors import (BagError, CameraModelError, ConfigError, LtmapError,
                                   MapFormatError, NavigationError, ViewframeError)
from ltmap_ros.core.matching import Matches, match_landmarks, match_viewframes
from ltmap_ros.core.tree import LandmarkTree, TreeConfig, TreeNode, TreeStats
from ltmap_ros.core.viewframe import normalize_bearings, Viewframe

__all__ = [
    'BagError', 'CameraModelError', 'ConfigError', 'LtmapError', 'MapFormatError',
    'NavigationError', 'ViewframeError', 'Matches', 'match_landmarks', 'match_viewframes',
    'LandmarkTree', 'TreeConfig', 'TreeNode', 'TreeStats', 'normalize_bearings', 'Viewframe',
]
