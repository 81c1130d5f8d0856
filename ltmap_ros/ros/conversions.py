"""Message conversions without cv_bridge: images, yaw, velocity commands, time, JSON state."""

from __future__ import annotations

import array
import json
import math
from typing import Any, Mapping, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from ltmap_ros.core.angles import yaw_from_quaternion
from ltmap_ros.core.errors import MessageError

# ------------------------------------------------------------------------------------ images

# encoding -> (channels, numpy dtype) of the images array_to_image builds
IMAGE_ENCODINGS: dict[str, tuple[int, str]] = {
    'mono8': (1, 'u1'), '8UC1': (1, 'u1'), 'mono16': (1, 'u2'), '16UC1': (1, 'u2'),
    'rgb8': (3, 'u1'), 'bgr8': (3, 'u1'), '8UC3': (3, 'u1'),
    'rgba8': (4, 'u1'), 'bgra8': (4, 'u1'), '8UC4': (4, 'u1'),
    'rgb16': (3, 'u2'), 'bgr16': (3, 'u2'), '16UC3': (3, 'u2'),
    'rgba16': (4, 'u2'), 'bgra16': (4, 'u2'),
    '32FC1': (1, 'f4'),
}


def camera_size(extractor: Any) -> tuple[int, int] | None:
    """Return ``(width, height)`` [px] of a landmark extractor's camera, or None if unknown.

    :param extractor: an ``OrbLandmarkExtractor`` (or anything with a ``camera``), or None.
    :returns: the image size the camera model expects.
    """
    camera = getattr(extractor, 'camera', None)
    if camera is None:
        return None
    return int(camera.width), int(camera.height)


def image_to_gray(msg: Image | CompressedImage,
                  expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Return an Image or CompressedImage message as (H, W) uint8 grey levels.

    The conversion is :func:`ltmap_ros.bag.messages.image_from_message`, the one ``ltmap
    teach`` applies to the same messages read from a bag, so a bag replayed into a node gives
    the node exactly the pixels the offline tools see.

    :param msg: the image message (any encoding that function supports).
    :param expected_size: ``(width, height)`` [px] of the camera: an image of another size is
        refused from its header, before anything is decoded (no decompression bombs).
    :returns: (H, W) uint8 array.
    :raises MessageError: if the data does not match the size and encoding the message
        claims, the encoding is unsupported, or compressed bytes do not decode.
    """
    from ltmap_ros.bag.messages import COMPRESSED_IMAGE, IMAGE, image_from_message
    from ltmap_ros.core.errors import BagError

    msgtype = COMPRESSED_IMAGE if isinstance(msg, CompressedImage) else IMAGE
    try:
        return image_from_message(msg, msgtype, expected_size=expected_size)
    except BagError as error:
        raise MessageError(str(error)) from error


def array_to_image(pixels: np.ndarray, stamp: TimeMsg | None = None, frame_id: str = '',
                   encoding: str | None = None) -> Image:
    """Build a ``sensor_msgs/Image`` from a numpy array (packed rows, little endian).

    :param pixels: (H, W) uint8/uint16/float32 or (H, W, C) uint8/uint16 array.
    :param stamp: header stamp (default: zero).
    :param frame_id: header frame id.
    :param encoding: ROS encoding; default mono8/mono16/32FC1 for (H, W), bgr8/bgra8 for
        (H, W, 3/4) uint8 (OpenCV channel order).
    :returns: the message.
    :raises MessageError: if the array does not fit the encoding.
    """
    pixels = np.asarray(pixels)
    if encoding is None:
        defaults = {(2, 'u1'): 'mono8', (2, 'u2'): 'mono16', (2, 'f4'): '32FC1',
                    (3, 'u1'): 'bgr8', (3, 'u2'): 'bgr16'}
        key = (pixels.ndim, pixels.dtype.str[1:])
        if pixels.ndim == 3 and pixels.shape[2] == 4 and pixels.dtype == np.uint8:
            encoding = 'bgra8'
        elif key in defaults and (pixels.ndim == 2 or pixels.shape[2] == 3):
            encoding = defaults[key]
        else:
            raise MessageError(f'no default encoding for a {pixels.dtype} array {pixels.shape}')
    if encoding not in IMAGE_ENCODINGS:
        raise MessageError(f'unsupported image encoding {encoding!r}')
    channels, code = IMAGE_ENCODINGS[encoding]
    shape_channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    if pixels.ndim not in (2, 3) or shape_channels != channels or pixels.dtype.str[1:] != code:
        raise MessageError(
            f'a {pixels.dtype} array of shape {pixels.shape} is not a {encoding} image')
    little = np.ascontiguousarray(pixels, dtype=np.dtype(code).newbyteorder('<'))
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(pixels.shape[0]), int(pixels.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(pixels.shape[1] * channels * little.dtype.itemsize)
    msg.data = array.array('B', little.tobytes())
    return msg


def gray_to_compressed(gray: np.ndarray, stamp: TimeMsg | None = None, frame_id: str = '',
                       image_format: str = 'png', jpeg_quality: int = 90) -> CompressedImage:
    """Build a ``sensor_msgs/CompressedImage`` from an 8-bit image.

    :param gray: (H, W) or (H, W, 3) uint8 array.
    :param stamp: header stamp (default: zero).
    :param frame_id: header frame id.
    :param image_format: ``'png'`` or ``'jpeg'``.
    :param jpeg_quality: JPEG quality 1..100.
    :returns: the message.
    :raises MessageError: for another format or if encoding fails.
    """
    import cv2

    if image_format not in ('png', 'jpeg'):
        raise MessageError(f'compressed format must be png or jpeg, got {image_format!r}')
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if image_format == 'jpeg' else []
    ok, encoded = cv2.imencode('.png' if image_format == 'png' else '.jpg',
                               np.ascontiguousarray(gray, dtype=np.uint8), params)
    if not ok:
        raise MessageError(f'{image_format} encoding of a {gray.shape} image failed')
    msg = CompressedImage()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.format = image_format
    msg.data = array.array('B', encoded.tobytes())
    return msg


# ---------------------------------------------------------------------------------- yaw

def odometry_yaw(msg: Any) -> float:
    """Return the yaw [rad] of a ``nav_msgs/Odometry`` message's pose.

    :param msg: the odometry message.
    :returns: yaw [rad].
    :raises MessageError: for an invalid orientation.
    """
    q = msg.pose.pose.orientation
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


def imu_yaw(msg: Any) -> float:
    """Return the yaw [rad] of a ``sensor_msgs/Imu`` message's orientation.

    :param msg: the IMU message.
    :returns: yaw [rad].
    :raises MessageError: if the IMU says it has no orientation (covariance[0] == -1) or the
        quaternion is invalid.
    """
    if msg.orientation_covariance[0] == -1.0:
        raise MessageError('IMU message carries no orientation (orientation_covariance[0] = -1)')
    q = msg.orientation
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


# ------------------------------------------------------------------------------- velocities

def make_twist(linear: Sequence[float] | np.ndarray, angular: Sequence[float] | np.ndarray,
               stamped: bool = False, stamp: TimeMsg | None = None,
               frame_id: str = 'base_link') -> Twist | TwistStamped:
    """Build a velocity command.

    :param linear: (3,) linear velocity [m/s] in ``base_link``.
    :param angular: (3,) angular velocity [rad/s] in ``base_link``.
    :param stamped: True for ``TwistStamped`` (as Jazzy's Nav2 uses), False for ``Twist``.
    :param stamp: header stamp of a stamped command.
    :param frame_id: header frame of a stamped command.
    :returns: the message.
    :raises MessageError: for non-finite components.
    """
    lin = [float(v) for v in linear]
    ang = [float(v) for v in angular]
    if len(lin) != 3 or len(ang) != 3 or not all(math.isfinite(v) for v in lin + ang):
        raise MessageError(f'invalid velocity command linear={lin} angular={ang}')
    twist = Twist()
    twist.linear.x, twist.linear.y, twist.linear.z = lin
    twist.angular.x, twist.angular.y, twist.angular.z = ang
    if not stamped:
        return twist
    msg = TwistStamped()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.twist = twist
    return msg


def twist_components(msg: Twist | TwistStamped) -> tuple[np.ndarray, np.ndarray]:
    """Return the linear [m/s] and angular [rad/s] parts of a Twist or TwistStamped.

    :param msg: the command.
    :returns: ((3,) linear, (3,) angular) float64.
    :raises MessageError: for non-finite components.
    """
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    linear = np.array([twist.linear.x, twist.linear.y, twist.linear.z], dtype=np.float64)
    angular = np.array([twist.angular.x, twist.angular.y, twist.angular.z], dtype=np.float64)
    if not (np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))):
        raise MessageError(f'non-finite velocity command {linear}, {angular}')
    return linear, angular


# ------------------------------------------------------------------------------------- time

def time_msg(nanoseconds: int) -> TimeMsg:
    """Return a ``builtin_interfaces/Time`` for a time in nanoseconds.

    :param nanoseconds: time [ns], >= 0.
    :returns: the message.
    """
    nanoseconds = max(0, int(nanoseconds))
    return TimeMsg(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def time_ns(stamp: TimeMsg) -> int:
    """Return a ``builtin_interfaces/Time`` in nanoseconds.

    :param stamp: the message.
    :returns: time [ns].
    """
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------------------ JSON state

def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    if isinstance(value, np.ndarray):
        return [_json_safe(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def json_message(payload: Mapping[str, Any]) -> String:
    """Return ``payload`` as a ``std_msgs/String`` holding compact, key-sorted JSON.

    Non-finite floats become ``null`` (strict JSON), numpy scalars and arrays plain values.

    :param payload: the state.
    :returns: the message.
    """
    return String(data=json.dumps(_json_safe(payload), sort_keys=True, allow_nan=False,
                                  separators=(',', ':')))


def parse_json_message(msg: String) -> dict[str, Any]:
    """Return the JSON object a ``std_msgs/String`` state message holds.

    :param msg: the message.
    :returns: the decoded object.
    :raises MessageError: if it is not a JSON object.
    """
    try:
        value = json.loads(msg.data)
    except json.JSONDecodeError as error:
        raise MessageError(f'state message is not JSON: {error}') from error
    if not isinstance(value, dict):
        raise MessageError('state message is not a JSON object')
    return value
