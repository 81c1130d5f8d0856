"""Watching the demo's ROS graph: an in-process observer node in its own rclpy Context.

It subscribes to the nodes' latched JSON ``~/state`` topics and to ``/odom``, and calls their
``std_srvs/Trigger`` services; rclpy and the message packages are imported only when it runs.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from ltmap_ros.core.errors import DemoError
from ltmap_ros.demo.config import ODOM_TOPIC


class StateWatch:
    """The JSON states received on one latched ``~/state`` topic (thread-safe).

    :param topic: the topic.
    """

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self._lock = threading.Lock()
        self._states: list[dict[str, Any]] = []
        self._offset = 0

    def add(self, state: dict[str, Any]) -> None:
        """Keep one state (called by the subscription)."""
        with self._lock:
            self._states.append(state)

    @property
    def last(self) -> dict[str, Any] | None:
        """Return the newest state, or None."""
        with self._lock:
            return self._states[-1] if self._states else None

    def reset(self) -> None:
        """Forget the states received so far (a new node of the same name follows)."""
        with self._lock:
            self._states.clear()

    def since(self, count: int = 0) -> list[dict[str, Any]]:
        """Return the states from the ``count``-th on."""
        with self._lock:
            return list(self._states[count:])

    def __len__(self) -> int:
        with self._lock:
            return len(self._states)


class OdomTrack:
    """Positions received on ``/odom``, each tagged with the leg that was running.

    :param leg: the initial tag (None: not recorded).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.leg: str | None = None
        self._points: dict[str, list[tuple[float, float, float, float]]] = {}
        self._latest: tuple[float, float, float, float] | None = None

    def add(self, x: float, y: float, yaw: float) -> None:
        """Keep one pose (called by the subscription)."""
        sample = (time.monotonic(), float(x), float(y), float(yaw))
        with self._lock:
            self._latest = sample
            if self.leg is not None:
                self._points.setdefault(self.leg, []).append(sample)

    @property
    def latest(self) -> tuple[float, float, float, float] | None:
        """Return the newest ``(wall time [s], x [m], y [m], yaw [rad])``, or None."""
        with self._lock:
            return self._latest

    def path(self, leg: str) -> np.ndarray:
        """Return the (N, 2) positions [m] recorded during ``leg``."""
        with self._lock:
            points = list(self._points.get(leg, []))
        return np.array([[p[1], p[2]] for p in points], dtype=np.float64).reshape(-1, 2)


class DemoObserver:
    """An rclpy node in its own Context, spun in a background thread, that watches the demo.

    :param domain_id: ROS_DOMAIN_ID to join (the children's).
    :param name: node name.
    """

    def __init__(self, domain_id: int, name: str = 'ltmap_demo_observer') -> None:
        from ltmap_ros.ros.spinning import BackgroundSpinner

        self._spinner = BackgroundSpinner(domain_id, thread_name='ltmap-demo-observer')
        try:
            self.node = self._spinner.create_node(name)
        except BaseException:
            self._spinner.close()
            raise
        self.context = self._spinner.context
        self.spin_errors = self._spinner.spin_errors
        self.watches: dict[str, StateWatch] = {}
        self.odom = OdomTrack()
        self._odom_subscription: Any = None

    def watch(self, topic: str) -> StateWatch:
        """Subscribe to a latched JSON ``~/state`` topic (once) and return its watch.

        :param topic: e.g. ``/teach/state``.
        :returns: the watch.
        """
        if topic in self.watches:
            return self.watches[topic]
        from std_msgs.msg import String

        from ltmap_ros.ros.conversions import parse_json_message
        from ltmap_ros.ros.qos import latched_qos

        watch = StateWatch(topic)

        def on_state(msg: String) -> None:
            try:
                watch.add(parse_json_message(msg))
            except Exception as error:  # noqa: BLE001 - a bad state must not stop the spin
                self.spin_errors.append(error)

        self.node.create_subscription(String, topic, on_state, latched_qos())
        self.watches[topic] = watch
        return watch

    def track_odometry(self, topic: str = ODOM_TOPIC) -> OdomTrack:
        """Subscribe to ``nav_msgs/Odometry`` (once); positions go to :attr:`odom`.

        :param topic: the odometry topic.
        :returns: the track.
        """
        if self._odom_subscription is None:
            from nav_msgs.msg import Odometry

            from ltmap_ros.ros.conversions import odometry_yaw

            def on_odom(msg: Odometry) -> None:
                p = msg.pose.pose.position
                self.odom.add(p.x, p.y, odometry_yaw(msg))

            self._odom_subscription = self.node.create_subscription(
                Odometry, topic, on_odom, 50)
        return self.odom

    def call_trigger(self, service: str, timeout_s: float) -> tuple[bool, str]:
        """Call a ``std_srvs/Trigger`` service and wait for its answer.

        :param service: e.g. ``/teach/save_map``.
        :param timeout_s: deadline for the service to appear and answer [s].
        :returns: ``(success, message)``.
        :raises DemoError: if there is no answer in time.
        """
        from std_srvs.srv import Trigger

        from ltmap_ros.ros.processes import wait_for

        client = self.node.create_client(Trigger, service)
        try:
            deadline = time.monotonic() + timeout_s
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise DemoError(f'service {service} did not appear within {timeout_s:.0f} s')
            future = client.call_async(Trigger.Request())
            if not wait_for(future.done, max(0.1, deadline - time.monotonic())):
                raise DemoError(f'service {service} did not answer within {timeout_s:.0f} s')
            response = future.result()
            return bool(response.success), str(response.message)
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down."""
        self._spinner.close()

    def __enter__(self) -> DemoObserver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
