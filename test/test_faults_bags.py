"""Damaged bags (issue 12, class 4): cut, listed twice, malformed messages, damaged chunks.

The reader says what was lost (expected from metadata.yaml or the MCAP summary, against what
was read, per topic), refuses a metadata file that lists a file twice, and skips and counts
messages whose CDR bytes do not decode; ``ltmap teach`` goes on and says what it skipped.
Bags are made here with ``ltmap make-bag`` and damaged (truncate, flipped bytes, bad records);
the real bags of ``../shared/data/bags`` must read without a word of damage.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from ltmap_ros.bag import messages as M
from ltmap_ros.bag.reader import BagReader, ReadStats
from ltmap_ros.core.errors import BagError

REPO = Path(__file__).resolve().parents[1]
SHARED_BAGS = [REPO.parent / 'shared' / 'data' / 'bags',
               REPO.parents[1] / 'shared' / 'data' / 'bags']  # from a worktree in wt/<branch>
SMALL_ORB = ['-p', 'orb_n_features:=200', '-p', 'orb_edge_threshold:=9',
             '-p', 'orb_patch_size:=9']
BAD_IMAGES = (3, 7)        # image messages whose CDR is cut short
WRONG_SIZE_IMAGES = (5,)   # image messages that decode, but are not the camera's size
BAD_ODOMETRY = (10, 50, 51)  # odometry messages replaced by garbage


def ltmap(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m ltmap_ros.cli ARGS`` from the worktree; return the finished process."""
    return subprocess.run([sys.executable, '-m', 'ltmap_ros.cli', *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def shared_bags() -> Path:
    for folder in SHARED_BAGS:
        if folder.is_dir():
            return folder
    pytest.skip(f'real test bags not present at {SHARED_BAGS[0]}')


@pytest.fixture(scope='module')
def good_bag(tmp_path_factory) -> Path:
    """Return a bag of a 4 m straight route, 160 x 160 px at 2 Hz, 50 Hz odometry: one chunk."""
    bag = tmp_path_factory.mktemp('bags') / 'good'
    done = ltmap('make-bag', '--out', str(bag), '--seed', '3', '--route', 'straight',
                 '--length-m', '4', '--rate', '2', '--speed', '0.5', '--scale', '0.25',
                 '--quiet')
    assert done.returncode == 0, done.stderr
    return bag


@pytest.fixture(scope='module')
def chunked_bag(tmp_path_factory) -> Path:
    """Return a bag of 320 x 320 px images at 4 Hz over 4 m: several MCAP chunks of ~1 MB."""
    bag = tmp_path_factory.mktemp('bags') / 'chunked'
    done = ltmap('make-bag', '--out', str(bag), '--seed', '4', '--route', 'straight',
                 '--length-m', '4', '--rate', '4', '--speed', '0.5', '--scale', '0.5',
                 '--quiet')
    assert done.returncode == 0, done.stderr
    return bag


@pytest.fixture(scope='module')
def bad_bag(good_bag: Path, tmp_path_factory) -> Path:
    """Return the good bag copied with malformed image and odometry messages, one wrong size."""
    from ltmap_ros.bag.writer import BagWriter

    bag = tmp_path_factory.mktemp('bags') / 'bad'
    counts: dict[str, int] = {}
    with BagReader(good_bag) as source, BagWriter(bag) as writer:
        for topic, info in source.topics.items():
            writer.add_topic(topic, info.type)
        for msg in source.messages():
            k = counts[msg.topic] = counts.get(msg.topic, -1) + 1
            data = msg.data
            if msg.topic == '/camera/image_raw' and k in BAD_IMAGES:
                data = data[:len(data) // 3]
            elif msg.topic == '/camera/image_raw' and k in WRONG_SIZE_IMAGES:
                data = M.serialize(M.image_message(np.zeros((10, 10), np.uint8),
                                                   msg.log_time_ns))
            elif msg.topic == '/odom' and k in BAD_ODOMETRY:
                data = bytes(np.random.default_rng(k).integers(0, 256, 40, dtype=np.uint8))
            writer.write(msg.topic, msg.log_time_ns, data)
    shutil.copy(good_bag / 'camera.yaml', bag / 'camera.yaml')
    return bag


def copy_bag(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    for path in target.iterdir():
        path.chmod(0o644)
    return target


def the_mcap(bag: Path) -> Path:
    (path,) = sorted(bag.glob('*.mcap'))
    return path


# ----------------------------------------------------------------------------- intact bags

@pytest.mark.parametrize('name', ['nav2_turtlebot', 'many_types_dummy_images', 'split_bag',
                                  'cdr_test'])
def test_real_bags_read_without_damage(shared_bags: Path, name: str) -> None:
    with BagReader(shared_bags / name) as bag:
        assert bag.warnings == []
        assert bag.expected == {topic: info.count for topic, info in bag.topics.items()}
        stats = ReadStats()
        read = sum(1 for _ in bag.messages(skip_bad=True, stats=stats))
        assert stats.finished and read == bag.message_count
        assert stats.skipped == {} and stats.lost_chunks == 0
        assert bag.damage(stats) == []


def test_a_made_bag_reads_without_damage(good_bag: Path) -> None:
    with BagReader(good_bag) as bag:
        assert bag.warnings == []
        assert bag.expected['/camera/image_raw'] == bag.topics['/camera/image_raw'].count > 10
        assert sum(1 for _ in bag.messages(skip_bad=True)) == bag.message_count
        assert bag.damage() == []
        later = list(bag.messages(start_ns=bag.start_ns + 2_000_000_000))  # a replay offset
        assert 0 < len(later) < bag.message_count
        assert bag.damage() == []  # a part of the bag is not a loss


# ----------------------------------------------------------------------------- cut bags

def test_a_cut_bag_says_what_is_missing_per_topic(chunked_bag: Path, tmp_path: Path) -> None:
    bag = copy_bag(chunked_bag, tmp_path / 'cut')
    mcap = the_mcap(bag)
    with BagReader(chunked_bag) as whole:
        expected = {topic: info.count for topic, info in whole.topics.items()}
    os.truncate(mcap, mcap.stat().st_size // 2)
    with BagReader(bag) as cut:
        assert cut.expected == expected  # from metadata.yaml
        held = {topic: info.count for topic, info in cut.topics.items()}
        for topic, count in expected.items():
            assert 0 < held[topic] < count
            assert (f'{topic}: {count} messages expected, the files hold {held[topic]} '
                    f'({count - held[topic]} missing)') in ' '.join(cut.warnings)
        list(cut.messages(topics=['/camera/image_raw', '/odom']))
        lines = cut.damage()
        images = held['/camera/image_raw']
        assert lines[0] == (f'/camera/image_raw: {expected["/camera/image_raw"]} expected, '
                            f'{images} read, {expected["/camera/image_raw"] - images} missing')
        assert lines[1].startswith('/odom: ') and '/imu' not in ' '.join(lines[:2])
        assert any('file ends inside a record' in line for line in lines)
    # ltmap teach teaches what is there, and says what is not
    done = ltmap('teach', str(bag), '--out', str(tmp_path / 'cut.ltmap'), '--quiet',
                 *SMALL_ORB)
    assert done.returncode == 0, done.stderr
    assert f'ltmap teach: warning: {lines[0]}' in done.stderr
    assert (tmp_path / 'cut.ltmap').is_file()


def test_a_damaged_chunk_is_skipped_and_the_rest_is_read(chunked_bag: Path,
                                                         tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = copy_bag(chunked_bag, tmp_path / 'chunk')
    mcap = the_mcap(bag)
    with mcap.open('rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 3
    data = bytearray(mcap.read_bytes())
    # chunk 1: its compression name's length becomes absurd; chunk 2: a record length inside
    at = chunks[1].chunk_start_offset + 1 + 8 + 28
    data[at:at + 4] = b'\xff\xff\xff\x7f'
    at = chunks[2].chunk_start_offset + 1 + 8 + 28 + 4 + 8  # after '' and the records' length
    data[at + 1:at + 9] = b'\xff' * 8  # the first record's length
    mcap.write_bytes(bytes(data))
    with BagReader(chunked_bag) as whole, BagReader(bag) as damaged:
        all_stamps = [m.log_time_ns for m in whole.messages()]
        stats = ReadStats()
        read = list(damaged.messages(skip_bad=True, stats=stats))
        assert stats.finished and stats.lost_chunks >= 1
        assert 0 < len(read) < len(all_stamps)
        stamps = [m.log_time_ns for m in read]
        assert stamps == sorted(stamps)
        assert set(stamps) <= set(all_stamps)
        assert max(stamps) == max(all_stamps)  # the chunks after the damage are read
        lines = damaged.damage(stats)
        assert any('missing' in line for line in lines)
        assert any('unreadable chunk' in line for line in lines)
        assert sum(damaged.expected.values()) == len(all_stamps)


# ----------------------------------------------------------------------------- listed twice

def test_a_metadata_file_listing_a_file_twice_is_refused(good_bag: Path, tmp_path: Path) -> None:
    bag = copy_bag(good_bag, tmp_path / 'twice')
    metadata = bag / 'metadata.yaml'
    document = yaml.safe_load(metadata.read_text())
    info = document['rosbag2_bagfile_information']
    name = info['relative_file_paths'][0]
    for names in ([name, name], [name, f'twice/{name}']):  # the second as rosbag2 < v4 wrote
        info['relative_file_paths'] = names
        metadata.write_text(yaml.safe_dump(document))
        with pytest.raises(BagError, match=f"lists the file '{names[1]}' twice"):
            BagReader(bag)
    done = ltmap('bag-info', str(bag))
    assert done.returncode == 1 and 'twice' in done.stderr
    assert 'Traceback' not in done.stderr


def test_a_split_bag_listing_a_file_twice_is_refused(shared_bags: Path, tmp_path: Path) -> None:
    bag = copy_bag(shared_bags / 'split_bag', tmp_path / 'split')
    metadata = bag / 'metadata.yaml'
    document = yaml.safe_load(metadata.read_text())
    files = document['rosbag2_bagfile_information']['relative_file_paths']
    files.append(files[2])
    metadata.write_text(yaml.safe_dump(document))
    with pytest.raises(BagError, match='wbag_2.mcap.* twice'):
        BagReader(bag)


# ----------------------------------------------------------------------------- bad messages

def test_malformed_messages_are_skipped_and_counted_per_topic(bad_bag: Path) -> None:
    with BagReader(bad_bag) as bag:
        everything = list(bag.messages())  # unchecked: the bytes as recorded
        assert len(everything) == bag.message_count
        stats = ReadStats()
        good = list(bag.messages(skip_bad=True, stats=stats))
        assert stats.skipped == {'/camera/image_raw': len(BAD_IMAGES),
                                 '/odom': len(BAD_ODOMETRY)}
        assert len(good) == len(everything) - len(BAD_IMAGES) - len(BAD_ODOMETRY)
        assert stats.read['/imu'] == bag.topics['/imu'].count
        for msg in good:
            bag.decode(msg)
        lines = bag.damage(stats)
        images = bag.topics['/camera/image_raw'].count
        assert lines[0] == (f'/camera/image_raw: {images} expected, {images - len(BAD_IMAGES)} '
                            f'read, {len(BAD_IMAGES)} skipped as bad')
        assert lines[1].startswith('/odom: ') and f'{len(BAD_ODOMETRY)} skipped' in lines[1]
        assert any('bad message on /odom' in line for line in lines)


def test_teach_skips_and_counts_bad_messages_and_makes_a_map(bad_bag: Path, good_bag: Path,
                                                             tmp_path: Path) -> None:
    import json

    out, summary = tmp_path / 'bad.ltmap', tmp_path / 'bad.json'
    done = ltmap('teach', str(bad_bag), '--out', str(out), '--json', str(summary), '--quiet',
                 *SMALL_ORB)
    assert done.returncode == 0, done.stderr
    skipped_images = len(BAD_IMAGES) + len(WRONG_SIZE_IMAGES)
    with BagReader(good_bag) as bag:
        images = bag.topics['/camera/image_raw'].count
    assert (f'ltmap teach: warning: /camera/image_raw: {images} expected, '
            f'{images - skipped_images} read, {skipped_images} skipped as bad') in done.stderr
    assert f'{len(BAD_ODOMETRY)} skipped as bad' in done.stderr
    assert 'is 10x10 px but the camera is 160x160 px' in done.stderr
    report = json.loads(summary.read_text())
    assert report['frames'] == images - skipped_images
    assert report['skipped'] == {'/camera/image_raw': skipped_images, '/odom': len(BAD_ODOMETRY)}
    from ltmap_ros.core.tree import LandmarkTree
    assert LandmarkTree.load(out).stats().viewframes >= 2


def test_bag_info_says_what_is_missing_and_count_finds_bad_messages(
        bad_bag: Path, chunked_bag: Path, tmp_path: Path) -> None:
    with BagReader(bad_bag) as bag:
        odometry = bag.topics['/odom'].count
    with BagReader(chunked_bag) as bag:
        images = bag.topics['/camera/image_raw'].count
    done = ltmap('bag-info', str(bad_bag), '--count')
    assert done.returncode == 1
    assert (f'/odom: {odometry} expected, {odometry - len(BAD_ODOMETRY)} read, '
            f'{len(BAD_ODOMETRY)} skipped as bad') in done.stderr
    assert 'counted messages differ from the stored counts on /camera/image_raw, /odom' \
        in done.stderr
    bag = copy_bag(chunked_bag, tmp_path / 'cut')
    mcap = the_mcap(bag)
    os.truncate(mcap, mcap.stat().st_size * 2 // 3)
    done = ltmap('bag-info', str(bag))
    assert done.returncode == 0
    assert 'ltmap bag-info: warning: ' in done.stderr
    assert f'/camera/image_raw: {images} messages expected, the files hold' in done.stderr


def test_messages_of_a_type_nobody_defines_pass_unchecked(tmp_path: Path) -> None:
    """A type rosbags does not know and the bag does not define may still be installed."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'custom'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/custom', 'my_msgs/msg/Thing', typestore=store,
                                           msgdef='', rihs01='RIHS01_' + '0' * 64)
        for k in range(3):
            writer.write(connection, 1000 + k, bytes([0, 1, 0, 0, k]))
    with BagReader(bag) as reader:
        stats = ReadStats()
        assert [m.data[-1] for m in reader.messages(skip_bad=True, stats=stats)] == [0, 1, 2]
        assert stats.skipped == {}


def test_a_zstd_bag_file_that_inflates_too_far_is_refused_as_it_inflates(
        good_bag: Path, tmp_path: Path, monkeypatch) -> None:
    import tracemalloc

    import zstandard

    from ltmap_ros.bag import reader as reader_module

    packed = tmp_path / 'bomb.mcap.zstd'
    with packed.open('wb') as stream, zstandard.ZstdCompressor().stream_writer(stream) as out:
        out.write(the_mcap(good_bag).read_bytes()[:8])  # the MCAP magic, then 256 MB of zeros
        for _ in range(256):
            out.write(bytes(1 << 20))
    assert packed.stat().st_size < 100_000
    monkeypatch.setattr(reader_module, 'MAX_INFLATED_BYTES', 32 << 20)
    tracemalloc.start()
    try:
        with pytest.raises(BagError, match='inflates to more than 33554432 bytes; refused'):
            BagReader(packed)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 48 << 20, f'{peak} bytes held while inflating'
    # a real one still reads, through a temporary file beyond SPOOL_BYTES
    monkeypatch.setattr(reader_module, 'SPOOL_BYTES', 1 << 16)
    good = tmp_path / 'good.mcap.zstd'
    good.write_bytes(zstandard.ZstdCompressor().compress(the_mcap(good_bag).read_bytes()))
    with BagReader(good_bag) as plain, BagReader(good) as inflated:
        assert [m.data for m in inflated.messages()] == [m.data for m in plain.messages()]


def test_a_compressed_chunk_that_inflates_too_far_is_skipped_not_allocated(
        tmp_path: Path, monkeypatch) -> None:
    from mcap.writer import CompressionType, Writer

    from ltmap_ros.bag import reader as reader_module

    path = tmp_path / 'zstd_chunks.mcap'
    text = M.typestore().types['std_msgs/msg/String']
    with path.open('wb') as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD, chunk_size=1)  # 1 per chunk
        writer.start()
        schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        channel = writer.register_channel('/text', 'cdr', schema)
        for k, size in enumerate([10, 3 << 20, 10, 10]):  # the second chunk inflates to 3 MB
            data = M.serialize(text(data='x' * size), 'std_msgs/msg/String')
            writer.add_message(channel, 1000 + k, data, 1000 + k)
        writer.finish()
    monkeypatch.setattr(reader_module, 'MAX_CHUNK_BYTES', 1 << 20)
    with BagReader(path) as bag:
        stats = ReadStats()
        read = [m.log_time_ns for m in bag.messages(stats=stats)]
        assert stats.lost_chunks == 1 and 1001 not in read and read[-1] == 1003
        assert any('claims 31' in line and 'over the limit of 1048576' in line
                   for line in bag.damage(stats))


def test_a_huge_or_absurdly_nested_metadata_file_is_refused(tmp_path: Path) -> None:
    import tracemalloc

    bag = tmp_path / 'huge'
    bag.mkdir()
    with (bag / 'metadata.yaml').open('wb') as stream:
        stream.write(b'rosbag2_bagfile_information:\n')
        stream.truncate(256 << 20)  # sparse
    tracemalloc.start()
    try:
        with pytest.raises(BagError, match='268435456 bytes, over the 16777216'):
            BagReader(bag)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20
    nested = tmp_path / 'nested'
    nested.mkdir()
    (nested / 'metadata.yaml').write_text('rosbag2_bagfile_information: ' + '[' * 100_000)
    with pytest.raises(BagError, match='not a rosbag2 metadata file'):
        BagReader(nested)
