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

Damage is read past and accounted for, never silent::

    for msg in bag.messages(topics, skip_bad=True, stats=stats):  # stats: a ReadStats, or
        ...                                                       # bag.last_read afterwards
    bag.expected               # {topic: count} that metadata.yaml (else the MCAP summary) lists
    bag.damage(stats)          # one line per topic that lost messages: expected, read, skipped

``skip_bad=True`` decodes every message and skips (and counts per topic) those whose CDR bytes
do not decode; a chunk of an indexed MCAP file that cannot be read is skipped and reported, and
the iteration goes on with the next chunk. A ``metadata.yaml`` that lists a file twice is
refused.

Counts: from an MCAP file's summary statistics where it has them, otherwise by reading every
message record once when the bag is opened (e.g. files with a summary but no statistics, or no
summary at all because the recorder was killed). A file cut short is read up to the last whole
record and a warning is kept in ``warnings``. The counts never come from rosbags' MCAP reader,
which has been seen to return no messages for MCAP files that rosbag2 wrote.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import heapq
import os
from pathlib import Path
import re
import tempfile
from types import TracebackType
from typing import Any, BinaryIO, Iterable, Iterator

from ltmap_ros.core.errors import BagError

try:  # pragma: no cover - exercised only where the dependency is missing
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.opcode import Opcode
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema
    from mcap.stream_reader import get_chunk_data_stream, StreamReader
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


MAX_PROBLEMS = 20  # reasons kept per iteration (counts are always complete)
MAX_INFLATED_BYTES = 16 << 30  # [bytes] most a .zstd bag file may inflate to
SPOOL_BYTES = 256 << 20  # [bytes] of an inflated file kept in memory (beyond: a temporary file)
MAX_METADATA_BYTES = 16 << 20  # [bytes] of metadata.yaml (rosbag2 writes a few KB)
MAX_CHUNK_BYTES = 1 << 30  # [bytes] most an MCAP chunk may inflate to (rosbag2 writes ~1 MB)


def _selected(topic: str, log_time_ns: int, wanted: frozenset[str] | None,
              start_ns: int | None, end_ns: int | None) -> bool:
    """Return whether a message of ``topic`` logged at ``log_time_ns`` is asked for.

    :param topic: the message's topic.
    :param log_time_ns: its log time [ns].
    :param wanted: the topics asked for, or None for every topic.
    :param start_ns: first log time asked for [ns], inclusive, or None.
    :param end_ns: log time to stop before [ns], exclusive, or None.
    :returns: True if the message is in the selection.
    """
    return ((wanted is None or topic in wanted)
            and (start_ns is None or log_time_ns >= start_ns)
            and (end_ns is None or log_time_ns < end_ns))


@dataclass
class ReadStats:
    """What one :meth:`BagReader.messages` iteration read, skipped and could not read.

    :param read: messages yielded, per topic
    :param skipped: messages skipped because their CDR bytes do not decode, per topic
    :param lost_chunks: chunks of indexed MCAP files that could not be read (their messages are
        missing from ``read``)
    :param problems: the first :data:`MAX_PROBLEMS` reasons, one line each
    :param finished: the iteration reached the end of the bag
    :param topics: the topics the iteration was asked for (``None``: every topic)
    :param whole: the iteration covered the whole bag (no start or end time), so what it did
        not read of the expected counts is missing
    """

    read: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    lost_chunks: int = 0
    problems: list[str] = field(default_factory=list)
    finished: bool = False
    topics: frozenset[str] | None = None
    whole: bool = True

    def problem(self, text: str) -> None:
        """Keep the reason ``text`` if fewer than :data:`MAX_PROBLEMS` are kept."""
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(text)

    def skip(self, topic: str, reason: str) -> None:
        """Count a message of ``topic`` skipped for ``reason``."""
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        self.problem(reason)

    def reject(self, topic: str, reason: str) -> None:
        """Count a message of ``topic`` that was read but then found bad as skipped instead.

        For a reader of the messages that finds one unusable (an image that does not decode).
        """
        self.read[topic] = self.read.get(topic, 0) - 1
        self.skip(topic, reason)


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
    indexed: bool  # summary with chunk indexes: read chunk by chunk
    ordered: bool  # (linear reading only) log times never decrease in file order
    truncated: str | None = None
    summary: Any = None  # the mcap Summary of an indexed file


def _brief(error: BaseException, limit: int = 160) -> str:
    """Return ``Type: message`` of an exception on one line, at most ``limit`` characters."""
    text = ' '.join(f'{type(error).__name__}: {error}'.split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _natural_key(path: Path) -> list[Any]:
    """Sort key that puts ``bag_2.mcap`` before ``bag_10.mcap``."""
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', path.name)]


def _open_maybe_compressed(path: Path) -> BinaryIO:
    """Open ``path`` for reading; a ``.zstd`` file (rosbag2 file compression) is inflated.

    Inflated data is kept in memory up to :data:`SPOOL_BYTES`, in a temporary file beyond;
    a file that inflates to more than :data:`MAX_INFLATED_BYTES` is refused as it inflates
    (a small file can claim terabytes).
    """
    if path.suffix == '.zstd':
        try:
            import zstandard
        except ImportError as error:
            raise BagError(f'{path}: zstd-compressed bag file, but zstandard is missing') \
                from error
        spool = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES)
        inflated = 0
        try:
            with path.open('rb') as handle:
                stream = zstandard.ZstdDecompressor().stream_reader(handle)
                while True:
                    chunk = stream.read(1 << 20)
                    if not chunk:
                        break
                    inflated += len(chunk)
                    if inflated > MAX_INFLATED_BYTES:
                        raise BagError(f'{path}: inflates to more than {MAX_INFLATED_BYTES} '
                                       'bytes; refused')
                    spool.write(chunk)
        except zstandard.ZstdError as error:
            spool.close()
            raise BagError(f'{path}: cannot decompress: {_brief(error)}') from error
        except BaseException:
            spool.close()
            raise
        spool.seek(0)
        return spool  # type: ignore[return-value]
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
        self._metadata_counts: dict[str, int] = {}
        self.last_read: ReadStats = ReadStats()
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
        self.expected: dict[str, int] = self._expected_counts()
        for topic, count in sorted(self.expected.items()):
            held = topics[topic].count if topic in topics else 0
            if held < count:
                self.warnings.append(f'{self.path}: {topic}: {count} messages expected, the '
                                     f'files hold {held} ({count - held} missing)')
            elif held > count:
                self.warnings.append(f'{self.path}: {topic}: {count} messages expected, the '
                                     f'files hold {held} (more than expected)')

    # ------------------------------------------------------------------ properties and dunder

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message [s] (0 for an empty bag)."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def message_count(self) -> int:
        """Number of messages over every topic and file."""
        return sum(info.count for info in self.topics.values())

    def _expected_counts(self) -> dict[str, int]:
        """Return the message counts per topic the bag's own records promise.

        From ``metadata.yaml`` where it lists the topic; otherwise from the summary statistics
        of the MCAP files that have them (a file cut short has none: its topics are counted
        from what is there, and only a warning says it was cut).
        """
        expected = dict(self._metadata_counts)
        if self.storage != 'mcap':
            return expected
        from_summaries: dict[str, int] = {}
        for info in self._mcap:
            if info.summary is None:
                continue
            for channel_id, (topic, _, _) in info.channels.items():
                from_summaries[topic] = (from_summaries.get(topic, 0)
                                         + info.counts.get(channel_id, 0))
        for topic, count in from_summaries.items():
            expected.setdefault(topic, count)
        return expected

    def damage(self, stats: ReadStats | None = None,
               topics: Iterable[str] | None = None) -> list[str]:
        """Return one line per topic that lost messages, and the lost chunks; empty if none.

        :param stats: a finished iteration's :class:`ReadStats` (default :attr:`last_read`)
        :param topics: the topics to report (default: those the iteration read)
        :returns: lines like ``/odom: 551 expected, 300 read, 2 skipped as bad, 249 missing``,
            then where a file was cut and the first reasons
        """
        stats = self.last_read if stats is None else stats
        if topics is None:
            topics = self.topics if stats.topics is None else stats.topics
        names = sorted(set(topics) | set(stats.skipped))
        lines = []
        for topic in names:
            read = stats.read.get(topic, 0)
            skipped = stats.skipped.get(topic, 0)
            expected = self.expected.get(topic)
            known = expected is not None and stats.finished and stats.whole
            missing = expected - read - skipped if expected is not None and known else 0
            if skipped or missing > 0:
                parts = [f'{expected} expected' if expected is not None else 'count unknown',
                         f'{read} read']
                if skipped:
                    parts.append(f'{skipped} skipped as bad')
                if missing > 0:
                    parts.append(f'{missing} missing')
                lines.append(f'{topic}: ' + ', '.join(parts))
        if stats.lost_chunks:
            lines.append(f'{stats.lost_chunks} unreadable chunk(s) skipped')
        if lines:
            lines.extend(info.truncated for info in self._mcap if info.truncated)
            lines.extend(stats.problems)
        return lines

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
            size = metadata.stat().st_size
            if size > MAX_METADATA_BYTES:
                raise BagError(f'{metadata}: {size} bytes, over the {MAX_METADATA_BYTES} a '
                               'rosbag2 metadata file may have; refused')
            document = yaml.safe_load(metadata.read_text())
            info = document['rosbag2_bagfile_information']
            storage = str(info.get('storage_identifier', 'mcap'))
            names = list(info.get('relative_file_paths') or [])
            listed = info.get('topics_with_message_count') or []
        except (yaml.YAMLError, TypeError, KeyError, AttributeError, UnicodeDecodeError,
                RecursionError) as error:
            raise BagError(f'{metadata}: not a rosbag2 metadata file: {_brief(error)}') from error
        except OSError as error:
            raise BagError(f'{metadata}: cannot read: {error.strerror or error}') from error
        for entry in listed if isinstance(listed, list) else []:
            try:
                name = str(entry['topic_metadata']['name'])
                count = int(entry['message_count'])
            except (TypeError, KeyError, ValueError):
                continue
            self._metadata_counts[name] = self._metadata_counts.get(name, 0) + count
        if storage not in ('mcap', 'sqlite3'):
            raise BagError(f'{metadata}: unsupported storage_identifier {storage!r} '
                           "(this reader knows 'mcap' and 'sqlite3')")
        files = []
        seen: dict[str, str] = {}
        for name in names:
            candidate = metadata.parent / str(name)
            if not candidate.is_file():
                # rosbag2 before metadata version 4 stored paths including the bag folder name
                candidate = metadata.parent / Path(str(name)).name
            if not candidate.is_file():
                raise BagError(f'{metadata}: lists {name!r}, which is not in {metadata.parent}')
            real = os.path.realpath(candidate)
            if real in seen:
                raise BagError(f'{metadata}: lists the file {name!r} twice (also as '
                               f'{seen[real]!r}); every message would be read twice')
            seen[real] = str(name)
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
                self.warnings.append(f'{path}: unreadable summary ({_brief(error)}); scanning')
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
                    indexed=True, ordered=True, summary=summary)
            handle.seek(0)
            info = self._scan_mcap(path, handle)
            info.indexed = bool(summary is not None and summary.chunk_indexes
                                and info.truncated is None)
            if info.indexed:
                info.summary = summary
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
        records = 0
        try:
            for record in StreamReader(handle).records:
                records += 1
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
            if records == 0:
                raise BagError(f'{path}: not a readable MCAP file: not even its header record '
                               f'can be read ({_brief(error)})') from error
            truncated = f'{path}: file ends inside a record ({_brief(error)}); read ' \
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
                 end_ns: int | None = None, *, skip_bad: bool = False,
                 stats: ReadStats | None = None) -> Iterator[RawMessage]:
        """Yield the bag's messages in log-time order across all its files.

        :param topics: topic names to yield; ``None`` for all (an empty iterable yields nothing)
        :param start_ns: first log time to yield [ns], inclusive; ``None`` for the beginning
        :param end_ns: log time to stop before [ns], exclusive; ``None`` for the end
        :param skip_bad: decode every message (as :meth:`decode`) and skip, counting them per
            topic, those whose bytes do not decode (messages of a type that neither the bag
            nor rosbags defines cannot be checked and are yielded); otherwise yield the bytes
            unchecked
        :param stats: where to count what was read and skipped (default: a new
            :class:`ReadStats`, kept as :attr:`last_read`)
        :returns: iterator of :class:`RawMessage`
        :raises BagError: a file cannot be read while iterating (an unreadable chunk of an
            indexed MCAP file is skipped and counted in ``stats`` instead)
        """
        wanted = None if topics is None else frozenset(topics)
        stats = ReadStats() if stats is None else stats
        stats.topics = wanted
        stats.whole = start_ns is None and end_ns is None
        self.last_read = stats
        if self.storage == 'mcap':
            streams = [self._iter_mcap(info, wanted, start_ns, end_ns, stats)
                       for info in self._mcap
                       if wanted is None or any(ch[0] in wanted for ch in info.channels.values())]
        else:
            streams = [self._iter_db3(reader, wanted, start_ns, end_ns) for reader in self._db3]
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda message: message.log_time_ns)
        read = stats.read
        for message in merged:
            if skip_bad:
                reason = self._malformed(message)
                if reason is not None:
                    stats.skip(message.topic, reason)
                    continue
            read[message.topic] = read.get(message.topic, 0) + 1
            yield message
        stats.finished = True

    def _malformed(self, msg: RawMessage) -> str | None:
        """Return why ``msg``'s bytes do not decode as its type, or None.

        None too for a type that neither the bag nor rosbags defines: its messages cannot be
        checked here (a node with the type installed may still read them), so they pass.
        """
        definition = self._definitions.get((msg.topic, msg.type), _Definition('', ''))
        try:
            self._typestore(msg.type, definition)
        except BagError:
            return None
        try:
            self.decode(msg)
        except BagError as error:
            return str(error)
        return None

    def _iter_mcap(self, info: _McapFile, wanted: frozenset[str] | None, start_ns: int | None,
                   end_ns: int | None, stats: ReadStats) -> Iterator[RawMessage]:
        """Messages of one MCAP file, in log-time order."""
        try:
            handle = _open_maybe_compressed(info.path)
        except OSError as error:
            raise BagError(f'{info.path}: cannot open: {error}') from error
        with handle:
            if info.indexed:
                yield from self._indexed_mcap(info, handle, wanted, start_ns, end_ns, stats)
                return
            selected = self._linear_mcap(info, handle, wanted, start_ns, end_ns)
            if info.ordered:
                yield from selected
            else:
                yield from sorted(selected, key=lambda message: message.log_time_ns)

    @staticmethod
    def _chunk_records(path: Path, handle: BinaryIO, index: ChunkIndex,
                       stats: ReadStats) -> list[Any]:
        """Return the records of one chunk; those after a damaged record are lost (counted)."""
        handle.seek(index.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(handle))
        claimed = chunk.uncompressed_size
        if chunk.compression == 'zstd':  # the frame's own claim is what zstd allocates
            import zstandard
            claimed = max(claimed, zstandard.frame_content_size(chunk.data[:18]))
        if claimed > MAX_CHUNK_BYTES:
            raise BagError(f'the chunk claims {claimed} bytes inflated, over the limit of '
                           f'{MAX_CHUNK_BYTES}')
        stream, length = get_chunk_data_stream(chunk)
        records: list[Any] = []
        try:
            while stream.count < length:
                opcode = stream.read1()
                size = stream.read8()
                if opcode == Opcode.MESSAGE:
                    records.append(Message.read(stream, size))
                elif opcode == Opcode.CHANNEL:
                    records.append(Channel.read(stream))
                elif opcode == Opcode.SCHEMA:
                    records.append(Schema.read(stream))
                else:
                    stream.read(size)
        except Exception as error:  # noqa: BLE001 - mcap raises several kinds
            stats.lost_chunks += 1
            stats.problem(f'{path}: chunk at byte {index.chunk_start_offset} damaged after '
                          f'{len(records)} records ({_brief(error)}); the rest of it is lost')
        return records

    def _indexed_mcap(self, info: _McapFile, handle: BinaryIO, wanted: frozenset[str] | None,
                      start_ns: int | None, end_ns: int | None,
                      stats: ReadStats) -> Iterator[RawMessage]:
        """Messages of an MCAP file with chunk indexes, chunk by chunk, in log-time order.

        Chunks are opened only when the next message could come from them (as mcap's seeking
        reader does); ties keep file order. A chunk that cannot be read is skipped and counted.
        """
        summary = info.summary
        channels = info.channels
        # entries: (time, 0 = chunk / 1 = message, file offset, index in chunk, payload)
        queue: list[tuple[int, int, int, int, Any]] = []
        for index in summary.chunk_indexes:
            if start_ns is not None and index.message_end_time < start_ns:
                continue
            if end_ns is not None and index.message_start_time >= end_ns:
                continue
            if wanted is not None and index.message_index_offsets and not any(
                    channels.get(cid, ('',))[0] in wanted
                    for cid in index.message_index_offsets):
                continue
            queue.append((index.message_start_time, 0, index.chunk_start_offset, 0, index))
        heapq.heapify(queue)
        while queue:
            _, kind, offset, _, item = heapq.heappop(queue)
            if kind == 1:
                yield item
                continue
            try:
                records = self._chunk_records(info.path, handle, item, stats)
            except Exception as error:  # noqa: BLE001 - mcap raises several kinds
                stats.lost_chunks += 1
                stats.problem(f'{info.path}: chunk at byte {offset} unreadable '
                              f'({_brief(error)}); its messages are lost')
                continue
            for number, record in enumerate(records):
                if not isinstance(record, Message):
                    continue
                channel = channels.get(record.channel_id)
                if channel is None:
                    stats.skip('?', f'{info.path}: message on unknown channel id '
                                    f'{record.channel_id} in the chunk at byte {offset}')
                    continue
                topic, msgtype, _ = channel
                if not _selected(topic, record.log_time, wanted, start_ns, end_ns):
                    continue
                heapq.heappush(queue, (record.log_time, 1, offset, number, RawMessage(
                    topic, msgtype, record.log_time, bytes(record.data))))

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
                if not _selected(topic, record.log_time, wanted, start_ns, end_ns):
                    continue
                yield RawMessage(topic, msgtype, record.log_time, bytes(record.data))
        except Exception as error:  # noqa: BLE001
            if info.truncated is None:
                raise BagError(f'{info.path}: cannot read messages: {_brief(error)}') from error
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
            raise BagError(f'{reader.path}: cannot read messages: {_brief(error)}') from error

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
                           f'{msg.log_time_ns} ns, {len(msg.data)} bytes: '
                           f'{_brief(error)}') from error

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
                           f'{_brief(error)}') from error
        if msgtype not in store.fielddefs:
            raise BagError(f'{self.path}: no definition of {msgtype} in the bag, and rosbags '
                           'does not know it')
        self._typestores[key] = store
        return store
