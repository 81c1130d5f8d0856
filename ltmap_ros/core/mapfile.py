"""The ``.ltmap`` map file: a sealed NumPy ``.npz`` of flat arrays plus a JSON header; no pickle.

Layout (format version 1). A zip archive of uncompressed ``.npy`` members, read with
``allow_pickle=False``:

- ``header``: uint8 UTF-8 JSON ``{"format": "ltmap", "version": 1, "dimension": 2|3,
  "config": TreeConfig.to_dict(), "arrays": {name: {"dtype", "shape", "sha256"}},
  "counts": {"nodes", "entries", "viewframes"}, "software": "ltmap_ros X.Y.Z"}``;
- ``node_parent`` (M,) int32: parent of each node, nodes in depth-first pre-order (root first,
  parent -1; every other parent is an earlier node on the path to the node before it);
- ``node_count`` (M,) int32: entries stored in each node (the root has none);
- ``bearings`` (E, 3) float32 unit vectors and ``descriptors`` (E, 32) uint8, node by node;
- ``leaf_stamp`` (L,) float64 [s] and ``leaf_position`` (L, 3) float64 [m] per leaf (leaves in
  pre-order are the viewframes in teach order), NaN where unknown.

Bearings are stored as float32 (12 bytes instead of 24 per entry; ~1e-7 rad, far below any
bearing noise). The tree keeps its bearings rounded to float32 in memory as well, so a map
round-trips exactly. The archive's zip comment holds ``ltmap-sha256:`` and the SHA-256 of every
byte before it (the *seal*), so truncation at any byte and any flipped byte are detected before
the archive is parsed; the header's per-array checksums then guard each array. Files are
written to a temporary file in the target's folder, fsynced and renamed over the target.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
import struct
import tempfile
from typing import Any, Mapping
import zipfile
import zlib

import numpy as np

from ltmap_ros.core.errors import ConfigError, MapFormatError
from ltmap_ros.core.tree import LandmarkTree, TreeConfig
from ltmap_ros.core.viewframe import DESCRIPTOR_BYTES, UNIT_TOLERANCE

FORMAT_NAME = 'ltmap'
FORMAT_VERSION = 1
SEAL_PREFIX = b'ltmap-sha256:'
SEAL_LENGTH = len(SEAL_PREFIX) + 64
# name -> (dtype, shape after the first axis)
ARRAY_SPECS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    'node_parent': (np.dtype('<i4'), ()),
    'node_count': (np.dtype('<i4'), ()),
    'bearings': (np.dtype('<f4'), (3,)),
    'descriptors': (np.dtype('u1'), (DESCRIPTOR_BYTES,)),
    'leaf_stamp': (np.dtype('<f8'), ()),
    'leaf_position': (np.dtype('<f8'), (3,)),
}
_EOCD = b'PK\x05\x06'
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member times: the same tree gives the same bytes


def array_sha256(array: np.ndarray) -> str:
    """Return the hex SHA-256 of an array's C-order bytes."""
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _npy_bytes(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.asanyarray(array), allow_pickle=allow_pickle)
    return buffer.getvalue()


def seal(archive: bytes) -> bytes:
    """Return a zip archive sealed: its comment becomes the SHA-256 of all bytes before it.

    :param archive: a complete zip archive without a comment.
    :raises ValueError: if ``archive`` does not end with a comment-less end-of-central-directory.
    """
    if len(archive) < 22 or archive[-22:-18] != _EOCD or archive[-2:] != b'\x00\x00':
        raise ValueError('seal needs a zip archive without a comment')
    body = archive[:-2] + struct.pack('<H', SEAL_LENGTH)
    return body + SEAL_PREFIX + hashlib.sha256(body).hexdigest().encode('ascii')


def pack_archive(members: Mapping[str, np.ndarray], allow_pickle: bool = False) -> bytes:
    """Return the sealed zip archive of ``.npy`` members (uncompressed, fixed member times).

    :param members: member name (without ``.npy``) -> array.
    :param allow_pickle: let object arrays be pickled (only to make bad files in tests).
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, 'w', compression=zipfile.ZIP_STORED) as archive:
        for name, array in members.items():
            info = zipfile.ZipInfo(f'{name}.npy', date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            archive.writestr(info, _npy_bytes(array, allow_pickle))
    return seal(buffer.getvalue())


def encode_header(header: Mapping[str, Any]) -> np.ndarray:
    """Return a header dict as the uint8 array of its UTF-8 JSON."""
    text = json.dumps(header, sort_keys=True, separators=(',', ':'), allow_nan=False)
    return np.frombuffer(text.encode('utf-8'), dtype=np.uint8).copy()


def build_header(tree: LandmarkTree, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Return the header of a map file holding ``arrays`` (from :meth:`LandmarkTree.to_arrays`)."""
    from ltmap_ros import __version__
    return {
        'format': FORMAT_NAME,
        'version': FORMAT_VERSION,
        'dimension': tree.config.dimension,
        'config': tree.config.to_dict(),
        'arrays': {name: {'dtype': array.dtype.str, 'shape': list(array.shape),
                          'sha256': array_sha256(array)} for name, array in arrays.items()},
        'counts': {'nodes': int(len(arrays['node_parent'])),
                   'entries': int(len(arrays['bearings'])),
                   'viewframes': int(len(arrays['leaf_stamp']))},
        'software': f'ltmap_ros {__version__}',
    }


def encode_tree(tree: LandmarkTree) -> bytes:
    """Return the bytes of the map file of ``tree``."""
    arrays = tree.to_arrays()
    members = {'header': encode_header(build_header(tree, arrays))}
    members.update(arrays)
    return pack_archive(members)


def _file_mode(target: Path) -> int:
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        pass
    umask = 0o022
    try:  # reading the umask without changing it (os.umask would race with other threads)
        with open('/proc/self/status', encoding='ascii') as status:
            for line in status:
                if line.startswith('Umask:'):
                    umask = int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o666 & ~umask


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temporary file in the same folder, fsync, rename.

    A failure at any point leaves an existing file at ``path`` unchanged and removes the
    temporary file.

    :raises OSError: if the folder is missing or not writable, or the disk is full.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path('.')
    mode = _file_mode(target)
    descriptor, temporary = tempfile.mkstemp(dir=folder, prefix=f'.{target.name}.',
                                             suffix='.tmp')
    try:
        with os.fdopen(descriptor, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(temporary, mode)
        os.replace(temporary, target)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable; not every file system supports it
        folder_descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder_descriptor)
    except OSError:
        pass
    finally:
        os.close(folder_descriptor)


def save_tree(tree: LandmarkTree, path: str | Path) -> None:
    """Write ``tree`` to the map file ``path`` atomically (see the module docstring).

    :raises OSError: if the file cannot be written (an existing file is left intact).
    """
    write_atomic(path, encode_tree(tree))


# --------------------------------------------------------------------------- reading

def _fail(source: str, problem: str) -> MapFormatError:
    return MapFormatError(f'{source}: {problem}')


def check_seal(data: bytes, source: str = '<bytes>') -> None:
    """Check the ltmap seal of a map file's bytes.

    :raises MapFormatError: if the bytes are not a zip archive, lack the seal (truncated, or
        not written by ltmap_ros) or do not match it (corrupted).
    """
    if not data.startswith(b'PK\x03\x04'):
        if not data:
            raise _fail(source, 'empty file, not an ltmap map')
        raise _fail(source, 'not an ltmap map (not a zip/npz archive of arrays)')
    seal_at = len(data) - SEAL_LENGTH
    eocd_at = seal_at - 22
    if (eocd_at < 0 or data[eocd_at:eocd_at + 4] != _EOCD
            or data[seal_at - 2:seal_at] != struct.pack('<H', SEAL_LENGTH)
            or data[seal_at:seal_at + len(SEAL_PREFIX)] != SEAL_PREFIX):
        raise _fail(source, 'truncated, or not written by ltmap_ros (no ltmap seal at the end '
                            'of the archive)')
    digest = hashlib.sha256(data[:seal_at]).hexdigest().encode('ascii')
    if data[seal_at + len(SEAL_PREFIX):] != digest:
        raise _fail(source, 'checksum mismatch: the file is corrupted')


def unpack_archive(data: bytes, source: str = '<bytes>') -> dict[str, np.ndarray]:
    """Return the arrays of a sealed archive, read without pickle.

    :raises MapFormatError: on a broken seal, a compressed, duplicated or non-``.npy`` member,
        or an array that cannot be read or holds Python objects.
    """
    check_seal(data, source)
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            infos = archive.infolist()
            names = [info.filename for info in infos]
            if len(set(names)) != len(names):
                raise _fail(source, f'duplicate archive members in {names}')
            for info in infos:
                if not info.filename.endswith('.npy'):
                    raise _fail(source, f'unexpected archive member {info.filename!r}')
                if info.compress_type != zipfile.ZIP_STORED:
                    raise _fail(source, f'member {info.filename!r} is compressed; ltmap files '
                                        f'store arrays uncompressed')
                name = info.filename[:-len('.npy')]
                with archive.open(info) as member:
                    raw = member.read()
                try:
                    arrays[name] = np.lib.format.read_array(io.BytesIO(raw), allow_pickle=False)
                except ValueError as error:
                    if 'allow_pickle' in str(error) or 'bject' in str(error):
                        raise _fail(source, f'array {name!r} holds Python objects (pickle); '
                                            f'refused') from error
                    raise _fail(source, f'array {name!r} cannot be read: {error}') from error
    except MapFormatError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, KeyError, EOFError, OSError,
            NotImplementedError, zlib.error, struct.error, RuntimeError) as error:
        raise _fail(source, f'broken archive: {error}') from error
    return arrays


def _decode_header(arrays: Mapping[str, np.ndarray], source: str) -> dict[str, Any]:
    if 'header' not in arrays:
        raise _fail(source, "missing array 'header'")
    raw = arrays['header']
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise _fail(source, f'header must be a 1-D uint8 array, got {raw.dtype} {raw.shape}')
    try:
        header = json.loads(raw.tobytes().decode('utf-8'))
    except (UnicodeDecodeError, ValueError) as error:
        raise _fail(source, f'header is not UTF-8 JSON: {error}') from error
    if not isinstance(header, dict) or header.get('format') != FORMAT_NAME:
        raise _fail(source, "not an ltmap map (header format is not 'ltmap')")
    version = header.get('version')
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise _fail(source, f'invalid format version {version!r}')
    if version > FORMAT_VERSION:
        raise _fail(source, f'format version {version} is newer than this ltmap_ros reads '
                            f'(up to {FORMAT_VERSION}); upgrade ltmap_ros')
    return header


def _check_arrays(arrays: Mapping[str, np.ndarray], header: Mapping[str, Any],
                  source: str) -> None:
    present = set(arrays) - {'header'}
    missing = sorted(set(ARRAY_SPECS) - present)
    if missing:
        raise _fail(source, f'missing arrays {missing}')
    extra = sorted(present - set(ARRAY_SPECS))
    if extra:
        raise _fail(source, f'unexpected arrays {extra}')
    described = header.get('arrays')
    if not isinstance(described, dict):
        raise _fail(source, 'header has no array checksums')
    for name, (dtype, tail) in ARRAY_SPECS.items():
        array = arrays[name]
        if array.dtype != dtype:
            raise _fail(source, f'array {name!r} has dtype {array.dtype}, expected {dtype}')
        if array.ndim != 1 + len(tail) or array.shape[1:] != tail:
            expected = '(n, ' + ', '.join(map(str, tail)) + ')' if tail else '(n,)'
            raise _fail(source, f'array {name!r} has shape {array.shape}, expected {expected}')
        entry = described.get(name)
        if not isinstance(entry, dict) or entry.get('sha256') != array_sha256(array):
            raise _fail(source, f'checksum mismatch for array {name!r}')
        if entry.get('shape') != list(array.shape) or entry.get('dtype') != array.dtype.str:
            raise _fail(source, f'array {name!r} is {array.dtype.str} {list(array.shape)} but '
                                f'the header says {entry.get("dtype")} {entry.get("shape")}')


def _check_structure(arrays: Mapping[str, np.ndarray], source: str) -> None:
    parent = arrays['node_parent'].astype(np.int64)
    count = arrays['node_count'].astype(np.int64)
    nodes = len(parent)
    if nodes == 0:
        raise _fail(source, 'no nodes (a map has at least its root)')
    if len(count) != nodes:
        raise _fail(source, f'{nodes} node parents but {len(count)} node counts')
    if parent[0] != -1:
        raise _fail(source, f'node 0 must be the root (parent -1), has parent {parent[0]}')
    if count[0] != 0:
        raise _fail(source, f'the root must be empty, holds {count[0]} entries')
    if np.any(count < 0):
        raise _fail(source, f'negative entry count at node {int(np.argmax(count < 0))}')
    entries = len(arrays['bearings'])
    if int(count.sum()) != entries or len(arrays['descriptors']) != entries:
        raise _fail(source, f'node counts sum to {int(count.sum())} entries but there are '
                            f'{entries} bearings and {len(arrays["descriptors"])} descriptors')
    rest = parent[1:]
    bad = np.nonzero((rest < 0) | (rest >= nodes))[0]
    if len(bad):
        i = int(bad[0]) + 1
        raise _fail(source, f'parent index {parent[i]} of node {i} out of range [0, {nodes})')
    bad = np.nonzero(rest >= np.arange(1, nodes))[0]
    if len(bad):
        i = int(bad[0]) + 1
        node, steps = i, 0
        while steps <= nodes and node > 0:
            node, steps = int(parent[node]), steps + 1
            if node == i:
                raise _fail(source, f'the node parents form a cycle through node {i}')
        raise _fail(source, f'parent {parent[i]} of node {i} is not an earlier node '
                            f'(nodes must be in depth-first pre-order)')
    on_path = [0]  # the path from the root to the previous node
    for i in range(1, nodes):
        p = int(parent[i])
        while on_path and on_path[-1] != p:
            on_path.pop()
        if not on_path:
            raise _fail(source, f'nodes are not in depth-first pre-order: parent {p} of node '
                                f'{i} is not on the path to node {i - 1}')
        on_path.append(i)
    has_children = np.bincount(rest, minlength=nodes) > 0
    leaves = int(np.count_nonzero(~has_children[1:]))
    for name in ('leaf_stamp', 'leaf_position'):
        if len(arrays[name]) != leaves:
            raise _fail(source, f'{leaves} leaves but {len(arrays[name])} rows in {name!r}')


def _check_values(arrays: Mapping[str, np.ndarray], source: str) -> None:
    bearings = arrays['bearings'].astype(np.float64)
    if not np.all(np.isfinite(bearings)):
        row = int(np.argmin(np.all(np.isfinite(bearings), axis=1)))
        raise _fail(source, f'bearing {row} is NaN or infinite')
    if len(bearings):
        error = np.abs(np.linalg.norm(bearings, axis=1) - 1.0)
        if error.max() > UNIT_TOLERANCE:
            raise _fail(source, f'bearing {int(np.argmax(error))} is not a unit vector '
                                f'(norm off by {error.max():.3g})')
    stamps = arrays['leaf_stamp']
    if np.any(np.isinf(stamps)):
        raise _fail(source, f'leaf stamp {int(np.argmax(np.isinf(stamps)))} is infinite')
    positions = arrays['leaf_position']
    known = np.isfinite(positions)
    partial = ~(np.all(known, axis=1) | np.all(np.isnan(positions), axis=1))
    if np.any(partial):
        raise _fail(source, f'leaf position {int(np.argmax(partial))} is partly unknown or '
                            f'infinite')


def load_tree(path: str | Path) -> LandmarkTree:
    """Read a map file written by :func:`save_tree`, checking everything first.

    :raises MapFormatError: naming the file and the problem: missing or unreadable file, not a
        zip/npz, truncated, corrupted (seal or array checksum), an object (pickle) array, a
        newer format version, missing/extra arrays, wrong dtypes or shapes, parent indices out
        of range, a cycle, nodes out of pre-order, counts that disagree, NaN or non-unit
        bearings, or an invalid configuration.
    """
    source = str(path)
    try:
        with open(path, 'rb') as stream:
            data = stream.read()
    except OSError as error:
        raise _fail(source, f'cannot read: {error.strerror or error}') from error
    return decode_tree(data, source)


def decode_tree(data: bytes, source: str = '<bytes>') -> LandmarkTree:
    """Return the tree held by the bytes of a map file (see :func:`load_tree`).

    :param data: the whole file.
    :param source: the name to put in error messages.
    :raises MapFormatError: as :func:`load_tree`.
    """
    arrays = unpack_archive(data, source)
    header = _decode_header(arrays, source)
    _check_arrays(arrays, header, source)
    _check_structure(arrays, source)
    _check_values(arrays, source)
    config_values = header.get('config')
    if not isinstance(config_values, dict):
        raise _fail(source, 'header has no tree configuration')
    try:
        config = TreeConfig.from_dict(config_values)
    except (ConfigError, TypeError) as error:
        raise _fail(source, f'invalid tree configuration: {error}') from error
    if header.get('dimension', config.dimension) != config.dimension:
        raise _fail(source, f'header dimension {header.get("dimension")!r} disagrees with the '
                            f'configuration ({config.dimension})')
    return LandmarkTree.from_arrays(config, **{name: arrays[name] for name in ARRAY_SPECS})


def read_header(path: str | Path) -> dict[str, Any]:
    """Return the JSON header of a map file (after checking its seal and version).

    :raises MapFormatError: as :func:`load_tree` does for the container and the header.
    """
    source = str(path)
    try:
        with open(path, 'rb') as stream:
            data = stream.read()
    except OSError as error:
        raise _fail(source, f'cannot read: {error.strerror or error}') from error
    return _decode_header(unpack_archive(data, source), source)
