"""The floor plan of the indoor world: corridors and halls with walls close to the route.

The second world kind of :mod:`ltmap_ros.synth.world` (``WorldConfig(kind='indoor')``, made by
``world_config('indoor')``): the same route as the street of the same seed, with the scene built
around it. Along the route (and ``end_wall_m`` beyond both ends) the space is cut into
sections, each a corridor (walls ``corridor_m`` from the route on each side) or a hall
(``hall_m``); the walls are upright, textured panels that face the route, joined by a short
step wall where two sections' widths differ, and an end wall closes each end. There is no
ceiling: above the walls the camera sees the plain sky, which holds no features (the world's
skyline has no buildings), so a room is a yard or a hall with a featureless ceiling far away.
Furniture (cabinets, pillars) stands between the route and the walls.

A wall panel that would come closer to any part of the route than ``WorldConfig.
route_clearance_m`` (where the route bends back near itself, or on the inside of a tight turn)
is left out: the route never runs through a wall. Sizes in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.route import check_range, Route


def check_pair(name: str, pair: tuple[float, float], low: float,
               high: float = math.inf) -> None:
    """Raise ConfigError unless ``pair`` is a ``(min, max)`` tuple inside ``[low, high]``.

    :param name: parameter name, for the message
    :param pair: the value to check
    :param low: lower bound of both
    :param high: upper bound of both
    """
    if not (isinstance(pair, tuple) and len(pair) == 2):
        raise ConfigError(f'{name} must be a (min, max) pair, got {pair!r}')
    check_range(f'{name}[0]', pair[0], low, high)
    check_range(f'{name}[1]', pair[1], low, high)
    if pair[0] > pair[1]:
        raise ConfigError(f'{name} must have min <= max, got {pair!r}')


@dataclass(frozen=True)
class IndoorConfig:
    """The floor plan of the indoor world.

    :param corridor_m: (min, max) distance of a corridor wall from the route, per side [m]
    :param hall_m: (min, max) distance of a hall wall from the route, per side [m]
    :param hall_fraction: probability that a section is a hall [-]
    :param section_m: (min, max) length of a section along the route [m]
    :param panel_m: (min, max) width of one wall panel [m]
    :param corridor_height_m: (min, max) wall height of a corridor [m]
    :param hall_height_m: (min, max) wall height of a hall [m]
    :param end_wall_m: the end walls stand this far beyond the route's ends [m]
    :param furniture_wall_gap_m: furniture keeps this far from the walls [m]
    """

    corridor_m: tuple[float, float] = (1.5, 2.5)
    hall_m: tuple[float, float] = (3.0, 6.0)
    hall_fraction: float = 0.35
    section_m: tuple[float, float] = (6.0, 20.0)
    panel_m: tuple[float, float] = (1.5, 3.5)
    corridor_height_m: tuple[float, float] = (2.6, 3.2)
    hall_height_m: tuple[float, float] = (3.5, 6.0)
    end_wall_m: float = 3.0
    furniture_wall_gap_m: float = 0.3

    def __post_init__(self) -> None:
        check_pair('corridor_m', self.corridor_m, 0.1, 100.0)
        check_pair('hall_m', self.hall_m, 0.1, 100.0)
        check_range('hall_fraction', self.hall_fraction, 0.0, 1.0)
        check_pair('section_m', self.section_m, 0.5, 1000.0)
        check_pair('panel_m', self.panel_m, 0.1, 100.0)
        check_pair('corridor_height_m', self.corridor_height_m, 0.1, 100.0)
        check_pair('hall_height_m', self.hall_height_m, 0.1, 100.0)
        check_range('end_wall_m', self.end_wall_m, 0.0, 100.0)
        check_range('furniture_wall_gap_m', self.furniture_wall_gap_m, 0.0, 10.0)


@dataclass(frozen=True)
class Section:
    """One stretch of the floor plan.

    :param start_m: first arc length [m] (negative before the route's start)
    :param end_m: last arc length [m]
    :param left_m: distance of the left wall from the route [m]
    :param right_m: distance of the right wall from the route [m]
    :param height_m: wall height [m]
    :param hall: a hall (else a corridor)
    """

    start_m: float
    end_m: float
    left_m: float
    right_m: float
    height_m: float
    hall: bool


@dataclass(frozen=True)
class Panel:
    """A wall panel to build: a board standing on the ground from ``a`` to ``b``.

    :param a: (2,) one end of the footprint [m]
    :param b: (2,) the other end [m]
    :param height_m: [m]
    :param toward: (2,) a point the textured front faces (on the route) [m]
    """

    a: np.ndarray
    b: np.ndarray
    height_m: float
    toward: np.ndarray


class FloorPlan:
    """Sections and wall panels of one indoor world.

    :param route: the route the plan is built around
    :param config: the plan's sizes
    :param rng: random stream (sections, then panel widths)
    :param clearance_m: no panel comes closer than this to the route [m]
    """

    def __init__(self, route: Route, config: IndoorConfig, rng: np.random.Generator,
                 clearance_m: float) -> None:
        self.route = route
        self.config = config
        self.clearance_m = float(clearance_m)
        self.sections = self._make_sections(rng)
        panels = self._make_panels(rng)
        self.panels = [p for p in panels if self.footprint_clearance(p.a, p.b) >= clearance_m]
        self.dropped = len(panels) - len(self.panels)

    # ---------------------------------------------------------------- plan

    def _make_sections(self, rng: np.random.Generator) -> list[Section]:
        config = self.config
        start = -config.end_wall_m
        end = self.route.length + config.end_wall_m
        sections = []
        s = start
        while s < end - 1e-9:
            length = rng.uniform(*config.section_m)
            stop = end if end - (s + length) < config.section_m[0] / 2 else min(s + length, end)
            hall = bool(rng.random() < config.hall_fraction)
            distances = config.hall_m if hall else config.corridor_m
            heights = config.hall_height_m if hall else config.corridor_height_m
            sections.append(Section(s, stop, rng.uniform(*distances), rng.uniform(*distances),
                                    rng.uniform(*heights), hall))
            s = stop
        return sections

    def offset(self, s: float, side: float, distance: float) -> np.ndarray:
        """Return the point ``distance`` [m] left (``side`` +1) or right (-1) of arc ``s``."""
        foot = self.route.xy_at(s, extrapolate=True)
        heading = self.route.heading_at(s)
        return foot + side * distance * np.array([-math.sin(heading), math.cos(heading)])

    def _straight(self, rng: np.random.Generator, a: np.ndarray, b: np.ndarray,
                  height: float, toward: np.ndarray) -> list[Panel]:
        """Panels of a straight wall from ``a`` to ``b`` (widths from ``panel_m``)."""
        length = float(np.linalg.norm(b - a))
        if length < 1e-6:
            return []
        panels = []
        done = 0.0
        while done < length - 1e-6:
            width = min(rng.uniform(*self.config.panel_m), length - done)
            if length - done - width < self.config.panel_m[0] / 2:
                width = length - done
            p0 = a + (b - a) * (done / length)
            p1 = a + (b - a) * ((done + width) / length)
            panels.append(Panel(p0, p1, height, toward))
            done += width
        return panels

    def _make_panels(self, rng: np.random.Generator) -> list[Panel]:
        config = self.config
        route = self.route
        panels: list[Panel] = []
        for section in self.sections:
            for side, distance in ((1.0, section.left_m), (-1.0, section.right_m)):
                s = section.start_m
                while s < section.end_m - 1e-6:
                    step = min(rng.uniform(*config.panel_m), section.end_m - s)
                    if section.end_m - s - step < config.panel_m[0] / 2:
                        step = section.end_m - s
                    middle = s + step / 2
                    panels.append(Panel(self.offset(s, side, distance),
                                        self.offset(s + step, side, distance),
                                        section.height_m,
                                        route.xy_at(middle, extrapolate=True)))
                    s += step
        for before, after in zip(self.sections[:-1], self.sections[1:]):
            s = after.start_m
            foot = route.xy_at(s, extrapolate=True)
            for side, d0, d1 in ((1.0, before.left_m, after.left_m),
                                 (-1.0, before.right_m, after.right_m)):
                if abs(d1 - d0) > 1e-6:
                    panels += self._straight(rng, self.offset(s, side, d0),
                                             self.offset(s, side, d1),
                                             max(before.height_m, after.height_m), foot)
        for section, s in ((self.sections[0], self.sections[0].start_m),
                           (self.sections[-1], self.sections[-1].end_m)):
            inside = route.xy_at(min(max(s, 0.0), route.length))
            panels += self._straight(rng, self.offset(s, 1.0, section.left_m),
                                     self.offset(s, -1.0, section.right_m), section.height_m,
                                     inside)
        return panels

    # ---------------------------------------------------------------- geometry

    def footprint_clearance(self, a: np.ndarray, b: np.ndarray, spacing_m: float = 0.05
                            ) -> float:
        """Return the least distance [m] of the segment ``a``-``b`` to the route.

        Sampled every ``spacing_m`` (the true least distance is at most half that lower).
        """
        count = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / spacing_m)) + 1)
        points = a[None] + np.linspace(0.0, 1.0, count)[:, None] * (b - a)[None]
        return float(self.route.distance_to(points).min())

    def wall_distance(self, s: Any, side: Any) -> np.ndarray:
        """Return the distance [m] of the wall left (``side`` > 0) or right of arc(s) ``s``."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        side = np.broadcast_to(np.asarray(side, dtype=float), s.shape)
        starts = np.array([section.start_m for section in self.sections])
        index = np.clip(np.searchsorted(starts, s, side='right') - 1, 0, len(starts) - 1)
        left = np.array([section.left_m for section in self.sections])[index]
        right = np.array([section.right_m for section in self.sections])[index]
        return np.where(side > 0, left, right)

    def inside(self, points: np.ndarray, margin_m: float) -> np.ndarray:
        """Return, for (K, 2) points [m], whether each is at least ``margin_m`` inside the walls.

        Inside: between the route and the wall of its section on its side (measured from the
        nearest route point), and not beyond the end walls.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        s, distance = self.route.project(points)
        heading = self.route.heading_at(s)
        foot = self.route.xy_at(s)
        rel = points - foot
        side = np.sign(np.cos(heading) * rel[:, 1] - np.sin(heading) * rel[:, 0])
        return distance <= self.wall_distance(s, side) - margin_m
