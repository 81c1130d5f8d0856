"""Routes of the synthetic world: smooth planar paths (a spline through waypoints).

Sampled by arc length; a seeded random loop-free route of a given length, or fixed shapes, or a
file.

A route lives on the ground plane (z = 0) of the world frame; its poses look along the path.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.kinematics import Pose

ROUTE_KINDS = ('random', 'straight', 's_curve')


@dataclass(frozen=True)
class RouteConfig:
    """How a route is made.

    :param kind: ``'random'`` (seeded, smooth, loop-free), ``'straight'`` (along +x) or
        ``'s_curve'`` (a sine along +x)
    :param length_m: route length [m], > 0 (the spline is cut at exactly this length)
    :param segment_m: mean waypoint spacing of a random route [m], > 0
    :param max_turn: largest heading change at a random waypoint [rad], in (0, pi/2]
    :param clearance_m: a random route never comes closer than this to a part of itself more
        than ``pi * clearance_m`` away along the path [m], >= 0
    :param amplitude_m: lateral amplitude of the s-curve [m], >= 0
    :param period_m: wavelength of the s-curve along x [m], > 0
    :param resolution_m: spacing of the dense arc-length samples [m], in (0, 1]
    """

    kind: str = 'random'
    length_m: float = 100.0
    segment_m: float = 15.0
    max_turn: float = math.radians(50.0)
    clearance_m: float = 12.0
    amplitude_m: float = 8.0
    period_m: float = 50.0
    resolution_m: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in ROUTE_KINDS:
            raise ConfigError(f'route kind must be one of {ROUTE_KINDS}, got {self.kind!r}')
        check_range('length_m', self.length_m, 0.0, math.inf, low_open=True)
        check_range('segment_m', self.segment_m, 0.0, math.inf, low_open=True)
        check_range('max_turn', self.max_turn, 0.0, math.pi / 2, low_open=True)
        check_range('clearance_m', self.clearance_m, 0.0, math.inf)
        check_range('amplitude_m', self.amplitude_m, 0.0, math.inf)
        check_range('period_m', self.period_m, 0.0, math.inf, low_open=True)
        check_range('resolution_m', self.resolution_m, 0.0, 1.0, low_open=True)


def check_range(name: str, value: Any, low: float, high: float, low_open: bool = False,
                high_open: bool = False) -> None:
    """Raise ConfigError unless ``value`` is a finite number in the given interval.

    :param name: parameter name, for the message
    :param value: the value to check
    :param low: lower bound
    :param high: upper bound (``math.inf`` for none)
    :param low_open: exclude ``low``
    :param high_open: exclude ``high``
    :raises ConfigError: says the name, the allowed interval and the value
    """
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (
            value < high if high_open else value <= high)
    if not ok:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise ConfigError(f'{name} must be a finite number in {interval}, got {value!r}')


def _catmull_rom(points: np.ndarray, samples_per_segment: int) -> np.ndarray:
    """Dense samples of the centripetal Catmull-Rom spline through ``points`` (N, 2)."""
    ends = np.vstack([2 * points[0] - points[1], points, 2 * points[-1] - points[-2]])
    out = [points[:1]]
    u = np.linspace(0.0, 1.0, samples_per_segment + 1)[1:, None]
    for i in range(len(points) - 1):
        p0, p1, p2, p3 = ends[i], ends[i + 1], ends[i + 2], ends[i + 3]
        t0 = 0.0
        t1 = t0 + max(float(np.linalg.norm(p1 - p0)), 1e-9) ** 0.5
        t2 = t1 + max(float(np.linalg.norm(p2 - p1)), 1e-9) ** 0.5
        t3 = t2 + max(float(np.linalg.norm(p3 - p2)), 1e-9) ** 0.5
        t = t1 + u * (t2 - t1)
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    return np.vstack(out)


class Route:
    """A smooth planar path through waypoints, parametrised by arc length ``s`` [m].

    :param waypoints: (N, 2) [m], N >= 2, consecutive points distinct
    :param resolution_m: spacing of the dense samples [m]
    :param length_m: cut the path at this arc length [m] (default: its full length)
    :raises ConfigError: too few or repeated waypoints, or a cut longer than the path
    """

    def __init__(self, waypoints: Any, resolution_m: float = 0.05,
                 length_m: float | None = None) -> None:
        points = np.asarray(waypoints, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise ConfigError(f'a route needs (N >= 2, 2) waypoints, got shape {points.shape}')
        if not np.isfinite(points).all():
            raise ConfigError('route waypoints must be finite')
        if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) < 1e-6):
            raise ConfigError('route waypoints must not repeat consecutively')
        self.waypoints = points
        dense = _catmull_rom(points, 400) if len(points) > 2 else np.linspace(
            points[0], points[1], 401)
        steps = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        total = float(arc[-1])
        if length_m is not None:
            if length_m > total + 1e-9:
                raise ConfigError(f'route cut at {length_m} m, but the path is {total:.2f} m')
            total = float(length_m)
        count = max(2, int(math.ceil(total / resolution_m)) + 1)
        s = np.linspace(0.0, total, count)
        self.s = s
        self.points = np.column_stack([np.interp(s, arc, dense[:, 0]),
                                       np.interp(s, arc, dense[:, 1])])
        tangent = np.gradient(self.points, s, axis=0)
        self.headings = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        self.length = total

    # ---------------------------------------------------------------- sampling

    def xy_at(self, s: Any, extrapolate: bool = False) -> np.ndarray:
        """Return positions at arc lengths ``s`` [m]: (2,) for a scalar, (K, 2) for an array.

        :param s: arc length(s) [m]
        :param extrapolate: continue straight along the end tangents beyond [0, length]
            (otherwise ``s`` is clipped)
        """
        values = np.asarray(s, dtype=float)
        flat = values.reshape(-1)
        clipped = np.clip(flat, 0.0, self.length)
        xy = np.column_stack([np.interp(clipped, self.s, self.points[:, 0]),
                              np.interp(clipped, self.s, self.points[:, 1])])
        if extrapolate:
            beyond = flat - clipped
            heading = self.heading_at(clipped)
            xy += beyond[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        return xy[0] if values.ndim == 0 else xy

    def heading_at(self, s: Any) -> Any:
        """Return the path direction at ``s`` [m] (clipped to the route) [rad]."""
        values = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        heading = np.interp(values, self.s, self.headings)
        return float(heading) if np.ndim(heading) == 0 else heading

    def pose_at(self, s: float, z: float = 0.0, reverse: bool = False) -> Pose:
        """Return the pose at arc length ``s`` [m], looking along the path (or back along it).

        :param s: arc length [m], clipped to [0, length]
        :param z: height of the pose [m]
        :param reverse: look back towards the start
        """
        x, y = self.xy_at(float(s))
        yaw = self.heading_at(float(s)) + (math.pi if reverse else 0.0)
        return Pose.planar(float(x), float(y), math.atan2(math.sin(yaw), math.cos(yaw)), z=z)

    def poses_along(self, step_m: float, start_m: float = 0.0, end_m: float | None = None,
                    reverse: bool = False, z: float = 0.0) -> list[Pose]:
        """Return poses every ``step_m`` from ``start_m`` to ``end_m`` (both included).

        :param step_m: spacing [m], > 0
        :param start_m: first arc length [m]
        :param end_m: last arc length [m] (default: the route's end)
        :param reverse: walk from ``end_m`` back to ``start_m``, looking back
        :param z: height of the poses [m]
        :raises ConfigError: non-positive step or an empty interval
        """
        if not (math.isfinite(step_m) and step_m > 0):
            raise ConfigError(f'step_m must be > 0, got {step_m!r}')
        end = self.length if end_m is None else float(end_m)
        start = float(start_m)
        if not 0.0 <= start <= end <= self.length + 1e-9:
            raise ConfigError(f'poses_along needs 0 <= start_m <= end_m <= {self.length:.3f}, '
                              f'got {start}, {end}')
        count = int(math.floor((end - start) / step_m + 1e-9)) + 1
        stations = start + step_m * np.arange(count)
        if end - stations[-1] > 1e-6:
            stations = np.append(stations, end)
        if reverse:
            stations = end - (stations - start)
        return [self.pose_at(s, z=z, reverse=reverse) for s in stations]

    # ---------------------------------------------------------------- geometry

    def project(self, xy: Any) -> tuple[np.ndarray, np.ndarray]:
        """Return the nearest route point of each position.

        :param xy: (K, 2) or (2,) positions [m]
        :returns: arc length (K,) [m] of the nearest route point and distance (K,) [m] to it
        """
        q = np.atleast_2d(np.asarray(xy, dtype=float))
        a = self.points[:-1]
        d = np.diff(self.points, axis=0)
        seg2 = np.maximum(np.einsum('ij,ij->i', d, d), 1e-18)
        best_s = np.empty(len(q))
        best_d = np.empty(len(q))
        for start in range(0, len(q), 256):  # keep the (K, M) work arrays small
            chunk = q[start:start + 256]
            rel = chunk[:, None, :] - a[None]
            t = np.clip(np.einsum('kmi,mi->km', rel, d) / seg2, 0.0, 1.0)
            diff = rel - t[..., None] * d[None]
            dist2 = np.einsum('kmi,kmi->km', diff, diff)
            index = np.argmin(dist2, axis=1)
            rows = np.arange(len(chunk))
            best_d[start:start + 256] = np.sqrt(dist2[rows, index])
            best_s[start:start + 256] = self.s[index] + t[rows, index] * (
                self.s[index + 1] - self.s[index])
        return best_s, best_d

    def distance_to(self, xy: Any) -> np.ndarray:
        """Return the distance (K,) [m] of positions (K, 2) to the route."""
        return self.project(xy)[1]

    def min_self_distance(self, separation_m: float, spacing_m: float = 1.0) -> float:
        """Return the least distance [m] between route points far apart along the route.

        Points count when more than ``separation_m`` apart along the route (``inf`` if no such
        pair), sampled every ``spacing_m``.
        """
        stations = np.arange(0.0, self.length + 1e-9, spacing_m)
        xy = self.xy_at(stations)
        far = np.abs(stations[:, None] - stations[None, :]) > separation_m
        if not far.any():
            return math.inf
        dist = np.linalg.norm(xy[:, None] - xy[None], axis=2)
        return float(dist[far].min())

    def __repr__(self) -> str:
        return f'Route(length={self.length:.2f} m, waypoints={len(self.waypoints)})'


def _random_waypoints(rng: np.random.Generator, config: RouteConfig) -> np.ndarray:
    heading = rng.uniform(-math.pi, math.pi)
    points = [np.zeros(2)]
    travelled = 0.0
    while travelled < config.length_m + 2 * config.segment_m:
        step = config.segment_m * rng.uniform(0.7, 1.3)
        points.append(points[-1] + step * np.array([math.cos(heading), math.sin(heading)]))
        travelled += step
        heading += rng.uniform(-config.max_turn, config.max_turn)
    return np.array(points)


def make_route(seed: int | np.random.Generator, config: RouteConfig | None = None) -> Route:
    """Return the route a seed and a config define.

    :param seed: integer seed, or a numpy Generator to draw from
    :param config: route shape (default: a 100 m random route)
    :returns: the route, starting at the origin
    :raises ConfigError: no loop-free random route found in 200 attempts
    """
    config = config or RouteConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if config.kind == 'straight':
        return Route([[0.0, 0.0], [config.length_m, 0.0]], config.resolution_m)
    if config.kind == 's_curve':
        x = np.linspace(0.0, config.length_m * 1.5, max(8, int(config.length_m)))
        y = config.amplitude_m * np.sin(2 * math.pi * x / config.period_m)
        return Route(np.column_stack([x, y]), config.resolution_m, length_m=config.length_m)
    for _ in range(200):
        route = Route(_random_waypoints(rng, config), config.resolution_m,
                      length_m=config.length_m)
        if route.min_self_distance(math.pi * config.clearance_m) >= config.clearance_m:
            return route
    raise ConfigError(f'no loop-free route with clearance {config.clearance_m} m found: '
                      'lower clearance_m or max_turn')


def load_route(path: str | Path, resolution_m: float = 0.05,
               length_m: float | None = None) -> Route:
    """Return the route through the waypoints in a file.

    CSV: one ``x, y`` pair [m] per line (``#`` starts a comment; a header line is skipped);
    YAML: ``waypoints: [[x, y], ...]``.

    :param path: ``.csv``, ``.txt``, ``.yaml`` or ``.yml`` file
    :param resolution_m: dense sample spacing [m]
    :param length_m: cut the route at this length [m] (default: the whole path)
    :raises ConfigError: unreadable file or bad waypoints
    """
    file = Path(path)
    try:
        text = file.read_text()
    except OSError as error:
        raise ConfigError(f'{file}: cannot read route: {error}') from error
    if file.suffix in ('.yaml', '.yml'):
        import yaml
        try:
            document = yaml.safe_load(text)
            points = document['waypoints']
        except (yaml.YAMLError, TypeError, KeyError) as error:
            raise ConfigError(f'{file}: expected a YAML mapping with "waypoints": {error!r}') \
                from error
    else:
        points = []
        for number, line in enumerate(text.splitlines(), 1):
            line = line.split('#', 1)[0].strip()
            if not line:
                continue
            fields = [f for f in line.replace(',', ' ').split() if f]
            try:
                points.append([float(fields[0]), float(fields[1])])
            except (ValueError, IndexError) as error:
                if points or number > 1:
                    raise ConfigError(f'{file}:{number}: expected "x, y", got {line!r}') \
                        from error
    try:
        return Route(points, resolution_m, length_m=length_m)
    except ConfigError as error:
        raise ConfigError(f'{file}: {error}') from error
