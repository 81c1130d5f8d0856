"""Helpers for tests that talk to rclpy.

A Context and a spinning executor per test, deadline waits, and a runner for the installed node
executables (what ``ros2 run`` starts).
"""

from __future__ import annotations

from pathlib import Path
import threading
from typing import Any, Callable

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future

# The process runner lives in the package (``ltmap demo`` uses it too); re-exported here.
from ltmap_ros.ros.processes import (config_file, executable, NodeProcess, PACKAGE,  # noqa: F401
                                     package_prefix, POLL_S, ros_args, wait_for)
from ltmap_ros.ros.spinning import BackgroundSpinner


class RosTestContext:
    """A fresh rclpy Context with a SingleThreadedExecutor spinning in a background thread.

    Use as a context manager: on exit the spin thread is stopped and joined, every node
    destroyed, the executor shut down, and only then the context shut down. An exception
    raised by a callback does not stop the spinning; it is kept in ``spin_errors`` and fails
    the test when the context closes.
    """

    def __init__(self) -> None:
        self._spinner = BackgroundSpinner(thread_name='ros-test-spin')
        self.context = self._spinner.context
        self.executor = self._spinner.executor
        self.spin_errors = self._spinner.spin_errors

    def add(self, node: Node) -> Node:
        """Spin ``node`` in this context's executor and destroy it at the end.

        :param node: a node created with ``context=self.context``.
        :returns: the node.
        """
        return self._spinner.add(node)

    def node(self, name: str, **kwargs: Any) -> Node:
        """Create, add and return a plain helper node in this context.

        :param name: node name.
        :param kwargs: passed to :class:`rclpy.node.Node`.
        :returns: the node.
        """
        return self._spinner.create_node(name, **kwargs)

    def wait_for_future(self, future: Future, timeout_s: float) -> bool:
        """Wait until ``future`` is done (the spin thread completes it) or the deadline.

        :param future: e.g. from ``client.call_async`` or set in a subscription callback.
        :param timeout_s: deadline [s].
        :returns: True if done in time.
        """
        return wait_for(future.done, timeout_s)

    def close(self) -> None:
        """Stop spinning, join the thread, destroy the nodes, shut everything down."""
        self._spinner.close()

    def __enter__(self) -> RosTestContext:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close()
        if exc_type is None and self.spin_errors:
            raise AssertionError(f'a callback raised while spinning: {self.spin_errors[0]!r}')


class RemoteParameters:
    """Set and get the parameters of a running node over its parameter services.

    :param ros: the test's context (its spin thread completes the futures).
    :param node_name: the remote node's name.
    :param timeout_s: deadline of each call [s].
    """

    def __init__(self, ros: RosTestContext, node_name: str, timeout_s: float) -> None:
        self._ros, self._timeout_s = ros, timeout_s
        self._client = AsyncParameterClient(ros.node(f'{node_name}_param_client'), node_name)
        assert self._client.wait_for_services(timeout_sec=timeout_s)

    def assign(self, name: str, value: Any) -> Any:
        """Set one parameter; return its ``SetParametersResult`` (successful, reason)."""
        future = self._client.set_parameters([Parameter(name, value=value)])
        assert self._ros.wait_for_future(future, self._timeout_s)
        return future.result().results[0]

    def value(self, name: str) -> Any:
        """Return the current value of one parameter: a bool, int, float or str."""
        future = self._client.get_parameters([name])
        assert self._ros.wait_for_future(future, self._timeout_s)
        value = future.result().values[0]
        return {1: value.bool_value, 2: value.integer_value, 3: value.double_value,
                4: value.string_value}[value.type]


def write_string_bag(path: Path, topics: dict[str, int], period_ns: int = 10_000_000,
                     start_ns: int = 1_000_000_000) -> Path:
    """Write a small MCAP bag of ``std_msgs/String`` messages (``'<topic> <i>'``).

    Messages of all topics interleave, one every ``period_ns`` per topic.

    :param path: bag folder to create (must not exist).
    :param topics: ``{topic: number of messages}``.
    :param period_ns: time between two messages of a topic [ns].
    :param start_ns: log time of the first messages [ns].
    :returns: ``path``.
    """
    from ltmap_ros.bag.messages import typestore
    from ltmap_ros.bag.writer import BagWriter

    string = typestore().types['std_msgs/msg/String']
    with BagWriter(path) as writer:
        for topic in topics:
            writer.add_topic(topic, 'std_msgs/msg/String')
        for i in range(max(topics.values(), default=0)):
            for topic, count in topics.items():
                if i < count:
                    writer.write(topic, start_ns + i * period_ns, string(data=f'{topic} {i}'))
    return path


class Collector:
    """Subscribes to a topic and keeps every message received, thread-safely.

    :param node: the node to subscribe with (spun by a :class:`RosTestContext`).
    :param msg_type: message class, or None to receive raw serialised bytes of ``raw_type``.
    :param topic: topic name.
    :param qos: QoS profile or depth.
    :param raw_type: message class when ``raw=True``.
    :param raw: receive serialised bytes instead of messages.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: Any = 10,
                 raw: bool = False) -> None:
        self._lock = threading.Lock()
        self._messages: list[Any] = []
        self.subscription = node.create_subscription(msg_type, topic, self._on_message, qos,
                                                     raw=raw)

    def _on_message(self, msg: Any) -> None:
        with self._lock:
            self._messages.append(msg)

    @property
    def messages(self) -> list[Any]:
        """Return a copy of the messages received so far."""
        with self._lock:
            return list(self._messages)

    def __len__(self) -> int:
        with self._lock:
            return len(self._messages)

    def last(self) -> Any:
        """Return the latest message, or None."""
        with self._lock:
            return self._messages[-1] if self._messages else None

    def wait(self, count: int, timeout_s: float) -> bool:
        """Wait until at least ``count`` messages arrived or ``timeout_s`` [s] passed."""
        return wait_for(lambda: len(self) >= count, timeout_s)

    def wait_until(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        """Wait for a message satisfying ``predicate``; return it, or None at the deadline."""
        found: list[Any] = []

        def check() -> bool:
            for msg in self.messages:
                if predicate(msg):
                    found.append(msg)
                    return True
            return False
        return found[0] if wait_for(check, timeout_s) else None
