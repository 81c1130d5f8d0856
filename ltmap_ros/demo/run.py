"""The end-to-end demo through the ROS nodes: the orchestration.

Make a bag of a synthetic route, replay it into ``teach``, prune the map and cut it to a budget,
then ``simulate`` + ``repeat`` drive the route forwards and home again. The level run teaches the
same bag again with the overlay ``config/demo_pruned.yaml`` (the tree options that make a level
cut keep the route) and repeats that map cut by the overlay's ``prune_level``, forwards and home.

The nodes run as the installed executables (what ``ros2 run ltmap_ros <exe>`` starts), each a
child process with its log in ``<out>/logs``; an in-process observer node with its own rclpy
Context (:mod:`ltmap_ros.demo.observe`) watches their ``~/state`` topics and ``/odom``; the
measures and the report are in :mod:`ltmap_ros.demo.report`. Used by ``ltmap demo``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
import math
import os
from pathlib import Path
import signal
import threading
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ltmap_ros.core.errors import DemoError
from ltmap_ros.demo.config import DemoConfig, IMAGE_TOPIC, ODOM_TOPIC, TERMINAL_REPEAT_STATES
from ltmap_ros.demo.observe import DemoObserver
from ltmap_ros.demo.report import (bag_odometry, choose_prune_level, format_report,
                                   leaf_positions, level_table, path_distances,
                                   world_board_positions, write_json)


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
    :param lateral_rms_m: root mean square distance of the path to the taught path [m].
    :param lateral_max_m: largest distance of the path to the taught path [m].
    :param final_target: the target viewframe when the leg ended.
    :param timed_out: the leg hit its deadline.
    :param final_xy: the last ``/odom`` position of the leg [m].
    :param map_viewframes: viewframes of the map the repeat node follows, as its ``~/state``
        says (after its own pruning); -1 if it said nothing.
    :param map_entries: entries of that map, likewise.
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
    lateral_rms_m: float = math.nan
    lateral_max_m: float = math.nan
    final_target: int = -1
    timed_out: bool = False
    final_xy: list[float] = field(default_factory=list)
    map_viewframes: int = -1
    map_entries: int = -1

    def measure_path(self, path: np.ndarray, taught: np.ndarray) -> None:
        """Set the path deviation measures from the leg's driven and the taught positions.

        :param path: (N, 2) positions driven in the leg [m].
        :param taught: (M, 2) densely sampled taught positions [m] (the bag's odometry).
        """
        distances = path_distances(path, taught)
        if distances.size:
            self.mean_path_deviation_m = float(distances.mean())
            self.lateral_rms_m = float(np.sqrt(np.mean(distances ** 2)))
            self.lateral_max_m = float(distances.max())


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
        self._level_trees: tuple[Any, Any] = (None, None)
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
        from ltmap_ros.param_files import default_camera_yaml
        from ltmap_ros.synth.bag import SyntheticBagConfig, write_synthetic_bag

        c = self.config
        started = time.monotonic()
        bag = self.out / 'bag'
        if bag.exists():
            raise DemoError(f'{bag} exists already: give the demo an empty --out folder')
        self.say(f'make-bag: seed {c.seed}, {c.length_m:g} m random route, camera x'
                 f'{c.camera_scale:g} at {c.rate_hz:g} Hz -> {bag}')
        summary = write_synthetic_bag(bag, SyntheticBagConfig(
            seed=c.seed, route_kind='random', length_m=c.length_m, rate_hz=c.rate_hz,
            speed_m_s=c.speed_m_s, camera_scale=c.camera_scale, world=c.world),
            default_camera_yaml())
        self._phase('make_bag', started)
        result = {'path': str(bag), 'frames': summary.frames, 'topics': dict(summary.counts),
                  'duration_s': round(summary.duration_s, 3),
                  'route_length_m': round(summary.route_length_m, 3),
                  'camera_yaml': str(bag / 'camera.yaml')}
        self.say(f'make-bag: {summary.frames} images over {summary.distance_m:.1f} m, '
                 f'{summary.duration_s:.1f} s of bag')
        return result

    def teach(self, group: Any, observer: DemoObserver, bag: Mapping[str, Any],
              overlay: Path | None = None, label: str = '') -> dict[str, Any]:
        """Replay the bag into the ``teach`` node and save the map it builds.

        :param group: the process group.
        :param observer: the observer node.
        :param bag: what :meth:`make_bag` returned.
        :param overlay: a parameter file given after ``teach.yaml`` (its values win), or None.
        :param label: '' for the first teach (``route.ltmap``, logs ``teach``, ``replay``);
            else a suffix of the map, the logs and the phase (``levels``: ``route_levels``).
        """
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        started = time.monotonic()
        suffix = f'_{label}' if label else ''
        map_path = (self.out / f'route{suffix}.ltmap').resolve()
        teach_state = observer.watch('/teach/state')
        replay_state = observer.watch('/replay/state')
        teach_state.reset()      # a previous teach node of the same name latched its state
        replay_state.reset()
        files = [config_file('teach.yaml')] + ([overlay] if overlay is not None else [])
        teach = group.start('teach', ros_args(files, {
            'image_reliability': 'reliable', 'compass': 'odometry',
            'camera_yaml': str(Path(bag['camera_yaml']).resolve()),
            'map_path': str(map_path), 'prune_level': 0, 'max_entries': 0}),
            log_name=f'teach{suffix}')
        self._wait('the teach node to start', lambda: teach_state.last is not None,
                   c.startup_timeout_s, [teach])
        images = int(bag['topics'].get(IMAGE_TOPIC, bag['frames']))
        # teach subscribes the images and /odom: wait for both before playing
        replay = group.start('replay', ros_args(config_file('replay.yaml'), {
            'bag': str(Path(bag['path']).resolve()), 'rate': float(c.replay_rate),
            'topics': [IMAGE_TOPIC, ODOM_TOPIC], 'qos_reliability': 'reliable',
            'qos_depth': 0, 'wait_for_subscribers': 2, 'state_period': 0.5}),
            log_name=f'replay{suffix}')
        self.say(f'teach{suffix}: replaying {images} images at x{c.replay_rate:g} into teach '
                 f'(reliable QoS, nothing dropped)'
                 + (f', parameters teach.yaml + {overlay}' if overlay is not None else ''))

        def teach_done() -> bool:
            r, t = replay_state.last, teach_state.last
            return (r is not None and r.get('state') == 'finished' and t is not None
                    and int(t.get('images', 0)) >= images)

        def progress() -> str:
            r, t = replay_state.last or {}, teach_state.last or {}
            return (f'teach{suffix}: replay {r.get("state", "starting")} '
                    f'{r.get("topics", {}).get(IMAGE_TOPIC, 0)}/{images} images sent; teach '
                    f'received {t.get("images", 0)}, {t.get("viewframes", 0)} viewframes')

        timeout = (c.startup_timeout_s + float(bag['duration_s']) / c.replay_rate
                   + 2.0 * images)
        self._wait('teach to process every image of the bag', teach_done, timeout,
                   [teach, replay], progress)
        ok, message = observer.call_trigger('/teach/save_map', c.startup_timeout_s)
        if not ok:
            raise DemoError(f'/teach/save_map failed: {message}')
        self.say(f'teach{suffix}: ~/save_map: {message}')
        final = dict(teach_state.last or {})
        replay_final = dict(replay_state.last or {})
        group.stop(replay, c.stop_timeout_s)
        code = group.stop(teach, c.stop_timeout_s)
        if code != 0:
            raise DemoError(f'teach exited with code {code}; see {teach.log_path}')
        if not map_path.is_file():
            raise DemoError(f'teach saved no map at {map_path}; see {teach.log_path}')
        self._phase(f'teach{suffix}', started)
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

    def level_cut(self, map_path: Path, overlay: Path) -> tuple[dict[str, Any], Any, Any]:
        """Cut the level run's map as the repeat node will: ``repeat.yaml`` + the overlay.

        The repeat node loads the whole map and prunes it itself (``prune_level``, then
        ``max_entries`` by ``budget_strategy``: :func:`ltmap_ros.repeat.prepare_map`); the demo
        does the same here to know which viewframes survive (the picture, the goal positions).

        :param map_path: the map the level run's teach saved.
        :param overlay: the overlay parameter file (its ``repeat`` section).
        :returns: the summary of the cut, the whole tree, the cut tree.
        :raises ConfigError: if the files' repeat values are invalid.
        """
        from ltmap_ros.core.tree import LandmarkTree
        from ltmap_ros.params import from_mapping, read_parameter_file
        from ltmap_ros.repeat import prepare_map, RepeatParameters
        from ltmap_ros.ros.processes import config_file

        started = time.monotonic()
        values = {**read_parameter_file(config_file('repeat.yaml'), 'repeat'),
                  **read_parameter_file(overlay, 'repeat')}
        params = from_mapping(RepeatParameters, values)
        tree = LandmarkTree.load(map_path)
        full = tree.stats()
        cut = prepare_map(tree.copy(), params.prune_level, params.max_entries,
                          params.budget_strategy, params.prune_max_gap_m,
                          params.prune_min_landmarks)
        stats = cut.stats()
        teach_values = read_parameter_file(overlay, 'teach')
        self._phase('level_cut', started)
        applies = stats.entries < full.entries
        what = (f'prune_level {params.prune_level} (budget_strategy {params.budget_strategy}'
                + (f', max_entries {params.max_entries}' if params.max_entries else '') + ')')
        if not applies:
            what += f': the map is {full.depth} levels deep, the cut keeps all of it'
        self.say(f'level cut: {full.viewframes} viewframes, {full.entries} entries, depth '
                 f'{full.depth}; {what}: {stats.viewframes} viewframes, {stats.entries} '
                 f'entries ({100 * stats.entries / max(1, full.entries):.1f} %), '
                 f'{stats.nbytes} bytes')
        result = {'params_file': str(overlay), 'teach_options': teach_values,
                  'prune_level': params.prune_level, 'max_entries': params.max_entries,
                  'budget_strategy': params.budget_strategy, 'what': what,
                  'cut_applies': applies, 'path': str(map_path),
                  'viewframes': stats.viewframes, 'entries': stats.entries,
                  'depth': stats.depth, 'bytes': stats.nbytes,
                  'entries_fraction': stats.entries / full.entries if full.entries else 1.0,
                  'full': full.to_dict(), 'levels': level_table(tree)}
        return result, tree, cut

    def repeat_leg(self, group: Any, observer: DemoObserver, leg: LegResult, map_path: Path,
                   goal_xy: np.ndarray, camera_yaml: Path,
                   overlay: Path | None = None) -> LegResult:
        """Run one ``repeat`` node until it says arrived or lost, or the deadline.

        :param overlay: a parameter file given after ``repeat.yaml`` that decides how the node
            cuts the map it loads; None: the node follows ``map_path`` whole (``prune_level``
            and ``max_entries`` 0).
        """
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        started = time.monotonic()
        watch = observer.watch('/repeat/state')
        watch.reset()
        files = [config_file('repeat.yaml')] + ([overlay] if overlay is not None else [])
        cut = {} if overlay is not None else {'prune_level': 0, 'max_entries': 0}
        repeat = group.start('repeat', ros_args(files, {
            'map_path': str(map_path), 'direction': leg.direction, 'start': leg.start,
            'goal': leg.goal, 'camera_yaml': str(camera_yaml),
            'max_linear_speed': float(c.repeat_speed_m_s), 'image_reliability': 'best_effort',
            'stamped_cmd_vel': True, 'autostart': True, **cut}),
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
        leg.map_viewframes = int(state.get('viewframes', -1))
        leg.map_entries = int(state.get('entries', -1))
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
        """Teach, prune, simulate and repeat the legs; fill ``summary`` as stages end."""
        from ltmap_ros.ros.processes import config_file, ros_args

        c = self.config
        bag = summary['bag']
        summary['teach'] = self.teach(group, observer, bag)
        overlay = None
        if c.level_run:
            overlay = Path(c.level_params).resolve() if c.level_params else \
                config_file('demo_pruned.yaml')
            if not overlay.is_file():
                raise DemoError(f"the level run's parameter file {overlay} is missing")
            # before simulate starts: it publishes the images and /odom the teach node hears
            level_teach = self.teach(group, observer, bag, overlay, 'levels')
        prune, full_tree, tree = self.prune(Path(summary['teach']['map']))
        summary['prune'] = prune
        self._taught = bag_odometry(Path(bag['path']))
        self._trees = (full_tree, tree)
        first_xy, last_xy, last = _ends(tree)
        if overlay is not None:
            level, level_full, level_tree = self.level_cut(Path(level_teach['map']), overlay)
            level['teach'] = level_teach
            summary['level'] = level
            self._level_trees = (level_full, level_tree)
        camera_yaml = Path(bag['camera_yaml']).resolve()
        started = time.monotonic()
        sim_state = observer.watch('/simulate/state')
        observer.track_odometry()
        simulate = group.start('simulate', ros_args(config_file('simulate.yaml'), {
            'seed': c.seed, 'route_kind': 'random', 'route_length_m': float(c.length_m),
            'world': c.world,
            'camera_yaml': str(camera_yaml), 'start': 'route_start',
            'rate': float(c.rate_hz), 'stamped_cmd_vel': True,
            'image_reliability': 'best_effort'}))
        self._wait('the simulate node to start', lambda: sim_state.last is not None,
                   c.startup_timeout_s, [simulate])
        self._phase('simulate_start', started)
        self.say(f'simulate: world seed {c.seed} running at {c.rate_hz:g} Hz')
        forward, home = self._both_ways(group, observer, summary, '', Path(prune['path']),
                                        (first_xy, last_xy, last), camera_yaml)
        legs = [forward, home]
        if overlay is not None:
            # the level-cut map, from home again: the repeat node cuts it itself
            legs += self._both_ways(group, observer, summary['level'], 'level_',
                                    Path(summary['level']['path']), _ends(self._level_trees[1]),
                                    camera_yaml, overlay)
        summary['simulate'] = _node_state_summary(sim_state.last, (
            'frame', 'time_s', 'commands', 'bad_commands', 'errors'))
        summary['failed_legs'] = [leg.name for leg in legs if not leg.arrived]
        summary['success'] = not summary['failed_legs']

    def _both_ways(self, group: Any, observer: DemoObserver, record: dict[str, Any],
                   prefix: str, map_path: Path, ends: tuple[np.ndarray, np.ndarray, int],
                   camera_yaml: Path, overlay: Path | None = None) -> list[LegResult]:
        """Repeat a map forwards, then home from where that leg ended; fill ``record``.

        :param record: the dict the legs are written into (keys ``forward``, ``home``).
        :param prefix: the legs' name prefix ('' or ``level_``).
        :param ends: the first and last viewframe's positions [m] and the last index, in the
            map the repeat node follows.
        :returns: the two legs.
        """
        first_xy, last_xy, last = ends
        forward = LegResult(f'{prefix}forward', 'forward', 0, last)
        record['forward'] = asdict(forward)
        self.repeat_leg(group, observer, forward, map_path, last_xy, camera_yaml, overlay)
        forward.measure_path(observer.odom.path(forward.name), self._taught)
        record['forward'] = asdict(forward)
        # home from where the forward leg ended: its last target viewframe
        home = LegResult(f'{prefix}home', 'reverse', forward.final_target
                         if forward.final_target >= 0 else last, 0)
        self.repeat_leg(group, observer, home, map_path, first_xy, camera_yaml, overlay)
        home.measure_path(observer.odom.path(home.name), self._taught)
        record['home'] = asdict(home)
        return [forward, home]

    def plots(self, trees: tuple[Any, Any], observer: DemoObserver) -> list[str]:
        """Draw the paths, the tree and the memory by level; return the PNG paths.

        :param trees: the whole taught tree and the repeated (pruned) one.
        :param observer: the observer that recorded ``/odom``.
        """
        from ltmap_ros.viz.demo_plots import save_demo_figure, save_demo_tree

        full_tree, tree = trees
        prune, taught = self.summary['prune'], self._taught

        boards = world_board_positions(self.config.seed, self.config.length_m,
                                       self.config.world)
        paths = {'forward': observer.odom.path('forward'), 'home': observer.odom.path('home')}
        level_panel = None
        level = self.summary.get('level')
        level_full, level_tree = self._level_trees
        if level is not None and level_tree is not None:
            level_panel = {
                'repeated': {'forward': observer.odom.path('level_forward'),
                             'home': observer.odom.path('level_home')},
                'full_viewframes': leaf_positions(level_full),
                'viewframes': leaf_positions(level_tree), 'levels': level['levels'],
                'prune_level': int(level['prune_level']) if level['cut_applies'] else 0,
                'title': f'level run ({Path(level["params_file"]).name}): prune_level '
                         f'{level["prune_level"]} keeps {level["viewframes"]} of '
                         f'{level["full"]["viewframes"]} viewframes, '
                         f'{100 * level["entries_fraction"]:.0f} % of the entries'}
        overview = save_demo_figure(
            self.out / 'demo.png', taught=taught, repeated=paths,
            full_viewframes=leaf_positions(full_tree), viewframes=leaf_positions(tree),
            levels=prune['levels'], prune_level=int(prune['level']), boards=boards,
            title=f'ltmap demo: seed {self.config.seed}, {self.config.length_m:g} m route',
            repeated_map=prune if prune.get('budget_cut') else None, level_panel=level_panel,
            paths_title=_paths_title(prune) if level_panel is not None else '')
        pictures = [str(overview),
                    str(save_demo_tree(full_tree, self.out / 'tree.png', int(prune['level'])))]
        if level_panel is not None:
            pictures.append(str(save_demo_tree(level_full, self.out / 'tree_levels.png',
                                               level_panel['prune_level'])))
        return pictures


def _paths_title(prune: Mapping[str, Any]) -> str:
    """Return the title of the first paths panel: which map those legs repeated."""
    how = []
    if prune['level']:
        how.append(f'level {prune["level"]}')
    if prune.get('budget_cut'):
        how.append('mixed budget')
    return (f'{" + ".join(how) or "whole map"}: {prune["viewframes"]} of '
            f'{prune["full"]["viewframes"]} viewframes, '
            f'{100 * prune["entries_fraction"]:.0f} % of the entries')


def _ends(tree: Any) -> tuple[np.ndarray, np.ndarray, int]:
    """Return the first and last viewframe's taught positions [m] and the last index.

    :raises DemoError: if the map has fewer than two viewframes or their ends no position.
    """
    positions = [leaf.position for leaf in tree.leaves()]
    if len(positions) < 2 or positions[0] is None or positions[-1] is None:
        raise DemoError('the map has fewer than two viewframes with positions')
    return (np.asarray(positions[0][:2], dtype=np.float64),
            np.asarray(positions[-1][:2], dtype=np.float64), len(positions) - 1)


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
