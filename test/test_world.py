"""The synthetic world and its routes: seeded, loop-free, smooth, with consistent ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.route import load_route, make_route, Route, RouteConfig
from ltmap_ros.synth.world import BoardBand, SKY, World, WorldConfig


@pytest.fixture(scope='module')
def world() -> World:
    return World.from_seed(5)


# ---------------------------------------------------------------------------- routes

@pytest.mark.parametrize('seed', range(6))
def test_random_route_is_100m_smooth_and_loop_free(seed: int) -> None:
    config = RouteConfig()
    route = make_route(seed, config)
    assert route.length == pytest.approx(100.0)
    np.testing.assert_allclose(route.points[0], [0.0, 0.0])
    assert route.min_self_distance(math.pi * config.clearance_m) >= config.clearance_m
    steps = np.linalg.norm(np.diff(route.points, axis=0), axis=1)
    assert steps.max() < 2 * config.resolution_m  # no jumps
    turn_rate = np.abs(np.diff(route.headings)) / np.diff(route.s)
    assert turn_rate.max() < 0.5  # [rad/m]: a radius of curvature of at least 2 m
    assert make_route(seed, config).points.tobytes() == route.points.tobytes()


def test_route_kinds_and_sampling() -> None:
    straight = make_route(0, RouteConfig(kind='straight', length_m=10.0))
    poses = straight.poses_along(3.0)
    assert [round(p.x, 9) for p in poses] == [0.0, 3.0, 6.0, 9.0, 10.0]
    assert all(abs(p.yaw) < 1e-9 for p in poses)
    back = straight.poses_along(3.0, reverse=True)
    assert back[0].x == pytest.approx(10.0) and abs(abs(back[0].yaw) - math.pi) < 1e-9
    curve = make_route(0, RouteConfig(kind='s_curve', length_m=60.0, amplitude_m=5.0))
    assert curve.length == pytest.approx(60.0)
    assert np.abs(curve.points[:, 1]).max() == pytest.approx(5.0, abs=0.2)
    s, d = curve.project(curve.xy_at(np.array([12.5, 40.0])) + [0.0, 0.0])
    np.testing.assert_allclose(s, [12.5, 40.0], atol=1e-6)
    np.testing.assert_allclose(d, 0.0, atol=1e-6)
    # a point 2 m to the side of a straight route
    s, d = straight.project([[4.0, 2.0]])
    assert s[0] == pytest.approx(4.0) and d[0] == pytest.approx(2.0)
    np.testing.assert_allclose(straight.xy_at(12.0, extrapolate=True), [12.0, 0.0])
    np.testing.assert_allclose(straight.xy_at(12.0), [10.0, 0.0])
    with pytest.raises(ConfigError):
        straight.poses_along(0.0)


def test_route_files(tmp_path: Path) -> None:
    csv = tmp_path / 'route.csv'
    csv.write_text('x, y\n0, 0\n10, 0  # east\n10, 10\n')
    route = load_route(csv)
    np.testing.assert_allclose(route.waypoints, [[0, 0], [10, 0], [10, 10]])
    assert 19.0 < route.length < 21.0
    yml = tmp_path / 'route.yaml'
    yml.write_text('waypoints: [[0, 0], [5, 0]]\n')
    assert load_route(yml).length == pytest.approx(5.0)
    assert load_route(yml, length_m=3.0).length == pytest.approx(3.0)
    (tmp_path / 'bad.csv').write_text('0, 0\nnot a number\n')
    with pytest.raises(ConfigError, match='bad.csv:2'):
        load_route(tmp_path / 'bad.csv')
    with pytest.raises(ConfigError, match='waypoints'):
        Route([[0.0, 0.0]])


@pytest.mark.parametrize('kwargs, match', [
    ({'kind': 'loop'}, 'kind'), ({'length_m': 0.0}, 'length_m'),
    ({'max_turn': 2.0}, 'max_turn'), ({'resolution_m': 5.0}, 'resolution_m'),
    ({'clearance_m': -1.0}, 'clearance_m'),
])
def test_route_config_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RouteConfig(**kwargs)


# ---------------------------------------------------------------------------- world

def test_world_is_deterministic_per_seed() -> None:
    short = RouteConfig(length_m=20.0)
    world, again = World.from_seed(5, route_config=short), World.from_seed(5, route_config=short)
    assert again.feature_points.tobytes() == world.feature_points.tobytes()
    assert again.skyline.image.tobytes() == world.skyline.image.tobytes()
    assert again.boards[3].textures[0][0].tobytes() == world.boards[3].textures[0][0].tobytes()
    other = World.from_seed(6, route_config=short)
    assert other.feature_points.shape != world.feature_points.shape or \
        not np.array_equal(other.feature_points, world.feature_points)
    assert not np.array_equal(other.route.points, world.route.points)


def test_boards_near_and_far_and_off_the_route(world: World) -> None:
    kinds = world.summary()['boards']
    assert set(kinds) == {'board', 'post', 'facade'}
    centers = world.board_centers()
    _, lateral = world.route.project(centers[:, :2])
    widths = np.array([b.width for b in world.boards])
    assert np.all(lateral - widths / 2 >= world.config.route_clearance_m - 1e-9)
    assert lateral.min() < 5.0 and lateral.max() > 40.0  # near and far
    for board in world.boards:
        assert abs(np.linalg.norm(board.axis_u) - 1) < 1e-12 and abs(board.axis_u[2]) < 1e-12
        assert board.corners()[:, 2].min() >= -1e-9  # stands on (or above) the ground
        np.testing.assert_allclose(board.frame @ board.frame.T, np.eye(3), atol=1e-12)


def test_feature_points_lie_on_their_boards(world: World) -> None:
    on_board = world.feature_landmark >= 0
    assert on_board.sum() > 1000
    for board in world.boards[::7]:
        mine = np.flatnonzero(world.feature_landmark == board.id)
        local = (world.feature_points[mine] - board.center) @ board.frame.T
        np.testing.assert_allclose(local[:, 2], 0.0, atol=1e-9)  # in the board's plane
        assert np.all(np.abs(local[:, 0]) <= board.width / 2 + 1e-9)
        assert np.all(np.abs(local[:, 1]) <= board.height / 2 + 1e-9)
        sides = world.feature_side[mine]
        assert set(np.unique(sides)) <= {-1, 0, 1} and np.sum(sides == 0) == 4  # 4 corners


def test_blob_centres_are_where_the_texture_has_its_blobs(world: World) -> None:
    # the texel under each feature centre differs from the board background
    checked = 0
    for board in world.boards[:20]:
        for which, (texture, features) in enumerate(zip(board.textures, board.features)):
            level0 = texture[0]
            texel = board.width / level0.shape[1]
            background = np.median(level0[[0, -1], :])
            sign = 1.0 if which == 0 else -1.0
            column = ((board.width / 2 - sign * features[:, 0]) / texel).astype(int)
            row = ((board.height / 2 - features[:, 1]) / texel).astype(int)
            values = level0[np.clip(row, 0, level0.shape[0] - 1),
                            np.clip(column, 0, level0.shape[1] - 1)]
            assert np.all(np.abs(values.astype(float) - background) > 30)
            checked += len(features)
    assert checked > 100


def test_skyline_features_are_unit_directions_above_the_horizon(world: World) -> None:
    sky = world.feature_landmark == SKY
    directions = world.feature_points[sky]
    assert len(directions) > 50
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)
    elevation = np.arcsin(directions[:, 2])
    assert elevation.min() >= -1e-12
    assert elevation.max() <= world.skyline.max_elevation
    assert world.skyline.image.shape[1] == round(2 * math.pi / world.skyline.resolution)


def test_ground_texture_is_smooth_and_tileable(world: World) -> None:
    texture = world.ground.texture.astype(float)
    gradient = np.abs(np.diff(texture, axis=1)).max()
    wrap = np.abs(texture[:, 0] - texture[:, -1]).max()
    assert gradient < 20 and wrap < 20  # below ORB's FAST threshold: no ground keypoints
    assert texture.std() > 3


def test_world_config_validation() -> None:
    with pytest.raises(ConfigError, match='width_m'):
        BoardBand(10.0, (1.0, 2.0), (2.0, 1.0), (1.0, 2.0))
    with pytest.raises(ConfigError, match='kind'):
        BoardBand(10.0, (1.0, 2.0), (1.0, 2.0), (1.0, 2.0), kind='tree')
    with pytest.raises(ConfigError, match='haze_distance_m'):
        WorldConfig(haze_distance_m=0.0)
    with pytest.raises(ConfigError, match='bands'):
        WorldConfig(bands=())
    small = World.from_seed(1, WorldConfig(bands=(BoardBand(10.0, (3.0, 5.0), (1.0, 1.5),
                                                            (1.0, 1.5)),)),
                            RouteConfig(kind='straight', length_m=20.0))
    assert 3 <= len(small.boards) <= 6  # 10 per 100 m over 20 m + 2 x 15 m margins
