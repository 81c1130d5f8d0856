"""The ``.ltmap`` file: exact round trips, atomic saves, and every corruption refused clearly."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path
import zipfile

import numpy as np
import pytest

from ltmap_ros.core import LandmarkTree, MapFormatError, TreeConfig, Viewframe
from ltmap_ros.core import mapfile

PICKLE_RAN: list[str] = []


def record_unpickling(note: str) -> None:
    """Record that pickle code ran (it must never run)."""
    PICKLE_RAN.append(note)


class Trap:
    """An object whose unpickling would call :func:`record_unpickling`."""

    def __reduce__(self):
        return (record_unpickling, ('unpickled',))


def small_tree(dimension: int = 2, poses: bool = True, seed: int = 3) -> LandmarkTree:
    rng = np.random.default_rng(seed)
    descriptors = rng.integers(0, 256, (12, 32), dtype=np.uint8)
    bearings = rng.standard_normal((12, 3))
    if dimension == 2:
        bearings[:, 2] = 0.0
    bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
    tree = LandmarkTree(TreeConfig(max_hamming=30, max_angle=0.05, dimension=dimension))
    for k, ids in enumerate([range(6), range(8), range(3, 8), range(9, 12)]):
        ids = list(ids)
        position = [float(k), 0.5, 0.0] if poses and k != 1 else None
        tree.insert(Viewframe(bearings[ids], descriptors[ids],
                              stamp=100.0 + k if poses else None, position=position))
    return tree


def assert_same_tree(a: LandmarkTree, b: LandmarkTree) -> None:
    assert a.config == b.config
    arrays_a, arrays_b = a.to_arrays(), b.to_arrays()
    assert arrays_a.keys() == arrays_b.keys()
    for name in arrays_a:
        assert arrays_a[name].dtype == arrays_b[name].dtype
        np.testing.assert_array_equal(arrays_a[name], arrays_b[name])
    assert a.stats() == b.stats()
    for k in range(len(a)):
        va, vb = a.viewframe(k), b.viewframe(k)
        np.testing.assert_array_equal(va.bearings, vb.bearings)
        np.testing.assert_array_equal(va.descriptors, vb.descriptors)
        assert va.stamp == vb.stamp
        assert (va.position is None) == (vb.position is None)
        if va.position is not None:
            np.testing.assert_array_equal(va.position, vb.position)


def craft(path: Path, tree: LandmarkTree | None = None, arrays: dict | None = None,
          header_changes: dict | None = None, extra: dict | None = None,
          allow_pickle: bool = False) -> Path:
    """Write a sealed map file whose arrays or header were changed (checksums made to match)."""
    tree = tree or small_tree()
    members = tree.to_arrays()
    header = mapfile.build_header(tree, members)
    for name, array in (arrays or {}).items():
        members[name] = array
        if array.dtype != object:
            header['arrays'][name] = {'dtype': array.dtype.str, 'shape': list(array.shape),
                                      'sha256': mapfile.array_sha256(array)}
    header.update(header_changes or {})
    all_members = {'header': mapfile.encode_header(header), **members, **(extra or {})}
    path.write_bytes(mapfile.pack_archive(all_members, allow_pickle=allow_pickle))
    return path


def refused(path: Path, match: str) -> MapFormatError:
    with pytest.raises(MapFormatError, match=match) as info:
        LandmarkTree.load(path)
    assert str(path) in str(info.value)
    return info.value


# ----------------------------------------------------------------------------- round trips

@pytest.mark.parametrize('dimension', [2, 3])
@pytest.mark.parametrize('poses', [True, False])
def test_round_trip(tmp_path, dimension, poses):
    tree = small_tree(dimension, poses)
    path = tmp_path / 'map.ltmap'
    tree.save(path)
    loaded = LandmarkTree.load(path)
    assert_same_tree(tree, loaded)
    assert loaded.config.dimension == dimension
    assert [leaf.stamp for leaf in loaded.leaves()] == [leaf.stamp for leaf in tree.leaves()]
    header = mapfile.read_header(path)
    assert header['format'] == 'ltmap' and header['version'] == mapfile.FORMAT_VERSION
    assert header['dimension'] == dimension
    assert header['config'] == tree.config.to_dict()
    assert header['counts'] == {'nodes': tree.stats().nodes, 'entries': tree.stats().entries,
                                'viewframes': len(tree)}


def test_round_trip_of_pruned_and_empty_trees(tmp_path):
    for k, tree in enumerate([small_tree().pruned(1), LandmarkTree()]):
        path = tmp_path / f'{k}.ltmap'
        tree.save(path)
        assert_same_tree(tree, LandmarkTree.load(path))


def test_file_holds_the_documented_arrays(tmp_path):
    tree = small_tree()
    path = tmp_path / 'map.ltmap'
    tree.save(path)
    with np.load(path, allow_pickle=False) as npz:  # an ordinary .npz for numpy too
        names = set(npz.files)
        assert names == {'header', *mapfile.ARRAY_SPECS}
        assert npz['bearings'].dtype == np.float32 and npz['descriptors'].dtype == np.uint8
        assert npz['node_parent'].dtype == np.int32
        payload = sum(npz[name].nbytes for name in mapfile.ARRAY_SPECS)
    assert payload == tree.stats().nbytes


def test_saving_is_deterministic_and_overwrites(tmp_path):
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    first = path.read_bytes()
    small_tree().save(path)
    assert path.read_bytes() == first
    small_tree(seed=4).save(path)
    assert path.read_bytes() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ['map.ltmap']


def test_saved_file_mode_follows_the_umask(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


# ----------------------------------------------------------------------------- atomic save

@pytest.mark.parametrize('failing', ['fsync', 'replace', 'write'])
def test_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch, failing):
    path = tmp_path / 'map.ltmap'
    old = small_tree(seed=5)
    old.save(path)
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(28, 'No space left on device')

    class FullDisk(io.FileIO):
        def write(self, data):
            fail()

    if failing == 'write':
        monkeypatch.setattr(os, 'fdopen', lambda descriptor, mode: FullDisk(descriptor, 'wb'))
    else:
        monkeypatch.setattr(os, failing, fail)
    with pytest.raises(OSError):
        small_tree().save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['map.ltmap']
    assert_same_tree(LandmarkTree.load(path), old)


def test_save_into_a_missing_folder_raises_oserror(tmp_path):
    with pytest.raises(OSError):
        small_tree().save(tmp_path / 'missing' / 'map.ltmap')


# ----------------------------------------------------------------------------- corruption

def test_truncation_at_every_byte_is_refused(tmp_path):
    source = tmp_path / 'map.ltmap'
    small_tree().save(source)
    data = source.read_bytes()
    assert len(mapfile.decode_tree(data).to_arrays()['bearings']) == 13
    for size in range(len(data)):  # in memory: the same code load_tree runs after reading
        with pytest.raises(MapFormatError, match='<cut>'):
            mapfile.decode_tree(data[:size], '<cut>')
    path = tmp_path / 'cut.ltmap'
    for size in np.random.default_rng(0).choice(len(data), 20, replace=False):
        path.write_bytes(data[:size])
        refused(path, 'ltmap')


@pytest.mark.parametrize('mask', [0x01, 0x80, 0xFF])
def test_a_flipped_byte_anywhere_is_refused(tmp_path, mask):
    source = tmp_path / 'map.ltmap'
    small_tree().save(source)
    data = bytearray(source.read_bytes())
    for offset in range(len(data)):
        data[offset] ^= mask
        with pytest.raises(MapFormatError):
            mapfile.decode_tree(bytes(data))
        data[offset] ^= mask
    path = tmp_path / 'flipped.ltmap'
    for offset in np.random.default_rng(mask).choice(len(data), 20, replace=False):
        data[offset] ^= mask
        path.write_bytes(bytes(data))
        data[offset] ^= mask
        refused(path, 'corrupted|seal|not a zip')


def test_appended_bytes_are_refused(tmp_path):
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    path.write_bytes(path.read_bytes() + b'\0')
    refused(path, 'seal')


@pytest.mark.parametrize('content, match', [
    (b'', 'empty file'), (b'hello, not a map\n', 'not a zip'),
    (b'\x93NUMPY\x01\x00', 'not a zip'), (b'PK\x05\x06' + b'\0' * 18, 'not a zip'),
])
def test_not_a_map_is_refused(tmp_path, content, match):
    path = tmp_path / 'junk.ltmap'
    path.write_bytes(content)
    refused(path, match)


def test_missing_file_and_folder_are_refused(tmp_path):
    refused(tmp_path / 'nothing.ltmap', 'cannot read')
    refused(tmp_path, 'cannot read')


def test_plain_npz_without_the_seal_is_refused(tmp_path):
    path = tmp_path / 'plain.npz'
    arrays = small_tree().to_arrays()
    np.savez(path, header=np.zeros(3, dtype=np.uint8), **arrays)
    refused(path, 'seal')


def test_newer_version_is_refused(tmp_path):
    error = refused(craft(tmp_path / 'v2.ltmap', header_changes={'version': 2}), 'newer')
    assert 'version 2' in str(error)


@pytest.mark.parametrize('changes, match', [
    ({'version': 0}, 'version'), ({'version': '1'}, 'version'), ({'version': True}, 'version'),
    ({'format': 'other'}, 'format'), ({'config': {'max_hamming': 999}}, 'configuration'),
    ({'config': {'gate': 1.0}}, 'configuration'), ({'config': None}, 'configuration'),
    ({'dimension': 3}, 'dimension'), ({'arrays': None}, 'checksums'),
])
def test_bad_header_is_refused(tmp_path, changes, match):
    refused(craft(tmp_path / 'bad.ltmap', header_changes=changes), match)


def test_header_that_is_not_json_is_refused(tmp_path):
    path = tmp_path / 'bad.ltmap'
    members = {'header': np.frombuffer(b'{not json', dtype=np.uint8), **small_tree().to_arrays()}
    path.write_bytes(mapfile.pack_archive(members))
    refused(path, 'JSON')
    members['header'] = np.zeros((2, 2), dtype=np.uint8)
    path.write_bytes(mapfile.pack_archive(members))
    refused(path, 'header')


def test_pickle_inside_is_refused_without_running_it(tmp_path):
    trap = np.empty(1, dtype=object)
    trap[0] = Trap()
    path = craft(tmp_path / 'pickle.ltmap', arrays={'leaf_stamp': trap}, allow_pickle=True)
    with zipfile.ZipFile(path) as archive:  # the member really is a pickled object array
        assert b'record_unpickling' in archive.read('leaf_stamp.npy')
    refused(path, 'pickle')
    path = craft(tmp_path / 'extra.ltmap', extra={'payload': trap}, allow_pickle=True)
    refused(path, 'pickle')
    assert PICKLE_RAN == []


def test_array_checksum_mismatch_is_refused(tmp_path):
    tree = small_tree()
    arrays = tree.to_arrays()
    header = mapfile.build_header(tree, arrays)
    arrays['bearings'] = arrays['bearings'][:, [1, 0, 2]].copy()  # still unit vectors
    path = tmp_path / 'sum.ltmap'
    path.write_bytes(mapfile.pack_archive({'header': mapfile.encode_header(header), **arrays}))
    refused(path, "checksum mismatch for array 'bearings'")


def test_compressed_member_is_refused(tmp_path):
    tree = small_tree()
    arrays = tree.to_arrays()
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, 'w', compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr('header.npy', mapfile._npy_bytes(
            mapfile.encode_header(mapfile.build_header(tree, arrays))))
        for name, array in arrays.items():
            archive.writestr(f'{name}.npy', mapfile._npy_bytes(array))
    path = tmp_path / 'deflated.ltmap'
    path.write_bytes(mapfile.seal(buffer.getvalue()))
    refused(path, 'compressed')


def _cut(array: np.ndarray) -> np.ndarray:
    return array[:-1].copy()


@pytest.mark.parametrize('name, change, match', [
    ('node_parent', lambda a: a.astype(np.int64), 'dtype'),
    ('bearings', lambda a: a.astype(np.float64), 'dtype'),
    ('descriptors', lambda a: a.view(np.int8), 'dtype'),
    ('bearings', lambda a: a[:, :2].copy(), 'shape'),
    ('descriptors', lambda a: a[:, :16].copy(), 'shape'),
    ('leaf_position', lambda a: a[:, 0].copy(), 'shape'),
    ('node_parent', lambda a: a.reshape(1, -1), 'shape'),
    ('leaf_stamp', _cut, 'leaves'),
    ('leaf_position', _cut, 'leaves'),
    ('node_count', _cut, 'node counts'),
    ('descriptors', _cut, 'entries'),
    ('node_parent', lambda a: a[:0].copy(), 'no nodes'),
])
def test_wrong_dtypes_shapes_and_sizes_are_refused(tmp_path, name, change, match):
    arrays = small_tree().to_arrays()
    refused(craft(tmp_path / 'bad.ltmap', arrays={name: change(arrays[name])}), match)


def test_missing_and_unexpected_arrays_are_refused(tmp_path):
    tree = small_tree()
    arrays = tree.to_arrays()
    del arrays['leaf_position']
    path = tmp_path / 'missing.ltmap'
    path.write_bytes(mapfile.pack_archive(
        {'header': mapfile.encode_header(mapfile.build_header(tree, tree.to_arrays())),
         **arrays}))
    refused(path, 'missing arrays')
    refused(craft(tmp_path / 'extra.ltmap', extra={'notes': np.zeros(2)}), 'unexpected')
    path.write_bytes(mapfile.pack_archive(tree.to_arrays()))
    refused(path, 'missing array .header')


def _tree_arrays(parent: list[int], counts: list[int]) -> dict:
    """Return map arrays for a given parent list (one unit bearing per entry)."""
    parent_array = np.asarray(parent, dtype=np.int32)
    entries = int(sum(counts))
    has_children = np.zeros(len(parent), dtype=bool)
    for p in parent[1:]:
        if 0 <= p < len(parent):
            has_children[p] = True
    leaves = int(np.count_nonzero(~has_children[1:]))
    bearings = np.tile(np.array([1.0, 0.0, 0.0], dtype=np.float32), (entries, 1))
    return {'node_parent': parent_array, 'node_count': np.asarray(counts, dtype=np.int32),
            'bearings': bearings, 'descriptors': np.zeros((entries, 32), dtype=np.uint8),
            'leaf_stamp': np.full(leaves, np.nan), 'leaf_position': np.full((leaves, 3), np.nan)}


@pytest.mark.parametrize('parent, counts, match', [
    ([-1, 0, 5], [0, 1, 1], 'out of range'),
    ([-1, 0, -1], [0, 1, 1], 'out of range'),
    ([-1, 2, 1], [0, 1, 1], 'cycle'),
    ([-1, 0, 3, 1], [0, 1, 1, 1], 'not an earlier node'),
    ([-1, 0, 0, 1], [0, 1, 1, 1], 'pre-order'),
    ([0, 0], [0, 1], 'root'),
    ([-1, 0], [1, 1], 'root must be empty'),
    ([-1, 0, 1], [0, 3, -1], 'negative'),
])
def test_inconsistent_structure_is_refused(tmp_path, parent, counts, match):
    refused(craft(tmp_path / 'bad.ltmap', arrays=_tree_arrays(parent, counts)), match)


def test_a_valid_hand_made_structure_loads(tmp_path):
    tree = LandmarkTree.load(craft(tmp_path / 'ok.ltmap',
                                   arrays=_tree_arrays([-1, 0, 1, 1, 0], [0, 2, 1, 0, 1])))
    assert [len(node) for node in tree.nodes()] == [0, 2, 1, 0, 1]
    assert tree.stats().viewframes == 3 and tree.stats().depth == 2


@pytest.mark.parametrize('name, row, value, match', [
    ('bearings', 1, [np.nan, 0.0, 0.0], 'NaN'),
    ('bearings', 0, [np.inf, 0.0, 0.0], 'NaN or infinite'),
    ('bearings', 2, [1.0, 1.0, 0.0], 'unit'),
    ('bearings', 2, [0.0, 0.0, 0.0], 'unit'),
    ('leaf_stamp', 0, np.inf, 'infinite'),
    ('leaf_position', 1, [1.0, np.nan, 0.0], 'partly'),
    ('leaf_position', 1, [1.0, np.inf, 0.0], 'partly'),
])
def test_bad_values_are_refused(tmp_path, name, row, value, match):
    arrays = small_tree().to_arrays()
    changed = arrays[name].copy()
    changed[row] = value
    refused(craft(tmp_path / 'bad.ltmap', arrays={name: changed}), match)


def test_bearings_keep_float32_precision_through_a_file(tmp_path):
    tree = small_tree()
    path = tmp_path / 'map.ltmap'
    tree.save(path)
    loaded = LandmarkTree.load(path).viewframe(0).bearings
    np.testing.assert_array_equal(loaded, loaded.astype(np.float32).astype(np.float64))
    assert np.max(np.abs(np.linalg.norm(loaded, axis=1) - 1.0)) < 1e-6
    assert math.isclose(float(loaded[0] @ tree.viewframe(0).bearings[0]), 1.0, abs_tol=1e-7)


def test_header_is_readable_json_with_checksums(tmp_path):
    path = tmp_path / 'map.ltmap'
    small_tree().save(path)
    with zipfile.ZipFile(path) as archive:
        raw = np.lib.format.read_array(io.BytesIO(archive.read('header.npy')))
        assert archive.comment.startswith(mapfile.SEAL_PREFIX)
    header = json.loads(raw.tobytes().decode('utf-8'))
    assert set(header['arrays']) == set(mapfile.ARRAY_SPECS)
    assert all(len(entry['sha256']) == 64 for entry in header['arrays'].values())
