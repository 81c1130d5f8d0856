"""Closed-loop repeat in the synthetic world: renderer -> RepeatController -> kinematics.

:class:`RepeatSimulation` is a plain class: ``ltmap repeat-sim``, the demo and the ROS
``simulate`` node's tests can all drive a taught map with it. Each frame the world is rendered
at the robot's pose into the camera, the image goes to the
:class:`~ltmap_ros.repeat.RepeatController` (with the robot's true yaw as the odometry/IMU
compass, if the controller uses one), and the command it returns is integrated by the robot's
kinematics for one camera period. :func:`simulate` is one run of ``ltmap repeat-sim``: a
taught map, repeated in the world of a seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable

import numpy as np

from ltmap_ros.core.errors import ConfigError

RECOVERY_TOLERANCE_M = 0.15


@dataclass(frozen=True, eq=False)
class LateralError:
    """How far a driven path lies from the taught path.

    The taught path is the polyline of the teach run's poses (the route: the synthetic teach
    run drives exactly along it); each driven position's lateral error is its distance to that
    polyline.

    :param errors: (K,) lateral error of each driven position [m].
    :param travelled: (K,) distance driven up to each position [m] (0 at the start).
    """

    errors: np.ndarray
    travelled: np.ndarray

    @classmethod
    def of(cls, route: Any, path_xy: np.ndarray) -> LateralError:
        """Return the lateral error of a driven path against a taught route.

        :param route: the taught route (anything with ``distance_to((K, 2)) -> (K,)``).
        :param path_xy: (K, 2) driven positions [m], in driving order.
        """
        xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        return cls(np.asarray(route.distance_to(xy), dtype=np.float64),
                   np.concatenate([[0.0], np.cumsum(steps)]))

    @property
    def rms(self) -> float:
        """Root mean square lateral error [m] (nan for an empty path)."""
        return float(np.sqrt(np.mean(self.errors ** 2))) if self.errors.size else math.nan

    @property
    def peak(self) -> float:
        """Largest lateral error [m] (nan for an empty path)."""
        return float(np.max(self.errors)) if self.errors.size else math.nan

    @property
    def p95(self) -> float:
        """95th percentile of the lateral error [m] (nan for an empty path)."""
        return float(np.percentile(self.errors, 95)) if self.errors.size else math.nan

    def recovered_after(self, tolerance: float = RECOVERY_TOLERANCE_M) -> float | None:
        """Return the distance driven until the lateral error stays within ``tolerance``.

        :param tolerance: lateral error that counts as back on the path [m].
        :returns: the distance driven [m] to the first position from which every later
            position is within ``tolerance`` (0 when the whole path is); None when the last
            position is not (the robot never got back for good).
        """
        outside = np.flatnonzero(self.errors > tolerance)
        if outside.size == 0:
            return 0.0
        last = int(outside[-1])
        if last + 1 >= self.errors.size:
            return None
        return float(self.travelled[last + 1])


@dataclass(frozen=True)
class RepeatSimConfig:
    """How a closed-loop repeat run is simulated and judged.

    :param rate: camera rate [Hz] = control rate of the simulation, > 0.
    :param time_factor: the run stops after ``time_factor`` times the time the route takes
        at the controller's speed limit (plus ``min_time``), > 0.
    :param min_time: extra time allowed for localising and the final approach [s], >= 0.
    :param start_offset: lateral offset of the start from the route [m] (positive: left).
    :param start_yaw_offset: heading offset of the start from the route direction [rad].
    :param success_radius: a run succeeds when it arrives within this of the goal [m], > 0.
    :param start_at: start at this fraction of the route's length, in [0, 1] (None: at its
        start, or its end in reverse); the robot is not told where it is (it localises).
    :param odom_yaw_offset: the repeat run's odometry frame is turned by this against the
        teach run's [rad]: the yaw handed to the controller is the true yaw plus this.
    :param kidnap_at: teleport the robot once it has driven this far [m] (None: never).
    :param kidnap_by: ... this far along the route in the direction of travel [m] (negative:
        back), keeping its heading relative to the route; its odometry jumps with it.
    """

    rate: float = 10.0
    time_factor: float = 3.0
    min_time: float = 30.0
    start_offset: float = 0.0
    start_yaw_offset: float = 0.0
    success_radius: float = 0.5
    start_at: float | None = None
    odom_yaw_offset: float = 0.0
    kidnap_at: float | None = None
    kidnap_by: float = 10.0

    def __post_init__(self) -> None:
        for name in ('rate', 'time_factor', 'success_radius'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'{name} is {value}; allowed: a finite number > 0')
        if not (math.isfinite(self.min_time) and self.min_time >= 0.0):
            raise ConfigError(f'min_time is {self.min_time}; allowed: a finite number >= 0')
        if self.kidnap_at is not None and not (math.isfinite(self.kidnap_at) and
                                               self.kidnap_at >= 0.0):
            raise ConfigError(f'kidnap_at is {self.kidnap_at}; allowed: a distance >= 0 m')
        for name in ('start_offset', 'start_yaw_offset', 'odom_yaw_offset', 'kidnap_by'):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f'{name} must be finite, got {getattr(self, name)}')
        if self.start_at is not None and not 0.0 <= self.start_at <= 1.0:
            raise ConfigError(f'start_at is {self.start_at}; allowed [0, 1] (a fraction of the '
                              'route)')


@dataclass(frozen=True, eq=False)
class RepeatSimResult:
    """The outcome of one closed-loop run.

    :param arrived: the controller said ``arrived`` and the robot is within the success
        radius of the goal.
    :param state: the controller's last state.
    :param goal_error_m: distance of the final position from the taught goal [m].
    :param mean_path_deviation_m: mean distance of the driven positions from the taught
        route [m].
    :param frames: frames simulated.
    :param lost_frames: frames with nothing to home on (too few matches, or lost).
    :param path: (frames + 1, 3) driven positions [m] (start first).
    :param targets: (frames,) target viewframe index of each frame.
    :param duration_s: simulated time [s].
    :param lateral: the lateral error of the driven path against the taught route (None: not
        known, e.g. a result made without the route).
    :param localised_frames: frames until the robot first knew where it was (the first
        'following' frame, counted from 1); None if it was told its start, or never localised.
    :param localise_error_m: distance from the robot to the viewframe it localised at, at
        that frame [m] (None as above, or when the map holds no viewframe positions).
    :param kidnap: what happened after the kidnap (None: no kidnap): ``frame`` (the first
        frame at the new place), ``said_lost_frames`` (frames until the controller said it did
        not know where it was: state localising or lost; None if never),
        ``relocalised_frames`` (frames until it localised again; None if never),
        ``relocalise_error_m``, ``blind_frames`` (frames after the kidnap, before it
        relocalised, with a non-zero command while its target lay more than 3 m away: driving
        on a wrong belief; after the relocalisation the target is its own again, and on a
        pruned map viewframes can be 3-4 m apart).
    """

    arrived: bool
    state: str
    goal_error_m: float
    mean_path_deviation_m: float
    frames: int
    lost_frames: int
    path: np.ndarray = field(repr=False)
    targets: np.ndarray = field(repr=False)
    duration_s: float = 0.0
    lateral: LateralError | None = field(default=None, repr=False)
    localised_frames: int | None = None
    localise_error_m: float | None = None
    kidnap: dict[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        """Return the JSON summary of ``ltmap repeat-sim --json``.

        With ``lateral`` known it adds ``lateral_rms_m``, ``lateral_max_m``, ``lateral_p95_m``
        and ``recovered_after_m`` (see :meth:`LateralError.recovered_after`; null if the robot
        never stays within 0.15 m of the path); always ``localised_frames`` and
        ``localise_error_m`` (null unless the robot localised itself).
        """
        summary: dict[str, Any] = {
            'arrived': bool(self.arrived), 'goal_error_m': float(self.goal_error_m),
            'mean_path_deviation_m': float(self.mean_path_deviation_m),
            'frames': int(self.frames), 'lost_frames': int(self.lost_frames),
            'state': self.state, 'duration_s': float(self.duration_s),
            'localised_frames': self.localised_frames,
            'localise_error_m': None if self.localise_error_m is None
            else float(self.localise_error_m), 'kidnap': self.kidnap}
        if self.lateral is not None:
            summary.update({'lateral_rms_m': self.lateral.rms,
                            'lateral_max_m': self.lateral.peak,
                            'lateral_p95_m': self.lateral.p95,
                            'recovered_after_m': self.lateral.recovered_after()})
        return summary


class RepeatSimulation:
    """Drives a robot with a :class:`~ltmap_ros.repeat.RepeatController` in a rendered world.

    :param render: ``render(pose) -> (H, W) uint8`` image at a kinematics ``Pose``.
    :param controller: the repeat controller (started by :meth:`run`).
    :param robot: kinematics with ``.pose`` and ``.step(command, dt)``
        (``DifferentialDrive`` or ``Holonomic3D`` of :mod:`ltmap_ros.synth.kinematics`).
    :param route: the taught route (:class:`ltmap_ros.synth.route.Route`), for the deviation.
    :param goal_xy: (2,) the taught goal [m].
    :param config: rate, time limit and success radius.
    :param viewframes_xy: (V, 2) taught positions of the map's viewframes [m], to judge a
        localisation (None: not judged).
    """

    def __init__(self, render: Callable[[Any], np.ndarray], controller: Any, robot: Any,
                 route: Any, goal_xy: np.ndarray, config: RepeatSimConfig | None = None,
                 viewframes_xy: np.ndarray | None = None) -> None:
        self.render = render
        self.controller = controller
        self.robot = robot
        self.route = route
        self.goal_xy = np.asarray(goal_xy, dtype=np.float64).reshape(2)
        self.config = config or RepeatSimConfig()
        self.viewframes_xy = None if viewframes_xy is None else \
            np.asarray(viewframes_xy, dtype=np.float64).reshape(-1, 2)

    def max_frames(self) -> int:
        """Return the frame limit.

        That is the route's time at full speed, times the factor, plus the extra time.
        """
        speed = self.controller.config.max_linear_speed
        seconds = self.config.time_factor * self.route.length / speed + self.config.min_time
        return max(1, int(math.ceil(seconds * self.config.rate)))

    def run(self, progress: Callable[[int, int, Any], None] | None = None) -> RepeatSimResult:
        """Run until the controller arrives, is lost, or the time is up.

        :param progress: ``progress(frame, max_frames, step)`` after each frame.
        """
        from ltmap_ros.synth.kinematics import Twist

        dt = 1.0 / self.config.rate
        limit = self.max_frames()
        min_matches = getattr(self.controller.navigator_config, 'min_matches', 1)
        self.controller.start()
        positions = [np.array(self.robot.pose.position, dtype=np.float64)]
        targets = []
        lost = 0
        state = 'idle'
        frame = 0
        localised_frames: int | None = None
        localise_error: float | None = None
        travelled = 0.0
        kidnap: dict[str, Any] | None = None
        relocalised_before: int | None = None
        for frame in range(1, limit + 1):
            now = frame * dt
            if kidnap is None and self.config.kidnap_at is not None and \
                    travelled >= self.config.kidnap_at:
                self._teleport()
                kidnap = {'frame': frame, 'at_m': travelled, 'said_lost_frames': None,
                          'relocalised_frames': None, 'relocalise_error_m': None,
                          'blind_frames': 0}
                relocalised_before = getattr(self.controller, 'localised_count', None)
            pose = self.robot.pose
            yaw = float(pose.yaw) + self.config.odom_yaw_offset
            step = self.controller.add_image(self.render(pose), now,
                                             math.atan2(math.sin(yaw), math.cos(yaw)))
            state = step.state
            localised = getattr(self.controller, 'localised', None)
            told = getattr(self.controller, 'start_index', None) is not None
            if localised_frames is None and localised is not None and not told and \
                    kidnap is None:
                localised_frames = frame
                if self.viewframes_xy is not None and 0 <= localised < len(self.viewframes_xy):
                    localise_error = float(np.linalg.norm(
                        self.viewframes_xy[localised] - np.asarray(pose.position[:2])))
            targets.append(step.target)
            if state == 'lost' or step.matches < min_matches:
                lost += 1
            if kidnap is not None:
                self._judge_kidnap(kidnap, frame, step, pose, relocalised_before)
            if progress is not None:
                progress(frame, limit, step)
            if state in ('arrived', 'lost'):
                break
            command = self.controller.command_at(now)
            if kidnap is not None and kidnap['relocalised_frames'] is None and \
                    not command.is_zero and self.viewframes_xy is not None \
                    and 0 <= step.target < len(self.viewframes_xy) and np.linalg.norm(
                        self.viewframes_xy[step.target] - np.asarray(pose.position[:2])) > 3.0:
                kidnap['blind_frames'] += 1
            self.robot.step(Twist(tuple(command.linear), tuple(command.angular)), dt)
            moved = np.array(self.robot.pose.position, dtype=np.float64)
            travelled += float(np.linalg.norm(moved[:2] - positions[-1][:2]))
            positions.append(moved)
        path = np.array(positions)
        goal_error = float(np.linalg.norm(path[-1, :2] - self.goal_xy))
        lateral = LateralError.of(self.route, path[:, :2])
        deviation = float(np.mean(lateral.errors))
        arrived = state == 'arrived' and goal_error <= self.config.success_radius
        return RepeatSimResult(arrived=arrived, state=state, goal_error_m=goal_error,
                               mean_path_deviation_m=deviation, frames=frame, lost_frames=lost,
                               path=path, targets=np.array(targets, dtype=np.int64),
                               duration_s=frame * dt, lateral=lateral,
                               localised_frames=localised_frames,
                               localise_error_m=localise_error, kidnap=kidnap)

    def _teleport(self) -> None:
        """Move the robot ``kidnap_by`` along the route, keeping its heading to the route."""
        from ltmap_ros.synth.kinematics import Pose

        pose = self.robot.pose
        s, _ = self.route.project(np.asarray(pose.position[:2]))
        reverse = bool(getattr(self.controller, 'reverse', False))
        target = float(np.clip(s[0] + (-1.0 if reverse else 1.0) * self.config.kidnap_by, 0.0,
                               self.route.length))
        relative = float(pose.yaw) - float(self.route.heading_at(float(s[0])))
        xy = self.route.xy_at(target)
        yaw = float(self.route.heading_at(target)) + relative
        self.robot.pose = Pose.planar(float(xy[0]), float(xy[1]),
                                      math.atan2(math.sin(yaw), math.cos(yaw)))

    def _judge_kidnap(self, kidnap: dict[str, Any], frame: int, step: Any, pose: Any,
                      count_before: int | None) -> None:
        """Record when the controller noticed the kidnap and when it relocalised."""
        after = frame - kidnap['frame'] + 1
        if kidnap['said_lost_frames'] is None and step.state in ('localising', 'lost'):
            kidnap['said_lost_frames'] = after
        count = getattr(self.controller, 'localised_count', None)
        if kidnap['relocalised_frames'] is None and count is not None and \
                count_before is not None and count > count_before:
            kidnap['relocalised_frames'] = after
            localised = self.controller.localised
            if self.viewframes_xy is not None and localised is not None:
                kidnap['relocalise_error_m'] = float(np.linalg.norm(
                    self.viewframes_xy[localised] - np.asarray(pose.position[:2])))


def start_pose(route: Any, reverse: bool, config: RepeatSimConfig) -> Any:
    """Return the robot's start pose, shifted by the configured offsets.

    The route's start (or end, with ``reverse``), looking along the route as it was driven.

    Reverse starts where the teach run ended, facing the way it drove: the robot has to turn
    round to go home. The same rule as the ``simulate`` node's (:func:`closed_loop.start_pose`).
    With ``start_at``, the point at that fraction of the route, looking along it as driven
    (in reverse too: the robot turns round to go home).
    """
    from ltmap_ros.synth.closed_loop import start_pose as closed_loop_start_pose
    from ltmap_ros.synth.kinematics import Pose

    if config.start_at is None:
        return closed_loop_start_pose(route, 'route_end' if reverse else 'route_start',
                                      lateral_offset_m=config.start_offset,
                                      yaw_offset=config.start_yaw_offset)
    s = config.start_at * route.length
    base = route.pose_at(s)
    heading = float(route.heading_at(s)) + config.start_yaw_offset
    left = np.array([-math.sin(base.yaw), math.cos(base.yaw)])
    xy = np.array([base.x, base.y]) + config.start_offset * left
    yaw = math.atan2(math.sin(heading), math.cos(heading))
    return Pose.planar(float(xy[0]), float(xy[1]), yaw)


def plot_run(route: Any, result: RepeatSimResult, path_png: Any, title: str = '',
             leaves_xy: np.ndarray | None = None, board_xy: np.ndarray | None = None) -> None:
    """Write a PNG of the taught route vs the repeated path.

    :param route: the taught route.
    :param result: the run.
    :param path_png: output file.
    :param leaves_xy: (V, 2) positions of the map's viewframes [m], drawn as dots.
    :param board_xy: (B, 2) landmark board centres [m], drawn faintly.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, (axes, profile) = plt.subplots(1, 2, figsize=(13, 7.5),
                                           gridspec_kw={'width_ratios': [1.1, 1.0]})
    shown = np.vstack([route.points, result.path[:, :2]])
    low, high = shown.min(axis=0) - 8.0, shown.max(axis=0) + 8.0
    if board_xy is not None and len(board_xy):
        inside = np.all((board_xy >= low) & (board_xy <= high), axis=1)
        board_xy = board_xy[inside]
    if board_xy is not None and len(board_xy):
        axes.scatter(board_xy[:, 0], board_xy[:, 1], s=6, c='0.75', marker='s',
                     label='landmark boards')
    axes.plot(route.points[:, 0], route.points[:, 1], '-', color='tab:blue', lw=2,
              label='taught route')
    if leaves_xy is not None and len(leaves_xy):
        axes.plot(leaves_xy[:, 0], leaves_xy[:, 1], 'o', color='tab:blue', ms=4, mfc='white',
                  label=f'viewframes ({len(leaves_xy)})')
    path = result.path
    lateral = result.lateral
    if lateral is None:
        lateral = LateralError.of(route, path[:, :2])
    if len(path) >= 2:
        from matplotlib.collections import LineCollection

        segments = np.stack([path[:-1, :2], path[1:, :2]], axis=1)
        colour_of = 0.5 * (lateral.errors[:-1] + lateral.errors[1:])
        driven = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1) <= 1.5   # no jumps
        segments, colour_of = segments[driven], colour_of[driven]
        top = max(0.5, float(np.max(colour_of)))
        lines = LineCollection(segments, cmap='plasma', norm=plt.Normalize(0.0, top),
                               linewidths=2.0, label='repeated path (lateral error)')
        lines.set_array(colour_of)
        axes.add_collection(lines)
        figure.colorbar(lines, ax=axes, shrink=0.7, pad=0.02,
                        label='lateral error to the taught path [m]')
    profile.plot(lateral.travelled, lateral.errors, '-', color='tab:purple', lw=1.0)
    profile.axhline(RECOVERY_TOLERANCE_M, color='0.5', ls='--', lw=0.8,
                    label=f'{RECOVERY_TOLERANCE_M:.2f} m')
    profile.set_xlabel('distance driven [m]')
    profile.set_ylabel('lateral error to the taught path [m]')
    profile.set_ylim(0.0, max(0.3, 1.1 * float(np.max(lateral.errors)) if lateral.errors.size
                              else 0.3))
    profile.grid(True, alpha=0.3)
    profile.legend(loc='upper right', fontsize=8)
    axes.plot(path[0, 0], path[0, 1], '^', color='tab:red', ms=9, label='repeat start')
    axes.plot(path[-1, 0], path[-1, 1], 'x', color='tab:red', ms=10, mew=2, label='repeat end')
    verdict = 'arrived' if result.arrived else f'not arrived ({result.state})'
    figure.suptitle(f'{title}\n{verdict}: goal error {result.goal_error_m:.2f} m, lateral '
                    f'error RMS {lateral.rms:.2f} m, max {lateral.peak:.2f} m, p95 '
                    f'{lateral.p95:.2f} m, {result.frames} frames', fontsize=10)
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[1], high[1])
    axes.set_aspect('equal', adjustable='box')
    axes.grid(True, alpha=0.3)
    axes.legend(loc='best', fontsize=8)
    figure.tight_layout()
    figure.savefig(path_png, dpi=110)
    plt.close(figure)


def simulate(map_path: Path, seed: int, reverse: bool = False, params_file: Path | None = None,
             overrides: dict[str, Any] | None = None, prune_level: int | None = None,
             entries_fraction: float | None = None, camera: str | None = None,
             length_m: float = 100.0, route_kind: str = 'random', rate: float = 5.0,
             start_offset: float = 0.0, start_yaw: float = 0.0, time_factor: float = 3.0,
             out_png: Path | None = None, progress: bool = False,
             localise: bool = False, start_at: float | None = None,
             odom_yaw_offset: float = 0.0, kidnap_at: float | None = None,
             kidnap_by: float = 10.0) -> dict[str, Any]:
    """Run one closed-loop repeat of a map in the world of ``seed``; return the JSON summary.

    The summary holds ``arrived``, ``goal_error_m``, ``mean_path_deviation_m``, ``frames``,
    ``lost_frames`` (see :class:`RepeatSimResult`) and the map's
    size (``viewframes``, ``entries``, ``entries_fraction`` of the loaded map).

    :param localise: let the navigator localise the robot; otherwise (and unless the
        parameters name a ``start``) it is told it starts at the route's first viewframe (the
        last with ``reverse``), where the simulation puts it.
    :param start_at: start at this fraction of the route instead, in [0, 1]; the robot
        localises (``localise`` is implied).
    :param odom_yaw_offset: turn the repeat run's odometry frame by this against the teach
        run's [rad] (see :class:`RepeatSimConfig`).
    :param kidnap_at: teleport the robot once it has driven this far [m] ...
    :param kidnap_by: ... this far along the route [m] (see :class:`RepeatSimConfig`).
    """
    import dataclasses

    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.map_report import repeated_map_report
    from ltmap_ros.param_files import default_params_file
    from ltmap_ros.params import load_parameters
    from ltmap_ros.repeat import controller_from_parameters, REPEAT_NODE_NAME, RepeatParameters
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits, Holonomic3D
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World
    from ltmap_ros.vision.camera import load_camera

    values = dict(overrides or {})
    if camera is not None:
        values['camera_yaml'] = str(camera)
    if prune_level is not None:
        values['prune_level'] = prune_level
    values['direction'] = 'reverse' if reverse else 'forward'
    params = load_parameters(RepeatParameters, params_file or default_params_file('repeat.yaml'),
                             REPEAT_NODE_NAME, values)
    full = LandmarkTree.load(map_path)
    full_entries = full.stats().entries
    tree = params.load_map(str(map_path))
    if entries_fraction is not None:
        if not 0.0 < entries_fraction <= 1.0:
            raise ConfigError(f'--entries-fraction is {entries_fraction}; allowed (0, 1]')
        tree.fit_budget(int(math.floor(entries_fraction * full_entries)),
                        strategy=params.budget_strategy)
    if start_at is not None:
        localise = True
    if not localise and params.start < 0:
        params = dataclasses.replace(params, start=len(tree) - 1 if reverse else 0)
    world = World.from_seed(seed, route_config=RouteConfig(kind=route_kind, length_m=length_m))
    params = dataclasses.replace(params,
                                 camera_yaml=str(params.resolve_camera_yaml(map_path.parent)))
    camera_model = load_camera(params.camera_yaml)
    renderer = Renderer(world, camera_model, RenderOptions(seed=seed))
    controller = controller_from_parameters(params, tree)
    sim_config = RepeatSimConfig(rate=rate, time_factor=time_factor, start_offset=start_offset,
                                 start_yaw_offset=start_yaw, start_at=start_at,
                                 odom_yaw_offset=odom_yaw_offset, kidnap_at=kidnap_at,
                                 kidnap_by=kidnap_by)
    limits = DriveLimits(max_linear_speed=params.max_linear_speed,
                         max_angular_speed=params.max_angular_speed)
    pose = start_pose(world.route, reverse, sim_config)
    robot = Holonomic3D(pose, limits) if params.drive == 'holonomic' \
        else DifferentialDrive(pose, limits)
    goal = world.route.xy_at(0.0 if reverse else world.route.length)
    positions = [leaf.position for leaf in tree.leaves()]
    viewframes_xy = None if any(p is None for p in positions) else \
        np.array([p[:2] for p in positions], dtype=np.float64).reshape(-1, 2)
    simulation = RepeatSimulation(lambda p: renderer.render(p).image, controller, robot,
                                  world.route, goal, sim_config, viewframes_xy)

    def report(frame: int, limit: int, step: Any) -> None:
        if frame % 10 == 0 or step.state in ('arrived', 'lost'):
            print(f'\rrepeat-sim: frame {frame}/{limit} {step.state:10s} target '
                  f'{step.target}/{step.goal}', end='', file=sys.stderr)

    started = time.perf_counter()
    result = simulation.run(report if progress else None)
    if progress:
        print('', file=sys.stderr)
    stats = tree.stats()
    summary = result.summary()
    summary.update({'seed': seed, 'reverse': reverse, 'start_at': start_at,
                    'localisations': int(controller.localised_count),
                    'heading_corrections': int(controller.heading_corrections),
                    'jumps': int(controller.jumps),
                    'compass_offset_deg': math.degrees(controller.compass.offset),
                    'odom_yaw_offset_deg': math.degrees(odom_yaw_offset),
                    'start_offset_m': start_offset, 'start_yaw_deg': math.degrees(start_yaw),
                    'viewframes': int(stats.viewframes),
                    'entries': int(stats.entries),
                    'entries_fraction': float(stats.entries) / max(full_entries, 1),
                    'depth': int(stats.depth), 'budget_strategy': params.budget_strategy,
                    'wall_time_s': time.perf_counter() - started})
    summary.update(repeated_map_report(tree, full, params.prune_level))
    if out_png is not None:
        Path(out_png).parent.mkdir(parents=True, exist_ok=True)
        leaves = np.array([leaf.position[:2] for leaf in tree.leaves()
                           if leaf.position is not None]).reshape(-1, 2)
        title = (f'seed {seed}, {"reverse" if reverse else "forward"}, '
                 f'{stats.viewframes} viewframes, {stats.entries} entries '
                 f'({100 * summary["entries_fraction"]:.0f} % of the map)')
        plot_run(world.route, result, out_png, title=title, leaves_xy=leaves,
                 board_xy=np.asarray(world.board_centers())[:, :2])
    return summary
