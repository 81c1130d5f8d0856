"""Omnidirectional vision: camera models (pixel <-> bearing), ORB landmarks, visual compass.

Only :mod:`ltmap_ros.vision.camera` is imported here (numpy and PyYAML); the OpenCV parts live
in :mod:`ltmap_ros.vision.orb` and :mod:`ltmap_ros.vision.compass` and are imported by path.
"""

from __future__ import annotations

from ltmap_ros.vision.camera import (camera_from_dict, camera_to_dict, CameraModel,
                                     EquirectangularCamera, load_camera, mount_matrix, save_camera,
                                     UnifiedCamera)

__all__ = ['CameraModel', 'camera_from_dict', 'camera_to_dict', 'EquirectangularCamera',
           'load_camera', 'mount_matrix', 'save_camera', 'UnifiedCamera']
