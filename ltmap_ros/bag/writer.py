"""Write rosbag2 bags (metadata.yaml + MCAP or .db3) with rosbags' writer.

::

    with BagWriter('out/bag') as bag:                      # refuses an existing folder
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.write('/odom', stamp_ns, message_or_cdr_bytes)

The synthetic bags of ``ltmap make-bag`` are written by :mod:`ltmap_ros.synth.bag`.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

from ltmap_ros.core.errors import BagError


class BagWriter:
    """A rosbag2 bag being written: register topics, write messages, close.

    Use as a context manager; on an exception inside the ``with`` block the bag is still closed
    (metadata.yaml written) so what was recorded up to then stays readable.

    :param path: bag folder to create; must not exist
    :param storage: ``'mcap'`` (default) or ``'sqlite3'``
    :param version: rosbag2 metadata version, 8 or 9
    :param custom_data: string pairs stored in metadata.yaml's ``custom_data``
    :raises BagError: the folder exists already, or the storage or version is unknown
    """

    def __init__(self, path: str | Path, storage: str = 'mcap', version: int = 9,
                 custom_data: dict[str, str] | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; refusing to overwrite it (remove it or '
                           'choose another --out)')
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise BagError(f"unknown bag storage {storage!r}: use 'mcap' or 'sqlite3'")
        if version not in (8, 9):
            raise BagError(f'rosbag2 metadata version must be 8 or 9, got {version}')
        if not self.path.parent.is_dir():
            raise BagError(f'{self.path.parent}: no such folder to create the bag in')
        self.storage = storage
        try:
            self._writer = Writer(self.path, version=8 if version == 8 else 9,
                                  storage_plugin=plugins[storage])
            for key, value in (custom_data or {}).items():
                self._writer.set_custom_data(str(key), str(value))
            self._writer.open()
        except (WriterError, OSError) as error:
            raise BagError(f'{self.path}: cannot create the bag: {error}') from error
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register a topic with a ROS 2 Jazzy message type (its definition goes into the bag).

        :param topic: topic name, e.g. ``/camera/image_raw``
        :param msgtype: e.g. ``sensor_msgs/msg/Image``
        :raises BagError: the topic is registered already, or the type is unknown
        """
        from ltmap_ros.bag.messages import typestore
        if topic in self._connections:
            raise BagError(f'{self.path}: topic {topic} added twice')
        store = typestore()
        if msgtype not in store.fielddefs:
            raise BagError(f'{self.path}: unknown message type {msgtype!r} for {topic}')
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=store)
        self.counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, message: Any) -> None:
        """Write one message.

        :param topic: a topic registered with :meth:`add_topic`
        :param log_time_ns: the bag (receive) time of the message [ns]
        :param message: CDR bytes, or a rosbags message object (serialised here)
        :raises BagError: unknown topic, negative time, or the bag is closed
        """
        if self._closed:
            raise BagError(f'{self.path}: write after close')
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f'{self.path}: topic {topic} was not added')
        if log_time_ns < 0:
            raise BagError(f'{self.path}: negative log time {log_time_ns} ns on {topic}')
        if not isinstance(message, (bytes, bytearray, memoryview)):
            from ltmap_ros.bag.messages import serialize
            message = serialize(message, connection.msgtype)
        self._writer.write(connection, int(log_time_ns), bytes(message))
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the bag: write the MCAP summary and metadata.yaml. Idempotent."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
