"""Robot poses and kinematics: differential drive (v, omega) and holonomic 3D.

Twist-like velocity commands are integrated exactly over a time step (constant body twist on
SE(3)).

Frames (REP-103): the world frame is ``odom`` / ``map``, x forward, y left, z up in
``base_link``. A :class:`Pose` is ``base_link`` in the world: ``p_world = position + rotation @
p_base``. Angles are radians; ``yaw`` is about +z (counter-clockwise seen from above).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Sequence

import numpy as np

from ltmap_ros.core.angles import wrap_angle
from ltmap_ros.core.errors import ConfigError


# ---------------------------------------------------------------------------- rotations

def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed-axis x-y-z, as ROS' RPY).

    :param roll: about x [rad]
    :param pitch: about y [rad]
    :param yaw: about z [rad]
    :returns: (3, 3) rotation matrix
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_rotation(rotation: np.ndarray) -> tuple[float, float, float]:
    """Return ``(roll, pitch, yaw)`` [rad] of a rotation (inverse of :func:`rotation_from_rpy`).

    :param rotation: (3, 3) rotation matrix
    :returns: roll, pitch in [-pi/2, pi/2], yaw in (-pi, pi]
    """
    r = np.asarray(rotation, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])
    return roll, pitch, yaw


def quaternion_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """Return the unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix.

    :param rotation: (3, 3) rotation matrix
    :returns: (4,) quaternion
    """
    r = np.asarray(rotation, dtype=float)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def rotation_from_quaternion(quaternion: Sequence[float] | np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a quaternion ``(x, y, z, w)`` (normalised here).

    :param quaternion: (4,) quaternion, any non-zero length
    :returns: (3, 3) rotation matrix
    :raises ValueError: zero or non-finite quaternion
    """
    q = np.asarray(quaternion, dtype=float).reshape(4)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < 1e-12:
        raise ValueError(f'quaternion {q.tolist()} has no direction')
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def se3_exp(angular: np.ndarray, linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(R, t)`` of the exponential of a body twist held for unit time.

    :param angular: (3,) rotation vector (angular velocity x time) [rad]
    :param linear: (3,) body-frame translation rate x time [m]
    :returns: (3, 3) rotation and (3,) translation, both in the frame the twist started in
    """
    w = np.asarray(angular, dtype=float).reshape(3)
    v = np.asarray(linear, dtype=float).reshape(3)
    theta = float(np.linalg.norm(w))
    k = _hat(w)
    if theta < 1e-9:  # series expansions
        rotation = np.eye(3) + k + k @ k / 2.0
        jacobian = np.eye(3) + k / 2.0 + k @ k / 6.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta ** 2
        c = (theta - math.sin(theta)) / theta ** 3
        rotation = np.eye(3) + a * k + b * k @ k
        jacobian = np.eye(3) + b * k + c * k @ k
    return rotation, jacobian @ v


# ---------------------------------------------------------------------------- pose and twist

@dataclass(frozen=True, eq=False)
class Pose:
    """``base_link`` in the world frame.

    :param position: (3,) [m]
    :param rotation: (3, 3) world-from-base rotation (orthonormalised on construction)
    """

    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        position = np.array(self.position, dtype=float).reshape(3)
        rotation = np.array(self.rotation, dtype=float).reshape(3, 3)
        if not (np.isfinite(position).all() and np.isfinite(rotation).all()):
            raise ValueError('pose with non-finite position or rotation')
        u, _, vt = np.linalg.svd(rotation)  # keep it a rotation despite rounding
        rotation = u @ vt
        if np.linalg.det(rotation) < 0:
            raise ValueError('pose rotation must be proper (det +1)')
        position.setflags(write=False)
        rotation.setflags(write=False)
        object.__setattr__(self, 'position', position)
        object.__setattr__(self, 'rotation', rotation)

    @classmethod
    def planar(cls, x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
        """Return a pose on level ground.

        :param x: [m]
        :param y: [m]
        :param yaw: heading about +z [rad]
        :param z: height [m]
        """
        return cls(np.array((x, y, z), dtype=float), rotation_from_rpy(0.0, 0.0, yaw))

    @classmethod
    def from_rpy(cls, x: float, y: float, z: float, roll: float, pitch: float,
                 yaw: float) -> Pose:
        """Return a pose from position [m] and roll, pitch, yaw [rad]."""
        return cls(np.array((x, y, z), dtype=float), rotation_from_rpy(roll, pitch, yaw))

    @classmethod
    def from_quaternion(cls, position: Sequence[float], quaternion: Sequence[float]) -> Pose:
        """Return a pose from a position [m] and a quaternion ``(x, y, z, w)``."""
        return cls(np.array(position, dtype=float), rotation_from_quaternion(quaternion))

    @classmethod
    def coerce(cls, value: Any) -> Pose:
        """Return ``value`` as a Pose.

        ``value`` is a Pose, ``(x, y, z, yaw)``, ``(x, y, yaw)``, ``(x, y, z, roll, pitch,
        yaw)`` or ``(position (3,), rotation (3, 3))``.

        :raises ValueError: anything else
        """
        if isinstance(value, Pose):
            return value
        if isinstance(value, tuple) and len(value) == 2 and np.shape(value[1]) == (3, 3):
            return cls(value[0], value[1])
        array = np.asarray(value, dtype=float).reshape(-1)
        if array.size == 3:
            return cls.planar(array[0], array[1], array[2])
        if array.size == 4:
            return cls.planar(array[0], array[1], array[3], z=array[2])
        if array.size == 6:
            return cls.from_rpy(*array)
        raise ValueError(f'cannot read a pose from {value!r}')

    @property
    def x(self) -> float:
        """The x coordinate of the position [m]."""
        return float(self.position[0])

    @property
    def y(self) -> float:
        """The y coordinate of the position [m]."""
        return float(self.position[1])

    @property
    def z(self) -> float:
        """The z coordinate of the position [m]."""
        return float(self.position[2])

    @property
    def rpy(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) [rad]."""
        return rpy_from_rotation(self.rotation)

    @property
    def yaw(self) -> float:
        """Heading: angle of the base x axis projected on the ground, about +z [rad]."""
        return math.atan2(self.rotation[1, 0], self.rotation[0, 0])

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) ``(x, y, z, w)`` orientation."""
        return quaternion_from_rotation(self.rotation)

    def is_level(self, tolerance: float = 1e-9) -> bool:
        """Return True if base z is world z (no roll or pitch) within ``tolerance`` [-]."""
        return bool(abs(self.rotation[2, 2] - 1.0) <= tolerance)

    def to_base(self, points_world: np.ndarray) -> np.ndarray:
        """Return world points ``(N, 3)`` [m] in ``base_link``."""
        return (np.asarray(points_world, dtype=float) - self.position) @ self.rotation

    def compose(self, rotation: np.ndarray, translation: np.ndarray) -> Pose:
        """Return this pose moved by a body-frame motion ``(R, t)``."""
        return Pose(self.position + self.rotation @ np.asarray(translation, dtype=float),
                    self.rotation @ np.asarray(rotation, dtype=float))

    def distance_to(self, other: Pose) -> float:
        """Euclidean distance between the two positions [m]."""
        return float(np.linalg.norm(self.position - other.position))

    def __repr__(self) -> str:
        roll, pitch, yaw = self.rpy
        return (f'Pose(x={self.x:.3f}, y={self.y:.3f}, z={self.z:.3f}, roll={roll:.4f}, '
                f'pitch={pitch:.4f}, yaw={yaw:.4f})')


@dataclass(frozen=True)
class Twist:
    """A velocity command in ``base_link``, as ``geometry_msgs/Twist``.

    :param linear: (3,) [m/s]
    :param angular: (3,) [rad/s]
    """

    linear: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        linear = tuple(float(v) for v in np.asarray(self.linear, dtype=float).reshape(3))
        angular = tuple(float(v) for v in np.asarray(self.angular, dtype=float).reshape(3))
        if not all(math.isfinite(v) for v in linear + angular):
            raise ValueError(f'twist with non-finite values: {linear}, {angular}')
        object.__setattr__(self, 'linear', linear)
        object.__setattr__(self, 'angular', angular)

    @classmethod
    def planar(cls, v: float, omega: float) -> Twist:
        """Return forward speed ``v`` [m/s] and yaw rate ``omega`` [rad/s] as a Twist."""
        return cls((v, 0.0, 0.0), (0.0, 0.0, omega))

    @classmethod
    def coerce(cls, value: Any) -> Twist:
        """Return ``value`` as a Twist.

        ``value`` is a Twist, ``(v, omega)``, ``(linear (3,), angular (3,))``, or anything with
        ``.linear.x`` ... ``.angular.z`` fields (a ROS message).
        """
        if isinstance(value, Twist):
            return value
        if hasattr(value, 'linear') and hasattr(value, 'angular'):
            lin, ang = value.linear, value.angular
            if hasattr(lin, 'x'):
                return cls((lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z))
            return cls(lin, ang)
        if len(value) == 2 and np.ndim(value[0]) == 0:
            return cls.planar(float(value[0]), float(value[1]))
        if len(value) == 2:
            return cls(value[0], value[1])
        raise ValueError(f'cannot read a twist from {value!r}')


# ---------------------------------------------------------------------------- limits

def _check_limit(name: str, value: float | None, allow_none: bool) -> None:
    if value is None and allow_none:
        return
    if value is None or not (isinstance(value, (int, float)) and math.isfinite(value)
                             and value > 0):
        raise ConfigError(f'{name} must be a finite number > 0'
                          + (' or None (no limit)' if allow_none else '') + f', got {value!r}')


@dataclass(frozen=True)
class DriveLimits:
    """Speed and acceleration limits of a robot base.

    :param max_linear_speed: [m/s] > 0 (norm of the linear velocity for a holonomic robot)
    :param max_angular_speed: [rad/s] > 0 (norm of the angular velocity)
    :param max_linear_accel: [m/s^2] > 0, or ``None`` for an instant response
    :param max_angular_accel: [rad/s^2] > 0, or ``None`` for an instant response
    """

    max_linear_speed: float = 1.0
    max_angular_speed: float = 1.5
    max_linear_accel: float | None = None
    max_angular_accel: float | None = None

    def __post_init__(self) -> None:
        _check_limit('max_linear_speed', self.max_linear_speed, False)
        _check_limit('max_angular_speed', self.max_angular_speed, False)
        _check_limit('max_linear_accel', self.max_linear_accel, True)
        _check_limit('max_angular_accel', self.max_angular_accel, True)


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    """Return a (3,) vector as a tuple of three floats."""
    x, y, z = (float(value) for value in vector)
    return x, y, z


def _limit_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector * (limit / norm) if norm > limit else vector


def _limit_change(old: np.ndarray, new: np.ndarray, limit: float | None,
                  dt: float) -> np.ndarray:
    if limit is None:
        return new
    return old + _limit_norm(new - old, limit * dt)


def _check_dt(dt: float) -> float:
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt >= 0):
        raise ValueError(f'time step must be finite and >= 0 [s], got {dt!r}')
    return float(dt)


class DifferentialDrive:
    """A differential-drive (unicycle) robot on level ground: forward speed and yaw rate.

    Commands are clipped to the limits (and, if set, the acceleration limits) and held
    constant over each step, which is integrated exactly (a circular arc).

    :param pose: start pose (its roll and pitch are dropped; z is kept)
    :param limits: speed and acceleration limits
    """

    def __init__(self, pose: Pose | Any = None, limits: DriveLimits | None = None) -> None:
        start = Pose.planar(0.0, 0.0, 0.0) if pose is None else Pose.coerce(pose)
        self.limits = limits or DriveLimits()
        self.pose = Pose.planar(start.x, start.y, start.yaw, z=start.z)
        self.velocity = np.zeros(2)  # (v [m/s], omega [rad/s]) applied in the last step

    def step(self, command: Twist | Any, dt: float) -> Pose:
        """Apply ``command`` for ``dt`` seconds and return the new pose.

        :param command: a :class:`Twist` (only ``linear.x`` and ``angular.z`` are used),
            ``(v, omega)``, or a ROS Twist message
        :param dt: time step [s], >= 0
        :returns: the pose after the step
        :raises ValueError: negative or non-finite ``dt``
        """
        dt = _check_dt(dt)
        twist = Twist.coerce(command)
        limits = self.limits
        v = float(np.clip(twist.linear[0], -limits.max_linear_speed, limits.max_linear_speed))
        w = float(np.clip(twist.angular[2], -limits.max_angular_speed,
                          limits.max_angular_speed))
        v = float(_limit_change(self.velocity[:1], np.array([v]), limits.max_linear_accel,
                                dt)[0])
        w = float(_limit_change(self.velocity[1:], np.array([w]), limits.max_angular_accel,
                                dt)[0])
        self.velocity = np.array([v, w])
        x, y, yaw = self.pose.x, self.pose.y, self.pose.yaw
        dtheta = w * dt
        if abs(dtheta) < 1e-9:
            x += v * dt * math.cos(yaw + dtheta / 2)
            y += v * dt * math.sin(yaw + dtheta / 2)
        else:
            radius = v / w
            x += radius * (math.sin(yaw + dtheta) - math.sin(yaw))
            y -= radius * (math.cos(yaw + dtheta) - math.cos(yaw))
        self.pose = Pose.planar(x, y, float(wrap_angle(yaw + dtheta)), z=self.pose.z)
        return self.pose

    @property
    def twist(self) -> Twist:
        """The velocity applied in the last step, as a Twist in ``base_link``."""
        return Twist.planar(float(self.velocity[0]), float(self.velocity[1]))


class Holonomic3D:
    """A free-flying (or omnidirectional) body: linear and angular velocity in ``base_link``.

    Each step holds the (clipped) body twist constant and integrates it exactly on SE(3).

    :param pose: start pose
    :param limits: norms of linear and angular velocity (and their rates of change)
    """

    def __init__(self, pose: Pose | Any = None, limits: DriveLimits | None = None) -> None:
        self.pose = Pose.planar(0.0, 0.0, 0.0) if pose is None else Pose.coerce(pose)
        self.limits = limits or DriveLimits()
        self.linear = np.zeros(3)
        self.angular = np.zeros(3)

    def step(self, command: Twist | Any, dt: float) -> Pose:
        """Apply ``command`` for ``dt`` seconds and return the new pose.

        :param command: a :class:`Twist`, ``(linear (3,), angular (3,))`` or a ROS Twist
        :param dt: time step [s], >= 0
        :returns: the pose after the step
        :raises ValueError: negative or non-finite ``dt``
        """
        dt = _check_dt(dt)
        twist = Twist.coerce(command)
        limits = self.limits
        linear = _limit_norm(np.array(twist.linear), limits.max_linear_speed)
        angular = _limit_norm(np.array(twist.angular), limits.max_angular_speed)
        self.linear = _limit_change(self.linear, linear, limits.max_linear_accel, dt)
        self.angular = _limit_change(self.angular, angular, limits.max_angular_accel, dt)
        rotation, translation = se3_exp(self.angular * dt, self.linear * dt)
        self.pose = self.pose.compose(rotation, translation)
        return self.pose

    @property
    def twist(self) -> Twist:
        """The velocity applied in the last step, in ``base_link``."""
        return Twist(_triple(self.linear), _triple(self.angular))
