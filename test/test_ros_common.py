"""Shared node pieces (ltmap_ros.ros.qos, .parameters, .conversions, .diagnostics).

QoS profiles, declared parameters bound to a config, message conversions (images without
cv_bridge, yaw, twists, JSON state, time), error counting.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Iterator

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image, Imu
from std_msgs.msg import String

from ltmap_ros.core import angles
from ltmap_ros.core.errors import ConfigError, MessageError
from ltmap_ros.params import parameter, parameter_specs, validate_fields
from ltmap_ros.ros import conversions, diagnostics, parameters, qos
from ros_support import RosTestContext


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


# ---------------------------------------------------------------------------------- QoS

def test_qos_profiles() -> None:
    assert qos.sensor_qos().reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos.sensor_qos('reliable', 3).reliability == ReliabilityPolicy.RELIABLE
    assert qos.sensor_qos('reliable', 3).depth == 3
    latched = qos.latched_qos()
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1
    assert qos.command_qos().reliability == ReliabilityPolicy.RELIABLE
    assert qos.command_qos().depth == 10
    with pytest.raises(ConfigError, match='reliability must be one of'):
        qos.sensor_qos('sometimes')
    with pytest.raises(ConfigError, match='depth'):
        qos.sensor_qos('reliable', 0)


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class _Table:
    """A node parameter table as the nodes declare theirs (ltmap_ros.params)."""

    speed: float = parameter(1.0, 'Speed.', unit='m/s', low=-2.0, high=2.0)
    name: str = parameter('a', 'A name.', choices=('a', 'b'))
    items: tuple[str, ...] = parameter((), 'Some topics.', runtime='never')
    count: int = parameter(3, 'A count.', low=0, high=10, runtime='restart')

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.speed == 0.0:
            raise ConfigError('speed must not be 0.0')


SPECS = parameter_specs(_Table)


def test_descriptors_follow_the_table() -> None:
    speed, name, items, count = (parameters.descriptor(spec) for spec in SPECS)
    assert speed.type == ParameterType.PARAMETER_DOUBLE
    assert speed.floating_point_range[0].to_value == 2.0
    assert speed.description == 'Speed [m/s].' and not speed.read_only
    assert count.type == ParameterType.PARAMETER_INTEGER
    assert count.integer_range[0].from_value == 0 and not count.read_only
    assert items.type == ParameterType.PARAMETER_STRING_ARRAY
    assert items.read_only   # run-time rule 'never'
    assert 'one of: a, b' in name.additional_constraints
    with pytest.raises(ConfigError, match='run-time rule'):
        parameter(1, 'Bad.', runtime='sometimes')


def test_node_parameters_validate_then_apply(ros: RosTestContext) -> None:
    changes: list[tuple[Any, Any, frozenset[str]]] = []
    node = ros.add(Node('params_probe', context=ros.context, parameter_overrides=[
        Parameter('items', value=['/x', '/y'])]))
    params = parameters.NodeParameters(node, _Table,
                                       lambda old, new, names: changes.append((old, new, names)))
    assert params.config == _Table(1.0, 'a', ('/x', '/y'), 3)
    assert params.runtime(['speed', 'count']) == {'live', 'restart'}
    refused = node.set_parameters([Parameter('name', value='c')])[0]
    assert not refused.successful and "'name' is 'c'; allowed: one of a|b" in refused.reason
    refused = node.set_parameters([Parameter('speed', value=0.0)])[0]
    assert not refused.successful and 'speed must not be 0.0' in refused.reason
    refused = node.set_parameters([Parameter('speed', value=5.0)])[0]
    assert not refused.successful and 'out of range' in refused.reason
    refused = node.set_parameters([Parameter('items', value=['/z'])])[0]
    assert not refused.successful and 'read-only' in refused.reason
    assert params.config.speed == 1.0 and params.config.name == 'a' and not changes
    assert node.set_parameters([Parameter('speed', value=-1.5)])[0].successful
    assert params.config.speed == -1.5
    assert changes == [(_Table(1.0, 'a', ('/x', '/y'), 3),
                        _Table(-1.5, 'a', ('/x', '/y'), 3), frozenset({'speed'}))]


def test_empty_string_array_default_is_declared_as_string_array(ros: RosTestContext) -> None:
    node = ros.add(Node('array_probe', context=ros.context))
    values = parameters.declare_parameters(node, SPECS)
    assert values['items'] == ()
    parameter = node.get_parameter('items')
    assert parameter.type_ == Parameter.Type.STRING_ARRAY and list(parameter.value) == []
    assert node.describe_parameter('items').read_only


def test_bad_initial_values_raise_config_error(ros: RosTestContext) -> None:
    node = ros.add(Node('bad_probe', context=ros.context, parameter_overrides=[
        Parameter('speed', value=9.0)]))
    with pytest.raises(ConfigError, match="parameter 'speed'"):
        parameters.declare_parameters(node, SPECS)
    node2 = ros.add(Node('bad_probe2', context=ros.context, parameter_overrides=[
        Parameter('count', value=2.5)]))
    with pytest.raises(ConfigError, match="parameter 'count'"):
        parameters.declare_parameters(node2, SPECS)


# ------------------------------------------------------------------------------- images

@pytest.mark.parametrize('encoding, dtype, channels', [
    ('mono8', np.uint8, 1), ('mono16', np.uint16, 1), ('bgr8', np.uint8, 3),
    ('rgba8', np.uint8, 4), ('32FC1', np.float32, 1)])
def test_image_round_trip(rng: np.random.Generator, encoding: str, dtype: Any,
                          channels: int) -> None:
    shape = (7, 5) if channels == 1 else (7, 5, channels)
    if np.dtype(dtype).kind == 'f':
        pixels = rng.standard_normal(shape).astype(dtype)
    else:
        pixels = rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)
    msg = conversions.array_to_image(pixels, frame_id='camera', encoding=encoding)
    assert (msg.height, msg.width, msg.encoding, msg.header.frame_id) == (7, 5, encoding,
                                                                          'camera')
    assert msg.step == 5 * channels * np.dtype(dtype).itemsize
    little = np.dtype(dtype).newbyteorder('<')
    packed = np.frombuffer(bytes(msg.data), dtype=little).reshape(shape)
    np.testing.assert_array_equal(packed, pixels)   # packed rows, little endian
    if encoding in ('mono8', 'mono16'):   # the one decoder: 16 bit becomes its high byte
        expected = pixels if dtype == np.uint8 else (pixels >> 8).astype(np.uint8)
        np.testing.assert_array_equal(conversions.image_to_gray(msg), expected)


def test_image_with_row_padding_and_big_endian() -> None:
    values = np.arange(12, dtype='>u2').reshape(3, 4)
    msg = Image(height=3, width=4, encoding='mono16', is_bigendian=1, step=10)
    rows = [values[r].tobytes() + b'\xff\xee' for r in range(3)]
    msg.data = b''.join(rows)
    np.testing.assert_array_equal(conversions.image_to_gray(msg), (values >> 8).astype(np.uint8))


def test_broken_images_raise_message_error() -> None:
    short = Image(height=480, width=640, encoding='rgb8', step=1920)
    short.data = bytes(30)  # as in the many_types bag
    with pytest.raises(MessageError, match='needs'):
        conversions.image_to_gray(short)
    with pytest.raises(MessageError, match='unsupported encoding'):
        conversions.image_to_gray(Image(height=1, width=1, encoding='weird', step=1, data=b'x'))
    with pytest.raises(MessageError, match='step is shorter'):
        conversions.image_to_gray(Image(height=1, width=4, encoding='mono8', step=2, data=b'xx'))
    jpeg_header = CompressedImage(format='jpeg')
    jpeg_header.data = b'\xff\xd8\xff\xe0' + bytes(6)
    with pytest.raises(MessageError):
        conversions.image_to_gray(jpeg_header)
    with pytest.raises(MessageError, match='not a mono8 image'):
        conversions.array_to_image(np.zeros((2, 2, 3), np.uint8), encoding='mono8')


def test_nodes_refuse_an_image_that_does_not_fit_the_camera_before_decoding() -> None:
    # the teach and repeat nodes pass their camera's size: a compressed image claiming
    # another size (a decompression bomb, or the wrong camera) is refused from its header
    gray = np.zeros((48, 64), dtype=np.uint8)
    png = conversions.gray_to_compressed(gray, image_format='png')
    np.testing.assert_array_equal(conversions.image_to_gray(png, (64, 48)), gray)
    with pytest.raises(MessageError, match='64x48|64 x 48|expected'):
        conversions.image_to_gray(png, (640, 640))
    with pytest.raises(MessageError):
        conversions.image_to_gray(conversions.array_to_image(gray), (640, 640))

    @dataclass
    class Camera:
        width: int
        height: int

    @dataclass
    class Extractor:
        camera: Camera

    assert conversions.camera_size(Extractor(Camera(640, 480))) == (640, 480)
    assert conversions.camera_size(None) is None


def test_gray_from_colour_and_compressed(rng: np.random.Generator) -> None:
    gray = rng.integers(0, 256, size=(16, 24), dtype=np.uint8)
    back = conversions.image_to_gray(conversions.array_to_image(gray))
    np.testing.assert_array_equal(back, gray)
    png = conversions.gray_to_compressed(gray, image_format='png')
    assert png.format == 'png'
    np.testing.assert_array_equal(conversions.image_to_gray(png), gray)  # PNG is lossless
    colour = np.zeros((2, 2, 3), np.uint8)
    colour[..., 2] = 255  # pure red in BGR order
    luma = conversions.image_to_gray(conversions.array_to_image(colour))  # bgr8 by default
    assert np.all(luma == round(0.299 * 255))
    rgb = conversions.array_to_image(colour[..., ::-1].copy(), encoding='rgb8')
    np.testing.assert_array_equal(conversions.image_to_gray(rgb), luma)


# ------------------------------------------------------------------------------ yaw, twist

@pytest.mark.parametrize('yaw', [0.0, 0.3, -2.0, math.pi - 1e-6, 3.0])
def test_yaw_round_trip(yaw: float) -> None:
    assert angles.yaw_from_quaternion(*angles.quaternion_from_yaw(yaw)) == pytest.approx(yaw)
    x, y, z, w = angles.quaternion_from_yaw(yaw)
    assert angles.yaw_from_quaternion(2 * x, 2 * y, 2 * z, 2 * w) == pytest.approx(yaw)


def test_yaw_of_odometry_and_imu() -> None:
    odom = Odometry()
    q = angles.quaternion_from_yaw(1.25)
    (odom.pose.pose.orientation.x, odom.pose.pose.orientation.y,
     odom.pose.pose.orientation.z, odom.pose.pose.orientation.w) = q
    assert conversions.odometry_yaw(odom) == pytest.approx(1.25)
    imu = Imu()
    imu.orientation.z, imu.orientation.w = q[2], q[3]
    assert conversions.imu_yaw(imu) == pytest.approx(1.25)
    imu.orientation_covariance[0] = -1.0
    with pytest.raises(MessageError, match='no orientation'):
        conversions.imu_yaw(imu)
    with pytest.raises(MessageError, match='invalid orientation'):
        angles.yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(MessageError, match='invalid orientation'):
        angles.yaw_from_quaternion(math.nan, 0.0, 0.0, 1.0)


def test_twist_building_and_reading() -> None:
    plain = conversions.make_twist((0.5, 0.0, 0.0), (0.0, 0.0, -0.2))
    assert isinstance(plain, Twist) and plain.linear.x == 0.5 and plain.angular.z == -0.2
    stamped = conversions.make_twist((0.1, 0.2, 0.3), (0.4, 0.5, 0.6), stamped=True,
                                     stamp=conversions.time_msg(1_500_000_000), frame_id='base')
    assert isinstance(stamped, TwistStamped) and stamped.header.frame_id == 'base'
    assert conversions.time_ns(stamped.header.stamp) == 1_500_000_000
    linear, angular = conversions.twist_components(stamped)
    np.testing.assert_array_equal(linear, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(angular, [0.4, 0.5, 0.6])
    with pytest.raises(MessageError):
        conversions.make_twist((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    bad = Twist()
    bad.angular.z = math.inf
    with pytest.raises(MessageError):
        conversions.twist_components(bad)


# ------------------------------------------------------------------------ JSON and time

def test_json_state_is_strict_and_sorted() -> None:
    msg = conversions.json_message({'b': np.float64(1.5), 'a': math.nan, 'c': np.arange(2),
                                    'd': {'e': math.inf}})
    assert isinstance(msg, String)
    assert msg.data == '{"a":null,"b":1.5,"c":[0,1],"d":{"e":null}}'
    assert conversions.parse_json_message(msg) == {'a': None, 'b': 1.5, 'c': [0, 1],
                                                   'd': {'e': None}}
    with pytest.raises(MessageError):
        conversions.parse_json_message(String(data='[1, 2]'))
    with pytest.raises(MessageError):
        conversions.parse_json_message(String(data='{nope'))


def test_time_conversions() -> None:
    stamp = conversions.time_msg(12_345_678_901)
    assert (stamp.sec, stamp.nanosec) == (12, 345_678_901)
    assert conversions.time_ns(stamp) == 12_345_678_901


# -------------------------------------------------------------------------- error counter

class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)


def test_error_counter_counts_every_error_but_logs_throttled() -> None:
    logger = _Logger()
    counter = diagnostics.ErrorCounter(logger, 'image conversion', period_s=3600.0)
    for i in range(5):
        counter.record(ValueError(f'bad {i}'))
    assert counter.count == 5
    assert logger.lines == ['image conversion failed (1 so far): bad 0']
    every = diagnostics.ErrorCounter(logger, 'x', period_s=0.0)
    every.record(ValueError('a'))
    every.record(ValueError('b'))
    assert logger.lines[-2:] == ['x failed (1 so far): a', 'x failed (2 so far): b']


def test_image_times_keep_the_percentiles_of_the_last_images() -> None:
    times = diagnostics.ImageTimes(window=100)
    assert times.processed == 0 and all(math.isnan(v) for v in times.summary().values())
    for i in range(150):       # the first 50 fall out of the window
        times.add(wait_s=0.001 * i, processing_s=0.5 if i < 50 else 0.002)
    summary = times.summary()
    assert times.processed == 150
    assert summary['wait_p50_ms'] == pytest.approx(99.5)
    assert summary['wait_p99_ms'] == pytest.approx(148.01)
    assert summary['processing_p50_ms'] == summary['processing_p99_ms'] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        diagnostics.ImageTimes(window=0)
