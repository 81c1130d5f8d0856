"""BagWriter, the CDR message helpers, robust image decoding, and the synthetic bag generator."""

from __future__ import annotations

import array
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from ltmap_ros.bag import messages as M
from ltmap_ros.bag.reader import BagReader, RawMessage
from ltmap_ros.bag.writer import BagWriter
from ltmap_ros.core.errors import BagError, ConfigError
from ltmap_ros.synth.bag import SyntheticBagConfig, write_synthetic_bag

CAMERA = Path(__file__).resolve().parents[1] / 'config' / 'camera_catadioptric.yaml'


# ---------------------------------------------------------------------------- BagWriter

def test_writer_refuses_and_checks(tmp_path: Path) -> None:
    (tmp_path / 'taken').mkdir()
    with pytest.raises(BagError, match='refusing to overwrite'):
        BagWriter(tmp_path / 'taken')
    with pytest.raises(BagError, match='storage'):
        BagWriter(tmp_path / 'a', storage='zip')
    with pytest.raises(BagError, match='no such folder'):
        BagWriter(tmp_path / 'missing' / 'bag')
    with BagWriter(tmp_path / 'b', custom_data={'who': 'test'}) as writer:
        writer.add_topic('/odom', M.ODOMETRY)
        with pytest.raises(BagError, match='added twice'):
            writer.add_topic('/odom', M.ODOMETRY)
        with pytest.raises(BagError, match='unknown message type'):
            writer.add_topic('/x', 'no_msgs/msg/Nothing')
        with pytest.raises(BagError, match='was not added'):
            writer.write('/imu', 0, b'')
        with pytest.raises(BagError, match='negative'):
            writer.write('/odom', -1, b'')
        writer.write('/odom', 5, M.odometry_message(5, (1, 2, 3), (0, 0, 0, 1)))
    with pytest.raises(BagError, match='after close'):
        writer.write('/odom', 6, b'')
    metadata = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())
    assert metadata['rosbag2_bagfile_information']['custom_data'] == {'who': 'test'}
    with BagReader(tmp_path / 'b') as reader:
        message = next(reader.messages())
        position, _ = M.pose_from_odometry(reader.decode(message))
        np.testing.assert_allclose(position, [1, 2, 3])


# ---------------------------------------------------------------------------- messages

def test_message_builders_round_trip() -> None:
    stamp = 1_700_000_123_456_789_012
    image = (np.arange(30 * 40) % 256).astype(np.uint8).reshape(30, 40)
    raw = M.deserialize(M.serialize(M.image_message(image, stamp, 'cam')), M.IMAGE)
    assert (raw.height, raw.width, raw.encoding, raw.step) == (30, 40, 'mono8', 40)
    assert raw.header.frame_id == 'cam' and M.stamp_ns(raw.header.stamp) == stamp
    np.testing.assert_array_equal(M.image_from_message(raw), image)
    for fmt in ('png', 'jpeg'):
        data = M.serialize(M.compressed_image_message(image, stamp, fmt=fmt))
        decoded = M.image_from_message(data, M.COMPRESSED_IMAGE)
        assert decoded.shape == image.shape
        tolerance = 0 if fmt == 'png' else 12
        assert np.abs(decoded.astype(int) - image).max() <= tolerance
    odom = M.deserialize(M.serialize(M.odometry_message(
        stamp, (1.0, -2.0, 0.5), (0, 0, 2, 2), (0.3, 0, 0), (0, 0, -0.1))), M.ODOMETRY)
    assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
    assert odom.twist.twist.linear.x == pytest.approx(0.3)
    _, q = M.pose_from_odometry(odom)
    np.testing.assert_allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)])  # normalised
    imu = M.deserialize(M.serialize(M.imu_message(stamp, (0, 0, 0, 1), (0, 0, 0.2))), M.IMU)
    assert imu.linear_acceleration.z == pytest.approx(9.80665)
    np.testing.assert_allclose(M.orientation_from_imu(imu), [0, 0, 0, 1])
    assert M.split_stamp(-1) == (-1, 999_999_999)
    with pytest.raises(ValueError):
        M.image_message(np.zeros((2, 2, 3), np.uint8), 0)
    with pytest.raises(BagError, match='unknown message type'):
        M.deserialize(b'\x00\x01\x00\x00', 'nope/msg/Nope')
    with pytest.raises(BagError, match='do not decode'):
        M.deserialize(b'\x00\x01\x00\x00\x01', M.ODOMETRY)


def _image(encoding: str, data: bytes, width: int, height: int, step: int,
           big: int = 0) -> SimpleNamespace:
    return SimpleNamespace(height=height, width=width, encoding=encoding, step=step,
                           is_bigendian=big, data=data)


def test_image_decoding_of_every_encoding() -> None:
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    gray = M.image_from_message(_image('rgb8', rgb.tobytes(), 3, 2, 9))
    assert np.all(gray == round(0.299 * 200))
    bgr = M.image_from_message(_image('bgr8', rgb.tobytes(), 3, 2, 9))
    assert np.all(bgr == round(0.114 * 200))  # the same bytes read as blue
    padded = np.zeros((2, 12), np.uint8)  # step longer than width * 4: rows are padded
    padded[:, :12] = 100
    assert np.all(M.image_from_message(_image('bgra8', padded.tobytes(), 2, 2, 12)) == 100)
    sixteen = np.array([[0x1234, 0xFF00]], dtype='>u2')
    assert M.image_from_message(_image('mono16', sixteen.tobytes(), 2, 1, 4, big=1)).tolist() \
        == [[0x12, 0xFF]]
    little = sixteen.astype('<u2')
    assert M.image_from_message(_image('16UC1', little.tobytes(), 2, 1, 4)).tolist() == \
        [[0x12, 0xFF]]
    uyvy = bytes([10, 50, 20, 60])  # U Y V Y: the Y samples are 50 and 60
    assert M.image_from_message(_image('uyvy', uyvy, 2, 1, 4)).tolist() == [[50, 60]]
    assert M.image_from_message(_image('yuv422_yuy2', uyvy, 2, 1, 4)).tolist() == [[10, 20]]
    bayer = np.full((4, 4), 77, np.uint8)
    assert np.all(M.image_from_message(_image('bayer_rggb8', bayer.tobytes(), 4, 4, 4)) == 77)
    # rclpy messages carry array.array data, some tools lists of ints
    mono = array.array('B', [1, 2, 3, 4])
    assert M.image_from_message(_image('mono8', mono, 2, 2, 2)).tolist() == [[1, 2], [3, 4]]
    assert M.image_from_message(_image('8UC1', [5, 6], 2, 1, 2)).tolist() == [[5, 6]]


@pytest.mark.parametrize('message, match', [
    (_image('rgb8', bytes(30), 640, 480, 1920), '921600 bytes but holds 30'),
    (_image('mono8', bytes(4), 4, 1, 2), 'step is shorter'),
    (_image('32FC1', bytes(16), 2, 2, 8), 'unsupported encoding'),
    (_image('mono8', b'', 0, 0, 0), 'empty image'),
    (SimpleNamespace(format='jpeg', data=bytes([255, 216, 255, 224])), 'do not decode'),
    (SimpleNamespace(format='png', data=b''), 'no data'),
    (SimpleNamespace(format='16UC1; compressedDepth', data=b'12'), 'depth'),
])
def test_bad_images_raise_bag_error(message: object, match: str) -> None:
    with pytest.raises(BagError, match=match):
        M.image_from_message(message)


def test_raw_message_errors_name_the_message() -> None:
    raw = RawMessage('/cam', M.IMAGE, 42, M.serialize(M.image_message(np.zeros((2, 2), np.uint8),
                                                                      0))[:-2])
    with pytest.raises(BagError, match='/cam at log time 42 ns'):
        M.image_from_message(raw)
    with pytest.raises(BagError, match='not an image'):
        M.image_from_message(M.odometry_message(0, (0, 0, 0), (0, 0, 0, 1)))


# ---------------------------------------------------------------------------- synthetic bags

@pytest.mark.parametrize('compressed', [False, True])
def test_synthetic_bag(tmp_path: Path, compressed: bool) -> None:
    config = SyntheticBagConfig(seed=4, route_kind='straight', length_m=2.0, rate_hz=4.0,
                                state_rate_hz=20.0, speed_m_s=0.5, camera_scale=0.25,
                                compressed=compressed)
    calls = []
    summary = write_synthetic_bag(tmp_path / 'bag', config, CAMERA,
                                  progress=lambda done, total: calls.append((done, total)))
    assert summary.frames == len(calls) and calls[-1][0] == calls[-1][1]
    assert summary.distance_m == pytest.approx(2.0)
    with BagReader(tmp_path / 'bag') as reader:
        expected = M.COMPRESSED_IMAGE if compressed else M.IMAGE
        assert reader.topics['/camera/image_raw'].type == expected
        assert {t: i.count for t, i in reader.topics.items()} == summary.counts
        assert summary.counts['/odom'] == summary.counts['/imu'] > summary.frames
        stamps = [m.log_time_ns for m in reader.messages()]
        assert stamps == sorted(stamps)
        assert reader.duration_s == pytest.approx(summary.duration_s)
        positions = np.array([M.pose_from_odometry(m)[0] for m in reader.messages(['/odom'])])
        np.testing.assert_allclose(positions[:, 1:], 0.0, atol=1e-9)  # on the straight route
        assert positions[0, 0] == pytest.approx(0.0) and positions[-1, 0] == pytest.approx(2.0)
        assert np.all(np.diff(positions[:, 0]) >= -1e-12)
        odom = [M.pose_from_odometry(m)[1] for m in reader.messages(['/odom'])]
        imu = [M.orientation_from_imu(m) for m in reader.messages(['/imu'])]
        np.testing.assert_allclose(odom, imu)
        for message in reader.messages(['/camera/image_raw']):
            image = M.image_from_message(message)
            assert image.shape == (160, 160) and image.std() > 10
            decoded = reader.decode(message)
            assert decoded.header.frame_id == 'camera'
            assert M.stamp_ns(decoded.header.stamp) == message.log_time_ns
    camera = yaml.safe_load((tmp_path / 'bag' / 'camera.yaml').read_text())
    assert camera['width'] == 160
    made = yaml.safe_load((tmp_path / 'bag' / 'synthetic.yaml').read_text())
    assert made['seed'] == 4 and made['route_kind'] == 'straight'
    with pytest.raises(BagError, match='refusing to overwrite'):
        write_synthetic_bag(tmp_path / 'bag', config, CAMERA)


def test_synthetic_bag_frames_limit_and_curved_route(tmp_path: Path) -> None:
    config = SyntheticBagConfig(seed=1, route_kind='s_curve', length_m=30.0, rate_hz=2.0,
                                state_rate_hz=10.0, speed_m_s=2.0, accel_m_s2=4.0,
                                camera_scale=0.25, max_frames=10)
    summary = write_synthetic_bag(tmp_path / 'bag', config, CAMERA)
    assert summary.frames == 10 and summary.duration_s == pytest.approx(4.5)
    with BagReader(tmp_path / 'bag') as reader:
        odom = [reader.decode(m) for m in reader.messages(['/odom'])]
    yaw = np.unwrap([2 * math.atan2(o.pose.pose.orientation.z, o.pose.pose.orientation.w)
                     for o in odom])
    rate = np.array([o.twist.twist.angular.z for o in odom])
    assert np.abs(rate).max() > 0.1  # the s-curve turns
    # the recorded yaw rate is the rate of the recorded heading
    np.testing.assert_allclose(np.diff(yaw) / 0.1, (rate[1:] + rate[:-1]) / 2, atol=0.01)
    speed = np.array([o.twist.twist.linear.x for o in odom])
    step = np.linalg.norm(np.diff([[o.pose.pose.position.x, o.pose.pose.position.y]
                                   for o in odom], axis=0), axis=1)
    np.testing.assert_allclose(step / 0.1, (speed[1:] + speed[:-1]) / 2, atol=0.02)


def test_synthetic_bag_config_validation() -> None:
    with pytest.raises(ConfigError, match='rate_hz'):
        SyntheticBagConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match='route kind'):
        SyntheticBagConfig(route_kind='spiral')
    with pytest.raises(ConfigError, match='max_frames'):
        SyntheticBagConfig(max_frames=0)
    with pytest.raises(ConfigError, match='compression'):
        SyntheticBagConfig(compression='gif')
