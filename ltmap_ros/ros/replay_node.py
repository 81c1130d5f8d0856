"""``replay``: play a recorded rosbag2 bag onto its topics, publishing the recorded CDR bytes.

Timing follows the recorded log times divided by ``rate``; a background thread sleeps until
each message is due (the constructor never blocks). Topic selection, remapping, start offset,
loop, pause/resume services, an optional ``/clock`` and a latched JSON ``~/state``.
Parameters: the table :class:`ltmap_ros.node_params.ReplayParameters` (``config/replay.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib
import math
from pathlib import Path
import threading
import time
from typing import Any, Callable, Mapping, Sequence

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.bag.reader import BagReader, ReadStats
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.node_params import ReplayParameters, topic_key
from ltmap_ros.ros.checks import checked_topic
from ltmap_ros.ros.conversions import json_message, time_msg
from ltmap_ros.ros.diagnostics import ErrorCounter
from ltmap_ros.ros.parameters import NodeParameters
from ltmap_ros.ros.qos import latched_qos, reliability_policy
from ltmap_ros.ros.runner import run_node


@dataclass(frozen=True)
class PlannedTopic:
    """A recorded topic the node will publish.

    :param recorded: topic name in the bag.
    :param published: topic name it is published on (after remapping).
    :param type: ROS type name, e.g. ``geometry_msgs/msg/PoseWithCovarianceStamped``.
    :param msg_class: the installed message class.
    :param latched: published transient-local.
    """

    recorded: str
    published: str
    type: str  # noqa: A003 (a public field, named as TopicInfo.type)
    msg_class: Any
    latched: bool


@dataclass(frozen=True)
class ReplayPlan:
    """Which recorded topics are played (and as what), and which are skipped (and why).

    :param topics: ``{recorded name: PlannedTopic}``.
    :param skipped: ``{recorded name: reason}``.
    """

    topics: dict[str, PlannedTopic]
    skipped: dict[str, str]


def message_class(type_name: str) -> Any | None:
    """Return the installed message class for a ROS type name, or None if it is not installed.

    :param type_name: ``'pkg/msg/Type'`` (or ROS 1 style ``'pkg/Type'``).
    :returns: the generated Python class, or None.
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(p.isidentifier() for p in parts):
        return None
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
    except ImportError:
        return None
    cls = getattr(module, parts[2], None)
    return cls if isinstance(cls, type) else None


def plan_topics(bag_topics: Mapping[str, Any], config: ReplayParameters,
                resolve: Callable[[str], Any | None] = message_class) -> ReplayPlan:
    """Decide what to publish: the selected topics of known type, renamed by ``remap``.

    :param bag_topics: ``{recorded name: TopicInfo}`` from the bag reader.
    :param config: the node's config.
    :param resolve: type name -> message class or None (unknown to this install).
    :returns: the plan.
    :raises ConfigError: if a selected or remapped topic is not in the bag, or two topics
        would be published on one name.
    """
    by_key = {topic_key(name): name for name in bag_topics}
    if config.topics:
        missing = [t for t in config.topics if topic_key(t) not in by_key]
        if missing:
            raise ConfigError(f'topics {missing} are not in the bag; it has {sorted(bag_topics)}')
        selected = [by_key[topic_key(t)] for t in config.topics]
    else:
        selected = sorted(bag_topics)
    renames = {topic_key(source): target for source, target in config.remap_pairs()}
    unknown_sources = [s for s in renames if s not in by_key]
    if unknown_sources:
        raise ConfigError(f'remap names topics that are not in the bag: {unknown_sources}')
    latched = {topic_key(t) for t in config.latched_topics}
    planned: dict[str, PlannedTopic] = {}
    skipped: dict[str, str] = {}
    published: dict[str, str] = {}
    for name in selected:
        info = bag_topics[name]
        if getattr(info, 'serialization', 'cdr') != 'cdr':
            skipped[name] = f'serialization {info.serialization!r} is not cdr'
            continue
        cls = resolve(info.type)
        if cls is None:
            skipped[name] = f'type {info.type} is not installed'
            continue
        target = renames.get(topic_key(name), name)
        if topic_key(target) in published:
            raise ConfigError(f'topics {published[topic_key(target)]!r} and {name!r} would '
                              f'both be published on {target!r}')
        published[topic_key(target)] = name
        planned[name] = PlannedTopic(name, target, info.type, cls,
                                     topic_key(name) in latched)
    return ReplayPlan(planned, skipped)


class PlaybackClock:
    """Maps monotonic wall time to bag time: ``bag = anchor_bag + (wall - anchor_wall) * rate``.

    Pausing freezes the bag time; changing the rate re-anchors so the bag time is continuous.

    :param rate: speed factor, > 0.
    """

    def __init__(self, rate: float) -> None:
        self.rate = float(rate)
        self._anchor_wall = 0
        self._anchor_bag = 0
        self.paused = False

    def start(self, wall_ns: int, bag_ns: int) -> None:
        """Make bag time ``bag_ns`` [ns] happen at wall time ``wall_ns`` [ns]."""
        self._anchor_wall, self._anchor_bag = int(wall_ns), int(bag_ns)

    def bag_time(self, wall_ns: int) -> int:
        """Return the bag time [ns] at wall time ``wall_ns`` [ns]."""
        if self.paused:
            return self._anchor_bag
        return self._anchor_bag + int((wall_ns - self._anchor_wall) * self.rate)

    def wall_time(self, bag_ns: int) -> float:
        """Return the wall time [ns] at which bag time ``bag_ns`` is due (inf while paused)."""
        if self.paused:
            return math.inf
        return self._anchor_wall + (bag_ns - self._anchor_bag) / self.rate

    def set_rate(self, rate: float, wall_ns: int) -> None:
        """Change the speed factor at wall time ``wall_ns`` without a jump in bag time."""
        self.start(wall_ns, self.bag_time(wall_ns))
        self.rate = float(rate)

    def pause(self, wall_ns: int) -> None:
        """Freeze the bag time at its value at ``wall_ns``."""
        if not self.paused:
            self.start(wall_ns, self.bag_time(wall_ns))
            self.paused = True

    def resume(self, wall_ns: int) -> None:
        """Let the bag time run again from where it was frozen."""
        if self.paused:
            self.paused = False
            self._anchor_wall = int(wall_ns)


class ReplayNode(Node):
    """Plays a bag; see the module docstring. Parameters: config/replay.yaml.

    ``~/state`` moves from ``waiting`` (for ``wait_for_subscribers``) or ``paused``
    (``start_paused``, ``~/pause``) to ``playing`` and ends ``finished``; ``stopped`` if the
    bag cannot be read to its end (e.g. a truncated file).

    :param node_name: node name.
    :param kwargs: passed to :class:`rclpy.node.Node` (``context``,
        ``parameter_overrides``, ...).
    :raises ConfigError: if the parameters are invalid or name topics the bag lacks.
    :raises BagError: if the bag cannot be opened.
    """

    def __init__(self, node_name: str = 'replay', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            reader = getattr(self, '_reader', None)
            if reader is not None:
                reader.close()
            Node.destroy_node(self)
            raise

    def _setup(self) -> None:
        self._params = NodeParameters(self, ReplayParameters, self._on_parameters)
        config = self._params.config
        path = Path(config.bag).expanduser()
        self._reader = BagReader(path)  # closed by __init__ if anything below fails
        self._plan = plan_topics(self._reader.topics, config)
        for name, reason in self._plan.skipped.items():
            self.get_logger().warning(f'not playing {name}: {reason}')
        if not self._plan.topics:
            self.get_logger().warning(f'{path}: nothing to play')
        reliability = reliability_policy(config.qos_reliability)
        self._outputs: dict[str, Any] = {}
        for name, topic in self._plan.topics.items():
            checked_topic(self, 'remap' if topic.published != name else 'topics',
                          topic.published)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_ALL if config.qos_depth == 0
                else HistoryPolicy.KEEP_LAST,
                depth=max(1, config.qos_depth), reliability=reliability,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.latched
                else DurabilityPolicy.VOLATILE)
            self._outputs[name] = self.create_publisher(
                topic.msg_class, topic.published, qos)
        self._clock_pub = (self.create_publisher(Clock, '/clock', 10)
                           if config.publish_clock else None)
        self.get_logger().info(
            f'{path}: playing {len(self._outputs)} topics '
            f'({", ".join(t.published for t in self._plan.topics.values())}), '
            f'{self._reader.duration_s:.1f} s of bag at rate x{config.rate:g}')
        self._state_pub = self.create_publisher(String, '~/state', latched_qos())
        self.create_service(Trigger, '~/pause', self._on_pause)
        self.create_service(Trigger, '~/resume', self._on_resume)
        self._errors = ErrorCounter(self.get_logger(), 'publishing')
        self._read_stats = ReadStats()   # of the pass being played: malformed messages
        self._lock = threading.Condition()
        self._playback = PlaybackClock(config.rate)
        self._playback.paused = config.start_paused
        self._stop = False
        self._state = 'waiting' if config.wait_for_subscribers else (
            'paused' if config.start_paused else 'playing')
        self._counts = dict.fromkeys(self._plan.topics, 0)
        self._acknowledged = dict.fromkeys(self._plan.topics, 0)
        self._matched = dict.fromkeys(self._plan.topics, 0)
        self._unmatched = dict.fromkeys(self._plan.topics, 0)   # sent with nobody matched
        self._published = 0
        self._loops = 0
        self._position_ns = 0
        self._start_ns = self._reader.start_ns + int(round(config.start_offset * 1e9))
        self.create_timer(config.state_period, self._publish_state)
        self._publish_state()
        self._thread = threading.Thread(target=self._play, name='replay', daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- parameters

    def _on_parameters(self, old: ReplayParameters, new: ReplayParameters,
                       changed: frozenset[str]) -> None:
        if 'rate' in changed:
            with self._lock:
                self._playback.set_rate(new.rate, time.monotonic_ns())
                self._lock.notify_all()
        if 'loop' in changed:
            with self._lock:
                self._lock.notify_all()

    # ----------------------------------------------------------------- services

    def _on_pause(self, request: Any, response: Any) -> Any:
        with self._lock:
            if self._state in ('finished', 'stopped'):
                response.success, response.message = False, f'already {self._state}'
                return response
            self._playback.pause(time.monotonic_ns())
            if self._state == 'playing':
                self._state = 'paused'
            self._lock.notify_all()
        response.success, response.message = True, 'paused'
        self._publish_state()
        return response

    def _on_resume(self, request: Any, response: Any) -> Any:
        with self._lock:
            if self._state in ('finished', 'stopped'):
                response.success, response.message = False, f'already {self._state}'
                return response
            self._playback.resume(time.monotonic_ns())
            if self._state == 'paused':
                self._state = 'playing'
            self._lock.notify_all()
        response.success, response.message = True, 'playing'
        self._publish_state()
        return response

    # -------------------------------------------------------------------- state

    def state(self) -> dict[str, Any]:
        """Return what ``~/state`` publishes (a JSON object).

        :returns: ``{"state": waiting|playing|paused|finished|stopped, "bag": str,
            "published": int, "topics": {resolved topic name: count}, "acknowledged":
            {resolved topic name: messages every matched subscriber acknowledged},
            "subscribers": {resolved topic name: matched subscriptions}, "unmatched":
            {resolved topic name: messages sent while no subscriber was matched},
            "skipped": {recorded name: reason}, "malformed": {recorded name: messages of
            this pass whose CDR bytes do not decode, not published}, "loops": int,
            "position_s": float,
            "duration_s": float, "rate": float, "errors": int}``. ``acknowledged`` is a lower
            bound of the messages sent while a subscriber was matched, checked after every
            message and at the end (at most :attr:`ACK_WAIT_S` for the last ones);
            best-effort subscribers acknowledge nothing, so for them it counts what was sent.
        """
        with self._lock:
            return {
                'state': self._state, 'bag': str(self._params.config.bag),
                'published': self._published,
                'topics': {self._outputs[name].topic_name: count
                           for name, count in self._counts.items()},
                'acknowledged': {self._outputs[name].topic_name: count
                                 for name, count in self._acknowledged.items()},
                'subscribers': {self._outputs[name].topic_name: count
                                for name, count in self._matched.items()},
                'unmatched': {self._outputs[name].topic_name: count
                              for name, count in self._unmatched.items()},
                'skipped': dict(self._plan.skipped),
                'malformed': dict(self._read_stats.skipped), 'loops': self._loops,
                'position_s': self._position_ns * 1e-9,
                'duration_s': self._reader.duration_s, 'rate': self._playback.rate,
                'errors': self._errors.count,
            }

    def _publish_state(self) -> None:
        try:
            self._state_pub.publish(json_message(self.state()))
        except Exception as error:  # noqa: BLE001 - e.g. during shutdown
            if self.context.ok():
                self._errors.record(error)

    def _set_state(self, state: str) -> None:
        with self._lock:
            self._state = state
        self._publish_state()

    # ----------------------------------------------------------------- playback

    def _sleep_until(self, wall_ns: float) -> bool:
        """Sleep until monotonic time ``wall_ns`` [ns], or less.

        Less if woken (pause, resume, rate change, stop) or after at most 1 s; the caller then
        recomputes what is due.

        :returns: False if the node is stopping.
        """
        with self._lock:
            if self._stop:
                return False
            remaining_s = (wall_ns - time.monotonic_ns()) * 1e-9
            if remaining_s > 0.0:
                self._lock.wait(min(remaining_s, 1.0))
            return not self._stop

    def _wait_for_subscribers(self, count: int) -> bool:
        while True:
            with self._lock:
                if self._stop:
                    return False
            total = sum(pub.get_subscription_count() for pub in self._outputs.values())
            if total >= count:
                return True
            with self._lock:
                self._lock.wait(0.05)

    # how long the matched subscriptions must stay the same for discovery to count as done [s]
    DISCOVERY_SETTLE_S = 0.3

    def _wait_for_discovery(self, timeout_s: float) -> bool:
        """Wait until discovery has matched the subscribers already running, at most ``timeout_s``.

        DDS says nothing when discovery is complete: done here means every played topic has a
        matched subscription, as many as the ROS graph knows of, and none came for
        :attr:`DISCOVERY_SETTLE_S`. A topic nobody subscribes to waits the whole timeout.

        :returns: False if the node is stopping.
        """
        start = last_change = time.monotonic()
        seen: tuple[int, ...] | None = None
        while True:
            with self._lock:
                if self._stop:
                    return False
            now = time.monotonic()
            matched = tuple(pub.get_subscription_count() for pub in self._outputs.values())
            known = tuple(self.count_subscribers(pub.topic_name)
                          for pub in self._outputs.values())
            if matched != seen:
                seen, last_change = matched, now
                with self._lock:
                    self._matched = dict(zip(self._outputs, matched))
            complete = all(m >= max(1, k) for m, k in zip(matched, known))
            if (complete and now - last_change >= self.DISCOVERY_SETTLE_S) or \
                    now - start >= timeout_s:
                return True
            with self._lock:
                self._lock.wait(0.02)

    def _update_acknowledged(self, name: str) -> None:
        """Record that every message so far of ``name`` was acknowledged, if it was."""
        publisher = self._outputs[name]
        with self._lock:
            sent = self._counts[name] - self._unmatched[name]
        matched = publisher.get_subscription_count()
        # with no subscriber matched, "all acknowledged" is true of nobody: not counted
        if matched and publisher.wait_for_all_acked(Duration(seconds=0)):
            with self._lock:
                self._acknowledged[name] = max(self._acknowledged[name], sent)
        with self._lock:
            self._matched[name] = matched

    # Longest wait for the last acknowledgements once the bag is played [s]: a subscriber in
    # another process acknowledges on the writer's next heartbeat, every 3 s by default in
    # Fast DDS (as RepeatNode.STOP_DELIVERY_S).
    ACK_WAIT_S = 3.5

    def _await_acknowledgements(self, timeout_s: float) -> None:
        """At the end: wait at most ``timeout_s`` [s] for the last acknowledgements."""
        deadline = time.monotonic() + timeout_s
        pending = dict(self._outputs)
        while pending and time.monotonic() < deadline:
            for name in list(pending):
                with self._lock:
                    if self._stop:
                        return
                    sent = self._counts[name] - self._unmatched[name]
                if not pending[name].get_subscription_count():
                    del pending[name]
                    continue
                if pending[name].wait_for_all_acked(Duration(seconds=0.05)):
                    with self._lock:
                        self._acknowledged[name] = max(self._acknowledged[name], sent)
                    del pending[name]

    def _play(self) -> None:
        config = self._params.config
        try:
            if config.wait_for_subscribers:
                if not self._wait_for_subscribers(config.wait_for_subscribers):
                    return
            if config.discovery_timeout > 0.0 and self._outputs:
                if not self._wait_for_discovery(config.discovery_timeout):
                    return
            if config.wait_for_subscribers:
                with self._lock:
                    paused = self._playback.paused
                self._set_state('paused' if paused else 'playing')
            while True:
                published_before = self._published
                if not self._play_once():
                    return
                with self._lock:
                    again = (self._params.config.loop
                             and self._published > published_before and not self._stop)
                    if again:
                        self._loops += 1
                if not again:
                    break
            self.get_logger().info(f'finished: {self._published} messages published')
            self._set_state('finished')
            self._await_acknowledgements(self.ACK_WAIT_S)
            self._publish_state()
            self.get_logger().info(f'acknowledged {self.state()["acknowledged"]}')
        except Exception as error:  # noqa: BLE001 - the thread must end cleanly
            if self.context.ok() and not self._stop:
                self.get_logger().error(f'playback failed: {error!r}')
                self._set_state('stopped')

    def _play_once(self) -> bool:
        """Play from ``start_offset`` to the end once.

        :returns: False if the node is stopping.
        """
        clock_period_ns = 1e9 / self._params.config.clock_frequency
        with self._lock:
            self._playback.start(time.monotonic_ns(), self._start_ns)
        next_clock_ns = float(time.monotonic_ns())
        if not self._outputs:
            return True
        stats = ReadStats()
        with self._lock:
            self._read_stats = stats
        for msg in self._reader.messages(topics=list(self._outputs), start_ns=self._start_ns,
                                         skip_bad=True, stats=stats):
            while True:
                now = time.monotonic_ns()
                with self._lock:
                    due_ns = self._playback.wall_time(msg.log_time_ns)
                    if self._clock_pub is not None and now >= next_clock_ns:
                        # never ahead of a message not yet published
                        bag_now = min(self._playback.bag_time(now), msg.log_time_ns)
                        self._clock_pub.publish(Clock(clock=time_msg(bag_now)))
                        next_clock_ns = now + clock_period_ns
                if now >= due_ns:
                    break
                wake_ns = min(due_ns, next_clock_ns) if self._clock_pub is not None else due_ns
                if not self._sleep_until(wake_ns):
                    return False
            try:
                matched = self._outputs[msg.topic].get_subscription_count()
                self._outputs[msg.topic].publish(msg.data)
            except Exception as error:  # noqa: BLE001 - count it and carry on
                if not self.context.ok():
                    return False
                self._errors.record(error)
                continue
            with self._lock:
                self._counts[msg.topic] += 1
                self._unmatched[msg.topic] += not matched
                self._published += 1
                self._position_ns = msg.log_time_ns - self._reader.start_ns
            self._update_acknowledged(msg.topic)
        for line in self._reader.damage(stats=stats):
            self.get_logger().warning(f'bag damage: {line}')
        return True

    # ----------------------------------------------------------------- shutdown

    def destroy_node(self) -> None:
        """Stop the playback thread, join it, close the bag, then destroy the node."""
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        self._thread.join(timeout=10.0)
        self._reader.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``replay``: ``ros2 run ltmap_ros replay --ros-args -p bag:=PATH``.

    :param args: command line (default ``sys.argv``).
    :returns: the exit code.
    """
    return run_node(ReplayNode, args)


__all__ = ['PlaybackClock', 'PlannedTopic', 'ReplayNode', 'ReplayPlan', 'main', 'message_class',
           'plan_topics']
