"""The end-to-end demo through the ROS nodes.

Make a bag of a synthetic route, replay it into ``teach``, prune the map and cut it to a budget,
then ``simulate`` + ``repeat`` drive the route forwards and home again.

The nodes run as the installed executables (what ``ros2 run ltmap_ros <exe>`` starts), each a
child process with its log in ``<out>/logs``; an in-process observer node with its own rclpy
Context watches their ``~/state`` topics and ``/odom``. Used by ``ltmap demo``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import threading
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ltmap_ros.core.errors import ConfigError, DemoError

IMAGE_TOPIC = '/camera/image_raw'
ODOM_TOPIC = '/odom'
TERMINAL_REPEAT_STATES = ('arrived', 'lost')


# ------------------------------------------------------------------------------ the settings

@dataclass(frozen=True)
class DemoConfig:
    """What the demo drives, and its deadlines.

    :param seed: world and route seed (``ltmap make-bag --seed``), >= 0.
    :param length_m: route length [m], in [2, 1000].
    :param camera_scale: the default catadioptric camera (640x640) is resized by this, in
        (0, 1]; 0.5 renders 320x320 images.
    :param rate_hz: camera rate of the bag and of the simulator [Hz], in [1, 30].
    :param speed_m_s: teach speed of the bag [m/s], in (0, 2].
    :param replay_rate: replay speed factor (teach queues what it cannot follow at once:
        the image QoS is reliable, so nothing is dropped), in (0, 20].
    :param prune_level: tree level the repeated map is pruned to (root 0); 0 keeps the whole
        map; -1 picks the shallowest level keeping at least ``keep_fraction`` of the entries.
    :param keep_fraction: with ``prune_level`` -1, the share of entries the pruned map keeps at
        least, in (0, 1].
    :param budget_fraction: the repeated map is then cut to at most this share of the taught
        map's entries the way the repeat node's default ``budget_strategy`` (``mixed``) does:
        whole viewframes forgotten evenly along the route (the first and the last are kept),
        then landmarks of every leaf; in [0, 1]; 0 or 1: no budget.
    :param repeat_speed_m_s: speed limit of the repeat node [m/s], in (0, 2].
    :param goal_tolerance_m: a leg succeeds when ``repeat`` says arrived and ``/odom`` is within
        this distance of the goal viewframe's taught position [m], > 0.
    :param time_factor: a repeat leg gives up after this times the route length over the
        repeat speed (plus ``turn_allowance_s``), in [1, 100].
    :param turn_allowance_s: added to each leg's deadline (turning round, localising) [s], >= 0.
    :param startup_timeout_s: deadline for a node to come up (its first ``~/state``) [s], > 0.
    :param stop_timeout_s: time a node gets after SIGINT before SIGTERM [s], > 0.
    :param domain_id: ROS_DOMAIN_ID of the nodes and the observer, in [0, 232].
    :param progress_period_s: how often a waiting stage prints its progress [s], > 0.
    """

    seed: int = 1
    length_m: float = 15.0
    camera_scale: float = 0.5
    rate_hz: float = 5.0
    speed_m_s: float = 0.5
    replay_rate: float = 2.0
    prune_level: int = 0
    keep_fraction: float = 0.8
    budget_fraction: float = 0.35
    repeat_speed_m_s: float = 0.5
    goal_tolerance_m: float = 0.5
    time_factor: float = 3.0
    turn_allowance_s: float = 30.0
    startup_timeout_s: float = 60.0
    stop_timeout_s: float = 20.0
    domain_id: int = 0
    progress_period_s: float = 5.0

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, allowed: str) -> None:
            if not ok:
                raise ConfigError(f'demo {name} is {getattr(self, name)!r}; allowed: {allowed}')

        finite = {name: isinstance(getattr(self, name), (int, float))
                  and math.isfinite(getattr(self, name)) for name in (
                      'length_m', 'camera_scale', 'rate_hz', 'speed_m_s', 'replay_rate',
                      'keep_fraction', 'budget_fraction', 'repeat_speed_m_s', 'goal_tolerance_m',
                      'time_factor',
                      'turn_allowance_s', 'startup_timeout_s', 'stop_timeout_s',
                      'progress_period_s')}
        check('seed', isinstance(self.seed, int) and self.seed >= 0, 'an integer >= 0')
        check('length_m', finite['length_m'] and 2.0 <= self.length_m <= 1000.0, '[2, 1000] m')
        check('camera_scale', finite['camera_scale'] and 0.0 < self.camera_scale <= 1.0,
              '(0, 1]')
        check('rate_hz', finite['rate_hz'] and 1.0 <= self.rate_hz <= 30.0, '[1, 30] Hz')
        check('speed_m_s', finite['speed_m_s'] and 0.0 < self.speed_m_s <= 2.0, '(0, 2] m/s')
        check('replay_rate', finite['replay_rate'] and 0.0 < self.replay_rate <= 20.0,
              '(0, 20]')
        check('prune_level', isinstance(self.prune_level, int) and self.prune_level >= -1,
              '-1 (automatic), 0 (no pruning) or a level >= 1')
        check('keep_fraction', finite['keep_fraction'] and 0.0 < self.keep_fraction <= 1.0,
              '(0, 1]')
        check('budget_fraction', finite['budget_fraction'] and
              0.0 <= self.budget_fraction <= 1.0, '[0, 1] (0: no budget)')
        check('repeat_speed_m_s', finite['repeat_speed_m_s']
              and 0.0 < self.repeat_speed_m_s <= 2.0, '(0, 2] m/s')
        check('goal_tolerance_m', finite['goal_tolerance_m'] and self.goal_tolerance_m > 0.0,
              '> 0 m')
        check('time_factor', finite['time_factor'] and 1.0 <= self.time_factor <= 100.0,
              '[1, 100]')
        check('turn_allowance_s', finite['turn_allowance_s'] and self.turn_allowance_s >= 0.0,
              '>= 0 s')
        check('startup_timeout_s', finite['startup_timeout_s'] and self.startup_timeout_s > 0,
              '> 0 s')
        check('stop_timeout_s', finite['stop_timeout_s'] and self.stop_timeout_s > 0, '> 0 s')
        check('domain_id', isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232,
              '[0, 232]')
        check('progress_period_s', finite['progress_period_s'] and self.progress_period_s > 0,
              '> 0 s')

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        """Return the settings of ``ltmap demo --quick``: an 8 m route, tighter deadlines.

        :param overrides: fields to set differently.
        :returns: the config.
        """
        values: dict[str, Any] = {'length_m': 8.0, 'time_factor': 2.5,
                                  'turn_allowance_s': 20.0}
        values.update(overrides)
        return cls(**values)

    def leg_timeout_s(self) -> float:
        """Return the deadline of one repeat leg [s]."""
        return self.time_factor * self.length_m / self.repeat_speed_m_s + self.turn_allowance_s


# ------------------------------------------------------------------------ the observer node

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


# ------------------------------------------------------------------------------ plain helpers

def bag_odometry(bag: Path) -> np.ndarray:
    """Return the (N, 2) ``/odom`` positions [m] recorded in a bag, in log-time order.

    :param bag: the bag folder or file.
    :returns: the positions (the taught path).
    :raises BagError: if the bag cannot be read.
    """
    from ltmap_ros.bag.reader import BagReader

    points = []
    with BagReader(bag) as reader:
        for raw in reader.messages([ODOM_TOPIC]):
            msg = reader.decode(raw)
            points.append((msg.pose.pose.position.x, msg.pose.pose.position.y))
    return np.array(points, dtype=np.float64).reshape(-1, 2)


def level_table(tree: Any) -> list[dict[str, Any]]:
    """Return the map's size pruned at each level ``1 .. depth`` (the last row: the whole map).

    :param tree: a :class:`~ltmap_ros.core.tree.LandmarkTree`.
    :returns: ``[{"level", "viewframes", "entries", "bytes", "entries_fraction",
        "entries_at_level"}]``.
    """
    full = tree.stats()
    rows = []
    for stats in tree.level_stats():
        rows.append({'level': int(stats.depth), 'viewframes': int(stats.viewframes),
                     'entries': int(stats.entries), 'bytes': int(stats.nbytes),
                     'entries_fraction': stats.entries / full.entries if full.entries else 1.0,
                     'entries_at_level': int(full.entries_by_level[stats.depth])})
    return rows


def choose_prune_level(table: Sequence[Mapping[str, Any]], requested: int,
                       keep_fraction: float) -> int:
    """Return the level to prune to (0: none).

    :param table: :func:`level_table` of the map.
    :param requested: a level >= 1, 0 for none, -1 for the shallowest level keeping at least
        ``keep_fraction`` of the entries.
    :param keep_fraction: see above, in (0, 1].
    :returns: the level; 0 when it would keep the whole map anyway.
    """
    depth = int(table[-1]['level']) if table else 0
    if requested == 0 or depth == 0:
        return 0
    if requested > 0:
        return 0 if requested >= depth else requested
    for row in table:
        if row['entries_fraction'] >= keep_fraction:
            return 0 if row['level'] >= depth else int(row['level'])
    return 0


def path_deviation(path: np.ndarray, reference: np.ndarray) -> float:
    """Return the mean distance [m] of the points of ``path`` to the dense ``reference``.

    :param path: (N, 2) positions [m].
    :param reference: (M, 2) densely sampled positions [m] (the bag's odometry).
    :returns: the mean nearest-point distance; NaN for an empty path.
    """
    if len(path) == 0 or len(reference) == 0:
        return math.nan
    distances = []
    for chunk in np.array_split(path, max(1, len(path) // 256)):
        d2 = ((chunk[:, None, :] - reference[None, :, :]) ** 2).sum(axis=2)
        distances.append(np.sqrt(d2.min(axis=1)))
    return float(np.concatenate(distances).mean())


def _node_state_summary(state: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any]:
    return {key: state.get(key) for key in keys} if state else {}


@dataclass
class LegResult:
    """One repeat leg (forward, or home).

    :param name: ``'forward'`` or ``'home'``.
    :param direction: the repeat node's ``direction``.
    :param start: the viewframe the robot was told it starts at.
    :param goal: the goal viewframe.
    :param state: the last ``~/state`` state (arrived, lost, following on a timeout...).
    :param goal_error_m: distance of the final ``/odom`` position to the goal viewframe's taught
        position [m].
    :param arrived: the node said arrived and the goal error is within the tolerance.
    :param images: images the repeat node processed.
    :param odom_messages: ``/odom`` messages of the leg.
    :param wall_s: wall time of the leg [s].
    :param mean_path_deviation_m: mean distance of the path to the taught path [m].
    :param final_target: the target viewframe when the leg ended.
    :param timed_out: the leg hit its deadline.
    """

    name: str
    direction: str
    start: int
    goal: int
    state: str = 'not run'
    goal_error_m: float = math.nan
    arrived: bool = False
    images: int = 0
    odom_messages: int = 0
    wall_s: float = 0.0
    mean_path_deviation_m: float = math.nan
    final_target: int = -1
    timed_out: bool = False
    final_xy: list[float] = field(default_factory=list)


# ------------------------------------------------------------------------------- the demo

class Demo:
    """Runs the whole story once; see the module docstring. Use :meth:`run`.

    :param config: the settings.
    :param out_dir: the output folder (bag, maps, logs, report, PNGs).
    :param log: where progress lines go (default: print to stdout, flushed).
    """

    def __init__(self, config: DemoConfig, out_dir: Path,
                 log: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.out = Path(out_dir)
        self.log_dir = self.out / 'logs'
        self._log = log or (lambda text: print(text, flush=True))
        self._t0 = time.monotonic()
        self.phases: dict[str, float] = {}
        self.summary: dict[str, Any] = {}
        self._trees: tuple[Any, Any] = (None, None)
        self._taught = np.zeros((0, 2))

    # -------------------------------------------------------------------------- helpers

    def say(self, text: str) -> None:
        """Print one progress line, stamped with the time since the start."""
        self._log(f'[demo {time.monotonic() - self._t0:6.1f} s] {text}')

    def _env(self) -> dict[str, str]:
        env = {'ROS_DOMAIN_ID': str(self.config.domain_id), 'PYTHONUNBUFFERED': '1'}
        for name, value in (('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
                            ('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4'),
                            ('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'),
                            ('MPLBACKEND', 'Agg')):
            env[name] = os.environ.get(name, value)
        return env

    def _wait(self, what: str, predicate: Callable[[], bool], timeout_s: float,
              processes: Sequence[Any], progress: Callable[[], str] | None = None) -> None:
        """Wait for ``predicate`` with a deadline, failing early if a node died."""
        deadline = time.monotonic() + timeout_s
        next_report = time.monotonic() + self.config.progress_period_s
        while not predicate():
            for process in processes:
                if not process.running():
                    raise DemoError(
                        f'{process.name} exited (code {process.process.returncode}) while '
                        f'waiting for {what}; its log {process.log_path} ends:\n'
                        f'{process.tail(15)}')
            now = time.monotonic()
            if now >= deadline:
                raise DemoError(f'{what}: not done within {timeout_s:.0f} s')
            if progress is not None and now >= next_report:
                next_report = now + self.config.progress_period_s
                self.say(progress())
            time.sleep(0.05)

    def _phase(self, name: str, started: float) -> None:
        self.phases[name] = round(time.monotonic() - started, 2)

    # ------------------------------------------------------------------------- the stages

    def make_bag(self) -> dict[str, Any]:
        """Drive the route in the synthetic world and record the bag (``ltmap make-bag``)."""
        from ltmap_ros.bag.make_bag_cli import default_camera_yaml
        from ltmap_ros.bag.writer import SyntheticBagConfig, write_synthetic_bag

        c = self.config
        started = time.monotonic()
        bag = self.out / 'bag'
        if bag.exists():
            raise DemoError(f'{bag} exists already: give the demo an empty --out folder')
        self.say(f'make-bag: seed {c.seed}, {c.length_m:g} m random route, camera x'
                 f'{c.camera_scale:g} at {c.rate_hz:g} Hz -> {bag}')
        summary = write_synthetic_bag(bag, SyntheticBagConfig(
            seed=c.seed, route_kind='random', length_m=c.length_m, rate_hz=c.rate_hz,
            speed_m_s=c.speed_m_s, camera_scale=c.camera_scale), default_camera_yaml())
        self._phase('make_bag', started)
        result = {'path': str(bag), 'frames': summary.frames, 'topics': dict(summary.counts),
                  'duration_s': round(summary.duration_s, 3),
                  'route_length_m': round(summary.route_length_m, 3),
                  'camera_yaml': str(bag / 'camera.yaml')}
        self.say(f'make-bag: {summary.frames} images over {summary.distance_m:.1f} m, '
                 f'{summary.duration_s:.1f} s of bag')
        return result

    def teach(self, group: Any, observer: DemoObserver, bag: Mapping[str, Any]) -> dict[str, Any]:
        """Replay the bag into the ``teach`` node and save the map it builds."""
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        started = time.monotonic()
        map_path = (self.out / 'route.ltmap').resolve()
        teach_state = observer.watch('/teach/state')
        replay_state = observer.watch('/replay/state')
        teach = group.start('teach', ros_args(config_file('teach.yaml'), {
            'image_reliability': 'reliable', 'compass': 'odometry',
            'camera_yaml': str(Path(bag['camera_yaml']).resolve()),
            'map_path': str(map_path), 'prune_level': 0, 'max_entries': 0}))
        self._wait('the teach node to start', lambda: teach_state.last is not None,
                   c.startup_timeout_s, [teach])
        images = int(bag['topics'].get(IMAGE_TOPIC, bag['frames']))
        # teach subscribes the images and /odom: wait for both before playing
        replay = group.start('replay', ros_args(config_file('replay.yaml'), {
            'bag': str(Path(bag['path']).resolve()), 'rate': float(c.replay_rate),
            'topics': [IMAGE_TOPIC, ODOM_TOPIC], 'qos_reliability': 'reliable',
            'qos_depth': 0, 'wait_for_subscribers': 2, 'state_period': 0.5}))
        self.say(f'teach: replaying {images} images at x{c.replay_rate:g} into teach '
                 f'(reliable QoS, nothing dropped)')

        def teach_done() -> bool:
            r, t = replay_state.last, teach_state.last
            return (r is not None and r.get('state') == 'finished' and t is not None
                    and int(t.get('images', 0)) >= images)

        def progress() -> str:
            r, t = replay_state.last or {}, teach_state.last or {}
            return (f'teach: replay {r.get("state", "starting")} '
                    f'{r.get("topics", {}).get(IMAGE_TOPIC, 0)}/{images} images sent; teach '
                    f'received {t.get("images", 0)}, {t.get("viewframes", 0)} viewframes')

        timeout = (c.startup_timeout_s + float(bag['duration_s']) / c.replay_rate
                   + 2.0 * images)
        self._wait('teach to process every image of the bag', teach_done, timeout,
                   [teach, replay], progress)
        ok, message = observer.call_trigger('/teach/save_map', c.startup_timeout_s)
        if not ok:
            raise DemoError(f'/teach/save_map failed: {message}')
        self.say(f'teach: ~/save_map: {message}')
        final = dict(teach_state.last or {})
        replay_final = dict(replay_state.last or {})
        group.stop(replay, c.stop_timeout_s)
        code = group.stop(teach, c.stop_timeout_s)
        if code != 0:
            raise DemoError(f'teach exited with code {code}; see {teach.log_path}')
        if not map_path.is_file():
            raise DemoError(f'teach saved no map at {map_path}; see {teach.log_path}')
        self._phase('teach', started)
        return {'map': str(map_path), 'images_sent': images,
                'images_received': int(final.get('images', 0)),
                'replay_published': int(replay_final.get('published', 0)),
                **_node_state_summary(final, ('frames', 'viewframes', 'entries', 'depth',
                                              'bytes', 'no_compass', 'bad_images', 'errors')),
                'save_map': message}

    def prune(self, map_path: Path) -> tuple[dict[str, Any], Any, Any]:
        """Tabulate the map by level, prune and cut it to the budget; write the repeated map."""
        from ltmap_ros.core.tree import LandmarkTree

        c = self.config
        started = time.monotonic()
        tree = LandmarkTree.load(map_path)
        table = level_table(tree)
        level = choose_prune_level(table, c.prune_level, c.keep_fraction)
        full = tree.stats()
        by_level = tree.pruned(level) if level else tree
        pruned = by_level
        budget = 0
        if 0.0 < c.budget_fraction < 1.0:
            budget = int(math.floor(c.budget_fraction * full.entries))
            if by_level.stats().entries > budget:
                pruned = by_level.copy()
                pruned.fit_budget(budget, strategy='mixed')
        stats = pruned.stats()
        name = (f'route_level{level}' if level else 'route') + (
            f'_budget{budget}' if pruned is not by_level else '')
        pruned_path = (self.out / f'{name}.ltmap').resolve()
        if pruned is not tree:
            pruned.save(pruned_path)
        self._phase('prune', started)
        what = f'pruned at level {level}' if level else 'the whole map (no pruning)'
        if pruned is not by_level:
            what += (f', cut to {100 * c.budget_fraction:.0f} % of the entries by forgetting '
                     f'{by_level.stats().viewframes - stats.viewframes} whole viewframes '
                     f'evenly and trimming the leaves')
        self.say(f'prune: {full.viewframes} viewframes, {full.entries} entries, depth '
                 f'{full.depth}; repeating {what}: {stats.viewframes} viewframes, '
                 f'{stats.entries} entries, {stats.nbytes} bytes')
        result = {'level': level, 'budget': budget, 'budget_cut': pruned is not by_level,
                  'what': what, 'path': str(pruned_path),
                  'viewframes': stats.viewframes,
                  'entries': stats.entries, 'depth': stats.depth, 'bytes': stats.nbytes,
                  'entries_fraction': stats.entries / full.entries if full.entries else 1.0,
                  'full': full.to_dict(), 'levels': table}
        return result, tree, pruned

    def repeat_leg(self, group: Any, observer: DemoObserver, leg: LegResult, map_path: Path,
                   goal_xy: np.ndarray, camera_yaml: Path) -> LegResult:
        """Run one ``repeat`` node until it says arrived or lost, or the deadline."""
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        started = time.monotonic()
        watch = observer.watch('/repeat/state')
        watch.reset()
        repeat = group.start('repeat', ros_args(config_file('repeat.yaml'), {
            'map_path': str(map_path), 'direction': leg.direction, 'start': leg.start,
            'goal': leg.goal, 'camera_yaml': str(camera_yaml),
            'max_linear_speed': float(c.repeat_speed_m_s), 'image_reliability': 'best_effort',
            'stamped_cmd_vel': True, 'autostart': True, 'prune_level': 0, 'max_entries': 0}),
            log_name=f'repeat_{leg.name}')
        self._wait(f'the repeat node ({leg.name}) to start', lambda: watch.last is not None,
                   c.startup_timeout_s, [repeat])
        observer.odom.leg = leg.name
        leg_started = time.monotonic()
        self.say(f'repeat {leg.name}: direction {leg.direction}, viewframe {leg.start} -> '
                 f'{leg.goal}')

        def finished() -> bool:
            state = watch.last or {}
            return state.get('state') in TERMINAL_REPEAT_STATES

        def progress() -> str:
            state, odom = watch.last or {}, observer.odom.latest
            where = (f', at ({odom[1]:.1f}, {odom[2]:.1f}) m, '
                     f'{float(np.hypot(*(np.array(odom[1:3]) - goal_xy))):.1f} m from the goal'
                     if odom else '')
            return (f'repeat {leg.name}: {state.get("state")} target {state.get("target")}/'
                    f'{leg.goal}, {state.get("matches")} matches, {state.get("images")} '
                    f'images{where}')

        try:
            self._wait(f'repeat {leg.name} to arrive', finished, c.leg_timeout_s(), [repeat],
                       progress)
        except DemoError as error:
            if 'not done within' not in str(error):
                raise
            leg.timed_out = True
            self.say(f'repeat {leg.name}: deadline of {c.leg_timeout_s():.0f} s passed')
        state = dict(watch.last or {})
        leg.wall_s = round(time.monotonic() - leg_started, 2)
        group.stop(repeat, c.stop_timeout_s)
        time.sleep(max(0.5, 2.0 / c.rate_hz))   # the robot stops: command timeout, one frame
        observer.odom.leg = None
        latest = observer.odom.latest
        leg.state = str(state.get('state', 'unknown'))
        leg.images = int(state.get('images', 0))
        leg.final_target = int(state.get('target', -1))
        leg.odom_messages = len(observer.odom.path(leg.name))
        if latest is not None:
            leg.final_xy = [round(latest[1], 4), round(latest[2], 4)]
            leg.goal_error_m = float(np.hypot(*(np.array(latest[1:3]) - goal_xy)))
        leg.arrived = leg.state == 'arrived' and leg.goal_error_m <= c.goal_tolerance_m
        self._phase(f'repeat_{leg.name}', started)
        self.say(f'repeat {leg.name}: {leg.state}, goal error {leg.goal_error_m:.2f} m, '
                 f'{leg.images} images in {leg.wall_s:.0f} s')
        return leg

    # ------------------------------------------------------------------------------ run

    def run(self) -> dict[str, Any]:
        """Run every stage, write ``summary.json``, ``report.md`` and the PNGs.

        Every child process is stopped on the way out, whatever happens.

        :returns: the summary (also in ``<out>/summary.json``).
        :raises DemoError: if a node dies or a stage misses its deadline.
        """
        from ltmap_ros.ros.processes import ProcessGroup, package_prefix

        c = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.say(f'ltmap_ros from {package_prefix()}, ROS_DOMAIN_ID {c.domain_id}, '
                 f'logs in {self.log_dir}')
        summary: dict[str, Any] = {'config': asdict(c), 'out': str(self.out), 'success': False}
        self.summary = summary
        group = ProcessGroup(self.log_dir, self._env())
        observer: DemoObserver | None = None
        try:
            summary['bag'] = self.make_bag()
            observer = DemoObserver(c.domain_id)
            self._run_nodes(group, observer, summary)
        except (KeyboardInterrupt, _Interrupted):
            summary['error'] = 'interrupted (Ctrl-C or SIGTERM)'
            raise
        except BaseException as error:
            summary['error'] = f'{type(error).__name__}: {error}'
            raise
        finally:
            self.say('stopping the nodes')
            summary['exit_codes'] = group.stop_all(c.stop_timeout_s)
            if observer is not None:
                observer.close()
            summary['phases_s'] = dict(self.phases)
            summary['wall_s'] = round(time.monotonic() - self._t0, 1)
            write_json(self.out / 'summary.json', summary)
        started = time.monotonic()
        summary['plots'] = self.plots(self._trees, observer)
        self._phase('plots', started)
        summary['wall_s'] = round(time.monotonic() - self._t0, 1)
        summary['phases_s'] = dict(self.phases)
        summary['report'] = str(self.out / 'report.md')
        write_json(self.out / 'summary.json', summary)
        (self.out / 'report.md').write_text(format_report(summary))
        return summary

    def _run_nodes(self, group: Any, observer: DemoObserver, summary: dict[str, Any]) -> None:
        """Teach, prune, simulate and repeat both legs; fill ``summary`` as stages end."""
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        bag = summary['bag']
        summary['teach'] = self.teach(group, observer, bag)
        prune, full_tree, tree = self.prune(Path(summary['teach']['map']))
        summary['prune'] = prune
        self._taught = bag_odometry(Path(bag['path']))
        self._trees = (full_tree, tree)
        leaves = tree.leaves()
        positions = [leaf.position for leaf in leaves]
        if len(leaves) < 2 or positions[0] is None or positions[-1] is None:
            raise DemoError('the map has fewer than two viewframes with positions')
        first_xy = np.asarray(positions[0][:2], dtype=np.float64)
        last_xy = np.asarray(positions[-1][:2], dtype=np.float64)
        camera_yaml = Path(bag['camera_yaml']).resolve()
        started = time.monotonic()
        sim_state = observer.watch('/simulate/state')
        observer.track_odometry()
        simulate = group.start('simulate', ros_args(config_file('simulate.yaml'), {
            'seed': c.seed, 'route_kind': 'random', 'route_length_m': float(c.length_m),
            'camera_yaml': str(camera_yaml), 'start': 'route_start',
            'rate': float(c.rate_hz), 'stamped_cmd_vel': True,
            'image_reliability': 'best_effort'}))
        self._wait('the simulate node to start', lambda: sim_state.last is not None,
                   c.startup_timeout_s, [simulate])
        self._phase('simulate_start', started)
        self.say(f'simulate: world seed {c.seed} running at {c.rate_hz:g} Hz')
        last = len(leaves) - 1
        map_path = Path(prune['path'])
        forward = LegResult('forward', 'forward', 0, last)
        summary['forward'] = asdict(forward)
        self.repeat_leg(group, observer, forward, map_path, last_xy, camera_yaml)
        forward.mean_path_deviation_m = path_deviation(observer.odom.path('forward'),
                                                       self._taught)
        summary['forward'] = asdict(forward)
        # home from where the forward leg ended: its last target viewframe
        home = LegResult('home', 'reverse', forward.final_target if forward.final_target >= 0
                         else last, 0)
        self.repeat_leg(group, observer, home, map_path, first_xy, camera_yaml)
        home.mean_path_deviation_m = path_deviation(observer.odom.path('home'), self._taught)
        summary['home'] = asdict(home)
        summary['simulate'] = _node_state_summary(sim_state.last, (
            'frame', 'time_s', 'commands', 'bad_commands', 'errors'))
        summary['success'] = bool(forward.arrived and home.arrived)

    def plots(self, trees: tuple[Any, Any], observer: DemoObserver) -> list[str]:
        """Draw the paths, the tree and the memory by level; return the PNG paths.

        :param trees: the whole taught tree and the repeated (pruned) one.
        :param observer: the observer that recorded ``/odom``.
        """
        from ltmap_ros.viz.demo_plots import save_demo_figure, save_demo_tree

        full_tree, tree = trees
        prune, taught = self.summary['prune'], self._taught

        boards = world_board_positions(self.config.seed, self.config.length_m)
        paths = {'forward': observer.odom.path('forward'), 'home': observer.odom.path('home')}
        overview = save_demo_figure(
            self.out / 'demo.png', taught=taught, repeated=paths,
            full_viewframes=leaf_positions(full_tree), viewframes=leaf_positions(tree),
            levels=prune['levels'], prune_level=int(prune['level']), boards=boards,
            title=f'ltmap demo: seed {self.config.seed}, {self.config.length_m:g} m route',
            repeated_map=prune if prune.get('budget_cut') else None)
        tree_png = save_demo_tree(full_tree, self.out / 'tree.png', int(prune['level']))
        return [str(overview), str(tree_png)]


def leaf_positions(tree: Any) -> np.ndarray:
    """Return the (V, 2) taught positions [m] of a map's viewframes (NaN where unknown)."""
    rows = [leaf.position[:2] if leaf.position is not None else (math.nan, math.nan)
            for leaf in tree.leaves()]
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def world_board_positions(seed: int, length_m: float) -> np.ndarray:
    """Return the (B, 2) board centres [m] of the demo's synthetic world (for the picture)."""
    from ltmap_ros.sim.route import RouteConfig
    from ltmap_ros.sim.world import World

    world = World.from_seed(seed, route_config=RouteConfig(kind='random', length_m=length_m))
    return np.array([board.center[:2] for board in world.boards],
                    dtype=np.float64).reshape(-1, 2)


def _json_ready(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return _json_ready(value.item())
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented strict JSON (NaN becomes null)."""
    Path(path).write_text(json.dumps(_json_ready(data), indent=2, allow_nan=False) + '\n')


def format_summary(summary: Mapping[str, Any]) -> str:
    """Return the lines ``ltmap demo`` prints at the end."""
    teach, prune = summary['teach'], summary['prune']
    full = prune['full']
    lines = [
        '',
        '== ltmap demo summary ==',
        f'bag:      {summary["bag"]["frames"]} images, {summary["bag"]["route_length_m"]:.1f} m '
        f'route, {summary["bag"]["duration_s"]:.1f} s',
        f'teach:    {teach["images_received"]}/{teach["images_sent"]} images received by the '
        f'teach node -> {full["viewframes"]} viewframes, {full["entries"]} entries, depth '
        f'{full["depth"]}, {full["nbytes"]} bytes',
        'map by level (k: viewframes / entries / bytes kept when pruned at level k):',
    ]
    for row in prune['levels']:
        lines.append(f'  {row["level"]:3d}: {row["viewframes"]:4d} / {row["entries"]:7d} / '
                     f'{row["bytes"]:9d}  ({100 * row["entries_fraction"]:5.1f} % of entries)')
    what = prune.get('what') or (f'level {prune["level"]}' if prune['level'] else
                                 'the whole map')
    lines.append(f'repeated: {what}: {prune["viewframes"]} viewframes, {prune["entries"]} '
                 f'entries ({100 * prune["entries_fraction"]:.1f} %), {prune["bytes"]} bytes')
    for name in ('forward', 'home'):
        leg = summary[name]
        error = leg['goal_error_m']
        error_text = f'{error:.2f} m' if isinstance(error, float) and math.isfinite(error) \
            else 'n/a'
        lines.append(
            f'{name + ":":9s} {leg["state"]}{" (deadline)" if leg["timed_out"] else ""}, goal '
            f'error {error_text}, {leg["images"]} images, {leg["wall_s"]:.0f} s, mean path '
            f'deviation {_fmt(leg["mean_path_deviation_m"])} m -> '
            f'{"OK" if leg["arrived"] else "FAILED"}')
    phases = ', '.join(f'{k} {v:.0f} s' for k, v in summary.get('phases_s', {}).items())
    lines.append(f'time:     {summary.get("wall_s", 0):.0f} s ({phases})')
    lines.append(f'result:   {"SUCCESS" if summary["success"] else "FAILURE"}')
    return '\n'.join(lines)


def _fmt(value: Any) -> str:
    return f'{value:.2f}' if isinstance(value, float) and math.isfinite(value) else 'n/a'


def format_report(summary: Mapping[str, Any]) -> str:
    """Return ``report.md``: the summary, the tables and the pictures."""
    prune, c = summary['prune'], summary['config']
    lines = [
        '# ltmap demo report', '',
        f'Seed {c["seed"]}, {c["length_m"]:g} m random route, catadioptric camera scaled '
        f'x{c["camera_scale"]:g}, {c["rate_hz"]:g} Hz; ROS_DOMAIN_ID {c["domain_id"]}.',
        'Every stage ran through the installed nodes (`replay` -> `teach`; `simulate` + '
        '`repeat`); logs in `logs/`.', '',
        f'**Result: {"success" if summary["success"] else "failure"}** '
        f'(wall time {summary.get("wall_s", 0):.0f} s).', '',
        '![taught and repeated paths, memory by level](demo.png)', '',
        '## Map size by level', '',
        '| level k | viewframes | entries | bytes | share of entries |',
        '| ---: | ---: | ---: | ---: | ---: |',
    ]
    for row in prune['levels']:
        mark = ' **(repeated)**' if row['level'] == (prune['level'] or prune['full']['depth']) \
            and not prune.get('budget_cut') else ''
        lines.append(f'| {row["level"]}{mark} | {row["viewframes"]} | {row["entries"]} | '
                     f'{row["bytes"]} | {100 * row["entries_fraction"]:.1f} % |')
    lines += ['', f'Repeated: {prune.get("what") or "the whole map"}: {prune["viewframes"]} '
              f'viewframes, {prune["entries"]} entries '
              f'({100 * prune["entries_fraction"]:.1f} % of the taught map), '
              f'{prune["bytes"]} bytes.']
    lines += ['', '## Repeat', '',
              '| leg | direction | viewframes | state | goal error [m] | mean deviation [m] | '
              'images | wall [s] |',
              '| --- | --- | --- | --- | ---: | ---: | ---: | ---: |']
    for name in ('forward', 'home'):
        leg = summary[name]
        lines.append(f'| {name} | {leg["direction"]} | {leg["start"]} -> {leg["goal"]} | '
                     f'{leg["state"]}{" (deadline)" if leg["timed_out"] else ""} | '
                     f'{_fmt(leg["goal_error_m"])} | {_fmt(leg["mean_path_deviation_m"])} | '
                     f'{leg["images"]} | {leg["wall_s"]:.0f} |')
    lines += ['', f'Goal tolerance {c["goal_tolerance_m"]:g} m (`/odom` against the goal '
              "viewframe's taught position).", '', '## The tree', '', '![the tree](tree.png)',
              '', '## Timing', '', '| stage | wall [s] |', '| --- | ---: |']
    lines += [f'| {k} | {v:.1f} |' for k, v in summary.get('phases_s', {}).items()]
    lines += ['', '```', format_summary(summary).strip(), '```', '']
    return '\n'.join(lines)


class _Interrupted(BaseException):
    """SIGTERM turned into an exception, so the demo's cleanup runs."""


def run_demo(config: DemoConfig, out_dir: Path,
             log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run :class:`Demo` with SIGTERM handled like Ctrl-C (the children are stopped).

    :param config: the settings.
    :param out_dir: the output folder.
    :param log: progress sink (default: stdout).
    :returns: the summary.
    :raises DemoError: see :meth:`Demo.run`.
    :raises KeyboardInterrupt: on Ctrl-C or SIGTERM, after the cleanup.
    """
    def on_term(signum: int, frame: Any) -> None:
        raise _Interrupted()

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_term)
    try:
        return Demo(config, out_dir, log).run()
    except _Interrupted:
        raise KeyboardInterrupt from None
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


__all__ = ['Demo', 'DemoConfig', 'DemoObserver', 'LegResult', 'OdomTrack', 'StateWatch',
           'bag_odometry', 'choose_prune_level', 'format_report', 'format_summary',
           'level_table', 'path_deviation', 'run_demo', 'write_json']
