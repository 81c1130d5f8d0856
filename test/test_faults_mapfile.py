"""Map files that are allocation bombs, and temporary files left by killed saves (issue 12).

Every refusal is a :class:`MapFormatError` naming the file and the reason, raised before the
loader allocates what a file's headers claim, and without reading a large file whole to find
that its first bytes are wrong.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import textwrap
import time
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest

from ltmap_ros.core import LandmarkTree, MapFormatError, TreeConfig, Viewframe
from ltmap_ros.core import mapfile

REPO = Path(__file__).resolve().parents[1]


def small_tree(seed: int = 3) -> LandmarkTree:
    rng = np.random.default_rng(seed)
    descriptors = rng.integers(0, 256, (12, 32), dtype=np.uint8)
    bearings = rng.standard_normal((12, 3))
    bearings[:, 2] = 0.0
    bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
    tree = LandmarkTree(TreeConfig(max_hamming=30, max_angle=0.05, dimension=2))
    for k, ids in enumerate([range(6), range(8), range(3, 8), range(9, 12)]):
        ids = list(ids)
        tree.insert(Viewframe(bearings[ids], descriptors[ids], stamp=100.0 + k,
                              position=[float(k), 0.5, 0.0]))
    return tree


def sealed(members: dict[str, bytes]) -> bytes:
    """Return a sealed archive of raw member bytes (``.npy`` contents written by hand)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, 'w', compression=zipfile.ZIP_STORED) as archive:
        for name, raw in members.items():
            archive.writestr(zipfile.ZipInfo(f'{name}.npy', date_time=(1980, 1, 1, 0, 0, 0)),
                             raw)
    return mapfile.seal(buffer.getvalue())


def npy_claiming(shape: tuple[int, ...], descr: str, payload: bytes) -> bytes:
    """Return ``.npy`` bytes whose header claims ``shape`` but which hold only ``payload``."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {'descr': descr, 'fortran_order': False, 'shape': shape})
    return buffer.getvalue() + payload


def members_of(tree: LandmarkTree) -> dict[str, bytes]:
    arrays = mapfile.file_arrays(tree)
    members = {'header': mapfile.encode_header(mapfile.build_header(tree, arrays)), **arrays}
    return {name: mapfile._npy_bytes(array) for name, array in members.items()}


def refused(path: Path, match: str) -> MapFormatError:
    with pytest.raises(MapFormatError, match=match) as info:
        mapfile.load_tree(path)
    assert str(path) in str(info.value)
    return info.value


# ----------------------------------------------------------------------------- allocation bombs

@pytest.mark.parametrize('name, shape, descr', [
    ('bearings_oct', (10**13, 2), '<u2'),   # 40 TB claimed by a member of a few bytes
    ('descriptors', (2**40, 32), '|u1'),
    ('header', (10**12,), '|u1'),
])
def test_an_array_header_claiming_huge_arrays_is_refused_before_allocating(
        tmp_path: Path, name: str, shape: tuple[int, ...], descr: str) -> None:
    members = members_of(small_tree())
    members[name] = npy_claiming(shape, descr, b'\0' * 96)
    path = tmp_path / 'bomb.ltmap'
    path.write_bytes(sealed(members))  # the seal is valid: only the claims are absurd
    tracemalloc.start()
    try:
        error = refused(path, f'array {name!r} claims')
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert 'bytes but its member holds' in str(error)
    assert peak < 4 << 20, f'{peak} bytes allocated to refuse a {path.stat().st_size} B file'


def test_an_array_claiming_fewer_bytes_than_it_holds_is_refused(tmp_path: Path) -> None:
    members = members_of(small_tree())
    members['leaf_stamp'] = npy_claiming((2,), '<f8', b'\0' * 64)
    path = tmp_path / 'short.ltmap'
    path.write_bytes(sealed(members))
    refused(path, "array 'leaf_stamp' claims <f8 \\[2\\] = 16 bytes but its member holds 64")


def test_a_deeply_nested_json_header_is_refused_without_recursion_error(tmp_path: Path) -> None:
    members = members_of(small_tree())
    for depth in (100_000, 33):
        text = '{"format": "ltmap", "version": 2, "x": ' + '[' * depth + ']' * depth + '}'
        members['header'] = mapfile._npy_bytes(np.frombuffer(text.encode(), dtype=np.uint8))
        path = tmp_path / f'nested{depth}.ltmap'
        path.write_bytes(sealed(members))
        error = refused(path, 'nested')
        assert f'nested {depth + 1} deep' in str(error)
    # brackets inside strings are no nesting: this header is refused for its content only
    text = json.dumps({'format': 'ltmap', 'version': mapfile.FORMAT_VERSION, 'note': '[' * 1000})
    members['header'] = mapfile._npy_bytes(np.frombuffer(text.encode(), dtype=np.uint8))
    path = tmp_path / 'brackets.ltmap'
    path.write_bytes(sealed(members))
    refused(path, 'checksums')


def test_a_huge_json_header_is_refused_before_it_is_read(tmp_path: Path) -> None:
    members = members_of(small_tree())
    text = json.dumps({'format': 'ltmap', 'version': 2, 'pad': ' ' * (2 << 20)})
    members['header'] = mapfile._npy_bytes(np.frombuffer(text.encode(), dtype=np.uint8))
    path = tmp_path / 'fat.ltmap'
    path.write_bytes(sealed(members))
    refused(path, 'header of 20971.. bytes, over the limit of 1048576')


def test_an_archive_claiming_many_members_is_refused(tmp_path: Path) -> None:
    members = members_of(small_tree())
    members.update({f'pad{k}': mapfile._npy_bytes(np.zeros(1)) for k in range(20)})
    path = tmp_path / 'many.ltmap'
    path.write_bytes(sealed(members))
    refused(path, f'claims {len(members)} members; an ltmap map has at most 16')


def overlapping_archive(inner: dict[str, bytes], outer: int) -> bytes:
    """Return a sealed zip whose first ``outer`` members each hold all the members after them.

    Each of those members is a ``.npy`` uint8 array whose header claims exactly the bytes that
    follow it, so every claim matches its own member, yet the members overlap: reading them
    all reads the inner members ``outer + 1`` times.
    """
    entries: list[tuple[str, int, bytes]] = []  # (name, offset of its local header, data)
    blob = b''
    for name, raw in inner.items():
        entries.append((name, len(blob), raw))
        blob += _local_header(f'{name}.npy', raw) + raw
    for k in reversed(range(outer)):
        npy = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            npy, {'descr': '|u1', 'fortran_order': False, 'shape': (len(blob),)})
        raw = npy.getvalue() + blob
        local = _local_header(f'pad{k}.npy', raw)
        shift = len(local) + len(npy.getvalue())
        entries = [(f'pad{k}', 0, raw)] + [(n, o + shift, d) for n, o, d in entries]
        blob = local + raw
    directory = b''.join(_central_entry(f'{name}.npy', data, offset)
                         for name, offset, data in entries)
    end = struct.pack('<4sHHHHIIH', b'PK\x05\x06', 0, 0, len(entries), len(entries),
                      len(directory), len(blob), 0)
    return mapfile.seal(blob + directory + end)


def _local_header(name: str, data: bytes) -> bytes:
    return struct.pack('<4sHHHHHIIIHH', b'PK\x03\x04', 20, 0, 0, 0, 0x21,
                       zlib.crc32(data), len(data), len(data), len(name), 0) + name.encode()


def _central_entry(name: str, data: bytes, offset: int) -> bytes:
    return struct.pack('<4sHHHHHHIIIHHHHHII', b'PK\x01\x02', 20, 20, 0, 0, 0, 0x21,
                       zlib.crc32(data), len(data), len(data), len(name), 0, 0, 0, 0,
                       0o644 << 16, offset) + name.encode()


def test_members_that_overlap_are_refused_before_they_are_read(tmp_path: Path) -> None:
    inner = members_of(small_tree())
    data = overlapping_archive(inner, outer=6)
    path = tmp_path / 'overlap.ltmap'
    path.write_bytes(data)
    with zipfile.ZipFile(path) as archive:  # a valid zip: every member reads, CRC and all
        sizes = [len(archive.read(info)) for info in archive.infolist()]
    assert sum(sizes) > 6 * len(data) // 2
    refused(path, 'the members claim .* bytes together, more than the archive holds')


@pytest.mark.parametrize('first', [b'\x7fELF', b'PK\x03\x04'])
def test_a_large_file_is_refused_without_being_read_whole(tmp_path: Path, first: bytes) -> None:
    """A 256 MiB (sparse) file that is no map: refused after reading a few bytes of it."""
    path = tmp_path / 'large.ltmap'
    with path.open('wb') as stream:
        stream.write(first + b'\0' * 60)
        stream.truncate(256 << 20)
    tracemalloc.start()
    started = time.perf_counter()
    try:
        refused(path, 'not a zip' if first != b'PK\x03\x04' else 'no ltmap seal')
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20, f'{peak} bytes allocated to refuse it'
    assert time.perf_counter() - started < 2.0


def test_a_file_over_the_size_limit_is_refused_before_hashing(tmp_path: Path,
                                                              monkeypatch) -> None:
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    size = path.stat().st_size
    monkeypatch.setattr(mapfile, 'MAX_FILE_BYTES', size - 1)
    monkeypatch.setattr(mapfile.hashlib, 'sha256', None)  # hashing would fail loudly
    refused(path, f'{size} bytes, over the {size - 1} bytes')


def test_read_header_reads_only_the_header(tmp_path: Path) -> None:
    members = members_of(small_tree())
    members['bearings_oct'] = npy_claiming((10**13, 2), '<u2', b'\0' * 96)
    path = tmp_path / 'bomb.ltmap'
    path.write_bytes(sealed(members))
    with pytest.raises(MapFormatError, match="array 'bearings_oct' claims"):
        mapfile.read_header(path)
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    assert mapfile.read_header(path)['counts']['entries'] == 13


# ----------------------------------------------------------------------------- leftovers

KILLED_SAVE = textwrap.dedent("""
    import os, signal, sys
    from ltmap_ros.core import mapfile
    path = sys.argv[1]
    def die(src, dst):  # the temporary file is complete and fsynced: killed before the rename
        os.kill(os.getpid(), signal.SIGKILL)
    os.replace = die
    mapfile.write_atomic(path, b'new bytes that never arrive')
""")


def killed_save(path: Path) -> None:
    """Run a save in a child process that is SIGKILLed just before its rename."""
    process = subprocess.run([sys.executable, '-c', KILLED_SAVE, str(path)], cwd=REPO,
                             timeout=60, capture_output=True)
    assert process.returncode == -signal.SIGKILL, process.stderr.decode()


def temporaries(folder: Path, name: str = 'map.ltmap') -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f'.{name}.'))


@pytest.mark.parametrize('then', ['save', 'load'])
def test_a_killed_save_leaves_a_temporary_that_the_next_save_or_load_removes(
        tmp_path: Path, then: str) -> None:
    path = tmp_path / 'map.ltmap'
    small_tree(seed=5).save(path)
    before = path.read_bytes()
    killed_save(path)
    first = temporaries(tmp_path)
    assert len(first) == 1, first  # a complete temporary, named with the (dead) pid
    killed_save(path)  # the next save removes it before it, too, is killed
    second = temporaries(tmp_path)
    assert len(second) == 1 and second != first, (first, second)
    assert path.read_bytes() == before  # the map itself is the old one
    if then == 'save':
        small_tree(seed=6).save(path)
    else:
        mapfile.load_tree(path)
    assert temporaries(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ['map.ltmap']


def test_a_live_writers_temporary_and_other_maps_are_kept(tmp_path: Path) -> None:
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    sleeper = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        live = tmp_path / f'.map.ltmap.{sleeper.pid}.abcd1234.tmp'   # a concurrent saver
        mine = tmp_path / f'.map.ltmap.{os.getpid()}.efgh5678.tmp'   # another thread of ours
        other = tmp_path / '.map.ltmap.x.ltmap.999999.abcd1234.tmp'  # map 'map.ltmap.x.ltmap'
        unrelated = tmp_path / '.map.ltmap.notes.txt'
        for file in (live, mine, other, unrelated):
            file.write_bytes(b'partial')
        small_tree(seed=7).save(path)
        mapfile.load_tree(path)
        assert live.exists() and mine.exists() and other.exists() and unrelated.exists()
        # once the concurrent saver is gone, its temporary is stale
        sleeper.kill()
        sleeper.wait(timeout=30)
        assert mapfile.remove_stale_temporaries(path) == [live]
    finally:
        sleeper.kill()
        sleeper.wait(timeout=30)
    assert mine.exists()


def test_old_temporaries_are_stale_whatever_their_pid(tmp_path: Path) -> None:
    path = tmp_path / 'map.ltmap'
    legacy = tmp_path / '.map.ltmap.k3j_x9qz.tmp'  # named by an older version: no pid
    reused = tmp_path / f'.map.ltmap.{os.getpid()}.abcdefgh.tmp'
    for file in (legacy, reused):
        file.write_bytes(b'partial')
    assert mapfile.remove_stale_temporaries(path) == []  # young: could be a live writer's
    old = time.time() - mapfile.STALE_TEMPORARY_AGE_S - 60
    for file in (legacy, reused):
        os.utime(file, (old, old))
    assert sorted(mapfile.remove_stale_temporaries(path)) == sorted([legacy, reused])


SAVE_LOOP = """
import sys
from pathlib import Path
from ltmap_ros.core import mapfile
path, versions = sys.argv[1], [Path(name).read_bytes() for name in sys.argv[2:]]
print('ready', flush=True)
while True:
    for data in versions:
        mapfile.write_atomic(path, data)
"""


def test_saves_killed_at_random_moments_leave_the_old_or_the_new_map(tmp_path: Path) -> None:
    """60 SIGKILLs at random moments of a process that saves a 0.2 MB map over and over."""
    trees = [small_tree(seed=seed) for seed in (11, 12)]
    rng = np.random.default_rng(2024)
    for tree in trees:  # more entries, so that each save takes a while
        for k in range(4):
            bearings = rng.standard_normal((1500, 3))
            bearings[:, 2] = 0.0
            bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
            tree.insert(Viewframe(bearings, rng.integers(0, 256, (1500, 32), dtype=np.uint8),
                                  stamp=float(k), position=[float(k), 1.0, 0.0]))
    versions = [mapfile.encode_tree(tree) for tree in trees]
    assert versions[0] != versions[1] and len(versions[0]) > 200_000
    sources = []
    for k, data in enumerate(versions):
        sources.append(tmp_path / f'version{k}.bin')
        sources[-1].write_bytes(data)
    folder = tmp_path / 'maps'
    folder.mkdir()
    path = folder / 'map.ltmap'
    mapfile.write_atomic(path, versions[0])
    seen = {0: 0, 1: 0}
    leftovers = 0
    for _ in range(60):
        child = subprocess.Popen([sys.executable, '-c', SAVE_LOOP, str(path),
                                  *map(str, sources)], cwd=REPO, stdout=subprocess.PIPE)
        try:
            assert child.stdout.readline() == b'ready\n'
            time.sleep(float(rng.uniform(0.0, 0.03)))  # the moment to kill at, not a wait
        finally:
            child.send_signal(signal.SIGKILL)
            assert child.wait(timeout=30) == -signal.SIGKILL
            child.stdout.close()
        data = path.read_bytes()
        assert data in versions, 'the map is neither the old nor the new one'
        seen[versions.index(data)] += 1
        left = temporaries(folder)
        assert len(left) <= 1, left
        leftovers += len(left)
        loaded = mapfile.load_tree(path)  # loads, and removes the dead saver's temporary
        assert loaded.stats().entries == trees[versions.index(data)].stats().entries
        assert temporaries(folder) == []
    assert sorted(p.name for p in folder.iterdir()) == ['map.ltmap']
    print(f'60 kills: map was version 0 {seen[0]} times, version 1 {seen[1]} times; '
          f'{leftovers} kills left a temporary file, each removed by the next load')
