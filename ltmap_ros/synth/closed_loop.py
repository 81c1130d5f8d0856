"""A robot in the rendered synthetic world, driven by velocity commands from outside.

:class:`ClosedLoopSimulator` is the plain class behind the ROS ``simulate`` node: each
:meth:`~ClosedLoopSimulator.step` integrates the latest command for one camera period (zero
once the command is older than the timeout, in simulated time) and renders the camera image at
the new pose. It knows nothing of ROS; the node only turns its frames into messages.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits, Holonomic3D, Pose, Twist

DRIVES = ('differential', 'holonomic')
START_MODES = ('route_start', 'route_end', 'explicit')


@dataclass(frozen=True)
class ClosedLoopConfig:
    """How the simulated robot moves.

    :param rate: camera rate = simulation rate [Hz], > 0; one step lasts ``1 / rate`` [s].
    :param drive: ``'differential'`` (v, omega) or ``'holonomic'`` (3D twist).
    :param max_linear_speed: speed limit [m/s], > 0.
    :param max_angular_speed: turn-rate limit [rad/s], > 0.
    :param command_timeout: a command older than this (simulated time) is replaced by zero
        [s], > 0.
    :raises ConfigError: for a value out of its range.
    """

    rate: float = 10.0
    drive: str = 'differential'
    max_linear_speed: float = 1.0
    max_angular_speed: float = 1.5
    command_timeout: float = 0.5

    def __post_init__(self) -> None:
        for name in ('rate', 'max_linear_speed', 'max_angular_speed', 'command_timeout'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f'{name} is {value!r}; allowed: a finite number > 0')
        if self.drive not in DRIVES:
            raise ConfigError(f'drive is {self.drive!r}; allowed: {"|".join(DRIVES)}')

    @property
    def period(self) -> float:
        """Duration of one step [s]."""
        return 1.0 / self.rate

    def limits(self) -> DriveLimits:
        """Return the kinematic limits."""
        return DriveLimits(max_linear_speed=self.max_linear_speed,
                           max_angular_speed=self.max_angular_speed)


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One simulated camera frame.

    :param index: frame number (0: the start pose, before any motion).
    :param time_s: simulated time of the frame [s] (``index / rate``).
    :param pose: ``base_link`` in the world when the image was taken.
    :param twist: velocity applied during the step that led here (base frame).
    :param image: (H, W) uint8 camera image.
    :param stale: True if the step used a zero command because none was fresh.
    :param render: the renderer's full result (ground truth), or None.
    """

    index: int
    time_s: float
    pose: Pose
    twist: Twist
    image: np.ndarray
    stale: bool
    render: Any = None


def start_pose(route: Any, mode: str, lateral_offset_m: float = 0.0,
               yaw_offset: float = 0.0, explicit: tuple[float, float, float] = (0.0, 0.0, 0.0),
               z: float = 0.0) -> Pose:
    """Return a start pose at the route's start or end, or at an explicit ``(x, y, yaw)``.

    At the start or end, the pose looks along the route as driven.

    :param route: a :class:`ltmap_ros.synth.route.Route`.
    :param mode: ``'route_start'``, ``'route_end'`` or ``'explicit'``.
    :param lateral_offset_m: shift to the left of the route direction [m] (not for explicit).
    :param yaw_offset: added to the route direction [rad] (not for explicit).
    :param explicit: ``(x [m], y [m], yaw [rad])`` for ``'explicit'``.
    :param z: height of ``base_link`` [m].
    :returns: the pose.
    :raises ConfigError: for an unknown mode.
    """
    if mode == 'explicit':
        x, y, yaw = (float(v) for v in explicit)
        return Pose.planar(x, y, yaw, z=z)
    if mode not in START_MODES:
        raise ConfigError(f'start is {mode!r}; allowed: {"|".join(START_MODES)}')
    s = route.length if mode == 'route_end' else 0.0
    base = route.pose_at(s)
    heading = float(route.heading_at(s)) + yaw_offset
    left = np.array([-math.sin(base.yaw), math.cos(base.yaw)])
    xy = np.array([base.x, base.y]) + lateral_offset_m * left
    return Pose.planar(float(xy[0]), float(xy[1]),
                       math.atan2(math.sin(heading), math.cos(heading)), z=z)


class ClosedLoopSimulator:
    """A robot in a rendered world, stepped at the camera rate by outside commands.

    :param renderer: anything with ``render(pose) -> result`` whose ``result.image`` is the
        (H, W) uint8 image (:class:`ltmap_ros.synth.render.Renderer`), or a plain callable
        ``render(pose) -> image``.
    :param start: the start pose.
    :param config: rate, drive and limits.
    """

    def __init__(self, renderer: Any, start: Pose, config: ClosedLoopConfig | None = None
                 ) -> None:
        self.config = config or ClosedLoopConfig()
        self._render = renderer.render if hasattr(renderer, 'render') else renderer
        drive = DifferentialDrive if self.config.drive == 'differential' else Holonomic3D
        self.robot = drive(start, self.config.limits())
        self.frames = 0
        self._command = Twist()
        self._command_time: float | None = None
        self.commands = 0

    @property
    def time_s(self) -> float:
        """Simulated time of the next frame [s]."""
        return self.frames * self.config.period

    @property
    def pose(self) -> Pose:
        """The robot's current pose."""
        return self.robot.pose

    def set_config(self, config: ClosedLoopConfig) -> None:
        """Change the limits or timeout while running (rate and drive must stay).

        :param config: the new config.
        :raises ConfigError: if it changes the rate or the drive.
        """
        if config.rate != self.config.rate or config.drive != self.config.drive:
            raise ConfigError('rate and drive cannot change while the simulator runs')
        self.config = config
        self.robot.limits = config.limits()

    def command(self, command: Twist | Any) -> None:
        """Take a velocity command in the base frame, valid from the current simulated time.

        :param command: a kinematics :class:`Twist`, a ROS Twist, or ``(v, omega)``.
        :raises ValueError: for a non-finite command.
        """
        self._command = Twist.coerce(command)
        self._command_time = self.time_s
        self.commands += 1

    def command_age(self) -> float | None:
        """Return how old the latest command is in simulated time [s], or None if none came."""
        return None if self._command_time is None else self.time_s - self._command_time

    def fresh(self) -> bool:
        """Return True if the latest command is not older than the timeout."""
        age = self.command_age()
        return age is not None and age <= self.config.command_timeout + 1e-9

    def step(self) -> SimFrame:
        """Advance one period with the current command (zero if stale) and render.

        The first call renders the start pose without moving.

        :returns: the new frame.
        """
        stale = False
        if self.frames > 0:
            stale = not self.fresh()
            self.robot.step(Twist() if stale else self._command, self.config.period)
        pose = self.robot.pose
        result = self._render(pose)
        image = getattr(result, 'image', result)
        frame = SimFrame(index=self.frames, time_s=self.time_s, pose=pose,
                         twist=self.robot.twist, image=image, stale=stale,
                         render=None if image is result else result)
        self.frames += 1
        return frame
