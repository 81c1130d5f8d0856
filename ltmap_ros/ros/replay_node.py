"""``replay``: play a recorded rosbag2 bag onto its topics, publishing the recorded CDR bytes.

Timing follows the recorded log times divided by ``rate``; a background thread sleeps until
each message is due (the constructor never blocks). Topic selection, remapping, start offset,
loop, pause/resume services, an optional ``/clock`` and a latched JSON ``~/state``.
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib
import math
from pathlib import Path
import threading
import time
from typing import Any, Callable, Mapping, Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.ros.conversions import json_message, time_msg
from ltmap_ros.ros.diagnostics import ErrorCounter
from ltmap_ros.ros.parameters import NodeParameters, ParamSpec
from ltmap_ros.ros.qos import latched_qos, reliability_policy
from ltmap_ros.ros.runner import run_node

_RELIABILITIES = ('reliable', 'best_effort')


def replay_parameters() -> list[ParamSpec]:
    """Return every parameter of the replay node (config/replay.yaml mirrors this table).

    :returns: the parameter specs, in declaration order.
    """
    return [
        ParamSpec('bag', '', 'Bag to play: a rosbag2 folder (metadata.yaml optional), a single '
                  '.mcap file, or a .db3 file.', read_only=True),
        ParamSpec('rate', 1.0, 'Playback speed factor: 2.0 plays twice as fast as recorded.',
                  minimum=1e-3, maximum=1000.0),
        ParamSpec('loop', False, 'Start again from start_offset after the last message.'),
        ParamSpec('topics', [], 'Recorded topics to play; empty plays every topic.',
                  read_only=True, array_type='string'),
        ParamSpec('remap', [], "Topic renames, each 'recorded:=published'.", read_only=True,
                  array_type='string'),
        ParamSpec('start_offset', 0.0, 'Skip this much of the bag from its start [s].',
                  minimum=0.0, read_only=True),
        ParamSpec('publish_clock', False, 'Publish the bag time on /clock '
                  '(rosgraph_msgs/Clock) while playing.', read_only=True),
        ParamSpec('clock_frequency', 40.0, 'How often /clock is published [Hz].',
                  minimum=1.0, maximum=1000.0, read_only=True),
        ParamSpec('qos_reliability', 'reliable', 'Reliability of the played topics.',
                  choices=_RELIABILITIES, read_only=True),
        ParamSpec('qos_depth', 10, 'History depth of each played topic [messages]; 0 keeps '
                  'all (no message is ever dropped, the publisher waits for slow readers).',
                  minimum=0, maximum=10000, read_only=True),
        ParamSpec('latched_topics', ['/tf_static'], 'Recorded topics published transient-local '
                  '(late subscribers still get them).', read_only=True),
        ParamSpec('wait_for_subscribers', 0, 'Wait until the played topics have at least this '
                  'many subscriptions in total before playing [count]; 0 starts at once.',
                  minimum=0, maximum=1000, read_only=True),
        ParamSpec('start_paused', False, 'Start paused; call ~/resume to play.',
                  read_only=True),
        ParamSpec('state_period', 1.0, 'How often ~/state is refreshed while playing [s].',
                  minimum=0.05, maximum=60.0, read_only=True),
    ]


def _topic_key(name: str) -> str:
    """Return a topic name with a leading slash (rosbag2 may record ``AAA`` for ``/AAA``)."""
    return name if name.startswith('/') else '/' + name


def _check_topic_name(name: str, where: str) -> None:
    if not name or name.strip() != name or any(ch in name for ch in ' #:\t'):
        raise ConfigError(f'{where}: {name!r} is not a topic name')


@dataclass(frozen=True)
class ReplayConfig:
    """What the replay node plays, how fast, and how.

    :param bag: bag folder, ``.mcap`` or ``.db3`` file (non-empty).
    :param rate: speed factor, > 0 (1.0: as recorded).
    :param loop: start again after the last message.
    :param topics: recorded topic names to play (empty: all).
    :param remap: ``(recorded, published)`` topic pairs.
    :param start_offset: skip this much of the bag [s], >= 0.
    :param publish_clock: publish ``/clock`` with the bag time.
    :param clock_frequency: ``/clock`` rate [Hz], > 0.
    :param qos_reliability: ``'reliable'`` or ``'best_effort'``.
    :param qos_depth: history depth [messages], 0 for keep-all.
    :param latched_topics: recorded topics published transient-local.
    :param wait_for_subscribers: total subscriptions to wait for before playing, >= 0.
    :param start_paused: wait for ``~/resume`` before playing.
    :param state_period: refresh period of ``~/state`` [s], > 0.
    :raises ConfigError: for a value outside its range, saying which and what is allowed.
    """

    bag: str
    rate: float = 1.0
    loop: bool = False
    topics: tuple[str, ...] = ()
    remap: tuple[tuple[str, str], ...] = ()
    start_offset: float = 0.0
    publish_clock: bool = False
    clock_frequency: float = 40.0
    qos_reliability: str = 'reliable'
    qos_depth: int = 10
    latched_topics: tuple[str, ...] = ('/tf_static',)
    wait_for_subscribers: int = 0
    start_paused: bool = False
    state_period: float = 1.0

    def __post_init__(self) -> None:
        if not self.bag:
            raise ConfigError("parameter 'bag' is empty: give a bag folder, .mcap or .db3 file")
        if not (math.isfinite(self.rate) and 0.0 < self.rate <= 1000.0):
            raise ConfigError(f"parameter 'rate' is {self.rate}; allowed: (0, 1000]")
        if not (math.isfinite(self.start_offset) and self.start_offset >= 0.0):
            raise ConfigError(
                f"parameter 'start_offset' is {self.start_offset} s; allowed: >= 0")
        if not (math.isfinite(self.clock_frequency) and self.clock_frequency > 0.0):
            raise ConfigError(
                f"parameter 'clock_frequency' is {self.clock_frequency} Hz; allowed: > 0")
        if self.qos_reliability not in _RELIABILITIES:
            raise ConfigError(f"parameter 'qos_reliability' is {self.qos_reliability!r}; "
                              f'allowed: {"|".join(_RELIABILITIES)}')
        if self.qos_depth < 0:
            raise ConfigError(f"parameter 'qos_depth' is {self.qos_depth}; allowed: >= 0")
        if self.wait_for_subscribers < 0:
            raise ConfigError(f"parameter 'wait_for_subscribers' is "
                              f'{self.wait_for_subscribers}; allowed: >= 0')
        if not (math.isfinite(self.state_period) and self.state_period > 0.0):
            raise ConfigError(
                f"parameter 'state_period' is {self.state_period} s; allowed: > 0")
        for name in self.topics + self.latched_topics:
            _check_topic_name(name, 'parameter topics/latched_topics')
        sources = [source for source, _ in self.remap]
        if len(set(map(_topic_key, sources))) != len(sources):
            raise ConfigError(f"parameter 'remap' renames a topic twice: {sources}")

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> ReplayConfig:
        """Build the config from the node's parameters (``remap`` as ``'from:=to'`` strings).

        :param values: ``{parameter name: value}``.
        :returns: the config.
        :raises ConfigError: for a malformed remap or any value out of range.
        """
        pairs = []
        for rule in values.get('remap', ()):
            source, sep, target = str(rule).partition(':=')
            if not sep:
                raise ConfigError(f"parameter 'remap': {rule!r} is not 'recorded:=published'")
            _check_topic_name(source, "parameter 'remap'")
            _check_topic_name(target, "parameter 'remap'")
            pairs.append((source, target))
        fields = {name: values[name] for name in (
            'bag', 'rate', 'loop', 'start_offset', 'publish_clock', 'clock_frequency',
            'qos_reliability', 'qos_depth', 'wait_for_subscribers', 'start_paused',
            'state_period') if name in values}
        for name in ('topics', 'latched_topics'):
            if name in values:
                fields[name] = tuple(str(v) for v in values[name])
        return cls(remap=tuple(pairs), **fields)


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


def plan_topics(bag_topics: Mapping[str, Any], config: ReplayConfig,
                resolve: Callable[[str], Any | None] = message_class) -> ReplayPlan:
    """Decide what to publish: the selected topics of known type, renamed by ``remap``.

    :param bag_topics: ``{recorded name: TopicInfo}`` from the bag reader.
    :param config: the node's config.
    :param resolve: type name -> message class or None (unknown to this install).
    :returns: the plan.
    :raises ConfigError: if a selected or remapped topic is not in the bag, or two topics
        would be published on one name.
    """
    by_key = {_topic_key(name): name for name in bag_topics}
    if config.topics:
        missing = [t for t in config.topics if _topic_key(t) not in by_key]
        if missing:
            raise ConfigError(f'topics {missing} are not in the bag; it has {sorted(bag_topics)}')
        selected = [by_key[_topic_key(t)] for t in config.topics]
    else:
        selected = sorted(bag_topics)
    renames = {_topic_key(source): target for source, target in config.remap}
    unknown_sources = [s for s in renames if s not in by_key]
    if unknown_sources:
        raise ConfigError(f'remap names topics that are not in the bag: {unknown_sources}')
    latched = {_topic_key(t) for t in config.latched_topics}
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
        target = renames.get(_topic_key(name), name)
        if _topic_key(target) in published:
            raise ConfigError(f'topics {published[_topic_key(target)]!r} and {name!r} would '
                              f'both be published on {target!r}')
        published[_topic_key(target)] = name
        planned[name] = PlannedTopic(name, target, info.type, cls,
                                     _topic_key(name) in latched)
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
        self._params = NodeParameters(self, replay_parameters(), ReplayConfig.from_parameters,
                                      self._on_parameters)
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
        self._state_pub = self.create_publisher(String, '~/state', latched_qos())
        self.create_service(Trigger, '~/pause', self._on_pause)
        self.create_service(Trigger, '~/resume', self._on_resume)
        self._errors = ErrorCounter(self.get_logger(), 'publishing')
        self._lock = threading.Condition()
        self._playback = PlaybackClock(config.rate)
        self._playback.paused = config.start_paused
        self._stop = False
        self._state = 'waiting' if config.wait_for_subscribers else (
            'paused' if config.start_paused else 'playing')
        self._counts = dict.fromkeys(self._plan.topics, 0)
        self._published = 0
        self._loops = 0
        self._position_ns = 0
        self._start_ns = self._reader.start_ns + int(round(config.start_offset * 1e9))
        self.create_timer(config.state_period, self._publish_state)
        self._publish_state()
        self._thread = threading.Thread(target=self._play, name='replay', daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- parameters

    def _on_parameters(self, old: ReplayConfig, new: ReplayConfig,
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
            "published": int, "topics": {resolved topic name: count}, "skipped": {recorded
            name: reason}, "loops": int, "position_s": float, "duration_s": float,
            "rate": float, "errors": int}``.
        """
        with self._lock:
            return {
                'state': self._state, 'bag': str(self._params.config.bag),
                'published': self._published,
                'topics': {self._outputs[name].topic_name: count
                           for name, count in self._counts.items()},
                'skipped': dict(self._plan.skipped), 'loops': self._loops,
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

    def _play(self) -> None:
        config = self._params.config
        try:
            if config.wait_for_subscribers:
                if not self._wait_for_subscribers(config.wait_for_subscribers):
                    return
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
            self._set_state('finished')
            self.get_logger().info(f'finished: {self._published} messages published')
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
        for msg in self._reader.messages(topics=list(self._outputs),
                                         start_ns=self._start_ns):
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
                self._outputs[msg.topic].publish(msg.data)
            except Exception as error:  # noqa: BLE001 - count it and carry on
                if not self.context.ok():
                    return False
                self._errors.record(error)
                continue
            with self._lock:
                self._counts[msg.topic] += 1
                self._published += 1
                self._position_ns = msg.log_time_ns - self._reader.start_ns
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


__all__ = ['PlaybackClock', 'PlannedTopic', 'ReplayConfig', 'ReplayNode', 'ReplayPlan', 'main',
           'message_class', 'plan_topics', 'replay_parameters']
