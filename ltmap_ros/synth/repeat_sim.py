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
    """

    rate: float = 10.0
    time_factor: float = 3.0
    min_time: float = 30.0
    start_offset: float = 0.0
    start_yaw_offset: float = 0.0
    success_radius: float = 0.5

    def __post_init__(self) -> None:
        for name in ('rate', 'time_factor', 'success_radius'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'{name} is {value}; allowed: a finite number > 0')
        if not (math.isfinite(self.min_time) and self.min_time >= 0.0):
            raise ConfigError(f'min_time is {self.min_time}; allowed: a finite number >= 0')
        for name in ('start_offset', 'start_yaw_offset'):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f'{name} must be finite, got {getattr(self, name)}')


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

    def summary(self) -> dict[str, Any]:
        """Return the JSON summary of ``ltmap repeat-sim --json``."""
        return {'arrived': bool(self.arrived), 'goal_error_m': float(self.goal_error_m),
                'mean_path_deviation_m': float(self.mean_path_deviation_m),
                'frames': int(self.frames), 'lost_frames': int(self.lost_frames),
                'state': self.state, 'duration_s': float(self.duration_s)}


class RepeatSimulation:
    """Drives a robot with a :class:`~ltmap_ros.repeat.RepeatController` in a rendered world.

    :param render: ``render(pose) -> (H, W) uint8`` image at a kinematics ``Pose``.
    :param controller: the repeat controller (started by :meth:`run`).
    :param robot: kinematics with ``.pose`` and ``.step(command, dt)``
        (``DifferentialDrive`` or ``Holonomic3D`` of :mod:`ltmap_ros.synth.kinematics`).
    :param route: the taught route (:class:`ltmap_ros.synth.route.Route`), for the deviation.
    :param goal_xy: (2,) the taught goal [m].
    :param config: rate, time limit and success radius.
    """

    def __init__(self, render: Callable[[Any], np.ndarray], controller: Any, robot: Any,
                 route: Any, goal_xy: np.ndarray, config: RepeatSimConfig | None = None) -> None:
        self.render = render
        self.controller = controller
        self.robot = robot
        self.route = route
        self.goal_xy = np.asarray(goal_xy, dtype=np.float64).reshape(2)
        self.config = config or RepeatSimConfig()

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
        for frame in range(1, limit + 1):
            now = frame * dt
            pose = self.robot.pose
            step = self.controller.add_image(self.render(pose), now, float(pose.yaw))
            state = step.state
            targets.append(step.target)
            if state == 'lost' or step.matches < min_matches:
                lost += 1
            if progress is not None:
                progress(frame, limit, step)
            if state in ('arrived', 'lost'):
                break
            command = self.controller.command_at(now)
            self.robot.step(Twist(tuple(command.linear), tuple(command.angular)), dt)
            positions.append(np.array(self.robot.pose.position, dtype=np.float64))
        path = np.array(positions)
        goal_error = float(np.linalg.norm(path[-1, :2] - self.goal_xy))
        deviation = float(np.mean(self.route.distance_to(path[:, :2])))
        arrived = state == 'arrived' and goal_error <= self.config.success_radius
        return RepeatSimResult(arrived=arrived, state=state, goal_error_m=goal_error,
                               mean_path_deviation_m=deviation, frames=frame, lost_frames=lost,
                               path=path, targets=np.array(targets, dtype=np.int64),
                               duration_s=frame * dt)


def start_pose(route: Any, reverse: bool, config: RepeatSimConfig) -> Any:
    """Return the robot's start pose, shifted by the configured offsets.

    The route's start (or end, with ``reverse``), looking along the route as it was driven.

    Reverse starts where the teach run ended, facing the way it drove: the robot has to turn
    round to go home. The same rule as the ``simulate`` node's (:func:`closed_loop.start_pose`).
    """
    from ltmap_ros.synth.closed_loop import start_pose as closed_loop_start_pose

    return closed_loop_start_pose(route, 'route_end' if reverse else 'route_start',
                                  lateral_offset_m=config.start_offset,
                                  yaw_offset=config.start_yaw_offset)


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

    figure, axes = plt.subplots(figsize=(8, 8))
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
    axes.plot(path[:, 0], path[:, 1], '-', color='tab:red', lw=1.2, label='repeated path')
    axes.plot(path[0, 0], path[0, 1], '^', color='tab:red', ms=9, label='repeat start')
    axes.plot(path[-1, 0], path[-1, 1], 'x', color='tab:red', ms=10, mew=2, label='repeat end')
    verdict = 'arrived' if result.arrived else f'not arrived ({result.state})'
    axes.set_title(f'{title}\n{verdict}: goal error {result.goal_error_m:.2f} m, mean '
                   f'deviation {result.mean_path_deviation_m:.2f} m, {result.frames} frames',
                   fontsize=10)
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
             localise: bool = False) -> dict[str, Any]:
    """Run one closed-loop repeat of a map in the world of ``seed``; return the JSON summary.

    The summary holds ``arrived``, ``goal_error_m``, ``mean_path_deviation_m``, ``frames``,
    ``lost_frames`` (see :class:`RepeatSimResult`) and the map's
    size (``viewframes``, ``entries``, ``entries_fraction`` of the loaded map).

    :param localise: let the navigator localise the robot; otherwise (and unless the
        parameters name a ``start``) it is told it starts at the route's first viewframe (the
        last with ``reverse``), where the simulation puts it.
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
    if not localise and params.start < 0:
        params = dataclasses.replace(params, start=len(tree) - 1 if reverse else 0)
    world = World.from_seed(seed, route_config=RouteConfig(kind=route_kind, length_m=length_m))
    params = dataclasses.replace(params,
                                 camera_yaml=str(params.resolve_camera_yaml(map_path.parent)))
    camera_model = load_camera(params.camera_yaml)
    renderer = Renderer(world, camera_model, RenderOptions(seed=seed))
    controller = controller_from_parameters(params, tree)
    sim_config = RepeatSimConfig(rate=rate, time_factor=time_factor, start_offset=start_offset,
                                 start_yaw_offset=start_yaw)
    limits = DriveLimits(max_linear_speed=params.max_linear_speed,
                         max_angular_speed=params.max_angular_speed)
    pose = start_pose(world.route, reverse, sim_config)
    robot = Holonomic3D(pose, limits) if params.drive == 'holonomic' \
        else DifferentialDrive(pose, limits)
    goal = world.route.xy_at(0.0 if reverse else world.route.length)
    simulation = RepeatSimulation(lambda p: renderer.render(p).image, controller, robot,
                                  world.route, goal, sim_config)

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
    summary.update({'seed': seed, 'reverse': reverse, 'viewframes': int(stats.viewframes),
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
