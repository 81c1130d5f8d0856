"""What the ltmap_ros nodes share.

QoS profiles, declared parameters bound to frozen configs, message conversions without
cv_bridge, error counting, and the Jazzy ``main()`` pattern (optionally with signal handlers
that let a node publish while it is destroyed).
"""

from __future__ import annotations

import array
from dataclasses import dataclass
import json
import math
import os
import signal
import threading
import time
from typing import Any, Callable, Generic, Iterable, Mapping, Sequence, TypeVar

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
import rclpy.logging
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from ltmap_ros.core.errors import ConfigError, LtmapError, MessageError

C = TypeVar('C')

# --------------------------------------------------------------------------------------- QoS

RELIABILITY_NAMES = ('best_effort', 'reliable')


def reliability_policy(name: str) -> ReliabilityPolicy:
    """Return the rclpy reliability policy called ``name``.

    :param name: ``'best_effort'`` or ``'reliable'``.
    :returns: the matching :class:`ReliabilityPolicy`.
    :raises ConfigError: for any other name.
    """
    if name == 'best_effort':
        return ReliabilityPolicy.BEST_EFFORT
    if name == 'reliable':
        return ReliabilityPolicy.RELIABLE
    raise ConfigError(f'reliability must be one of {RELIABILITY_NAMES}, got {name!r}')


def sensor_qos(reliability: str = 'best_effort', depth: int = 5) -> QoSProfile:
    """Return the sensor-data profile (keep last, volatile) with a chosen reliability.

    Best effort suits a live camera (drop rather than queue); reliable suits a replayed bag
    whose every frame must arrive. A reliable subscriber does not match a best-effort publisher.

    :param reliability: ``'best_effort'`` or ``'reliable'``.
    :param depth: history depth [messages], >= 1.
    :returns: a new :class:`QoSProfile`.
    :raises ConfigError: for an unknown reliability or a depth < 1.
    """
    if depth < 1:
        raise ConfigError(f'QoS depth must be >= 1, got {depth}')
    profile = QoSProfile(
        history=qos_profile_sensor_data.history, depth=depth,
        reliability=reliability_policy(reliability),
        durability=qos_profile_sensor_data.durability)
    return profile


def command_qos(depth: int = 10) -> QoSProfile:
    """Return the profile for commands (``/cmd_vel``): reliable, volatile, keep last ``depth``.

    :param depth: history depth [messages], >= 1.
    :returns: a new :class:`QoSProfile`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Return the profile of latched state topics: reliable, transient local, depth 1.

    A subscriber that joins late still receives the last state published.

    :returns: a new :class:`QoSProfile`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# -------------------------------------------------------------------------------- parameters

_ARRAY_TYPES = {
    'string': Parameter.Type.STRING_ARRAY,
    'double': Parameter.Type.DOUBLE_ARRAY,
    'integer': Parameter.Type.INTEGER_ARRAY,
    'bool': Parameter.Type.BOOL_ARRAY,
}
_INT64_MAX = 2 ** 63 - 1


@dataclass(frozen=True)
class ParamSpec:
    """One declared node parameter: name, default, what it does, and its allowed range.

    The parameter's type is the default's type (write floats as ``5.0``, in YAML too); an
    empty list default needs ``array_type``. ``minimum``/``maximum`` become the descriptor's
    ``FloatingPointRange``/``IntegerRange`` (inclusive, enforced by rclpy); stricter rules
    (exclusive bounds, choices, syntax) are enforced by the node's config dataclass.

    :param name: parameter name.
    :param default: default value (bool, int, float, str, or a list of one of these).
    :param description: one sentence, with the unit, shown by ``ros2 param describe``.
    :param read_only: True where the value cannot change once the node runs.
    :param minimum: inclusive lower bound for numbers (None: unbounded).
    :param maximum: inclusive upper bound for numbers (None: unbounded).
    :param choices: allowed values of a string parameter (documented in the descriptor).
    :param array_type: ``'string'|'double'|'integer'|'bool'`` for an empty list default.
    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    minimum: float | int | None = None
    maximum: float | int | None = None
    choices: tuple[str, ...] = ()
    array_type: str | None = None

    def __post_init__(self) -> None:
        self.parameter_type()  # raises on a default whose type cannot be declared

    def parameter_type(self) -> Parameter.Type:
        """Return the rclpy parameter type of this parameter.

        :returns: the :class:`Parameter.Type` the default implies.
        :raises ConfigError: for an empty list without ``array_type`` or an unsupported type.
        """
        if isinstance(self.default, (list, tuple)) and len(self.default) == 0:
            if self.array_type not in _ARRAY_TYPES:
                raise ConfigError(
                    f'parameter {self.name!r}: an empty list default needs array_type in '
                    f'{sorted(_ARRAY_TYPES)}')
            return _ARRAY_TYPES[self.array_type]
        try:
            kind = Parameter.Type.from_parameter_value(
                list(self.default) if isinstance(self.default, tuple) else self.default)
        except TypeError as error:
            raise ConfigError(f'parameter {self.name!r}: {error}') from error
        if kind in (Parameter.Type.NOT_SET, Parameter.Type.BYTE_ARRAY):
            raise ConfigError(f'parameter {self.name!r}: unsupported default {self.default!r}')
        return kind

    def descriptor(self, read_only: bool | None = None) -> ParameterDescriptor:
        """Return the :class:`ParameterDescriptor` of this parameter.

        :param read_only: override of ``self.read_only`` (used while declaring).
        :returns: descriptor with description, constraints text and numeric range.
        """
        kind = self.parameter_type()
        descriptor = ParameterDescriptor(
            name=self.name, type=kind.value, description=self.description,
            read_only=self.read_only if read_only is None else read_only)
        constraints = []
        if self.choices:
            constraints.append('one of: ' + ', '.join(self.choices))
        if self.minimum is not None or self.maximum is not None:
            if kind == Parameter.Type.DOUBLE:
                low = -math.inf if self.minimum is None else float(self.minimum)
                high = math.inf if self.maximum is None else float(self.maximum)
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=low, to_value=high, step=0.0)]
            elif kind == Parameter.Type.INTEGER:
                low = -_INT64_MAX if self.minimum is None else int(self.minimum)
                high = _INT64_MAX if self.maximum is None else int(self.maximum)
                descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
            constraints.append(f'range: [{self.minimum}, {self.maximum}]')
        descriptor.additional_constraints = '; '.join(constraints)
        return descriptor


def python_value(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays become tuples, the rest unchanged.

    :param value: a value as rclpy stores it (lists and ``array.array`` for arrays).
    :returns: bool/int/float/str, or a tuple of them.
    """
    if isinstance(value, (list, tuple, array.array)):
        return tuple(value)
    return value


def declare_parameters(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every parameter of ``specs`` on ``node`` and return their effective values.

    Overrides (``--params-file``, ``-p``, ``parameter_overrides``) win over the defaults. An
    empty list default is declared by type (rclpy would infer a byte array from ``[]``) and
    then initialised, so ``ros2 param get`` shows it; a YAML ``[]`` also means the default.

    :param node: the node to declare on.
    :param specs: the parameters.
    :returns: ``{name: value}`` with arrays as tuples.
    :raises ConfigError: if an override has the wrong type or lies outside its range.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        kind = spec.parameter_type()
        try:
            if isinstance(spec.default, (list, tuple)) and len(spec.default) == 0:
                parameter = node.declare_parameter(spec.name, kind, spec.descriptor(False))
                if parameter.type_ == Parameter.Type.NOT_SET:
                    node.set_parameters([Parameter(spec.name, kind, [])])
                if spec.read_only:
                    node.set_descriptor(spec.name, spec.descriptor())
                parameter = node.get_parameter(spec.name)
            else:
                default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
                parameter = node.declare_parameter(spec.name, default, spec.descriptor())
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ConfigError(f'parameter {spec.name!r}: {error}') from error
        values[spec.name] = python_value(parameter.value)
    return values


class NodeParameters(Generic[C]):
    """A node's declared parameters, bound to a frozen config built from them.

    On a set request, the on-set callback only validates: it builds the candidate config and
    refuses with the :class:`ConfigError` text as the reason (the old value is kept). After a
    successful set, the post-set callback rebuilds :attr:`config` and calls ``on_change``.

    :param node: the node.
    :param specs: every parameter of the node, in one place.
    :param build: makes the config from ``{name: value}``; raises ConfigError when invalid.
    :param on_change: ``on_change(old, new, changed_names)`` after a successful set.
    :raises ConfigError: if the initial values do not make a valid config.
    """

    def __init__(self, node: Node, specs: Sequence[ParamSpec],
                 build: Callable[[Mapping[str, Any]], C],
                 on_change: Callable[[C, C, frozenset[str]], None] | None = None) -> None:
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._build = build
        self._on_change = on_change
        self.values = declare_parameters(node, specs)
        self.config: C = build(self.values)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _candidate(self, parameters: Iterable[Parameter]) -> dict[str, Any]:
        candidate = dict(self.values)
        for parameter in parameters:
            if parameter.name in self._specs:
                candidate[parameter.name] = python_value(parameter.value)
        return candidate

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._build(self._candidate(parameters))
        except (ConfigError, ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True, reason='')

    def _apply(self, parameters: list[Parameter]) -> None:
        changed = frozenset(p.name for p in parameters if p.name in self._specs)
        if not changed:
            return
        old = self.config
        self.values = self._candidate(parameters)
        self.config = self._build(self.values)
        if self._on_change is not None:
            try:
                self._on_change(old, self.config, changed)
            except Exception as error:  # noqa: BLE001 - a callback must never kill the node
                self._node.get_logger().error(
                    f'applying parameters {sorted(changed)} failed: {error}')


# ---------------------------------------------------------------------------- error counting

class ErrorCounter:
    """Counts bad inputs and logs them at most once per period, so a node never dies on one.

    :param logger: the node's logger.
    :param what: what failed, e.g. ``'image conversion'``.
    :param period_s: minimum time between two log lines [s].
    """

    def __init__(self, logger: Any, what: str, period_s: float = 5.0) -> None:
        self._logger = logger
        self._what = what
        self._period_s = period_s
        self._last_log = -math.inf
        self.count = 0

    def record(self, error: BaseException) -> None:
        """Count ``error`` and log it if the last log line is older than the period.

        :param error: the exception that was caught.
        """
        self.count += 1
        now = time.monotonic()
        if now - self._last_log >= self._period_s:
            self._last_log = now
            self._logger.warning(f'{self._what} failed ({self.count} so far): {error}')


# ------------------------------------------------------------------------------------ images

# encoding -> (channels, numpy dtype)
IMAGE_ENCODINGS: dict[str, tuple[int, str]] = {
    'mono8': (1, 'u1'), '8UC1': (1, 'u1'), 'mono16': (1, 'u2'), '16UC1': (1, 'u2'),
    'rgb8': (3, 'u1'), 'bgr8': (3, 'u1'), '8UC3': (3, 'u1'),
    'rgba8': (4, 'u1'), 'bgra8': (4, 'u1'), '8UC4': (4, 'u1'),
    'rgb16': (3, 'u2'), 'bgr16': (3, 'u2'), '16UC3': (3, 'u2'),
    'rgba16': (4, 'u2'), 'bgra16': (4, 'u2'),
    '32FC1': (1, 'f4'),
}
_MAX_IMAGE_PIXELS = 1 << 28


def image_to_array(msg: Image) -> np.ndarray:
    """Return the pixels of a ``sensor_msgs/Image`` as a numpy array (no copy where possible).

    Honours ``step`` (row padding) and ``is_bigendian``.

    :param msg: the image message.
    :returns: (H, W) or (H, W, C) array of the encoding's dtype.
    :raises MessageError: for an unknown encoding, impossible size, or data of the wrong length.
    """
    if msg.encoding not in IMAGE_ENCODINGS:
        raise MessageError(f'unsupported image encoding {msg.encoding!r}')
    channels, code = IMAGE_ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0 or height * width > _MAX_IMAGE_PIXELS:
        raise MessageError(f'impossible image size {width}x{height}')
    dtype = np.dtype(code).newbyteorder('>' if msg.is_bigendian else '<')
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise MessageError(
            f'image step {step} is shorter than a row of {width}x{msg.encoding} ({row_bytes} B)')
    data = msg.data
    size = len(data)
    if size != step * height:
        raise MessageError(
            f'image data holds {size} B but {width}x{height} {msg.encoding} with step {step} '
            f'needs {step * height} B')
    buffer = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(buffer).view(dtype).reshape(height, width, channels)
    pixels = pixels.astype(dtype.newbyteorder('='), copy=False)
    return pixels[:, :, 0] if channels == 1 else pixels


def image_to_gray(msg: Image | CompressedImage) -> np.ndarray:
    """Return an Image or CompressedImage message as (H, W) uint8 grey levels.

    The conversion is :func:`ltmap_ros.bag.messages.image_from_message`, the one ``ltmap
    teach`` applies to the same messages read from a bag, so a bag replayed into a node gives
    the node exactly the pixels the offline tools see.

    :param msg: the image message (any encoding that function supports).
    :returns: (H, W) uint8 array.
    :raises MessageError: if the data does not match the size and encoding the message
        claims, the encoding is unsupported, or compressed bytes do not decode.
    """
    from ltmap_ros.bag.messages import COMPRESSED_IMAGE, IMAGE, image_from_message
    from ltmap_ros.core.errors import BagError

    msgtype = COMPRESSED_IMAGE if isinstance(msg, CompressedImage) else IMAGE
    try:
        return image_from_message(msg, msgtype)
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


# ------------------------------------------------------------------------- poses and yaw

def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Return the yaw (rotation about z, REP-103) of a quaternion [rad] in (-pi, pi].

    :param x: quaternion x.
    :param y: quaternion y.
    :param z: quaternion z.
    :param w: quaternion w (scalar part); need not be normalised.
    :returns: yaw [rad].
    :raises MessageError: for a zero or non-finite quaternion.
    """
    norm2 = x * x + y * y + z * z + w * w
    if not math.isfinite(norm2) or norm2 < 1e-12:
        raise MessageError(f'invalid orientation quaternion ({x}, {y}, {z}, {w})')
    return math.atan2(2.0 * (w * z + x * y), norm2 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Return the unit quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about z.

    :param yaw: yaw [rad].
    :returns: (x, y, z, w).
    """
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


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

def make_twist(linear: Sequence[float], angular: Sequence[float], stamped: bool = False,
               stamp: TimeMsg | None = None, frame_id: str = 'base_link') -> Twist | TwistStamped:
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


# ------------------------------------------------------------------------------------- main

class ShutdownSignals:
    """SIGINT and SIGTERM handlers that end ``rclpy.spin`` but leave the context valid.

    They stand in for rclpy's own handlers (``rclpy.init(signal_handler_options=NO)``), which
    shut the context down before the node is destroyed, so that ``destroy_node`` can still
    publish. The first signal raises ``KeyboardInterrupt`` in the main thread: at once while
    the node is being built, else from a guard condition of the node, i.e. between two of its
    callbacks (a wakeup fd read by a thread triggers the guard condition, so an executor
    blocked in its wait wakes up). A first signal after the spin has ended does nothing (the
    final work is under way); a second signal raises ``KeyboardInterrupt`` wherever the main
    thread is, cutting the final work short.

    :meth:`install` and :meth:`uninstall` must be called from the main thread.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: list[int] = []   # the signals handled so far
        self._guard: Any = None
        self._old_handlers: dict[int, Any] = {}
        self._old_wakeup_fd = -1
        self._read_fd = self._write_fd = -1
        self._thread: threading.Thread | None = None

    def install(self) -> None:
        """Install the handlers and the wakeup fd (the previous ones are kept to restore)."""
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)   # the C-level handler must never block
        self._thread = threading.Thread(target=self._wake, name='ltmap-signals', daemon=True)
        self._thread.start()
        self._old_wakeup_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        for signum in self.SIGNALS:
            self._old_handlers[signum] = signal.signal(signum, self._on_signal)

    def watch(self, node: Node) -> None:
        """Make the next signal end the spin of ``node`` (call before spinning it).

        :param node: the node; the guard condition created on it dies with it.
        """
        self._guard = node.create_guard_condition(self._end_spin)

    def uninstall(self) -> None:
        """Restore the previous handlers and wakeup fd; stop the thread."""
        for signum, handler in self._old_handlers.items():
            signal.signal(signum, handler)
        self._old_handlers.clear()
        if self._write_fd >= 0:
            signal.set_wakeup_fd(self._old_wakeup_fd)
            os.close(self._write_fd)    # the thread reads end-of-file and returns
            self._write_fd = -1
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._read_fd >= 0:
            os.close(self._read_fd)
            self._read_fd = -1
        self._guard = None

    def _on_signal(self, signum: int, frame: Any) -> None:
        first = not self.received
        self.received.append(signum)
        if not first or self._guard is None:
            raise KeyboardInterrupt
        self._trigger()     # the wakeup thread does too; a second trigger is harmless

    def _wake(self) -> None:
        """Trigger the guard condition for every SIGINT/SIGTERM (runs in its own thread)."""
        while True:
            try:
                data = os.read(self._read_fd, 64)
            except OSError:
                return
            if not data:
                return
            if any(signum in data for signum in self.SIGNALS):
                self._trigger()

    def _trigger(self) -> None:
        guard = self._guard
        if guard is None:
            return
        try:
            guard.trigger()
        except Exception:  # noqa: BLE001 - destroyed with its node: the spin is over anyway
            pass

    def _end_spin(self) -> None:
        raise KeyboardInterrupt


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None = None, *,
             publish_on_shutdown: bool = False) -> int:
    """Run a node the Jazzy way and return the process exit code.

    By default ``rclpy.init`` installs rclpy's SIGINT and SIGTERM handlers, which shut the
    context down; the spin then ends with :class:`ExternalShutdownException` (or
    ``KeyboardInterrupt``) and the node is destroyed (its ``destroy_node`` does any final work
    that needs no ROS, e.g. saving a map). With ``publish_on_shutdown`` rclpy installs no
    handlers; :class:`ShutdownSignals` ends the spin with ``KeyboardInterrupt`` instead, and
    ``destroy_node`` runs while the context is still valid, so it can publish a last message
    and wait for its delivery. Either way a signal gives exit code 0.

    :param make_node: builds the node (after ``rclpy.init``).
    :param args: command line (default: ``sys.argv``), including ``--ros-args ...``.
    :param publish_on_shutdown: keep the context valid until the node is destroyed.
    :returns: 0 on a clean shutdown, 1 if the node could not be built from its parameters.
    """
    signals = ShutdownSignals() if publish_on_shutdown else None
    rclpy.init(args=args, signal_handler_options=None if signals is None
               else SignalHandlerOptions.NO)
    node: Node | None = None
    code = 0
    try:
        if signals is not None:
            signals.install()
        node = make_node()
        if signals is not None:
            signals.watch(node)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except LtmapError as error:
        if rclpy.ok():
            rclpy.logging.get_logger('ltmap_ros').fatal(f'cannot start: {error}')
            code = 1
    except Exception:
        if rclpy.ok():  # a real failure, not a signal that arrived while the node was built
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if signals is not None:
            signals.uninstall()
    return code
