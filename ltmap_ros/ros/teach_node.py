"""``teach``: builds the LT-Map of a route from the camera images (and a compass) over ROS.

A thin shell over :class:`ltmap_ros.teach.TeachSession`, the class ``ltmap teach BAG`` runs:
subscribes the images (``sensor_msgs/Image``, or ``CompressedImage`` with ``compressed``) and
``/odom`` or ``/imu`` as compass, pairs every image with the compass message of its stamp, and
feeds the session. Service ``~/save_map`` (std_srvs/Trigger); the map is also saved atomically
on shutdown (SIGINT, SIGTERM), to a fallback path if ``map_path`` cannot be written. Publishes
``~/state`` (std_msgs/String JSON, transient-local) and ``/diagnostics`` on every frame and
every second, and, where positions are known (odometry), ``~/viewframes``
(visualization_msgs/MarkerArray). Bad messages and stamps are counted there (see
:class:`ltmap_ros.pairing.StampPairing`); what can be checked at start-up (``map_path``'s
folder, topic names) is.
Parameters: the table :class:`ltmap_ros.teach.TeachParameters` (``config/teach.yaml``).
"""

from __future__ import annotations

from datetime import datetime
import os
from pathlib import Path
import tempfile
import threading
from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry
import numpy as np
import rclpy.logging
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image, Imu
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from ltmap_ros.core.errors import LtmapError, MapFormatError
from ltmap_ros.pairing import CompassSample, StampPairing
from ltmap_ros.ros.checks import check_writable_folder, checked_topic
from ltmap_ros.ros.conversions import (camera_size, image_to_gray, imu_yaw, json_message,
                                       odometry_yaw, time_ns)
from ltmap_ros.ros.diagnostics import ErrorCounter, flat_values
from ltmap_ros.ros.parameters import NodeParameters
from ltmap_ros.ros.qos import latched_qos, sensor_qos
from ltmap_ros.ros.runner import run_node
from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters, TeachSession


def image_qos(reliability: str) -> QoSProfile:
    """Return the QoS of the image and compass subscriptions.

    ``best_effort``: the sensor profile (keep last 5; a live camera drops rather than queues).
    ``reliable``: keep all, reliable, so no frame of a replayed bag is lost however slowly the
    landmarks are extracted (the publisher must be reliable too).

    :param reliability: ``'best_effort'`` or ``'reliable'``.
    :returns: the profile.
    :raises ConfigError: for another name.
    """
    if reliability == 'reliable':
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return sensor_qos(reliability)


# ------------------------------------------------------------------------------- the node

class TeachNode(Node):
    """The teach session as a node; see the module docstring.

    :param node_name: node name (``teach``: the section of ``config/teach.yaml``).
    :param kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``).
    :raises ConfigError: for invalid parameters.
    :raises CameraModelError: if the camera YAML cannot be loaded.
    """

    def __init__(self, node_name: str = TEACH_NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            Node.destroy_node(self)
            raise

    # how often ~/state and /diagnostics are refreshed when nothing else publishes them [s]
    STATE_PERIOD_S = 1.0

    def _setup(self) -> None:
        self._lock = threading.RLock()
        self._params = NodeParameters(self, TeachParameters, self._on_parameters)
        params = self._params.config
        # what can only fail later is checked now: one line and exit 1, not a lost map
        check_writable_folder('map_path', params.map_path)
        for name in ('image_topic', 'odom_topic', 'imu_topic'):
            checked_topic(self, name, getattr(params, name))
        self._session = TeachSession.from_parameters(params)
        self._stamp_faults = ErrorCounter(self.get_logger(), 'checking stamps')
        # reliable input: every image waits for its own compass reading, however late it comes
        # (nothing is dropped); a live camera (best effort) waits at most the default time
        self._pairing: StampPairing[tuple[Any, int]] = StampPairing(
            max_wait=None if params.image_reliability == 'reliable' else 0.5,
            max_jump=params.stamp_jump_s, clock_offset=params.clock_offset_s,
            on_event=self._on_stamp_fault)
        # positions only (other compasses); with the odometry compass its faults are the
        # pairing's own, counted once
        self._odometry: StampPairing[None] = StampPairing(
            max_jump=params.stamp_jump_s,
            on_event=None if params.compass == 'odometry' else self._on_stamp_fault)
        self._bad_images = ErrorCounter(self.get_logger(), 'reading an image')
        self._bad_compass = ErrorCounter(self.get_logger(), 'reading a compass message')
        self._errors = ErrorCounter(self.get_logger(), 'teaching a frame')
        self._compass_missing = ErrorCounter(self.get_logger(), 'waiting for the compass')
        self._images = 0
        self._no_compass = 0
        self._saved: str | None = None
        self._save_error: str | None = None
        self._destroyed = False
        self._state_pub = self.create_publisher(String, '~/state', latched_qos())
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._marker_pub = self.create_publisher(MarkerArray, '~/viewframes', latched_qos())
        qos = image_qos(params.image_reliability)
        # odometry: the compass (compass odometry) and the viewframe positions (any compass)
        self.create_subscription(Odometry, params.odom_topic, self._on_odometry, qos)
        if params.compass == 'imu':
            self.create_subscription(Imu, params.imu_topic, self._on_imu, qos)
        image_type = CompressedImage if params.compressed else Image
        self.create_subscription(image_type, params.image_topic, self._on_image, qos)
        self.create_service(Trigger, '~/save_map', self._on_save_map)
        self.create_timer(self.STATE_PERIOD_S, self._publish_state)
        self.get_logger().info(
            f'teaching from {params.image_topic} ({image_type.__name__}, '
            f'{params.image_reliability}), compass {params.compass}; map -> {params.map_path}')
        self._publish_state()

    # ------------------------------------------------------------------------- inputs

    def _on_image(self, msg: Image | CompressedImage) -> None:
        try:
            gray = image_to_gray(msg, camera_size(self._session.extractor))
        except Exception as error:  # noqa: BLE001 - a bad message must not kill the node
            self._bad_images.record(error)
            return
        stamp = time_ns(msg.header.stamp) or self.get_clock().now().nanoseconds
        with self._lock:
            self._images += 1
            if self._session.compass.needs_yaw():
                self._teach(self._pairing.add_image(stamp, (gray, stamp)))
                if not self._pairing.readings and self._pairing.waiting > 1:
                    self._compass_missing.record(LtmapError(
                        f'{self._pairing.waiting} images held: no {self._params.config.compass}'
                        f' message received yet (is {self._compass_topic()} published?)'))
            else:
                self._teach([((gray, stamp), None)])

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            p = msg.pose.pose.position
            position = np.array([p.x, p.y, p.z], dtype=np.float64)
            if not np.all(np.isfinite(position)):
                raise LtmapError(f'non-finite odometry position {position}')
            sample = CompassSample(time_ns(msg.header.stamp), odometry_yaw(msg), position)
        except Exception as error:  # noqa: BLE001
            self._bad_compass.record(error)
            return
        with self._lock:
            self._odometry.add_compass(sample)
            if self._params.config.compass == 'odometry':
                self._teach(self._pairing.add_compass(sample))

    def _on_imu(self, msg: Imu) -> None:
        try:
            sample = CompassSample(time_ns(msg.header.stamp), imu_yaw(msg), None)
        except Exception as error:  # noqa: BLE001
            self._bad_compass.record(error)
            return
        with self._lock:
            self._teach(self._pairing.add_compass(sample))

    def _on_stamp_fault(self, kind: str, text: str) -> None:
        self._stamp_faults.record(LtmapError(f'{kind}: {text}'))

    def stamp_faults(self) -> dict[str, int]:
        """Return the stamp faults counted so far, by kind (:data:`STAMP_EVENTS`)."""
        with self._lock:
            counts = dict(self._pairing.events)
            if self._params.config.compass != 'odometry':
                for kind, count in self._odometry.events.items():
                    if kind.startswith('compass_'):
                        counts['odometry_' + kind[len('compass_'):]] = count
            return counts

    def _compass_topic(self) -> str:
        params = self._params.config
        return params.imu_topic if params.compass == 'imu' else params.odom_topic

    def _teach(self, ready: list[tuple[tuple[Any, int], CompassSample | None]]) -> None:
        """Hand the released images to the session (the one line of work per image)."""
        for (gray, stamp), sample in ready:
            yaw = None if sample is None else sample.yaw
            if self._session.compass.needs_yaw() and yaw is None:
                self._no_compass += 1    # as ltmap teach: no compass yet, cannot be aligned
                continue
            odom = sample if self._params.config.compass == 'odometry' else \
                self._odometry.latest(stamp)
            position = None if odom is None else odom.position
            try:
                result = self._session.add_image(gray, stamp * 1e-9, yaw, position)
            except Exception as error:  # noqa: BLE001 - count it, keep teaching
                self._errors.record(error)
                continue
            if result.acquired:
                self._publish_markers()
            self._publish_state()

    # ------------------------------------------------------------------- parameters

    def _on_parameters(self, old: TeachParameters, new: TeachParameters,
                       changed: frozenset[str]) -> None:
        with self._lock:
            if 'restart' in self._params.runtime(changed):   # the ORB settings
                self._session.extractor = new.make_extractor()
            self._session.config = new.teach_config()
            if changed & {'max_entries', 'budget_strategy'} and new.max_entries:
                self._session.tree.fit_budget(new.max_entries, strategy=new.budget_strategy)
            if 'prune_level' in changed and new.prune_level:
                self._session.prune(new.prune_level)
                self.get_logger().info(f'pruned the map to level {new.prune_level}')
            self._publish_markers()
            self._publish_state()

    # ------------------------------------------------------------------------ saving

    def _on_save_map(self, request: Trigger.Request,
                     response: Trigger.Response) -> Trigger.Response:
        try:
            path = self.save_map()
        except Exception as error:  # noqa: BLE001 - the caller gets the reason
            response.success = False
            response.message = f'saving the map failed: {error}'
            return response
        response.success = path is not None and path == self._params.config.map_path
        if path is None:
            response.message = 'nothing to save: no viewframe taught yet'
        elif response.success:
            response.message = f'saved {self._summary_text()} to {path}'
        else:
            response.message = (f'saving to {self._params.config.map_path} failed '
                                f'({self._save_error}); saved {self._summary_text()} to {path} '
                                'instead')
        return response

    def save_map(self) -> str | None:
        """Finish the route (acquire the last frame), prune, and save the map atomically.

        Images still waiting for their compass reading are taught first; ``prune_level`` is
        applied as ``ltmap teach`` applies it. Teaching can go on afterwards.

        If ``map_path`` cannot be written (its folder was removed, the disk is full...), the
        map is saved to a fallback path (:meth:`fallback_paths`) and an error names both.

        :returns: the path written (``map_path``, or the fallback), or None when the map holds
            no viewframe.
        :raises MapFormatError: if neither ``map_path`` nor any fallback can be written.
        """
        with self._lock:
            params = self._params.config
            self._teach(self._pairing.flush())
            self._session.finish()
            if self._session.tree.stats().viewframes == 0:
                return None
            if params.prune_level:
                self._session.prune(params.prune_level)
            logger = self._shutdown_safe_logger()
            path = params.map_path
            try:
                self._session.save(path)
                self._save_error = None
            except (OSError, MapFormatError) as error:
                self._save_error = f'{type(error).__name__}: {error}'
                path = self._save_fallback(error)
                logger.error(f'saving the map to {params.map_path} failed '
                             f'({self._save_error}); saved it to {path} instead')
            else:
                logger.info(f'saved {self._summary_text()} to {path}')
            self._saved = path
            self._publish_markers()
            self._publish_state()
            return path

    def fallback_paths(self) -> list[Path]:
        """Return where the map goes when ``map_path`` cannot be written, in order.

        ``<stem>.rescued-<date-time>-<pid>.ltmap`` in ``$ROS_HOME`` (default ``~/.ros``, where
        ROS keeps its logs), then in the system's temporary folder (``$TMPDIR``).
        """
        stem = Path(self._params.config.map_path).stem or 'route'
        name = f'{stem}.rescued-{datetime.now():%Y%m%d-%H%M%S}-{os.getpid()}.ltmap'
        ros_home = Path(os.environ.get('ROS_HOME') or Path.home() / '.ros').expanduser()
        return [ros_home / name, Path(tempfile.gettempdir()) / name]

    def _save_fallback(self, first: BaseException) -> str:
        errors = [f'{self._params.config.map_path}: {first}']
        for candidate in self.fallback_paths():
            try:
                candidate.parent.mkdir(parents=True, exist_ok=True)
                self._session.save(str(candidate))
            except (OSError, MapFormatError) as error:
                errors.append(f'{candidate}: {error}')
                continue
            return str(candidate)
        raise MapFormatError('the map could not be saved anywhere: ' + '; '.join(errors))

    def destroy_node(self) -> None:
        """Save the map (shutdown by SIGINT/SIGTERM ends here) and destroy the node."""
        if not self._destroyed and hasattr(self, '_session'):
            self._destroyed = True
            try:
                if self.save_map() is None:
                    self._shutdown_safe_logger().warning(
                        'shutting down with an empty map: nothing saved')
            except Exception as error:  # noqa: BLE001 - still destroy the node
                self._shutdown_safe_logger().error(f'saving the map on shutdown failed: {error}')
        super().destroy_node()

    def _shutdown_safe_logger(self) -> Any:
        """Return the node's logger, or a console-only one once the context is shut down.

        Once the context is shut down (as on SIGINT), the node's logger would try to publish on
        /rosout and fail.
        """
        if self.context.ok():
            return self.get_logger()
        return rclpy.logging.get_logger(f'ltmap_ros.{self.get_name()}')

    # ----------------------------------------------------------------------- output

    def summary(self) -> dict[str, Any]:
        """Return the ``~/state`` content: the map's size and the input counters."""
        with self._lock:
            state = self._session.summary()
            state.update({'images': self._images, 'no_compass': self._no_compass,
                          'waiting': self._pairing.waiting,
                          'bad_images': self._bad_images.count,
                          'bad_compass': self._bad_compass.count,
                          'stamp_faults': self.stamp_faults(),
                          'errors': self._errors.count, 'map_path': self._params.config.map_path,
                          'saved': self._saved, 'save_error': self._save_error,
                          'unknown_parameters': list(self._params.unknown),
                          'prune_level': self._params.config.prune_level,
                          'max_entries': self._params.config.max_entries})
            return state

    def _summary_text(self) -> str:
        s = self._session.summary()
        return (f'{s["viewframes"]} viewframes, {s["entries"]} entries, depth {s["depth"]}, '
                f'{s["bytes"]} bytes')

    def _publish_state(self) -> None:
        if not self.context.ok():
            return
        state = self.summary()
        self._state_pub.publish(json_message(state))
        self._diagnostics_pub.publish(self._diagnostics(state))

    def _diagnostics(self, state: dict[str, Any]) -> DiagnosticArray:
        """Return ``state`` as /diagnostics: WARN while images wait for a missing compass."""
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: teaching'
        status.hardware_id = str(state['map_path'])
        held = not self._pairing.readings and self._pairing.waiting > 1
        status.level = DiagnosticStatus.WARN if held or state['save_error'] else \
            DiagnosticStatus.OK
        status.message = (f'{state["viewframes"]} viewframes'
                          + (', images held: no compass message yet' if held else '')
                          + (f', save failed: {state["save_error"]}' if state['save_error']
                             else ''))
        status.values = [KeyValue(key=key, value=value) for key, value in flat_values(state)]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg

    def _publish_markers(self) -> None:
        """Publish the viewframe positions (where odometry gave them) as markers."""
        leaves = self._session.tree.leaves()
        points = [leaf.position for leaf in leaves if leaf.position is not None]
        if not points or not self.context.ok():
            return
        frame = self._params.config.map_frame
        stamp = self.get_clock().now().to_msg()
        dots = Marker(type=Marker.SPHERE_LIST, action=Marker.ADD, ns='viewframes', id=0)
        line = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, ns='route', id=1)
        for marker, size, rgb in ((dots, 0.15, (0.1, 0.4, 0.9)), (line, 0.03, (0.5, 0.5, 0.5))):
            marker.header.frame_id = frame
            marker.header.stamp = stamp
            marker.pose.orientation.w = 1.0
            marker.scale.x = marker.scale.y = marker.scale.z = size
            marker.color.r, marker.color.g, marker.color.b = rgb
            marker.color.a = 1.0
            marker.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points]
        self._marker_pub.publish(MarkerArray(markers=[dots, line]))

    @property
    def session(self) -> TeachSession:
        """The plain teach session this node wraps (for tests in the same process)."""
        return self._session


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``teach``: ``ros2 run ltmap_ros teach --ros-args --params-file ...``.

    :param args: command line (default ``sys.argv``).
    :returns: the exit code.
    """
    return run_node(TeachNode, args)


__all__ = ['TeachNode', 'image_qos', 'main']
