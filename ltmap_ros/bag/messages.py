"""Build and read the sensor messages of a bag as CDR, without rclpy (rosbags' type system).

Builders return rosbags message objects (ROS 2 Jazzy definitions); :func:`serialize` turns one
into the CDR bytes a bag or ``Publisher.publish`` carries. Readers accept a decoded message from
any source that has the ROS field names (rosbags, ``mcap_ros2``, rclpy), or a
:class:`~ltmap_ros.bag.reader.RawMessage`, or raw CDR bytes with their type:

* :func:`image_from_message` -> ``(H, W)`` uint8 grayscale from ``sensor_msgs/Image``
  (mono8/16, rgb8, bgr8, rgba8, bgra8, 8UC1/3/4, 16UC1, bayer_*8, yuv422) or
  ``sensor_msgs/CompressedImage`` (PNG, JPEG, TIFF, WebP, BMP, PNM), raising
  :class:`~ltmap_ros.core.errors.ImageMessageError` (an ``ImageError`` and a ``BagError``) when
  the data does not match the size and encoding the message claims, when the image is not the
  expected camera size or over :data:`MAX_IMAGE_PIXELS`. A compressed image's size is read
  from its header (:func:`compressed_image_size`) and checked *before* it is decoded, so a
  small file that would decode to hundreds of megapixels costs nothing.
* :func:`pose_from_odometry`, :func:`orientation_from_imu` -> numpy arrays.

Quaternions are ``(x, y, z, w)`` as in ``geometry_msgs/Quaternion``. Times are integer
nanoseconds; ``header.stamp`` is split into ``sec`` and ``nanosec``.
"""

from __future__ import annotations

from functools import lru_cache
import struct
from typing import Any

import numpy as np

from ltmap_ros.core.errors import BagError, ImageMessageError

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
ODOMETRY = 'nav_msgs/msg/Odometry'
IMU = 'sensor_msgs/msg/Imu'

MAX_IMAGE_PIXELS = 1 << 26  # [px] hard limit on width x height of any image (67 Mpx)

# bytes per pixel and channel layout of the raw encodings image_from_message understands
_ENCODINGS: dict[str, tuple[int, str]] = {
    'mono8': (1, 'gray'), '8UC1': (1, 'gray'),
    'mono16': (2, 'gray16'), '16UC1': (2, 'gray16'),
    'rgb8': (3, 'rgb'), '8UC3': (3, 'bgr'), 'bgr8': (3, 'bgr'),
    'rgba8': (4, 'rgb'), 'bgra8': (4, 'bgr'), '8UC4': (4, 'bgr'),
    'bayer_rggb8': (1, 'bayer_rggb'), 'bayer_bggr8': (1, 'bayer_bggr'),
    'bayer_gbrg8': (1, 'bayer_gbrg'), 'bayer_grbg8': (1, 'bayer_grbg'),
    'yuv422': (2, 'uyvy'), 'uyvy': (2, 'uyvy'), 'yuv422_yuy2': (2, 'yuyv'), 'yuyv': (2, 'yuyv'),
}


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Return rosbags' ROS 2 Jazzy typestore, built once."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """Return ``(sec, nanosec)`` of a time in nanoseconds (``nanosec`` in [0, 1e9)).

    :param stamp_ns: time [ns]
    :returns: whole seconds and the remaining nanoseconds
    """
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


def stamp_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` (fields ``sec``, ``nanosec``) in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _header(stamp: int, frame_id: str) -> Any:
    types = typestore().types
    sec, nanosec = split_stamp(stamp)
    return types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id)


def _vector3(values: Any) -> Any:
    x, y, z = (float(v) for v in np.asarray(values, dtype=float).reshape(3))
    return typestore().types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def _quaternion(values: Any) -> Any:
    q = np.asarray(values, dtype=float).reshape(4)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'quaternion {q.tolist()} has no direction')
    x, y, z, w = (float(v) for v in q / norm)
    return typestore().types['geometry_msgs/msg/Quaternion'](x=x, y=y, z=z, w=w)


def _covariance(values: Any, size: int) -> np.ndarray:
    if values is None:
        return np.zeros(size, dtype=np.float64)
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size != size:
        raise ValueError(f'covariance needs {size} values, got {array.size}')
    return array.copy()


def image_message(image: np.ndarray, stamp: int, frame_id: str = 'camera') -> Any:
    """Return a ``sensor_msgs/Image`` holding a grayscale image as ``mono8``.

    :param image: ``(H, W)`` uint8 image
    :param stamp: header time [ns]
    :param frame_id: header frame
    :returns: rosbags ``sensor_msgs__msg__Image``
    :raises ValueError: the image is not a 2-D uint8 array
    """
    array = np.asarray(image)
    if array.ndim != 2 or array.dtype != np.uint8:
        raise ValueError(f'image_message needs an (H, W) uint8 image, got {array.shape} '
                         f'{array.dtype}')
    height, width = array.shape
    return typestore().types[IMAGE](
        header=_header(stamp, frame_id), height=height, width=width, encoding='mono8',
        is_bigendian=0, step=width, data=np.ascontiguousarray(array).reshape(-1).copy())


def compressed_image_message(image: np.ndarray, stamp: int, frame_id: str = 'camera',
                             fmt: str = 'png', jpeg_quality: int = 95) -> Any:
    """Return a ``sensor_msgs/CompressedImage`` of a grayscale image (PNG or JPEG).

    The ``format`` field follows compressed_image_transport: ``'mono8; png compressed mono8'``.

    :param image: ``(H, W)`` uint8 image
    :param stamp: header time [ns]
    :param frame_id: header frame
    :param fmt: ``'png'`` (lossless) or ``'jpeg'``
    :param jpeg_quality: JPEG quality in [1, 100] (ignored for PNG)
    :returns: rosbags ``sensor_msgs__msg__CompressedImage``
    :raises ValueError: bad image, format or quality
    """
    import cv2
    array = np.asarray(image)
    if array.ndim != 2 or array.dtype != np.uint8:
        raise ValueError(f'compressed_image_message needs an (H, W) uint8 image, got '
                         f'{array.shape} {array.dtype}')
    if fmt not in ('png', 'jpeg'):
        raise ValueError(f"compressed image format must be 'png' or 'jpeg', got {fmt!r}")
    if not 1 <= int(jpeg_quality) <= 100:
        raise ValueError(f'jpeg_quality must be in [1, 100], got {jpeg_quality}')
    params = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)] if fmt == 'jpeg' else []
    ok, encoded = cv2.imencode('.png' if fmt == 'png' else '.jpg', array, params)
    if not ok:  # pragma: no cover - OpenCV encodes every uint8 image
        raise ValueError('OpenCV could not encode the image')
    return typestore().types[COMPRESSED_IMAGE](
        header=_header(stamp, frame_id), format=f'mono8; {fmt} compressed mono8',
        data=np.asarray(encoded, dtype=np.uint8).reshape(-1))


def odometry_message(stamp: int, position: Any, orientation_xyzw: Any,
                     linear_velocity: Any = (0.0, 0.0, 0.0),
                     angular_velocity: Any = (0.0, 0.0, 0.0), frame_id: str = 'odom',
                     child_frame_id: str = 'base_link', pose_covariance: Any = None,
                     twist_covariance: Any = None) -> Any:
    """Return a ``nav_msgs/Odometry``.

    :param stamp: header time [ns]
    :param position: ``(3,)`` position of ``child_frame_id`` in ``frame_id`` [m]
    :param orientation_xyzw: ``(4,)`` orientation quaternion (normalised here)
    :param linear_velocity: ``(3,)`` velocity in ``child_frame_id`` [m/s]
    :param angular_velocity: ``(3,)`` angular velocity in ``child_frame_id`` [rad/s]
    :param frame_id: the fixed frame
    :param child_frame_id: the robot's frame
    :param pose_covariance: 36 values (row-major 6x6) or ``None`` for zeros
    :param twist_covariance: 36 values or ``None`` for zeros
    :returns: rosbags ``nav_msgs__msg__Odometry``
    """
    types = typestore().types
    x, y, z = (float(v) for v in np.asarray(position, dtype=float).reshape(3))
    pose = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=x, y=y, z=z),
        orientation=_quaternion(orientation_xyzw))
    twist = types['geometry_msgs/msg/Twist'](linear=_vector3(linear_velocity),
                                             angular=_vector3(angular_velocity))
    return types[ODOMETRY](
        header=_header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=types['geometry_msgs/msg/PoseWithCovariance'](
            pose=pose, covariance=_covariance(pose_covariance, 36)),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](
            twist=twist, covariance=_covariance(twist_covariance, 36)))


def imu_message(stamp: int, orientation_xyzw: Any, angular_velocity: Any = (0.0, 0.0, 0.0),
                linear_acceleration: Any = (0.0, 0.0, 9.80665), frame_id: str = 'base_link',
                orientation_covariance: Any = None, angular_velocity_covariance: Any = None,
                linear_acceleration_covariance: Any = None) -> Any:
    """Return a ``sensor_msgs/Imu``.

    :param stamp: header time [ns]
    :param orientation_xyzw: ``(4,)`` orientation of ``frame_id`` in the world frame
    :param angular_velocity: ``(3,)`` [rad/s] in ``frame_id``
    :param linear_acceleration: ``(3,)`` specific force [m/s^2] in ``frame_id`` (gravity
        included: ``(0, 0, 9.80665)`` at rest on level ground)
    :param frame_id: sensor frame
    :param orientation_covariance: 9 values (row-major 3x3) or ``None`` for zeros
    :param angular_velocity_covariance: 9 values or ``None`` for zeros
    :param linear_acceleration_covariance: 9 values or ``None`` for zeros
    :returns: rosbags ``sensor_msgs__msg__Imu``
    """
    return typestore().types[IMU](
        header=_header(stamp, frame_id), orientation=_quaternion(orientation_xyzw),
        orientation_covariance=_covariance(orientation_covariance, 9),
        angular_velocity=_vector3(angular_velocity),
        angular_velocity_covariance=_covariance(angular_velocity_covariance, 9),
        linear_acceleration=_vector3(linear_acceleration),
        linear_acceleration_covariance=_covariance(linear_acceleration_covariance, 9))


def serialize(message: Any, msgtype: str | None = None) -> bytes:
    """Return the CDR bytes (little endian, with the 4-byte encapsulation header) of a message.

    :param message: a rosbags message object
    :param msgtype: its type; default ``message.__msgtype__``
    :returns: the serialised message
    """
    name = msgtype or getattr(message, '__msgtype__')
    return bytes(typestore().serialize_cdr(message, name))


def deserialize(data: bytes, msgtype: str) -> Any:
    """Decode CDR bytes as a ROS 2 Jazzy message type.

    :param data: serialised message
    :param msgtype: e.g. ``sensor_msgs/msg/Image``
    :returns: rosbags message object
    :raises BagError: unknown type, or the bytes do not decode
    """
    store = typestore()
    if msgtype not in store.fielddefs:
        raise BagError(f'unknown message type {msgtype!r}')
    try:
        return store.deserialize_cdr(bytes(data), msgtype)
    except Exception as error:  # noqa: BLE001 - rosbags raises several kinds
        raise BagError(f'{len(data)} bytes do not decode as {msgtype}: {error!r}') from error


def _as_message(message: Any, msgtype: str | None) -> tuple[Any, str | None]:
    """Turn a RawMessage or raw bytes into a decoded message; pass decoded ones through."""
    data = getattr(message, 'data', None)
    raw_type = getattr(message, 'type', None)
    if isinstance(message, (bytes, bytearray, memoryview)):
        if msgtype is None:
            raise BagError('raw CDR bytes need their message type')
        return deserialize(bytes(message), msgtype), msgtype
    if isinstance(data, bytes) and isinstance(raw_type, str) and hasattr(message, 'log_time_ns'):
        return deserialize(data, raw_type), raw_type
    return message, msgtype or getattr(message, '__msgtype__', None)


def _byte_array(data: Any) -> np.ndarray:
    """Return message byte data as a flat uint8 array.

    Accepts numpy arrays (rosbags), bytes (mcap_ros2), ``array.array('B')`` (rclpy) and lists
    of ints or of one-byte ``bytes``.
    """
    if isinstance(data, np.ndarray):
        return data.reshape(-1).astype(np.uint8, copy=False)
    if isinstance(data, (list, tuple)):
        if data and isinstance(data[0], (bytes, bytearray)):
            return np.frombuffer(b''.join(data), dtype=np.uint8)
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    return np.frombuffer(data, dtype=np.uint8)


def image_from_message(message: Any, msgtype: str | None = None, *,
                       expected_size: tuple[int, int] | None = None,
                       max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Return the ``(H, W)`` uint8 grayscale picture of an Image or CompressedImage message.

    Colour becomes luma (ITU-R BT.601 weights), 16-bit becomes its high byte, Bayer mosaics are
    demosaiced, YUV 4:2:2 keeps its Y samples. The size is checked before any pixel is
    converted or decoded: a raw image's ``width``, ``height`` and ``step`` against its data and
    the limits, a compressed image's header (PNG IHDR, JPEG SOF, ...) against the limits.

    :param message: decoded message (rosbags, mcap_ros2 or rclpy), a ``RawMessage``, or CDR bytes
    :param msgtype: the message type, needed for raw bytes; otherwise guessed from the fields
    :param expected_size: ``(width, height)`` [px] the camera gives; any other size is refused
        (``None``: any size up to ``max_pixels``)
    :param max_pixels: most ``width * height`` [px] accepted
    :returns: ``(H, W)`` uint8 image (a new array, writable)
    :raises ImageMessageError: the data length does not match ``step * height``, the step is
        too short for ``width`` and the encoding, the encoding is not supported, the size is
        not ``expected_size`` or over ``max_pixels``, or compressed data has no readable header
        or does not decode
    :raises BagError: the message is no image, or its CDR bytes do not decode
    """
    try:
        return _image_from_message(message, msgtype, expected_size, max_pixels)
    except BagError as error:
        if hasattr(message, 'log_time_ns') and hasattr(message, 'topic'):
            raise type(error)(f'message on {message.topic} at log time {message.log_time_ns} '
                              f'ns: {error}') from error
        raise


def _image_from_message(message: Any, msgtype: str | None, expected_size: tuple[int, int] | None,
                        max_pixels: int) -> np.ndarray:
    decoded, name = _as_message(message, msgtype)
    if name == COMPRESSED_IMAGE or (name is None and hasattr(decoded, 'format')
                                    and not hasattr(decoded, 'encoding')):
        return _compressed_to_gray(decoded, expected_size, max_pixels)
    if name not in (IMAGE, None) or not hasattr(decoded, 'encoding'):
        raise BagError(f'not an image message: {name or type(decoded).__name__}')
    return _raw_to_gray(decoded, expected_size, max_pixels)


def _check_image_size(what: str, width: int, height: int,
                      expected_size: tuple[int, int] | None, max_pixels: int) -> None:
    """Refuse a ``width`` x ``height`` image that is not the camera's or over the limit."""
    if expected_size is not None and (width, height) != tuple(expected_size):
        raise ImageMessageError(f'{what}: the image is {width}x{height} px but the camera is '
                                f'{expected_size[0]}x{expected_size[1]} px')
    if width * height > max_pixels:
        raise ImageMessageError(f'{what}: {width}x{height} = {width * height} px is over the '
                                f'limit of {max_pixels} px')


def _raw_to_gray(msg: Any, expected_size: tuple[int, int] | None = None,
                 max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    encoding = str(msg.encoding)
    what = f'sensor_msgs/Image {width}x{height} {encoding!r} step {step}'
    if encoding not in _ENCODINGS:
        raise ImageMessageError(f'{what}: unsupported encoding (supported: '
                                f'{", ".join(_ENCODINGS)})')
    if height <= 0 or width <= 0:
        raise ImageMessageError(f'{what}: empty image')
    _check_image_size(what, width, height, expected_size, max_pixels)
    pixel_bytes, layout = _ENCODINGS[encoding]
    if step < width * pixel_bytes:
        raise ImageMessageError(f'{what}: step is shorter than {width} px x {pixel_bytes} '
                                f'bytes')
    held = len(msg.data)
    if held != step * height:
        raise ImageMessageError(f'{what}: needs step x height = {step * height} bytes but '
                                f'holds {held}')
    data = _byte_array(msg.data)
    if data.size != step * height:
        raise ImageMessageError(f'{what}: needs step x height = {step * height} bytes but '
                                f'holds {data.size}')
    rows = data.reshape(height, step)[:, :width * pixel_bytes]
    if layout == 'gray':
        return rows.copy()
    if layout == 'gray16':
        big = bool(getattr(msg, 'is_bigendian', 0))
        values = rows.copy().view('>u2' if big else '<u2')
        return (values >> 8).astype(np.uint8)
    if layout in ('rgb', 'bgr'):
        pixels = rows.reshape(height, width, pixel_bytes).astype(np.float32)
        red, blue = (pixels[..., 0], pixels[..., 2]) if layout == 'rgb' else \
            (pixels[..., 2], pixels[..., 0])
        luma = 0.299 * red + 0.587 * pixels[..., 1] + 0.114 * blue
        gray: np.ndarray = np.clip(np.rint(luma), 0, 255).astype(np.uint8)
        return gray
    if layout.startswith('bayer_'):
        import cv2
        # ROS names the top-left 2x2 pattern; OpenCV names the second row's: cv_bridge's table
        code = {'bayer_rggb': cv2.COLOR_BayerBG2GRAY, 'bayer_bggr': cv2.COLOR_BayerRG2GRAY,
                'bayer_gbrg': cv2.COLOR_BayerGR2GRAY, 'bayer_grbg': cv2.COLOR_BayerGB2GRAY}
        return cv2.cvtColor(np.ascontiguousarray(rows), code[layout])
    pairs = rows.reshape(height, width, 2)  # uyvy: U Y V Y ...; yuyv: Y U Y V ...
    return pairs[..., 1].copy() if layout == 'uyvy' else pairs[..., 0].copy()


_JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                       0xCF})


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` from the first SOF segment of a JPEG, or None."""
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return None  # not at a marker: a broken segment length
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a segment
            at += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or scan data before any frame header
            return None
        (length,) = struct.unpack_from('>H', data, at + 2)
        if marker in _JPEG_SOF:
            if at + 9 > len(data) or length < 7:
                return None
            height, width = struct.unpack_from('>HH', data, at + 5)
            return (width, height) if height else None  # 0: height set later (DNL)
        at += 2 + length
    return None


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` from the first IFD of a TIFF, or None."""
    order = '<' if data[:2] == b'II' else '>'
    if len(data) < 8:
        return None
    (ifd,) = struct.unpack_from(f'{order}I', data, 4)
    if ifd + 2 > len(data):
        return None
    (entries,) = struct.unpack_from(f'{order}H', data, ifd)
    size: dict[int, int] = {}
    for k in range(entries):
        at = ifd + 2 + 12 * k
        if at + 12 > len(data):
            return None
        tag, kind = struct.unpack_from(f'{order}HH', data, at)
        if tag in (256, 257):
            if kind == 3:
                (size[tag],) = struct.unpack_from(f'{order}H', data, at + 8)
            elif kind == 4:
                (size[tag],) = struct.unpack_from(f'{order}I', data, at + 8)
            else:
                return None
    return (size[256], size[257]) if len(size) == 2 else None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` of a WebP (lossy, lossless or extended), or None."""
    chunk = data[12:16]
    if chunk == b'VP8 ' and len(data) >= 30 and data[23:26] == b'\x9d\x01\x2a':
        width, height = struct.unpack_from('<HH', data, 26)
        return width & 0x3FFF, height & 0x3FFF
    if chunk == b'VP8L' and len(data) >= 25 and data[20] == 0x2F:
        (bits,) = struct.unpack_from('<I', data, 21)
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b'VP8X' and len(data) >= 30:
        return (int.from_bytes(data[24:27], 'little') + 1,
                int.from_bytes(data[27:30], 'little') + 1)
    return None


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` from a binary PGM/PPM/PBM header, or None."""
    tokens: list[bytes] = []
    for line in data[:1024].split(b'\n'):
        tokens.extend(line.split(b'#', 1)[0].split())
        if len(tokens) >= 3:
            break
    if len(tokens) < 3 or not (tokens[1].isdigit() and tokens[2].isdigit()):
        return None
    return int(tokens[1]), int(tokens[2])


def compressed_image_size(data: bytes) -> tuple[str, int, int] | None:
    """Return ``(format, width, height)`` read from a compressed image's header, or None.

    Reads only the first bytes (PNG IHDR, JPEG SOF segment, TIFF first IFD, WebP frame
    header, BMP info header, PNM header); nothing is decoded.

    :param data: the compressed bytes
    :returns: ``('png' | 'jpeg' | 'tiff' | 'webp' | 'bmp' | 'pnm', width [px], height [px])``,
        or None for another format or a header that is cut or broken
    """
    try:
        if data[:8] == b'\x89PNG\r\n\x1a\n' and data[12:16] == b'IHDR' and len(data) >= 24:
            width, height = struct.unpack_from('>II', data, 16)
            return 'png', width, height
        if data[:2] == b'\xff\xd8':
            size = _jpeg_size(data)
            return None if size is None else ('jpeg', *size)
        if data[:4] in (b'II*\x00', b'MM\x00*'):
            size = _tiff_size(data)
            return None if size is None else ('tiff', *size)
        if data[:4] == b'RIFF' and data[8:12] == b'WEBP':
            size = _webp_size(data)
            return None if size is None else ('webp', *size)
        if data[:2] == b'BM' and len(data) >= 26:
            (info,) = struct.unpack_from('<I', data, 14)
            if info == 12:
                width, height = struct.unpack_from('<HH', data, 18)
            else:
                width, height = struct.unpack_from('<ii', data, 18)
            return 'bmp', abs(width), abs(height)
        if data[:1] == b'P' and data[1:2] in (b'4', b'5', b'6'):
            size = _pnm_size(data)
            return None if size is None else ('pnm', *size)
    except struct.error:
        return None
    return None


def _compressed_to_gray(msg: Any, expected_size: tuple[int, int] | None = None,
                        max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    import cv2
    fmt = str(getattr(msg, 'format', ''))
    what = f'sensor_msgs/CompressedImage format {fmt!r}'
    if 'compressedDepth' in fmt:
        raise ImageMessageError(f'{what}: depth images are not supported')
    data = _byte_array(msg.data)
    if data.size == 0:
        raise ImageMessageError(f'{what}: no data')
    size = compressed_image_size(data.tobytes())  # a JPEG's frame header may come late
    if size is None:
        raise ImageMessageError(f'{what}: {data.size} bytes do not decode: no readable PNG, '
                                'JPEG, TIFF, WebP, BMP or PNM header (the size must be known '
                                'before decoding)')
    kind, width, height = size
    if width <= 0 or height <= 0:
        raise ImageMessageError(f'{what}: the {kind} header says {width}x{height} px')
    _check_image_size(f'{what} ({kind} header)', width, height, expected_size, max_pixels)
    try:
        image = cv2.imdecode(np.ascontiguousarray(data), cv2.IMREAD_GRAYSCALE)
    except cv2.error as error:
        raise ImageMessageError(f'{what}: {data.size} bytes do not decode: '
                                f'{str(error).strip().splitlines()[-1]}') from error
    if image is None or image.size == 0:
        raise ImageMessageError(f'{what}: {data.size} bytes do not decode as an image')
    if image.shape != (height, width):
        raise ImageMessageError(f'{what}: the {kind} header says {width}x{height} px but it '
                                f'decodes to {image.shape[1]}x{image.shape[0]}')
    return image


def pose_from_odometry(message: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(position (3,) [m], orientation (4,) xyzw)`` of a ``nav_msgs/Odometry``.

    :param message: decoded message, ``RawMessage`` or CDR bytes (type assumed Odometry)
    :returns: position and unit quaternion
    :raises BagError: not decodable as Odometry
    """
    msg, _ = _as_message(message, ODOMETRY)
    pose = msg.pose.pose
    position = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=float)
    q = pose.orientation
    return position, np.array([q.x, q.y, q.z, q.w], dtype=float)


def orientation_from_imu(message: Any) -> np.ndarray:
    """Return the ``(4,)`` xyzw orientation quaternion of a ``sensor_msgs/Imu``.

    :param message: decoded message, ``RawMessage`` or CDR bytes (type assumed Imu)
    :returns: quaternion as recorded
    :raises BagError: not decodable as Imu
    """
    msg, _ = _as_message(message, IMU)
    q = msg.orientation
    return np.array([q.x, q.y, q.z, q.w], dtype=float)
