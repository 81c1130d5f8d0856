"""A tiny bearing-only world for the teach and repeat tests: no camera, no renderer, no ORB."""

from __future__ import annotations

import math

import numpy as np

from ltmap_ros.core.viewframe import normalize_bearings, Viewframe


class PointWorld:
    """Landmark points with random descriptors, seen from a planar robot pose as bearings.

    Near landmarks lie in a band around the x axis (the route runs along it); far ones on a
    circle of radius ``far_radius`` (a skyline: their bearings barely change along the route).

    :param seed: seed of the landmark positions and descriptors.
    :param near: number of near landmarks.
    :param far: number of far landmarks.
    :param far_radius: distance of the far landmarks [m].
    :param visible_range: near landmarks further than this are not seen [m].
    """

    def __init__(self, seed: int = 0, near: int = 300, far: int = 60,
                 far_radius: float = 500.0, visible_range: float = 15.0) -> None:
        rng = np.random.default_rng(seed)
        near_points = np.column_stack([rng.uniform(-25.0, 25.0, near),
                                       rng.choice([-1.0, 1.0], near) * rng.uniform(2.0, 8.0,
                                                                                   near),
                                       rng.uniform(0.0, 3.0, near)])
        azimuth = rng.uniform(-math.pi, math.pi, far)
        far_points = np.column_stack([far_radius * np.cos(azimuth),
                                      far_radius * np.sin(azimuth),
                                      rng.uniform(10.0, 80.0, far)])
        self.points = np.vstack([near_points, far_points])
        self.descriptors = rng.integers(0, 256, (len(self.points), 32), dtype=np.uint8)
        self.is_far = np.r_[np.zeros(near, bool), np.ones(far, bool)]
        self.visible_range = visible_range
        self.camera_height = 0.5

    def view(self, x: float, y: float, yaw: float) -> Viewframe:
        """Return the base_link viewframe at pose (x [m], y [m], yaw [rad])."""
        offsets = self.points - np.array([x, y, self.camera_height])
        distance = np.linalg.norm(offsets[:, :2], axis=1)
        keep = self.is_far | (distance < self.visible_range)
        world = normalize_bearings(offsets[keep])
        c, s = math.cos(yaw), math.sin(yaw)
        base_from_world = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return Viewframe(normalize_bearings(world @ base_from_world.T), self.descriptors[keep])


def unicycle(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Return the pose (x, y, yaw) after driving at (v [m/s], omega [rad/s]) for dt [s]."""
    x, y, yaw = pose
    yaw_mid = yaw + 0.5 * omega * dt
    return np.array([x + v * dt * math.cos(yaw_mid), y + v * dt * math.sin(yaw_mid),
                     math.atan2(math.sin(yaw + omega * dt), math.cos(yaw + omega * dt))])
