"""Read rosbag2 bags: MCAP with the ``mcap`` library (split bags too), ``.db3`` with rosbags.

Public API (stable; the replay node and the offline tools use it)::

    from ltmap_ros.bag.reader import BagReader, RawMessage, TopicInfo

    with BagReader('/path/to/bag') as bag:   # a bag folder (metadata.yaml optional),
                                             # a single .mcap file, or a .db3 file
        bag.topics            # dict[str, TopicInfo(name, type, count, serialization)]
        bag.start_ns, bag.end_ns, bag.duration_s, bag.message_count
        bag.files, bag.storage ('mcap' | 'sqlite3'), bag.warnings (list[str])
        for msg in bag.messages(topics=['/odom'], start_ns=None, end_ns=None):
            msg.topic, msg.type, msg.log_time_ns, msg.data   # data: the recorded CDR bytes
            obj = bag.decode(msg)   # rosbags message object; BagError if the bytes are bad

``messages()`` yields in log-time order across every file of a split bag (ties keep file
order). ``topics=None`` means every topic; an empty list means none. ``start_ns`` is inclusive,
``end_ns`` exclusive, both bag (log) times in nanoseconds.

Counts: from an MCAP file's summary statistics where it has them, otherwise by reading every
message record once when the bag is opened (e.g. files with a summary but no statistics, or no
summary at all because the recorder was killed). A file cut short is read up to the last whole
record and a warning is kept in ``warnings``. The counts never come from rosbags' MCAP reader,
which has been seen to return no messages for MCAP files that rosbag2 wrote.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import heapq
import io
from pathlib import Path
import re
from types import TracebackType
from typing import Any, BinaryIO, Iterable, Iterator

from ltmap_ros.core.errors import BagError

try:  # pragma: no cover - exercised only where the dependency is missing
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
except ImportError as _error:  # pragma: no cover
    raise ImportError(f'ltmap_ros.bag.reader needs the mcap package: {_error}') from _error


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    :param name: topic name as recorded (rosbag2 keeps it as given, e.g. ``AAA`` or ``/odom``)
    :param type: ROS message type, e.g. ``sensor_msgs/msg/Image``
    :param count: number of messages on the topic, over every file of the bag
    :param serialization: message encoding, ``cdr`` for ROS 2
    """

    name: str
    type: str  # noqa: A003 (a public field, named as in rosbag2's metadata)
    count: int
    serialization: str


@dataclass(frozen=True)
class RawMessage:
    """One recorded message, undecoded.

    :param topic: topic name
    :param type: ROS message type, e.g. ``nav_msgs/msg/Odometry``
    :param log_time_ns: time the recorder received it [ns since the epoch, bag clock]
    :param data: the serialised message exactly as recorded (CDR with its 4-byte header)
    """

    topic: str
    type: str  # noqa: A003 (a public field, named as in rosbag2's metadata)
    log_time_ns: int
    data: bytes = field(repr=False)


@dataclass(frozen=True)
class _Definition:
    """The message definition a bag carries for one topic's type (empty when it has none)."""

    encoding: str  # 'ros2msg', 'ros2idl', or '' (no definition stored)
    text: str


@dataclass
class _McapFile:
    """What the reader knows about one MCAP file after opening it."""

    path: Path
    channels: dict[int, tuple[str, str, str]]  # channel id -> (topic, type, message encoding)
    counts: dict[int, int]  # channel id -> messages
    start_ns: int | None
    end_ns: int | None
    indexed: bool  # summary with chunk indexes: read chunks through mcap's seeking reader
    ordered: bool  # (linear reading only) log times never decrease in file order
    truncated: str | None = None


def _natural_key(path: Path) -> list[Any]:
    """Sort key that puts ``bag_2.mcap`` before ``bag_10.mcap``."""
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', path.name)]


def _open_maybe_compressed(path: Path) -> BinaryIO:
    """Open ``path`` for reading; a ``.zstd`` file (rosbag2 file compression) is inflated."""
    if path.suffix == '.zstd':
        try:
            import zstandard
        except ImportError as error:
            raise BagError(f'{path}: zstd-compressed bag file, but zstandard is missing') \
                from error
        with path.open('rb') as handle:
            try:
                data = zstandard.ZstdDecompressor().stream_reader(handle).read()
            except zstandard.ZstdError as error:
                raise BagError(f'{path}: cannot decompress: {error}') from error
        return io.BytesIO(data)
    return path.open('rb')


class BagReader:
    """Reader of a rosbag2 bag: a folder, a single ``.mcap`` file or a single ``.db3`` file.

    Use as a context manager, or call :meth:`close`. Each :meth:`messages` call opens its own
    file handles, so several iterations may run at once (e.g. a replay that loops).

    :param path: bag folder (with or without ``metadata.yaml``), ``.mcap`` or ``.db3`` file
    :raises BagError: the path does not exist, holds no bag, or a file is not a readable bag
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        self._mcap: list[_McapFile] = []
        self._db3: list[Any] = []  # open rosbags readers
        self._definitions: dict[tuple[str, str], _Definition] = {}
        self._typestores: dict[tuple[str, _Definition], Any] = {}
        if not self.path.exists():
            raise BagError(f'{self.path}: no such bag file or folder')
        self.storage, self.files = self._resolve()
        topics: dict[str, TopicInfo] = {}
        starts: list[int] = []
        ends: list[int] = []
        if self.storage == 'mcap':
            for file_path in self.files:
                info = self._open_mcap(file_path)
                self._mcap.append(info)
                for channel_id, (topic, msgtype, encoding) in info.channels.items():
                    self._add_topic(topics, topic, msgtype, encoding,
                                    info.counts.get(channel_id, 0))
                if info.start_ns is not None and info.end_ns is not None:
                    starts.append(info.start_ns)
                    ends.append(info.end_ns)
        else:
            self._open_db3(topics, starts, ends)
        self.topics: dict[str, TopicInfo] = topics
        self.start_ns: int = min(starts) if starts else 0
        self.end_ns: int = max(ends) if ends else 0

    # ------------------------------------------------------------------ properties and dunder

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message [s] (0 for an empty bag)."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def message_count(self) -> int:
        """Number of messages over every topic and file."""
        return sum(info.count for info in self.topics.values())

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Release the ``.db3`` connections (MCAP files are opened per iteration)."""
        for reader in self._db3:
            try:
                reader.close()
            except Exception:  # noqa: BLE001 - closing must not mask the caller's error
                pass
        self._db3 = []

    def __repr__(self) -> str:
        return (f'BagReader({str(self.path)!r}, storage={self.storage!r}, '
                f'files={len(self.files)}, topics={len(self.topics)}, '
                f'messages={self.message_count})')

    # ------------------------------------------------------------------ opening

    def _resolve(self) -> tuple[str, tuple[Path, ...]]:
        """Return the storage kind and the data files of the bag at ``self.path``."""
        path = self.path
        if path.is_file():
            name = path.name
            if name.endswith('.mcap') or name.endswith('.mcap.zstd'):
                return 'mcap', (path,)
            if name.endswith('.db3'):
                return 'sqlite3', (path,)
            if name == 'metadata.yaml':
                self.path = path.parent
                return self._resolve()
            raise BagError(f'{path}: not a bag file (expected .mcap, .db3 or a bag folder)')
        metadata = path / 'metadata.yaml'
        if metadata.is_file():
            return self._resolve_metadata(metadata)
        mcaps = sorted(list(path.glob('*.mcap')) + list(path.glob('*.mcap.zstd')),
                       key=_natural_key)
        if mcaps:
            return 'mcap', tuple(mcaps)
        db3s = sorted(path.glob('*.db3'), key=_natural_key)
        if db3s:
            return 'sqlite3', tuple(db3s)
        raise BagError(f'{path}: folder holds no metadata.yaml, .mcap or .db3 file')

    def _resolve_metadata(self, metadata: Path) -> tuple[str, tuple[Path, ...]]:
        """Return storage and files listed in a rosbag2 ``metadata.yaml``."""
        import yaml
        try:
            document = yaml.safe_load(metadata.read_text())
            info = document['rosbag2_bagfile_information']
            storage = str(info.get('storage_identifier', 'mcap'))
            names = list(info.get('relative_file_paths') or [])
        except (yaml.YAMLError, TypeError, KeyError, AttributeError) as error:
            raise BagError(f'{metadata}: not a rosbag2 metadata file: {error!r}') from error
        if storage not in ('mcap', 'sqlite3'):
            raise BagError(f'{metadata}: unsupported storage_identifier {storage!r} '
                           "(this reader knows 'mcap' and 'sqlite3')")
        files = []
        for name in names:
            candidate = metadata.parent / name
            if not candidate.is_file():
                # rosbag2 before metadata version 4 stored paths including the bag folder name
                candidate = metadata.parent / Path(name).name
            if not candidate.is_file():
                raise BagError(f'{metadata}: lists {name!r}, which is not in {metadata.parent}')
            files.append(candidate)
        if not files:
            raise BagError(f'{metadata}: lists no bag files (relative_file_paths is empty)')
        return storage, tuple(files)

    def _add_topic(self, topics: dict[str, TopicInfo], topic: str, msgtype: str,
                   encoding: str, count: int) -> None:
        """Merge one channel (of one file) into the topic table."""
        old = topics.get(topic)
        if old is None:
            topics[topic] = TopicInfo(topic, msgtype, count, encoding)
            return
        if old.type != msgtype:
            self.warnings.append(f'topic {topic} recorded with two types: {old.type} and '
                                 f'{msgtype}; reported as {old.type}')
        topics[topic] = TopicInfo(topic, old.type, old.count + count, old.serialization)

    def _open_mcap(self, path: Path) -> _McapFile:
        """Read the summary of one MCAP file, or scan it where it has no statistics."""
        try:
            handle = _open_maybe_compressed(path)
        except OSError as error:
            raise BagError(f'{path}: cannot open: {error}') from error
        with handle:
            try:
                reader = make_reader(handle)
            except (McapError, OSError, ValueError) as error:
                raise BagError(f'{path}: not an MCAP file: {error}') from error
            try:
                summary = reader.get_summary()
            except Exception as error:  # noqa: BLE001 - a damaged footer: fall back to a scan
                self.warnings.append(f'{path}: unreadable summary ({error!r}); scanning')
                summary = None
            if summary is not None:
                self._remember_definitions(summary.channels.values(), summary.schemas)
            if summary is not None and summary.statistics is not None and (
                    summary.chunk_indexes or summary.statistics.message_count == 0):
                stats = summary.statistics
                channels = {cid: self._channel_tuple(ch, summary.schemas)
                            for cid, ch in summary.channels.items()}
                has_messages = stats.message_count > 0
                return _McapFile(
                    path=path, channels=channels, counts=dict(stats.channel_message_counts),
                    start_ns=stats.message_start_time if has_messages else None,
                    end_ns=stats.message_end_time if has_messages else None,
                    indexed=True, ordered=True)
            handle.seek(0)
            info = self._scan_mcap(path, handle)
            info.indexed = bool(summary is not None and summary.chunk_indexes
                                and info.truncated is None)
            return info

    @staticmethod
    def _channel_tuple(channel: Channel, schemas: dict[int, Schema]) -> tuple[str, str, str]:
        """Return (topic, type, encoding) of an MCAP channel."""
        schema = schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else channel.metadata.get('type', '')
        return channel.topic, msgtype, channel.message_encoding

    def _remember_definitions(self, channels: Iterable[Channel],
                              schemas: dict[int, Schema]) -> None:
        """Keep the message definition of every (topic, type) for :meth:`decode`."""
        for channel in channels:
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue
            key = (channel.topic, schema.name)
            if key not in self._definitions:
                text = schema.data.decode('utf-8', errors='replace')
                self._definitions[key] = _Definition(schema.encoding, text)

    def _scan_mcap(self, path: Path, handle: BinaryIO) -> _McapFile:
        """Count the messages of an MCAP file by reading every record once."""
        schemas: dict[int, Schema] = {}
        channel_records: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        start: int | None = None
        end: int | None = None
        last = -1
        ordered = True
        truncated = None
        try:
            for record in StreamReader(handle).records:
                if isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                    stamp = record.log_time
                    start = stamp if start is None else min(start, stamp)
                    end = stamp if end is None else max(end, stamp)
                    if stamp < last:
                        ordered = False
                    last = stamp
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channel_records[record.id] = record
        except Exception as error:  # noqa: BLE001 - a file cut short: keep what was read
            truncated = f'{path}: file ends inside a record ({error!r}); read ' \
                        f'{sum(counts.values())} messages before that point'
            self.warnings.append(truncated)
        unknown = set(counts) - set(channel_records)
        if unknown:
            raise BagError(f'{path}: messages on channel ids {sorted(unknown)} that have no '
                           'channel record')
        self._remember_definitions(channel_records.values(), schemas)
        channels = {cid: self._channel_tuple(ch, schemas) for cid, ch in channel_records.items()}
        return _McapFile(path=path, channels=channels, counts=counts, start_ns=start, end_ns=end,
                         indexed=False, ordered=ordered, truncated=truncated)

    def _open_db3(self, topics: dict[str, TopicInfo], starts: list[int],
                  ends: list[int]) -> None:
        """Open the ``.db3`` file(s) with rosbags."""
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError

        targets: list[Path]
        if self.path.is_dir() and (self.path / 'metadata.yaml').is_file():
            targets = [self.path]
        else:
            targets = list(self.files)
        for target in targets:
            try:
                reader = Reader(target)
                reader.open()
            except (ReaderError, OSError, ValueError, KeyError) as error:
                raise BagError(f'{target}: cannot open as a rosbag2 sqlite3 bag: {error}') \
                    from error
            self._db3.append(reader)
            for connection in reader.connections:
                fmt = {'MSG': 'ros2msg', 'IDL': 'ros2idl'}.get(connection.msgdef.format.name, '')
                key = (connection.topic, connection.msgtype)
                if key not in self._definitions:
                    self._definitions[key] = _Definition(fmt, connection.msgdef.data or '')
                serialization = getattr(connection.ext, 'serialization_format', 'cdr')
                self._add_topic(topics, connection.topic, connection.msgtype, serialization,
                                connection.msgcount)
            if reader.message_count:
                starts.append(reader.start_time)
                ends.append(reader.end_time - 1)  # rosbags' end_time is one past the last

    # ------------------------------------------------------------------ messages

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RawMessage]:
        """Yield the bag's messages in log-time order across all its files.

        :param topics: topic names to yield; ``None`` for all (an empty iterable yields nothing)
        :param start_ns: first log time to yield [ns], inclusive; ``None`` for the beginning
        :param end_ns: log time to stop before [ns], exclusive; ``None`` for the end
        :returns: iterator of :class:`RawMessage`
        :raises BagError: a file cannot be read while iterating
        """
        wanted = None if topics is None else frozenset(topics)
        if self.storage == 'mcap':
            streams = [self._iter_mcap(info, wanted, start_ns, end_ns) for info in self._mcap
                       if wanted is None or any(ch[0] in wanted for ch in info.channels.values())]
        else:
            streams = [self._iter_db3(reader, wanted, start_ns, end_ns) for reader in self._db3]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda message: message.log_time_ns)

    def _iter_mcap(self, info: _McapFile, wanted: frozenset[str] | None, start_ns: int | None,
                   end_ns: int | None) -> Iterator[RawMessage]:
        """Messages of one MCAP file, in log-time order."""
        channels = info.channels
        try:
            handle = _open_maybe_compressed(info.path)
        except OSError as error:
            raise BagError(f'{info.path}: cannot open: {error}') from error
        with handle:
            if info.indexed:
                reader = make_reader(handle)
                try:
                    for _, channel, message in reader.iter_messages(
                            topics=None if wanted is None else list(wanted),
                            starting_at=start_ns, ending_before=end_ns,
                            log_time_order=True):
                        _, msgtype, _ = channels.get(channel.id, (channel.topic, '', ''))
                        yield RawMessage(channel.topic, msgtype, message.log_time,
                                         bytes(message.data))
                except (McapError, OSError, ValueError) as error:
                    raise BagError(f'{info.path}: cannot read messages: {error}') from error
                return
            selected = self._linear_mcap(info, handle, wanted, start_ns, end_ns)
            if info.ordered:
                yield from selected
            else:
                yield from sorted(selected, key=lambda message: message.log_time_ns)

    @staticmethod
    def _linear_mcap(info: _McapFile, handle: BinaryIO, wanted: frozenset[str] | None,
                     start_ns: int | None, end_ns: int | None) -> Iterator[RawMessage]:
        """Messages of one MCAP file in file order, read record by record."""
        channels = info.channels
        try:
            for record in StreamReader(handle).records:
                if not isinstance(record, Message):
                    continue
                topic, msgtype, _ = channels[record.channel_id]
                if wanted is not None and topic not in wanted:
                    continue
                if start_ns is not None and record.log_time < start_ns:
                    continue
                if end_ns is not None and record.log_time >= end_ns:
                    continue
                yield RawMessage(topic, msgtype, record.log_time, bytes(record.data))
        except Exception as error:  # noqa: BLE001
            if info.truncated is None:
                raise BagError(f'{info.path}: cannot read messages: {error!r}') from error
            # the cut was found (and reported in warnings) when the bag was opened

    @staticmethod
    def _iter_db3(reader: Any, wanted: frozenset[str] | None, start_ns: int | None,
                  end_ns: int | None) -> Iterator[RawMessage]:
        """Messages of one rosbags sqlite3 reader, in timestamp order."""
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        try:
            for connection, stamp, data in reader.messages(connections=connections,
                                                           start=start_ns, stop=end_ns):
                yield RawMessage(connection.topic, connection.msgtype, int(stamp), bytes(data))
        except Exception as error:  # noqa: BLE001 - rosbags raises several kinds
            raise BagError(f'{reader.path}: cannot read messages: {error!r}') from error

    # ------------------------------------------------------------------ decoding

    def decode(self, msg: RawMessage) -> Any:
        """Deserialise a message with the definition stored in the bag (rosbags' CDR decoder).

        Types the bag carries no definition for are decoded with rosbags' ROS 2 Jazzy types.

        :param msg: a message from :meth:`messages`
        :returns: a rosbags message object (fields as in the .msg; byte arrays as numpy uint8)
        :raises BagError: the bytes do not decode as ``msg.type`` (says which message)
        """
        definition = self._definitions.get((msg.topic, msg.type), _Definition('', ''))
        store = self._typestore(msg.type, definition)
        try:
            return store.deserialize_cdr(msg.data, msg.type)
        except Exception as error:  # noqa: BLE001 - rosbags raises several kinds
            raise BagError(f'{self.path}: bad message on {msg.topic} ({msg.type}) at log time '
                           f'{msg.log_time_ns} ns, {len(msg.data)} bytes: {error!r}') from error

    def _typestore(self, msgtype: str, definition: _Definition) -> Any:
        """Return a rosbags typestore that knows ``msgtype`` as ``definition`` gives it."""
        key = (msgtype, definition)
        store = self._typestores.get(key)
        if store is not None:
            return store
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
        try:
            if definition.encoding == 'ros2msg' and definition.text.strip():
                store = get_typestore(Stores.EMPTY)
                store.register(get_types_from_msg(definition.text, msgtype))
            elif definition.encoding == 'ros2idl' and definition.text.strip():
                store = get_typestore(Stores.EMPTY)
                separator = '=' * 80 + '\n'
                types: dict[str, Any] = {}
                if definition.text.startswith(f'{separator}IDL: '):
                    for part in definition.text.split(separator)[1:]:
                        types.update(get_types_from_idl(part.split('\n', 1)[1]))
                else:
                    types.update(get_types_from_idl(definition.text))
                store.register(types)
            else:
                store = get_typestore(Stores.ROS2_JAZZY)
        except Exception as error:  # noqa: BLE001 - rosbags' parser raises several kinds
            raise BagError(f'{self.path}: cannot parse the definition of {msgtype}: '
                           f'{error!r}') from error
        if msgtype not in store.fielddefs:
            raise BagError(f'{self.path}: no definition of {msgtype} in the bag, and rosbags '
                           'does not know it')
        self._typestores[key] = store
        return store
