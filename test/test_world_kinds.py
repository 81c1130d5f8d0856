"""World kinds: the street stays as it was; the indoor world keeps its walls off the route."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.indoor import IndoorConfig
from ltmap_ros.synth.route import RouteConfig
from ltmap_ros.synth.world import SKY, World, world_config, WorldConfig

INDOOR_SEEDS = range(5)


def _digest(world: World) -> str:
    """Return a digest of everything a world is made of (geometry, textures, features, route)."""
    h = hashlib.sha256()
    for b in world.boards:
        h.update(np.round(np.concatenate([b.center, b.axis_u, [b.width, b.height]]), 9)
                 .tobytes())
        h.update(b.kind.encode())
        for side in (0, 1):
            h.update(b.textures[side][0].tobytes())
            h.update(np.round(b.features[side], 9).tobytes())
    h.update(world.skyline.image.tobytes())
    h.update(world.ground.texture.tobytes())
    h.update(np.round(world.feature_points, 9).tobytes())
    h.update(np.round(world.route.points, 9).tobytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope='module')
def indoor() -> dict[int, World]:
    return {seed: World.from_seed(seed, world_config('indoor'), RouteConfig(length_m=100.0))
            for seed in INDOOR_SEEDS}


# The digests of main at 5de8d71, before the indoor kind existed. numpy's float64 sin/cos/exp
# differ in the last bit between CPUs (SVML on AVX-512, libm elsewhere), and a texture pixel
# that lands on a rounding edge changes seed 0's digest: the second one is what 5de8d71 gives
# on an AVX2 machine (AMD EPYC, numpy 2.4.6, checked on 2026-12-22).
STREET_DIGESTS = {0: {'ca5bff675d7c3a22', 'ef2b669cd9a05c48'}, 3: {'3809105acf3ccb4f'}}


@pytest.mark.parametrize('seed, length', [(0, 100.0), (3, 30.0)])
def test_street_worlds_are_the_same_as_before_world_kinds(seed: int, length: float) -> None:
    route = RouteConfig(length_m=length)
    digest = _digest(World.from_seed(seed, route_config=route))
    assert digest in STREET_DIGESTS[seed]
    assert _digest(World.from_seed(seed, world_config('street'), route)) == digest


def test_world_kind_is_checked() -> None:
    with pytest.raises(ConfigError, match='world kind'):
        world_config('cave')
    with pytest.raises(ConfigError, match='world kind'):
        WorldConfig(kind='cave')
    with pytest.raises(ConfigError, match='corridor_m'):
        IndoorConfig(corridor_m=(3.0, 2.0))


def test_indoor_world_is_deterministic_and_has_the_street_route(indoor: dict[int, World]
                                                                ) -> None:
    again = World.from_seed(2, world_config('indoor'), RouteConfig(length_m=100.0))
    assert _digest(again) == _digest(indoor[2])
    street = World.from_seed(2, route_config=RouteConfig(length_m=100.0))
    assert street.route.points.tobytes() == indoor[2].route.points.tobytes()
    assert _digest(indoor[3]) != _digest(indoor[2])


def _segment_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray
                      ) -> np.ndarray:
    """Exact distances (M,) between segments p[i]-q[i] (M, 2) and the one segment a-b."""
    def point_segment(x: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
        d = s1 - s0
        t = np.clip(np.sum((x - s0) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-18),
                    0.0, 1.0)
        return np.linalg.norm(x - (s0 + t[..., None] * d), axis=-1)

    def cross(o: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) \
            - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    a2, b2 = np.broadcast_to(a, p.shape), np.broadcast_to(b, p.shape)
    crossing = (np.sign(cross(p, q, a2)) * np.sign(cross(p, q, b2)) < 0) & \
        (np.sign(cross(a2, b2, p)) * np.sign(cross(a2, b2, q)) < 0)
    distance = np.minimum.reduce([point_segment(p, a2, b2), point_segment(q, a2, b2),
                                  point_segment(a2, p, q), point_segment(b2, p, q)])
    return np.where(crossing, 0.0, distance)


@pytest.mark.parametrize('seed', INDOOR_SEEDS)
def test_indoor_walls_and_furniture_keep_off_the_route(indoor: dict[int, World],
                                                       seed: int) -> None:
    world = indoor[seed]
    points = world.route.points
    p, q = points[:-1], points[1:]
    kinds = world.summary()['boards']
    assert kinds['wall'] > 60 and kinds.get('board', 0) + kinds.get('post', 0) > 0
    least = math.inf
    for board in world.boards:
        corners = board.corners()
        least = min(least, float(_segment_distance(p, q, corners[0, :2],
                                                   corners[1, :2]).min()))
        assert corners[:, 2].min() >= -1e-9
    # nothing crosses the route, nothing stands closer than the clearance
    assert least >= world.config.route_clearance_m - 1e-6


def _ray_hits(origins: np.ndarray, directions: np.ndarray, world: World,
              kinds: tuple[str, ...] = ('wall',)) -> np.ndarray:
    """Distance (K,) [m] along 2-D rays to the nearest footprint of the given kinds (inf)."""
    best = np.full(len(origins), np.inf)
    for board in world.boards:
        if board.kind not in kinds:
            continue
        a, b = board.corners()[0, :2], board.corners()[1, :2]
        e = b - a
        denominator = directions[:, 0] * e[1] - directions[:, 1] * e[0]
        with np.errstate(divide='ignore', invalid='ignore'):
            rel = a - origins
            t = (rel[:, 0] * e[1] - rel[:, 1] * e[0]) / denominator
            u = (rel[:, 0] * directions[:, 1] - rel[:, 1] * directions[:, 0]) / denominator
        hit = (np.abs(denominator) > 1e-12) & (t > 0) & (u >= -1e-9) & (u <= 1 + 1e-9)
        best = np.where(hit & (t < best), t, best)
    return best


@pytest.mark.parametrize('seed', INDOOR_SEEDS)
def test_the_route_runs_between_walls_closed_at_both_ends(indoor: dict[int, World],
                                                          seed: int) -> None:
    world = indoor[seed]
    route = world.route
    plan = IndoorConfig()
    s = np.arange(0.0, route.length, 1.0)
    xy = route.xy_at(s)
    heading = route.heading_at(s)
    left = np.column_stack([-np.sin(heading), np.cos(heading)])
    for side in (left, -left):
        hits = _ray_hits(xy, side, world)
        # sideways, a wall (or, where one was left out near a bend, the next) within 6 m
        assert np.mean(hits <= plan.hall_m[1] + 0.5) >= 0.95
        assert np.all(hits >= plan.corridor_m[0] - 0.3)
    ahead = np.array([[math.cos(route.heading_at(route.length)),
                       math.sin(route.heading_at(route.length))]])
    end = _ray_hits(route.xy_at(np.array([route.length])), ahead, world)
    start = _ray_hits(route.xy_at(np.array([0.0])), -np.array(
        [[math.cos(route.heading_at(0.0)), math.sin(route.heading_at(0.0))]]), world)
    assert end[0] == pytest.approx(plan.end_wall_m, abs=0.05)
    assert start[0] == pytest.approx(plan.end_wall_m, abs=0.05)


def test_indoor_world_has_nothing_at_infinity_and_everything_near(
        indoor: dict[int, World]) -> None:
    for world in indoor.values():
        assert not np.any(world.feature_landmark == SKY)
        assert world.skyline.features.shape == (0, 2)
        on_board = world.feature_points[world.feature_landmark >= 0]
        _, lateral = world.route.project(on_board[:, :2])
        plan = IndoorConfig()   # the farthest point: an end wall's corner in a hall
        assert lateral.max() <= math.hypot(plan.hall_m[1], plan.end_wall_m) + 0.01
        furniture = [b for b in world.boards if b.kind != 'wall']
        inside = world.floor_plan.inside(
            np.array([c[:2] for b in furniture for c in b.corners()[:2]]), 0.0)
        assert inside.all()


def test_indoor_frames_see_walls_all_round() -> None:
    from ltmap_ros.param_files import default_camera_yaml
    from ltmap_ros.synth.render import LABEL_SKY, Renderer
    from ltmap_ros.vision.camera import load_camera

    world = World.from_seed(1, world_config('indoor'), RouteConfig(length_m=20.0))
    camera = load_camera(str(default_camera_yaml()))
    renderer = Renderer(world, camera)
    mask = np.asarray(camera.valid_mask()) > 0
    base = np.asarray(camera.bearing_map(), dtype=float) @ np.asarray(
        camera.base_from_camera, dtype=float).T
    near_horizon = mask & (np.abs(base[..., 2]) < math.sin(math.radians(3.0)))
    for s in (2.0, 10.0, 18.0):
        labels = renderer.render(world.route.pose_at(s)).labels
        assert np.mean(labels[near_horizon] >= 0) >= 0.95  # walls, not sky, at eye level
        assert np.mean(labels[mask] == LABEL_SKY) < 0.5
