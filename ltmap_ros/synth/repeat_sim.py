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
BUSY_POLICIES = ('drop', 'latest')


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

    def first_recovered(self, tolerance: float = RECOVERY_TOLERANCE_M) -> float | None:
        """Return the distance driven until the lateral error is first within ``tolerance``.

        Unlike :meth:`recovered_after` the error may leave the band again later: this is how
        long the start correction took, the later excursions aside.

        :param tolerance: lateral error that counts as back on the path [m].
        :returns: the distance driven [m] to the first position within ``tolerance`` (0 when
            the start is); None when no position is.
        """
        inside = np.flatnonzero(self.errors <= tolerance)
        return float(self.travelled[int(inside[0])]) if inside.size else None


@dataclass(frozen=True)
class RepeatSimConfig:
    """How a closed-loop repeat run is simulated and judged.

    :param rate: camera rate [Hz] = control rate of the simulation, > 0.
    :param time_factor: the give-up limit (``--give-up-factor``, alias ``--time-factor``): the
        run stops after ``time_factor`` times the time the route takes at the controller's
        speed limit (plus ``min_time``), > 0. It does not make the run real time.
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
    :param real_time: charge each processed frame's controller cost as latency in the
        simulated clock (see :meth:`RepeatSimulation._run_real_time`); False: every image is
        answered at the instant it is taken.
    :param cpu_slowdown: real time: multiply the measured cost by this (emulates a slower
        CPU), > 0.
    :param busy_policy: real time: an image arriving while the controller is busy is
        ``'drop'`` -ped, or kept as the ``'latest'`` waiting image (an older waiting one is
        dropped) and processed as soon as the controller is free.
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
    real_time: bool = False
    cpu_slowdown: float = 1.0
    busy_policy: str = 'drop'

    def __post_init__(self) -> None:
        if self.busy_policy not in BUSY_POLICIES:
            raise ConfigError(f'busy_policy is {self.busy_policy!r}; allowed: '
                              f'{"|".join(BUSY_POLICIES)}')
        for name in ('rate', 'time_factor', 'success_radius', 'cpu_slowdown'):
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
    :param real_time: the run charged the controller's cost in the simulated clock.
    :param frames_dropped: camera frames the controller never processed (real time: they
        arrived while it was busy).
    :param latencies_s: (A,) simulated-clock latency from each answered image's stamp to the
        moment its command took effect [s] (zeros without ``real_time``).
    :param cpu_costs_s: (P,) measured process CPU time of each processed frame's controller
        work (extraction + compass + navigator + command) [s], before ``cpu_slowdown``.
    :param cpu_slowdown: the factor the real-time run multiplied the measured costs by.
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
    real_time: bool = False
    frames_dropped: int = 0
    latencies_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    cpu_costs_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    cpu_slowdown: float = 1.0

    def summary(self) -> dict[str, Any]:
        """Return the JSON summary of ``ltmap repeat-sim --json``.

        With ``lateral`` known it adds ``lateral_rms_m``, ``lateral_max_m``, ``lateral_p95_m``,
        ``recovered_after_m`` (see :meth:`LateralError.recovered_after`; null if the robot
        never stays within 0.15 m of the path) and ``first_recovered_m`` (its first return
        into that band, :meth:`LateralError.first_recovered`); always ``localised_frames`` and
        ``localise_error_m`` (null unless the robot localised itself); and ``real_time``,
        ``frames_dropped``, ``answered_fraction`` (answered images / camera frames),
        ``latency_p50_ms`` / ``latency_p99_ms`` (simulated clock, image stamp to command; 0
        without real time; null when nothing was answered), ``controller_cpu_p50_ms`` /
        ``controller_cpu_p99_ms`` (measured CPU time per processed frame, before
        ``cpu_slowdown``) and ``cpu_slowdown``.
        """
        summary: dict[str, Any] = {
            'arrived': bool(self.arrived), 'goal_error_m': float(self.goal_error_m),
            'mean_path_deviation_m': float(self.mean_path_deviation_m),
            'frames': int(self.frames), 'lost_frames': int(self.lost_frames),
            'state': self.state, 'duration_s': float(self.duration_s),
            'localised_frames': self.localised_frames,
            'localise_error_m': None if self.localise_error_m is None
            else float(self.localise_error_m), 'kidnap': self.kidnap}
        summary.update(self.timing())
        if self.lateral is not None:
            summary.update({'lateral_rms_m': self.lateral.rms,
                            'lateral_max_m': self.lateral.peak,
                            'lateral_p95_m': self.lateral.p95,
                            'recovered_after_m': self.lateral.recovered_after(),
                            'first_recovered_m': self.lateral.first_recovered()})
        return summary

    def timing(self) -> dict[str, Any]:
        """Return the real-time keys of :meth:`summary`."""
        def percentile(values: np.ndarray, q: float) -> float | None:
            return float(1e3 * np.percentile(values, q)) if values.size else None

        return {'real_time': bool(self.real_time), 'frames_dropped': int(self.frames_dropped),
                'answered_fraction': float(self.latencies_s.size) / max(int(self.frames), 1),
                'latency_p50_ms': percentile(self.latencies_s, 50),
                'latency_p99_ms': percentile(self.latencies_s, 99),
                'controller_cpu_p50_ms': percentile(self.cpu_costs_s, 50),
                'controller_cpu_p99_ms': percentile(self.cpu_costs_s, 99),
                'cpu_slowdown': float(self.cpu_slowdown)}


@dataclass
class _Run:
    """What :meth:`RepeatSimulation.run` accumulates (plain mutable state)."""

    positions: list[np.ndarray]
    targets: list[int] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    frame: int = 0
    lost: int = 0
    dropped: int = 0
    state: str = 'idle'
    duration_s: float = 0.0
    travelled: float = 0.0
    finished: bool = False
    localised_frames: int | None = None
    localise_error: float | None = None
    kidnap: dict[str, Any] | None = None
    relocalised_before: int | None = None


@dataclass
class _Clock:
    """The simulated clock of a real-time run.

    :param time: simulated time the robot has been driven to [s].
    :param command: the command acting on the robot.
    :param busy_until: the controller is busy until then [s].
    :param pending: ``(command, started, stamp, final)`` of the image being processed: its
        command takes effect at ``busy_until``.
    :param answered: when the image whose command acts started processing [s].
    :param waiting: ``(frame, stamp)`` of the image waiting for the controller (``latest``).
    :param poses: robot pose at each arrived, not yet processed frame.
    """

    time: float
    command: Any
    busy_until: float = 0.0
    pending: tuple[Any, float, float, bool] | None = None
    answered: float | None = None
    waiting: tuple[int, float] | None = None
    poses: dict[int, Any] = field(default_factory=dict)


def _zero_command() -> Any:
    from ltmap_ros.repeat import VelocityCommand

    return VelocityCommand.zero()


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
    :param cost: real time: ``cost(measured) -> seconds`` charged for a frame whose
        controller work took ``measured`` seconds of process CPU time (None: ``measured *
        config.cpu_slowdown``); tests inject a fixed cost.
    """

    def __init__(self, render: Callable[[Any], np.ndarray], controller: Any, robot: Any,
                 route: Any, goal_xy: np.ndarray, config: RepeatSimConfig | None = None,
                 viewframes_xy: np.ndarray | None = None,
                 cost: Callable[[float], float] | None = None) -> None:
        self.cost = cost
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

        Without ``config.real_time`` every frame is answered at once: the command computed
        from the image of frame ``k`` drives the robot for the whole period after it. With it,
        see :meth:`_run_real_time`.

        :param progress: ``progress(frame, max_frames, step)`` after each processed frame.
        """
        run = _Run(positions=[np.array(self.robot.pose.position, dtype=np.float64)])
        self.controller.start()
        if self.config.real_time:
            self._run_real_time(run, progress)
        else:
            self._run_at_once(run, progress)
        path = np.array(run.positions)
        goal_error = float(np.linalg.norm(path[-1, :2] - self.goal_xy))
        lateral = LateralError.of(self.route, path[:, :2])
        deviation = float(np.mean(lateral.errors))
        arrived = run.state == 'arrived' and goal_error <= self.config.success_radius
        return RepeatSimResult(arrived=arrived, state=run.state, goal_error_m=goal_error,
                               mean_path_deviation_m=deviation, frames=run.frame,
                               lost_frames=run.lost, path=path,
                               targets=np.array(run.targets, dtype=np.int64),
                               duration_s=run.duration_s, lateral=lateral,
                               localised_frames=run.localised_frames,
                               localise_error_m=run.localise_error, kidnap=run.kidnap,
                               real_time=self.config.real_time,
                               frames_dropped=run.dropped,
                               latencies_s=np.array(run.latencies, dtype=np.float64),
                               cpu_costs_s=np.array(run.costs, dtype=np.float64),
                               cpu_slowdown=self.config.cpu_slowdown)

    def _run_at_once(self, run: _Run, progress: Callable[[int, int, Any], None] | None
                     ) -> None:
        """Every frame answered at once, its command held for one period (the default)."""
        dt = 1.0 / self.config.rate
        limit = self.max_frames()
        for frame in range(1, limit + 1):
            run.frame = frame
            now = frame * dt
            self._maybe_kidnap(run, frame)
            _, command, _ = self._process(run, frame, now, limit, progress)
            run.latencies.append(0.0)
            run.duration_s = frame * dt
            if run.state in ('arrived', 'lost'):
                break
            self._drive(command, dt)
            run.positions.append(np.array(self.robot.pose.position, dtype=np.float64))
            run.travelled += float(np.linalg.norm(run.positions[-1][:2] -
                                                  run.positions[-2][:2]))

    def _run_real_time(self, run: _Run, progress: Callable[[int, int, Any], None] | None
                       ) -> None:
        """Charge each processed frame's controller cost as latency in the simulated clock.

        Frame ``k`` arrives at ``k / rate`` (the robot has then driven ``k - 1`` periods, as
        without ``real_time``). If the controller is idle it starts at once; its cost ``c``
        (``cost(measured)``, by default the process CPU time of extraction + compass +
        navigator + command times ``cpu_slowdown``) makes the command take effect at
        ``k / rate + c``; until then the previous command keeps acting (the node's timer waits
        for the image callback). A frame that arrives while the controller is busy is dropped
        (``busy_policy='drop'``), or waits, replacing an older waiting one, and is processed
        the moment the controller is free (``'latest'``). While idle, the command drops to
        zero once the image it answered started processing more than ``image_timeout`` ago
        (the node's stale-input rule). Arrival or lost ends the run when that frame's answer
        takes effect.
        """
        dt = 1.0 / self.config.rate
        limit = self.max_frames()
        timeout = float(getattr(self.controller.config, 'image_timeout', math.inf))
        clock = _Clock(time=dt, command=self.controller.command_at(0.0))
        for frame in range(1, limit + 2):
            now = frame * dt
            if frame > 1:
                self._advance(run, clock, now, timeout, limit, progress)
                if run.finished:
                    break
                run.positions.append(np.array(self.robot.pose.position, dtype=np.float64))
                run.travelled += float(np.linalg.norm(run.positions[-1][:2] -
                                                      run.positions[-2][:2]))
            if frame > limit:
                break
            run.frame = frame
            run.duration_s = now
            self._maybe_kidnap(run, frame)
            clock.poses[frame] = self.robot.pose
            if now < clock.busy_until - 1e-12:
                if self.config.busy_policy == 'latest' and clock.waiting is not None:
                    clock.poses.pop(clock.waiting[0], None)
                    run.dropped += 1
                if self.config.busy_policy == 'latest':
                    clock.waiting = (frame, now)
                else:
                    clock.poses.pop(frame, None)
                    run.dropped += 1
                continue
            self._start(run, clock, frame, now, limit, progress)
        if clock.waiting is not None:
            run.dropped += 1

    def _start(self, run: _Run, clock: _Clock, frame: int, stamp: float, limit: int,
               progress: Callable[[int, int, Any], None] | None) -> None:
        """Start processing the image of ``frame`` (taken at ``stamp``) now (``clock.time``)."""
        now = clock.time
        pose = clock.poses.pop(frame)
        step, command, measured = self._process(run, frame, now, limit, progress, pose)
        cost = measured * self.config.cpu_slowdown if self.cost is None else \
            float(self.cost(measured))
        if not (math.isfinite(cost) and cost >= 0.0):
            raise ConfigError(f'the cost of frame {frame} is {cost}; allowed: a time >= 0 s')
        clock.busy_until = now + cost
        clock.pending = (command, now, stamp, run.state in ('arrived', 'lost'))

    def _advance(self, run: _Run, clock: _Clock, until: float, timeout: float, limit: int,
                 progress: Callable[[int, int, Any], None] | None) -> None:
        """Drive the robot from ``clock.time`` to ``until`` [s], handling answers on the way."""
        dt = 1.0 / self.config.rate
        while True:
            if clock.pending is not None and clock.busy_until <= clock.time + 1e-12:
                command, started, stamp, final = clock.pending
                clock.pending = None
                clock.command, clock.answered = command, started
                run.latencies.append(clock.time - stamp)
                if final:
                    run.finished = True
                    if clock.time > run.frame * dt + 1e-12:
                        run.positions.append(np.array(self.robot.pose.position,
                                                      dtype=np.float64))
                    run.duration_s = clock.time
                    return
                if clock.waiting is not None:
                    frame, waited = clock.waiting
                    clock.waiting = None
                    self._start(run, clock, frame, waited, limit, progress)
                continue
            if clock.pending is None and clock.answered is not None and \
                    not clock.command.is_zero and \
                    clock.time >= clock.answered + timeout - 1e-12:
                clock.command = _zero_command()
                continue
            if clock.time >= until - 1e-12:
                return
            at = until
            if clock.pending is not None:
                at = min(at, clock.busy_until)
            elif clock.answered is not None and not clock.command.is_zero:
                at = min(at, clock.answered + timeout)
            span = at - clock.time
            # a whole period is driven as exactly 1 / rate (k * dt - (k - 1) * dt is not), so
            # that a run at zero cost drives the path of a run without real time bit for bit
            self._drive(clock.command, dt if abs(span - dt) < 1e-12 else span)
            clock.time = at

    def _process(self, run: _Run, frame: int, now: float, limit: int,
                 progress: Callable[[int, int, Any], None] | None, pose: Any = None
                 ) -> tuple[Any, Any, float]:
        """Hand the image of ``frame`` at ``pose`` to the controller at time ``now`` [s].

        :returns: ``(step, command, measured)``: the controller's step, the command that
            answers the image, and the process CPU time of both calls [s].
        """
        pose = self.robot.pose if pose is None else pose
        yaw = float(pose.yaw) + self.config.odom_yaw_offset
        image = self.render(pose)
        started = time.process_time()
        step = self.controller.add_image(image, now, math.atan2(math.sin(yaw), math.cos(yaw)))
        command = self.controller.command_at(now)
        measured = time.process_time() - started
        run.costs.append(measured)
        run.state = step.state
        localised = getattr(self.controller, 'localised', None)
        told = getattr(self.controller, 'start_index', None) is not None
        if run.localised_frames is None and localised is not None and not told and \
                run.kidnap is None:
            run.localised_frames = frame
            if self.viewframes_xy is not None and 0 <= localised < len(self.viewframes_xy):
                run.localise_error = float(np.linalg.norm(
                    self.viewframes_xy[localised] - np.asarray(pose.position[:2])))
        run.targets.append(step.target)
        min_matches = getattr(self.controller.navigator_config, 'min_matches', 1)
        if run.state == 'lost' or step.matches < min_matches:
            run.lost += 1
        if run.kidnap is not None:
            self._judge_kidnap(run.kidnap, frame, step, pose, run.relocalised_before)
        if progress is not None:
            progress(frame, limit, step)
        if run.kidnap is not None and run.kidnap['relocalised_frames'] is None and \
                run.state not in ('arrived', 'lost') and \
                not command.is_zero and self.viewframes_xy is not None \
                and 0 <= step.target < len(self.viewframes_xy) and np.linalg.norm(
                    self.viewframes_xy[step.target] - np.asarray(pose.position[:2])) > 3.0:
            run.kidnap['blind_frames'] += 1
        return step, command, measured

    def _drive(self, command: Any, dt: float) -> None:
        """Integrate ``command`` for ``dt`` [s]."""
        from ltmap_ros.synth.kinematics import Twist

        self.robot.step(Twist(tuple(command.linear), tuple(command.angular)), dt)

    def _maybe_kidnap(self, run: _Run, frame: int) -> None:
        """Teleport the robot once it has driven ``kidnap_at`` (at most once)."""
        if run.kidnap is None and self.config.kidnap_at is not None and \
                run.travelled >= self.config.kidnap_at:
            self._teleport()
            run.kidnap = {'frame': frame, 'at_m': run.travelled, 'said_lost_frames': None,
                          'relocalised_frames': None, 'relocalise_error_m': None,
                          'blind_frames': 0}
            run.relocalised_before = getattr(self.controller, 'localised_count', None)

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


_MAP_RANGES: dict[tuple[str, int, int, int, float, str], dict[str, Any]] = {}


def _map_ranges(map_path: Path, full: Any, world: Any, route_kind: str) -> dict[str, Any]:
    """Return :func:`~ltmap_ros.synth.entry_ranges.depth_range_report` of the map file's tree.

    Computed once per map file and world in a process (a batch repeats each map several
    times). The camera height is the synthetic bags' (the teach run's camera).
    """
    from ltmap_ros.synth.bag import SyntheticBagConfig
    from ltmap_ros.synth.entry_ranges import depth_range_report

    stat = Path(map_path).stat()
    key = (str(Path(map_path).resolve()), stat.st_mtime_ns, stat.st_size, world.seed,
           float(world.route.length), f'{route_kind}/{world.config.kind}')
    report = _MAP_RANGES.get(key)
    if report is None:
        report = depth_range_report(full, world, SyntheticBagConfig().camera_height_m)
        _MAP_RANGES.clear()
        _MAP_RANGES[key] = report
    return dict(report)


def simulate(map_path: Path, seed: int, reverse: bool = False, params_file: Path | None = None,
             overrides: dict[str, Any] | None = None, prune_level: int | None = None,
             entries_fraction: float | None = None, camera: str | None = None,
             length_m: float = 100.0, route_kind: str = 'random', rate: float = 5.0,
             start_offset: float = 0.0, start_yaw: float = 0.0, time_factor: float = 3.0,
             out_png: Path | None = None, progress: bool = False,
             localise: bool = False, start_at: float | None = None,
             odom_yaw_offset: float = 0.0, kidnap_at: float | None = None,
             kidnap_by: float = 10.0, real_time: bool = False, cpu_slowdown: float = 1.0,
             busy_policy: str = 'drop', world_kind: str = 'street') -> dict[str, Any]:
    """Run one closed-loop repeat of a map in the world of ``seed``; return the JSON summary.

    The summary holds ``arrived``, ``goal_error_m``, ``mean_path_deviation_m``, ``frames``,
    ``lost_frames`` (see :class:`RepeatSimResult`), the map's
    size (``viewframes``, ``entries``, ``entries_fraction`` of the loaded map), and
    ``landmark_range_m``: the true range distribution of the whole taught map's landmarks
    (every viewframe's, cast from its taught position into the world:
    :func:`ltmap_ros.synth.ranges.range_summary`; it assumes the map was taught with the
    bag's odometry or IMU compass, whose frame is the world's), and, under
    ``map_ranges``, where the map file's whole tree stores far and near landmarks and what each
    prune level keeps (:func:`~ltmap_ros.synth.entry_ranges.depth_range_report`, with the
    world's ground truth).

    :param localise: let the navigator localise the robot; otherwise (and unless the
        parameters name a ``start``) it is told it starts at the route's first viewframe (the
        last with ``reverse``), where the simulation puts it.
    :param start_at: start at this fraction of the route instead, in [0, 1]; the robot
        localises (``localise`` is implied).
    :param odom_yaw_offset: turn the repeat run's odometry frame by this against the teach
        run's [rad] (see :class:`RepeatSimConfig`).
    :param kidnap_at: teleport the robot once it has driven this far [m] ...
    :param kidnap_by: ... this far along the route [m] (see :class:`RepeatSimConfig`).
    :param real_time: charge the controller's measured cost (process CPU time) as latency
        in the simulated clock; ``cpu_slowdown`` and ``busy_policy`` as in
        :class:`RepeatSimConfig`.
    :param world_kind: world kind given to make-bag (``'street'``, ``'indoor'``).
    """
    import dataclasses

    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.map_report import repeated_map_report
    from ltmap_ros.param_files import default_params_file
    from ltmap_ros.params import load_parameters
    from ltmap_ros.repeat import controller_from_parameters, REPEAT_NODE_NAME, RepeatParameters
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits, Holonomic3D
    from ltmap_ros.synth.ranges import map_landmark_ranges, range_summary
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World, world_config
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
    world = World.from_seed(seed, world_config(world_kind),
                            RouteConfig(kind=route_kind, length_m=length_m))
    params = dataclasses.replace(params,
                                 camera_yaml=str(params.resolve_camera_yaml(map_path.parent)))
    camera_model = load_camera(params.camera_yaml)
    renderer = Renderer(world, camera_model, RenderOptions(seed=seed))
    controller = controller_from_parameters(params, tree)
    sim_config = RepeatSimConfig(rate=rate, time_factor=time_factor, start_offset=start_offset,
                                 start_yaw_offset=start_yaw, start_at=start_at,
                                 odom_yaw_offset=odom_yaw_offset, kidnap_at=kidnap_at,
                                 kidnap_by=kidnap_by, real_time=real_time,
                                 cpu_slowdown=cpu_slowdown, busy_policy=busy_policy)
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
    summary.update({'seed': seed, 'world': world_kind, 'reverse': reverse, 'start_at': start_at,
                    'localisations': int(controller.localised_count),
                    'heading_corrections': int(controller.heading_corrections),
                    'jumps': int(controller.jumps),
                    'steady_frames': int(controller.steady_frames),
                    'compass_offset_deg': math.degrees(controller.compass.offset),
                    'odom_yaw_offset_deg': math.degrees(odom_yaw_offset),
                    'start_offset_m': start_offset, 'start_yaw_deg': math.degrees(start_yaw),
                    'viewframes': int(stats.viewframes),
                    'entries': int(stats.entries),
                    'entries_fraction': float(stats.entries) / max(full_entries, 1),
                    'depth': int(stats.depth), 'budget_strategy': params.budget_strategy,
                    'wall_time_s': time.perf_counter() - started})
    summary.update(repeated_map_report(tree, full, params.prune_level))
    summary['landmark_range_m'] = range_summary(*map_landmark_ranges(
        full, world, RenderOptions().camera_offset_m[2]))
    summary['map_ranges'] = _map_ranges(map_path, full, world, route_kind)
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
