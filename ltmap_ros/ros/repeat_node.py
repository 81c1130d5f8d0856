"""``repeat``: follows a taught route over ROS, forwards or back home.

A thin shell over :class:`ltmap_ros.repeat.RepeatController`, the class ``ltmap repeat-sim``
runs: loads ``map_path`` (pruned by ``prune_level`` / ``max_entries``), turns every camera image
(and the compass: ``/odom`` or ``/imu`` yaw) into a velocity command. Each processed image is
answered at once on ``/cmd_vel`` (TwistStamped or Twist) while running, a TwistStamped carrying
that image's header stamp (latency = receive time minus the stamp). It answers the newest
image: the image subscription keeps one (best effort by default), and an image that a newer one
overtook while its compass reading was merely late is dropped, not processed (``superseded`` in
``~/state``, beside ``processed`` and ``image_times``: p50 / p99 of the wait from an image's
stamp to its processing and of the processing, over the last 200 images). A timer at
``control_rate`` also publishes ``/cmd_vel``, stamped with the node clock: the latest command while
following, zero on arrival, when lost, after ``~/stop``, and once the last image is older than
``image_timeout``; on shutdown (SIGINT/SIGTERM) one last zero, whose delivery it awaits for at
most ``STOP_DELIVERY_S``. Also ``~/homing`` (geometry_msgs/Vector3Stamped, base frame), ``~/state``
(std_msgs/String JSON, transient-local) and ``/diagnostics``. Services ``~/start``, ``~/stop``
(std_srvs/Trigger). Parameters: :class:`ltmap_ros.repeat.RepeatParameters`
(``config/repeat.yaml``).
"""

from __future__ import annotations

import math
import threading
from typing import Any, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image, Imu
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.core.errors import LtmapError
from ltmap_ros.pairing import CompassSample, StampPairing
from ltmap_ros.repeat import (controller_from_parameters, REPEAT_NODE_NAME, RepeatConfig,
                              RepeatController, RepeatParameters, VelocityCommand)
from ltmap_ros.ros.checks import checked_topic
from ltmap_ros.ros.conversions import (camera_size, image_to_gray, imu_yaw, json_message,
                                       make_twist, odometry_yaw, time_ns)
from ltmap_ros.ros.diagnostics import ErrorCounter, flat_values, ImageTimes
from ltmap_ros.ros.parameters import NodeParameters
from ltmap_ros.ros.qos import command_qos, latched_qos, sensor_qos
from ltmap_ros.ros.runner import run_node

# The ORB settings: a change (rule 'restart') also makes a new landmark extractor.
_ORB = frozenset({'orb_n_features', 'orb_fast_threshold', 'orb_scale_factor', 'orb_n_levels',
                  'orb_edge_threshold', 'orb_patch_size', 'orb_border_margin',
                  'orb_score_harris'})


def limited_command(command: VelocityCommand, config: RepeatConfig) -> VelocityCommand:
    """Return ``command`` guaranteed finite and within the speed and turn limits.

    The controller already respects them; this is the last guard before the robot: a
    non-finite command becomes zero, a linear velocity longer than ``max_linear_speed`` is
    scaled down to it, an angular one longer than ``max_angular_speed`` likewise.

    :param command: the controller's command ((3,) linear [m/s], (3,) angular [rad/s]).
    :param config: the limits.
    :returns: the command to publish.
    """
    linear = np.array(command.linear, dtype=np.float64)     # copies: the command is frozen
    angular = np.array(command.angular, dtype=np.float64)
    if not (np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))):
        return VelocityCommand.zero()
    for vector, limit in ((linear, config.max_linear_speed),
                          (angular, config.max_angular_speed)):
        norm = float(np.linalg.norm(vector))
        if norm > limit:
            vector *= limit / norm
    return VelocityCommand(linear=linear, angular=angular)


class RepeatNode(Node):
    """The repeat controller as a node; see the module docstring.

    ``~/state`` and ``/diagnostics`` are published on every change of state and at least every
    :attr:`DIAGNOSTICS_PERIOD_S` (the diagnostic_updater convention of 1 Hz).

    :param node_name: node name (``repeat``: the section of ``config/repeat.yaml``).
    :param kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``).
    :raises ConfigError: for invalid parameters.
    :raises MapFormatError: if ``map_path`` is not a readable map.
    :raises NavigationError: if the map is empty or start/goal lie outside it.
    :raises CameraModelError: if the camera YAML cannot be loaded.
    """

    DIAGNOSTICS_PERIOD_S = 1.0
    # Longest wait for the last zero command to be acknowledged [s]. The message itself leaves
    # at once; a subscriber in another process acknowledges it on the writer's next heartbeat,
    # which Fast DDS sends every 3 s by default (measured: 2.6-3.0 s; in-process: at once).
    STOP_DELIVERY_S = 3.5
    # An image overtaken by a newer one before its compass reading came is dropped while the
    # compass is less than this late [s] (StampPairing supersede_lag); a compass further
    # behind (stopped) does not hold the images up.
    SUPERSEDE_LAG_S = 0.25

    def __init__(self, node_name: str = REPEAT_NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            Node.destroy_node(self)
            raise

    def _setup(self) -> None:
        self._lock = threading.RLock()
        self._params = NodeParameters(self, RepeatParameters, self._on_parameters)
        params = self._params.config
        for name in ('image_topic', 'odom_topic', 'imu_topic', 'cmd_vel_topic'):
            checked_topic(self, name, getattr(params, name))
        self._tree = params.load_map()
        self._stats = self._tree.stats()
        self._extractor = params.make_extractor()
        self._controller = self._make_controller(params)
        self._bad_images = ErrorCounter(self.get_logger(), 'reading an image')
        self._bad_compass = ErrorCounter(self.get_logger(), 'reading a compass message')
        self._errors = ErrorCounter(self.get_logger(), 'following the route')
        self._stamp_faults = ErrorCounter(self.get_logger(), 'checking stamps')
        self._images = 0
        self._commands = 0
        self._times = ImageTimes()
        # an image waits for the compass reading of its own stamp, at most until the next
        # image (a yaw from another instant, while turning, is a heading error)
        # (image), stamps that jump, repeat or come from another clock are counted and
        # recovered from (StampPairing)
        # a controller answers the newest image: one that a newer image overtook while its
        # compass reading was merely late is dropped (counted: superseded), not processed
        self._pairing: StampPairing[tuple[Any, float, Any]] = StampPairing(
            max_wait=0.0, max_jump=params.stamp_jump_s, clock_offset=params.clock_offset_s,
            on_event=self._on_stamp_fault, supersede_lag=self.SUPERSEDE_LAG_S)
        self._stale = True
        self._was_running = False
        self._diagnosed = -math.inf
        self._last_image_time: float | None = None   # node clock at the last image used [s]
        self._quiet_after: float | None = None   # publish zeros until this time [s]
        self._stopped_on_destroy = False
        stamped = params.stamped_cmd_vel
        self._cmd_pub = self.create_publisher(TwistStamped if stamped else Twist,
                                              params.cmd_vel_topic, command_qos())
        self._homing_pub = self.create_publisher(Vector3Stamped, '~/homing', 10)
        self._state_pub = self.create_publisher(String, '~/state', latched_qos())
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # the freshest image only: an old frame is worth nothing to a controller
        image_qos = sensor_qos(params.image_reliability, depth=1)
        image_type = CompressedImage if params.compressed else Image
        self.create_subscription(image_type, params.image_topic, self._on_image, image_qos)
        if params.compass == 'odometry':
            self.create_subscription(Odometry, params.odom_topic, self._on_odometry,
                                     sensor_qos('best_effort', depth=10))
        elif params.compass == 'imu':
            self.create_subscription(Imu, params.imu_topic, self._on_imu,
                                     sensor_qos('best_effort', depth=10))
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.create_timer(1.0 / params.control_rate, self._on_timer)
        if params.autostart:
            self._controller.start()
        self.get_logger().info(
            f'repeating {params.map_path}: {self._stats.viewframes} viewframes, '
            f'{self._stats.entries} entries, depth {self._stats.depth} (prune_level '
            f'{params.prune_level}, max_entries {params.max_entries}); direction '
            f'{params.direction}, goal {self._controller.state["goal"]}, '
            f'{"started" if params.autostart else "waiting for ~/start"}')
        # The first state says the node is up; published once it spins, not here: a signal
        # that follows it then always finds the node built and able to publish its last zero.
        self._first_state_timer = self.create_timer(0.0, self._publish_first_state)

    def _publish_first_state(self) -> None:
        self.destroy_timer(self._first_state_timer)
        with self._lock:
            self._publish_state()

    def _make_controller(self, params: RepeatParameters) -> RepeatController:
        return controller_from_parameters(params, self._tree, self._extractor)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------------- inputs

    def _on_stamp_fault(self, kind: str, text: str) -> None:
        self._stamp_faults.record(LtmapError(f'{kind}: {text}'))

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            sample = CompassSample(time_ns(msg.header.stamp), odometry_yaw(msg), None)
        except Exception as error:  # noqa: BLE001 - a bad message must not kill the node
            self._bad_compass.record(error)
            return
        with self._lock:
            self._follow(self._pairing.add_compass(sample))

    def _on_imu(self, msg: Imu) -> None:
        try:
            sample = CompassSample(time_ns(msg.header.stamp), imu_yaw(msg), None)
        except Exception as error:  # noqa: BLE001
            self._bad_compass.record(error)
            return
        with self._lock:
            self._follow(self._pairing.add_compass(sample))

    def _on_image(self, msg: Image | CompressedImage) -> None:
        try:
            gray = image_to_gray(msg, camera_size(self._extractor))
        except Exception as error:  # noqa: BLE001
            self._bad_images.record(error)
            return
        with self._lock:
            self._images += 1
            received = self._now()
            if not self._controller.compass.needs_yaw():
                self._follow([((gray, received, msg.header.stamp), None)])
                return
            stamp = time_ns(msg.header.stamp) or self.get_clock().now().nanoseconds
            self._follow(self._pairing.add_image(stamp, (gray, received, msg.header.stamp)))

    def _follow(self, ready: list[tuple[tuple[Any, float, Any], CompassSample | None]]) -> None:
        """Hand the freshest released image to the controller (older ones are dropped).

        While running, the command that answers the image is published at once, stamped with
        the image's header stamp; on arrival or when lost, the zero that stops the robot.
        """
        if not ready:
            return
        (gray, received, image_stamp), sample = ready[-1]
        yaw = None if sample is None else sample.yaw
        if self._controller.compass.needs_yaw() and yaw is None:
            self._bad_compass.record(RuntimeError(
                f'no {self._params.config.compass} reading at or before the image stamp: '
                'image ignored'))
            return
        was = self._controller.state['state']
        started = self._now()
        try:
            step = self._controller.add_image(gray, received, yaw)
        except Exception as error:  # noqa: BLE001 - count it, keep going
            self._errors.record(error)
            return
        self._last_image_time = received
        self._stale = False
        # the answer first: homing, ~/state and /diagnostics can wait
        if self._controller.running:
            self._publish_command(limited_command(self._controller.command_at(received),
                                                  self._controller.config), image_stamp)
        if step.state in ('arrived', 'lost') and was != step.state:
            self._publish_command(VelocityCommand.zero(), image_stamp)
            self.get_logger().info(f'{step.state} (target {step.target}, goal {step.goal}, '
                                   f'similarity {step.similarity:.3g})')
        self._times.add(started - 1e-9 * time_ns(image_stamp), self._now() - started)
        if step.state == 'following':
            self._publish_homing(step.homing_base)
        self._publish_state()

    # ------------------------------------------------------------------- commands

    def _on_timer(self) -> None:
        """Publish the command, or zeros, or nothing.

        While running, the controller's command (zero when the images are stale or it is still
        localising); after it stops (arrived, lost, ~/stop), zeros for ``image_timeout`` more,
        then nothing, so another source (teleop) can take over.
        """
        with self._lock:
            now = self._now()
            running = self._controller.running
            if running:
                self._publish_command(limited_command(self._controller.command_at(now),
                                                      self._controller.config))
            else:
                if self._was_running:
                    self._quiet_after = now + self._controller.config.image_timeout
                if self._quiet_after is not None and now <= self._quiet_after:
                    self._publish_command(VelocityCommand.zero())
            self._was_running = running
            stale = self._controller.stale(now)
            if stale != self._stale:
                self._stale = stale
                if stale and running:
                    self.get_logger().warning(
                        f'no image for {self._controller.config.image_timeout} s: stopping')
                self._publish_state()
            elif now - self._diagnosed >= self.DIAGNOSTICS_PERIOD_S or now < self._diagnosed:
                self._publish_state()      # ~/state stays fresh too, not only /diagnostics

    def _publish_command(self, command: VelocityCommand, stamp: Any = None) -> None:
        """Publish one command, stamped with ``stamp`` (an image's) or else the node clock."""
        if not self.context.ok():
            return
        params = self._params.config
        msg = make_twist(command.linear, command.angular, stamped=params.stamped_cmd_vel,
                         stamp=self.get_clock().now().to_msg() if stamp is None else stamp,
                         frame_id=params.base_frame)
        self._cmd_pub.publish(msg)
        self._commands += 1

    def _publish_homing(self, homing_base: np.ndarray) -> None:
        msg = Vector3Stamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._params.config.base_frame
        msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in homing_base)
        self._homing_pub.publish(msg)

    # ------------------------------------------------------------------- services

    def _on_start(self, request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            was = self._controller.state['state']
            try:
                self._controller.start()
            except Exception as error:  # noqa: BLE001 - the caller gets the reason
                response.success, response.message = False, f'cannot start: {error}'
                return response
            self._publish_state()
            response.success = True
            response.message = (f'started ({self._params.config.direction}, goal '
                                f'{self._controller.state["goal"]}; was {was})')
            return response

    def _on_stop(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self._controller.stop()
            self._publish_command(VelocityCommand.zero())
            self._quiet_after = self._now() + self._controller.config.image_timeout
            self._publish_state()
            response.success, response.message = True, 'stopped'
            return response

    # ------------------------------------------------------------------- shutdown

    def destroy_node(self) -> None:
        """Publish one zero command, wait until it is delivered, then destroy the node.

        ``run_node(..., publish_on_shutdown=True)`` (the ``repeat`` executable) calls this on
        SIGINT/SIGTERM while the context is still valid, so the robot stops at once rather than
        at its own ``/cmd_vel`` timeout. Delivery (acknowledgement by every matched reliable
        subscriber) is awaited for at most :attr:`STOP_DELIVERY_S`. Once the context is shut
        down nothing can be published and the node is only destroyed.
        """
        if not self._stopped_on_destroy and self.context.ok():
            self._stopped_on_destroy = True
            with self._lock:
                self._publish_command(VelocityCommand.zero())
            delivered = self._cmd_pub.wait_for_all_acked(Duration(seconds=self.STOP_DELIVERY_S))
            topic = self._cmd_pub.topic_name
            if delivered:
                self.get_logger().info(f'shutting down: zero command published on {topic}')
            else:
                self.get_logger().warning(
                    f'shutting down: the zero command on {topic} was not acknowledged within '
                    f'{self.STOP_DELIVERY_S} s')
        super().destroy_node()

    # ----------------------------------------------------------------- parameters

    def _on_parameters(self, old: RepeatParameters, new: RepeatParameters,
                       changed: frozenset[str]) -> None:
        with self._lock:
            if self._params.runtime(changed) == {'live'}:   # the running controller takes them
                self._controller.config = new.repeat_config()
                return
            if changed & _ORB:
                self._extractor = new.make_extractor()
            running = self._controller.running
            self._controller = self._make_controller(new)
            if running:
                self._controller.start()
            self.get_logger().info(f'parameters {sorted(changed)} changed: route following '
                                   f'{"restarted" if running else "reset"}')
            self._publish_state()

    # --------------------------------------------------------------------- output

    def summary(self) -> dict[str, Any]:
        """Return the ``~/state`` content: the controller's state, the map's size, counters."""
        with self._lock:
            params = self._params.config
            state = dict(self._controller.state)
            state.update({
                'direction': params.direction, 'running': self._controller.running,
                'stale': self._stale, 'last_image_time': self._last_image_time,
                'images': self._images, 'commands': self._commands,
                'processed': self._times.processed, 'superseded': self._pairing.superseded,
                'image_times': self._times.summary(),
                'bad_images': self._bad_images.count, 'bad_compass': self._bad_compass.count,
                'stamp_faults': dict(self._pairing.events),
                'unknown_parameters': list(self._params.unknown),
                'errors': self._errors.count, 'viewframes': int(self._stats.viewframes),
                'entries': int(self._stats.entries), 'depth': int(self._stats.depth),
                'bytes': int(self._stats.nbytes), 'prune_level': params.prune_level,
                'max_entries': params.max_entries, 'map_path': params.map_path})
            return state

    def _publish_state(self) -> None:
        if not self.context.ok():
            return
        self._state_pub.publish(json_message(self.summary()))
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if not self.context.ok():
            return
        self._diagnosed = self._now()
        self._diagnostics_pub.publish(self._diagnostics(self.summary()))

    def _diagnostics(self, state: Mapping[str, Any]) -> DiagnosticArray:
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: route following'
        status.hardware_id = str(state['map_path'])
        if state['state'] == 'lost':
            status.level = DiagnosticStatus.ERROR
        elif state['running'] and state['stale']:
            status.level = DiagnosticStatus.WARN
        else:
            status.level = DiagnosticStatus.OK
        status.message = state['state'] + (' (no images)' if state['running'] and
                                           state['stale'] else '')
        status.values = [KeyValue(key=key, value=value) for key, value in flat_values(state)]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg

    @property
    def controller(self) -> RepeatController:
        """The plain controller this node wraps (for tests in the same process)."""
        return self._controller


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``repeat``: ``ros2 run ltmap_ros repeat --ros-args --params-file ...``.

    :param args: command line (default ``sys.argv``).
    :returns: the exit code.
    """
    return run_node(RepeatNode, args, publish_on_shutdown=True)


__all__ = ['RepeatNode', 'limited_command', 'main']
