"""An rclpy Context of its own with an executor spinning in a background thread.

Used by ``ltmap demo``'s observer and by the ROS tests: a fresh Context (optionally on a given
domain), a SingleThreadedExecutor spun in a daemon thread, and a teardown in the only order
that does not abort rclpy: stop and join the thread, destroy the nodes, shut the executor
down, then the context.
"""

from __future__ import annotations

import threading
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node


class BackgroundSpinner:
    """A fresh Context and an executor spinning its nodes in a background thread.

    An exception raised by a callback does not stop the spinning; it is kept in
    ``spin_errors`` for the owner to report.

    :param domain_id: ROS_DOMAIN_ID to join, or None for the environment's.
    :param thread_name: name of the spin thread.
    """

    def __init__(self, domain_id: int | None = None, thread_name: str = 'ltmap-spin') -> None:
        self.context = Context()
        if domain_id is None:
            rclpy.init(context=self.context)
        else:
            rclpy.init(context=self.context, domain_id=domain_id)
        try:
            self.executor = SingleThreadedExecutor(context=self.context)
        except BaseException:
            self.context.try_shutdown()
            raise
        self.nodes: list[Node] = []
        self.spin_errors: list[BaseException] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=thread_name, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except (ExternalShutdownException, KeyboardInterrupt):
                return
            except Exception as error:  # noqa: BLE001 - kept for the owner to report
                self.spin_errors.append(error)

    def add(self, node: Node) -> Node:
        """Spin ``node`` (created with ``context=self.context``) and destroy it on close."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def create_node(self, name: str, **kwargs: Any) -> Node:
        """Create, add and return a plain node in this context."""
        return self.add(Node(name, context=self.context, **kwargs))

    def close(self) -> None:
        """Stop spinning, join the thread, destroy the nodes, shut everything down."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        for node in self.nodes:
            try:
                self.executor.remove_node(node)
            except Exception:  # noqa: BLE001 - best effort on teardown
                pass
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown(timeout_sec=5.0)
        self.context.try_shutdown()
