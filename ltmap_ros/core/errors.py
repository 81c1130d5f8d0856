"""Every exception ltmap_ros raises on purpose, in one place (pure Python, no dependencies)."""

from __future__ import annotations


class LtmapError(Exception):
    """Base class of every error ltmap_ros raises on purpose."""


class ViewframeError(LtmapError, ValueError):
    """A viewframe's arrays have the wrong shape, type, or hold non-finite / non-unit bearings."""


class MapFormatError(LtmapError):
    """A ``.ltmap`` file is not a map, is truncated, too new, or internally inconsistent."""


class ConfigError(LtmapError, ValueError):
    """A configuration value (tree, navigator, camera, node parameter) is out of its range."""


class CameraModelError(LtmapError):
    """A camera YAML is missing, malformed, or describes an impossible camera."""


class BagError(LtmapError):
    """A bag cannot be read or written (missing, corrupt, unknown storage, would overwrite)."""


class NavigationError(LtmapError):
    """Route following cannot start (empty map, start or goal out of range)."""


class MessageError(LtmapError, ValueError):
    """A ROS message cannot be converted (image size or encoding wrong, non-finite values)."""


class ImageError(LtmapError, ValueError):
    """An image has the wrong size, type or channel count for the camera that should see it."""


class ImageMessageError(ImageError, BagError):
    """An image message is refused: wrong size, over the pixel limit, or it does not decode.

    A :class:`BagError` too, so the readers of bags that catch those catch it.
    """


class DemoError(LtmapError):
    """The end-to-end demo cannot go on: a node died, or a stage missed its deadline."""
