"""Poses, rotations, differential drive and holonomic 3D kinematics."""

from __future__ import annotations

import math
from types import SimpleNamespace

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from ltmap_ros.core.angles import wrap_angle
from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.kinematics import (DifferentialDrive, DriveLimits, Holonomic3D, Pose,
                                        quaternion_from_rotation, rotation_from_quaternion,
                                        rotation_from_rpy, rpy_from_rotation, se3_exp, Twist)

angles = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_rpy_and_quaternion_round_trips(roll: float, pitch: float, yaw: float) -> None:
    rotation = rotation_from_rpy(roll, pitch, yaw)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rpy_from_rotation(rotation), (roll, pitch, yaw), atol=1e-9)
    q = quaternion_from_rotation(rotation)
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0
    np.testing.assert_allclose(rotation_from_quaternion(q), rotation, atol=1e-12)


def test_rotation_conventions() -> None:
    # yaw +90 deg turns x into y (counter-clockwise from above), as REP-103
    np.testing.assert_allclose(rotation_from_rpy(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-12)
    np.testing.assert_allclose(quaternion_from_rotation(rotation_from_rpy(0, 0, math.pi / 2)),
                               [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-12)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    np.testing.assert_allclose(wrap_angle(np.array([0.0, 2 * math.pi + 0.1])), [0.0, 0.1])
    with pytest.raises(ValueError):
        rotation_from_quaternion([0, 0, 0, 0])


def test_pose_coerce_and_accessors() -> None:
    pose = Pose.coerce((1.0, 2.0, 0.5, 0.3))
    assert (pose.x, pose.y, pose.z) == (1.0, 2.0, 0.5)
    assert pose.yaw == pytest.approx(0.3) and pose.is_level()
    assert Pose.coerce((1.0, 2.0, 0.3)).z == 0.0
    tilted = Pose.coerce((0, 0, 0, 0.1, -0.2, 0.3))
    assert not tilted.is_level() and tilted.rpy == pytest.approx((0.1, -0.2, 0.3))
    same = Pose.coerce((tilted.position, tilted.rotation))
    np.testing.assert_allclose(same.rotation, tilted.rotation)
    back = Pose.from_quaternion(pose.position, pose.quaternion)
    np.testing.assert_allclose(back.rotation, pose.rotation, atol=1e-12)
    # a point 1 m ahead of a robot facing +y is at base x = 1
    facing_y = Pose.planar(5.0, 5.0, math.pi / 2)
    np.testing.assert_allclose(facing_y.to_base(np.array([[5.0, 6.0, 0.0]])), [[1, 0, 0]],
                               atol=1e-12)
    with pytest.raises(ValueError):
        Pose.coerce('nonsense')
    with pytest.raises(ValueError):
        Pose((0, 0, math.nan))
    with pytest.raises(ValueError):
        Pose((0, 0, 0), np.diag([1.0, 1.0, -1.0]))


def test_twist_coerce() -> None:
    assert Twist.coerce((0.5, 0.1)) == Twist.planar(0.5, 0.1)
    message = SimpleNamespace(linear=SimpleNamespace(x=1.0, y=0.0, z=0.2),
                              angular=SimpleNamespace(x=0.0, y=0.1, z=0.3))
    assert Twist.coerce(message) == Twist((1.0, 0.0, 0.2), (0.0, 0.1, 0.3))
    with pytest.raises(ValueError):
        Twist((math.inf, 0, 0))


def test_limits_validation() -> None:
    with pytest.raises(ConfigError, match='max_linear_speed'):
        DriveLimits(max_linear_speed=0.0)
    with pytest.raises(ConfigError, match='max_angular_accel'):
        DriveLimits(max_angular_accel=-1.0)


def test_differential_drive_straight_and_arc() -> None:
    robot = DifferentialDrive(Pose.planar(0.0, 0.0, math.pi / 2),
                              DriveLimits(max_linear_speed=2.0, max_angular_speed=2.0))
    pose = robot.step((1.0, 0.0), 2.0)
    np.testing.assert_allclose(pose.position, [0.0, 2.0, 0.0], atol=1e-12)
    # quarter circle of radius v / omega = 2 m, turning left from heading +y: ends at (-2, 4)
    pose = robot.step(Twist.planar(1.0, 0.5), math.pi)
    np.testing.assert_allclose(pose.position[:2], [-2.0, 4.0], atol=1e-9)
    assert abs(wrap_angle(pose.yaw - math.pi)) < 1e-9
    assert robot.twist == Twist.planar(1.0, 0.5)


def test_differential_drive_step_size_does_not_matter() -> None:
    one = DifferentialDrive().step((0.7, -0.4), 3.0)
    many = DifferentialDrive()
    for _ in range(300):
        pose = many.step((0.7, -0.4), 0.01)
    np.testing.assert_allclose(pose.position, one.position, atol=1e-9)
    assert pose.yaw == pytest.approx(one.yaw, abs=1e-9)


def test_differential_drive_limits_and_acceleration() -> None:
    limits = DriveLimits(max_linear_speed=0.5, max_angular_speed=0.2, max_linear_accel=1.0)
    robot = DifferentialDrive(limits=limits)
    robot.step((10.0, -10.0), 0.1)
    assert robot.velocity == pytest.approx([0.1, -0.2])  # 1 m/s^2 for 0.1 s; omega clipped
    for _ in range(20):
        robot.step((10.0, 0.0), 0.1)
    assert robot.velocity[0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        robot.step((0.0, 0.0), -0.1)
    tilted = DifferentialDrive(Pose.from_rpy(1, 2, 0.3, 0.2, 0.1, 1.0))
    assert tilted.pose.is_level() and tilted.pose.z == pytest.approx(0.3)


def test_holonomic_matches_differential_drive_on_planar_commands() -> None:
    start = Pose.planar(1.0, -2.0, 0.4)
    planar = DifferentialDrive(start)
    free = Holonomic3D(start)
    for v, w in [(0.5, 0.3), (0.2, -0.8), (0.9, 0.0)]:
        a = planar.step((v, w), 0.7)
        b = free.step(Twist((v, 0, 0), (0, 0, w)), 0.7)
        np.testing.assert_allclose(b.position, a.position, atol=1e-12)
        assert b.yaw == pytest.approx(a.yaw, abs=1e-12)


def test_holonomic_moves_in_the_body_frame_and_clips_norms() -> None:
    robot = Holonomic3D(Pose.from_rpy(0, 0, 0, 0.0, 0.0, math.pi / 2),
                        DriveLimits(max_linear_speed=1.0, max_angular_speed=1.0))
    pose = robot.step(Twist((0.0, 1.0, 0.0), (0.0, 0.0, 0.0)), 1.0)  # body left = world -x
    np.testing.assert_allclose(pose.position, [-1.0, 0.0, 0.0], atol=1e-12)
    robot.step(Twist((3.0, 4.0, 0.0), (0.0, 0.0, 0.0)), 1.0)
    assert np.linalg.norm(robot.linear) == pytest.approx(1.0)
    # pitching up while flying forward climbs
    climber = Holonomic3D()
    for _ in range(100):
        pose = climber.step(Twist((1.0, 0, 0), (0, -0.5, 0)), 0.01)
    assert pose.z > 0.2 and pose.rpy[1] == pytest.approx(-0.5)


def test_se3_exp_constant_twist_composes() -> None:
    w = np.array([0.3, -0.2, 0.5])
    v = np.array([1.0, 0.4, -0.3])
    r1, t1 = se3_exp(w, v)
    r_half, t_half = se3_exp(w / 2, v / 2)
    np.testing.assert_allclose(r_half @ r_half, r1, atol=1e-12)
    np.testing.assert_allclose(t_half + r_half @ t_half, t1, atol=1e-12)
    r0, t0 = se3_exp(np.zeros(3), v)
    np.testing.assert_allclose(r0, np.eye(3))
    np.testing.assert_allclose(t0, v)
