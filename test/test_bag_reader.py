"""BagReader: counts checked by iterating, against the mcap library's summary, on real bags."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
import shutil

import numpy as np
import pytest
import yaml

from ltmap_ros.bag import messages as M
from ltmap_ros.bag.reader import BagReader, RawMessage
from ltmap_ros.core.errors import BagError

SHARED_BAGS = ('nav2_turtlebot', 'many_types_dummy_images', 'split_bag', 'cdr_test')


def iterated_counts(reader: BagReader, **kwargs) -> Counter:
    """Count messages per topic by iterating (the check never trusts a stored count)."""
    return Counter(message.topic for message in reader.messages(**kwargs))


def mcap_library_counts(folder: Path) -> Counter | None:
    """Per-topic counts from the mcap library's own summary statistics, summed over files."""
    from mcap.reader import make_reader
    counts: Counter = Counter()
    for path in sorted(folder.glob('*.mcap')):
        with path.open('rb') as handle:
            summary = make_reader(handle).get_summary()
        if summary is None or summary.statistics is None:
            return None
        for channel_id, count in summary.statistics.channel_message_counts.items():
            counts[summary.channels[channel_id].topic] += count
    return counts


def metadata_counts(folder: Path) -> Counter:
    """Per-topic counts that rosbag2 wrote into metadata.yaml."""
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return Counter({entry['topic_metadata']['name']: entry['message_count']
                    for entry in info['topics_with_message_count']})


def assert_log_time_order(reader: BagReader) -> int:
    last = -1
    total = 0
    for message in reader.messages():
        assert message.log_time_ns >= last
        assert reader.start_ns <= message.log_time_ns <= reader.end_ns
        last = message.log_time_ns
        total += 1
    return total


# ---------------------------------------------------------------------------- the shared bags

@pytest.mark.parametrize('name', SHARED_BAGS)
def test_shared_bag_counts_equal_mcap_summary(shared_data: Path, name: str) -> None:
    folder = shared_data / 'bags' / name
    with BagReader(folder) as reader:
        counted = iterated_counts(reader)
        assert counted == Counter({t: i.count for t, i in reader.topics.items()})
        assert sum(counted.values()) == reader.message_count > 0
        library = mcap_library_counts(folder)
        if library is not None:
            assert counted == library
        if (folder / 'metadata.yaml').is_file():
            assert counted == metadata_counts(folder)
        assert assert_log_time_order(reader) == reader.message_count
        assert reader.warnings == []


def test_nav2_turtlebot_counts_from_readme(shared_data: Path) -> None:
    # a single .mcap without metadata.yaml, given as its folder and as the file
    folder = shared_data / 'bags' / 'nav2_turtlebot'
    expected = {'/odom': 2639, '/tf': 5422, '/tf_static': 1, '/amcl_pose': 135}
    for path in (folder, folder / 'nav2_turtlebot.mcap'):
        with BagReader(path) as reader:
            assert dict(iterated_counts(reader)) == expected
            assert reader.topics['/odom'].type == 'nav_msgs/msg/Odometry'
            assert reader.topics['/amcl_pose'].serialization == 'cdr'
            assert 97.0 < reader.duration_s < 98.0


def test_split_bag_is_merged_in_log_time_order(shared_data: Path) -> None:
    folder = shared_data / 'bags' / 'split_bag'
    with BagReader(folder) as reader:
        assert len(reader.files) == 5
        stamps = [m.log_time_ns for m in reader.messages()]
        assert stamps == sorted(stamps)
        assert len(stamps) == 6074
        # messages come from every file: the first and last files' time ranges are both covered
        assert stamps[0] == 1000 and stamps[-1] == 2998
        subset = iterated_counts(reader, topics=['AAA', 'HHH'])
        assert subset == Counter({'AAA': 804, 'HHH': 726})
        later = list(reader.messages(topics=['AAA'], start_ns=2000, end_ns=2500))
        assert later and all(2000 <= m.log_time_ns < 2500 for m in later)
        assert len(later) == sum(1 for m in reader.messages(['AAA'])
                                 if 2000 <= m.log_time_ns < 2500)
        assert list(reader.messages(topics=[])) == []
        text = reader.decode(next(reader.messages(['AAA'])))
        assert isinstance(text.data, str)


def test_split_bag_without_metadata(shared_data: Path, tmp_path: Path) -> None:
    source = shared_data / 'bags' / 'split_bag'
    for path in source.glob('*.mcap'):
        shutil.copy(path, tmp_path / path.name)
    with BagReader(source) as with_meta, BagReader(tmp_path) as without:
        assert without.files == tuple(tmp_path / f'wbag_{i}.mcap' for i in range(5))
        assert iterated_counts(without) == iterated_counts(with_meta)
        assert [m.data for m in without.messages()] == [m.data for m in with_meta.messages()]


def test_rosbag2_written_types_decode_from_embedded_schema(shared_data: Path) -> None:
    # test_msgs is not a rosbags store type: decoding must use the bag's own definition
    with BagReader(shared_data / 'bags' / 'cdr_test') as reader:
        decoded = [reader.decode(m) for m in reader.messages(['/test_topic'])]
        assert len(decoded) == 3
        assert {type(d).__name__ for d in decoded} == {'test_msgs__msg__BasicTypes'}


def test_many_types_iterates_and_bad_images_raise(shared_data: Path) -> None:
    with BagReader(shared_data / 'bags' / 'many_types_dummy_images') as reader:
        assert len(reader.topics) == 94
        bad = 0
        for message in reader.messages(['/test/sensor_msgs/image',
                                        '/test/sensor_msgs/compressed_image']):
            reader.decode(message)  # the CDR itself is fine
            with pytest.raises(BagError, match=message.topic) as error:
                M.image_from_message(message)
            assert str(message.log_time_ns) in str(error.value)
            bad += 1
        assert bad == 4
        raw = next(reader.messages(['/test/sensor_msgs/image']))
        with pytest.raises(BagError, match='921600 bytes but holds 30'):
            M.image_from_message(reader.decode(raw))


def test_nav2_odometry_decodes(shared_data: Path) -> None:
    with BagReader(shared_data / 'bags' / 'nav2_turtlebot') as reader:
        first = next(reader.messages(['/odom']))
        position, quaternion = M.pose_from_odometry(reader.decode(first))
        assert np.isfinite(position).all()
        assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-6
        assert np.allclose(M.pose_from_odometry(first)[0], position)


def _write_plain_mcap(path: Path, stamps: list[int], **writer_options) -> list[bytes]:
    """Write std_msgs/String messages with the mcap library's own writer; return their CDR."""
    from mcap.writer import Writer
    payloads = []
    with path.open('wb') as handle:
        writer = Writer(handle, **writer_options)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        channel = writer.register_channel('/chatter', 'cdr', schema)
        for index, stamp in enumerate(stamps):
            text = f'm{index}'.encode()
            data = b'\x00\x01\x00\x00' + (len(text) + 1).to_bytes(4, 'little') + text + b'\x00'
            writer.add_message(channel, log_time=stamp, data=data, publish_time=stamp)
            payloads.append(data)
        writer.finish()
    return payloads


def test_truncated_mcap_reads_up_to_the_cut(shared_data: Path, tmp_path: Path) -> None:
    # as if the recorder had been killed: no footer, no summary, the last chunk cut
    whole = tmp_path / 'whole.mcap'
    payloads = _write_plain_mcap(whole, list(range(1000, 1400)), chunk_size=512)
    data = whole.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 3 // 5])
    with BagReader(cut) as reader:
        read = [m.data for m in reader.messages()]
        assert 0 < len(read) < len(payloads)
        assert read == payloads[:len(read)]
        assert reader.message_count == len(read)
        assert any('file ends inside a record' in warning for warning in reader.warnings)
    # the same for a real bag (one big chunk: nothing whole survives, and it says so)
    source = shared_data / 'bags' / 'nav2_turtlebot' / 'nav2_turtlebot.mcap'
    real = source.read_bytes()
    (tmp_path / 'nav2.mcap').write_bytes(real[:len(real) * 2 // 3])
    with BagReader(tmp_path / 'nav2.mcap') as reader:
        assert sum(iterated_counts(reader).values()) == reader.message_count
        assert any('file ends inside a record' in warning for warning in reader.warnings)


# ---------------------------------------------------------------------------- bags written here

def _write_rosbags_bag(path: Path, storage: str, count: int = 25) -> list[tuple[str, int, bytes]]:
    from ltmap_ros.bag.writer import BagWriter
    rng = np.random.default_rng(7)
    written = []
    with BagWriter(path, storage=storage) as writer:
        writer.add_topic('/camera/image_raw', M.IMAGE)
        writer.add_topic('/odom', M.ODOMETRY)
        for i in range(count):
            stamp = 1_700_000_000_000_000_000 + i * 50_000_000
            image = rng.integers(0, 256, (12, 16), dtype=np.uint8)
            data = M.serialize(M.image_message(image, stamp))
            writer.write('/camera/image_raw', stamp, data)
            written.append(('/camera/image_raw', stamp, data))
            if i % 2 == 0:
                odom = M.serialize(M.odometry_message(stamp + 1, (i, 0.0, 0.0), (0, 0, 0, 1)))
                writer.write('/odom', stamp + 1, odom)
                written.append(('/odom', stamp + 1, odom))
    return written


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_rosbags_writer_round_trip(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / 'bag'
    written = _write_rosbags_bag(bag, storage)
    with BagReader(bag) as reader:
        assert reader.storage == storage
        read = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert read == sorted(written, key=lambda item: item[1])
        assert iterated_counts(reader) == Counter({'/camera/image_raw': 25, '/odom': 13})
        assert reader.topics['/odom'].count == 13
        assert reader.start_ns == written[0][1]
        assert reader.end_ns == written[-1][1]
        message = next(reader.messages(['/camera/image_raw']))
        image = M.image_from_message(reader.decode(message))
        assert image.shape == (12, 16)
        assert np.array_equal(image, M.image_from_message(message))
    # the single data file on its own
    data_file = next(bag.glob('*.mcap' if storage == 'mcap' else '*.db3'))
    with BagReader(data_file) as reader:
        assert iterated_counts(reader) == Counter({'/camera/image_raw': 25, '/odom': 13})


def test_mcap_without_summary_or_chunks_and_out_of_order(tmp_path: Path) -> None:
    # a file written without chunks or statistics, with log times out of order: the reader
    # must count by scanning and still yield in log-time order
    path = tmp_path / 'plain.mcap'
    stamps = [50, 10, 40, 20, 30, 30]
    _write_plain_mcap(path, stamps, use_chunking=False, use_statistics=False)
    with BagReader(path) as reader:
        assert reader.topics['/chatter'].count == 6
        got = [m.log_time_ns for m in reader.messages()]
        assert got == sorted(stamps)
        assert reader.decode(next(reader.messages())).data == 'm1'
        assert (reader.start_ns, reader.end_ns) == (10, 50)


def test_raw_message_repr_hides_data() -> None:
    message = RawMessage('/t', 'std_msgs/msg/String', 5, b'\x00' * 1000)
    assert 'data' not in repr(message)


@pytest.mark.parametrize('make, match', [
    (lambda p: p / 'missing', 'no such bag'),
    (lambda p: (p / 'x.txt').write_text('hi') and p / 'x.txt', 'not a bag file'),
    (lambda p: (p / 'empty').mkdir() or p / 'empty', 'holds no metadata.yaml'),
    (lambda p: (p / 'bad.mcap').write_bytes(b'not an mcap file at all') and p / 'bad.mcap',
     'not an MCAP file'),
])
def test_errors_say_what_is_wrong(tmp_path: Path, make, match: str) -> None:
    with pytest.raises(BagError, match=match):
        BagReader(make(tmp_path))


def test_metadata_listing_a_missing_file(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _write_rosbags_bag(bag, 'mcap', count=2)
    next(bag.glob('*.mcap')).unlink()
    with pytest.raises(BagError, match='which is not in'):
        BagReader(bag)


def test_zstd_file_compressed_mcap(shared_data: Path, tmp_path: Path) -> None:
    # rosbag2's file compression mode stores <name>.mcap.zstd
    zstandard = pytest.importorskip('zstandard')
    source = shared_data / 'bags' / 'cdr_test' / 'cdr_test_0.mcap'
    packed = tmp_path / 'cdr_test_0.mcap.zstd'
    packed.write_bytes(zstandard.ZstdCompressor().compress(source.read_bytes()))
    with BagReader(packed) as reader, BagReader(source) as plain:
        assert [m.data for m in reader.messages()] == [m.data for m in plain.messages()]
        assert iterated_counts(reader) == Counter({'/array_topic': 4, '/test_topic': 3})
