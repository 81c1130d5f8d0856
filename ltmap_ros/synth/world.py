"""The synthetic world the catadioptric renderer draws, all made from one seed.

Textured boards and posts near and far along a route, a skyline panorama at infinity, and a
ground plane: the ``street`` kind (the default). The ``indoor`` kind (``world_config('indoor')``,
:mod:`ltmap_ros.synth.indoor`) puts walls 1.5-6 m from the same route instead, with furniture
and a plain sky (no skyline).

Every corner of every texture patch has a known 3-D position (or, for the skyline, a known
direction), so an ORB keypoint can be checked against the ground truth. Sizes in metres, angles
in radians. The world frame is REP-103 (z up); the ground is the plane z = 0.

    world = World.from_seed(7)                    # 100 m random route and its surroundings
    world.route, world.boards, world.skyline, world.ground
    world.feature_points, world.feature_landmark  # ground-truth corners (see World)
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Callable

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.indoor import check_pair as _check_pair, FloorPlan, IndoorConfig
from ltmap_ros.synth.route import check_range, make_route, Route, RouteConfig

SKY = -1  # landmark id of skyline features (they belong to no board)


@dataclass(frozen=True)
class BoardBand:
    """One population of boards, by lateral distance from the route.

    :param count_per_100m: boards per 100 m of route (plus the margins before and after) [-]
    :param distance_m: (min, max) lateral distance of the board centre from the route [m]
    :param width_m: (min, max) board width [m]
    :param height_m: (min, max) board height [m]
    :param bottom_m: (min, max) height of the lower edge above the ground [m]
    :param face_route: turn the board to face the route (within +-45 deg) instead of a random
        orientation
    :param kind: ``'board'``, ``'post'`` (a narrow, tall board with bands) or ``'facade'``
    """

    count_per_100m: float
    distance_m: tuple[float, float]
    width_m: tuple[float, float]
    height_m: tuple[float, float]
    bottom_m: tuple[float, float] = (0.0, 0.0)
    face_route: bool = False
    kind: str = 'board'

    def __post_init__(self) -> None:
        check_range('count_per_100m', self.count_per_100m, 0.0, 10_000.0)
        _check_pair('distance_m', self.distance_m, 0.0)
        _check_pair('width_m', self.width_m, 0.01)
        _check_pair('height_m', self.height_m, 0.01)
        _check_pair('bottom_m', self.bottom_m, 0.0)
        if self.kind not in ('board', 'post', 'facade'):
            raise ConfigError(f"board kind must be 'board', 'post' or 'facade', got "
                              f'{self.kind!r}')


WORLD_KINDS = ('street', 'indoor')


def _default_bands() -> tuple[BoardBand, ...]:
    return (
        BoardBand(45.0, (2.0, 8.0), (1.0, 2.4), (1.0, 2.2), (0.0, 1.2)),
        BoardBand(20.0, (2.0, 12.0), (0.25, 0.4), (2.5, 4.5), (0.0, 0.0), face_route=True,
                  kind='post'),
        BoardBand(25.0, (8.0, 25.0), (2.0, 5.0), (2.0, 4.0), (0.0, 2.0), face_route=True),
        BoardBand(12.0, (25.0, 70.0), (6.0, 14.0), (6.0, 16.0), (0.0, 0.0), face_route=True,
                  kind='facade'),
    )


def _indoor_bands() -> tuple[BoardBand, ...]:
    # furniture: cabinets, shelves and posters on stands, and pillars in the halls
    return (
        BoardBand(30.0, (1.5, 5.7), (0.5, 1.6), (0.6, 2.0), (0.0, 0.6), face_route=True),
        BoardBand(8.0, (1.8, 5.7), (0.3, 0.5), (2.5, 3.5), (0.0, 0.0), face_route=True,
                  kind='post'),
    )


def _place_band(rng: np.random.Generator, band: Any, length: float, margin: float,
                place: Callable[[float, float, float], bool]) -> None:
    """Place one band's boards along a route: draw candidate spots until enough are placed.

    The band's count per 100 m is taken over the route and ``margin`` [m] beyond each end; each
    attempt draws the arc length ``s`` [m], the side (+1 left, -1 right) and the lateral
    distance [m], in that order, and ``place(s, side, lateral)`` says whether a board stood
    there; at most 20 attempts per board.
    """
    count = int(round(band.count_per_100m * (length + 2 * margin) / 100.0))
    placed = 0
    for _ in range(20 * count):
        if placed >= count:
            break
        s = rng.uniform(-margin, length + margin)
        side = 1.0 if rng.random() < 0.5 else -1.0
        lateral = rng.uniform(*band.distance_m)
        placed += place(s, side, lateral)


@dataclass(frozen=True)
class WorldConfig:
    """What the world holds. Gray levels are 0..255.

    :param bands: the board populations
    :param margin_m: boards are also placed this far before the start and after the end [m]
    :param route_clearance_m: no board comes closer to the route than this [m]
    :param texel_m: finest texture resolution [m]; big boards get coarser texels
    :param max_texels: largest texture side [texels]
    :param blobs: (min, max) texture blobs (discs and small squares) per board side
    :param blob_radius: (min, max) blob radius as a fraction of the board's shorter side [-]
    :param square_fraction: fraction of the blobs drawn as squares instead of discs [-]
        (a square wider than a few pixels gives corner keypoints, not one at its centre)
    :param board_gray: (min, max) background gray of a board side [-]
    :param building_width: (min, max) skyline building width [rad]
    :param building_height: (min, max) skyline building height above the horizon [rad]
    :param building_gap: (min, max) azimuth gap between buildings [rad]
    :param window_size: (min, max) diameter of a (round) skyline window [rad]
    :param building_gray: (min, max) gray of a skyline building [-] (close to the sky's, so
        that the round windows, not the roof corners, make the strongest keypoints)
    :param sky_gray: (horizon, zenith) gray of the sky [-]
    :param ground_gray: mean gray of the ground [-]
    :param ground_contrast: standard deviation of the ground's smooth texture [gray levels]
    :param ground_texel_m: ground texture resolution [m]
    :param ground_tile_texels: side of the (repeating) ground texture tile [texels]
    :param haze_gray: gray the ground fades to towards the horizon [-]
    :param haze_distance_m: distance at which the ground is 63 % haze [m]
    :param kind: ``'street'`` (boards of ``bands`` along the route, a skyline of buildings) or
        ``'indoor'`` (walls of ``indoor``'s floor plan; ``bands`` is the furniture between the
        route and the walls; see :mod:`ltmap_ros.synth.indoor`)
    :param indoor: the floor plan of the indoor kind (unused by the street)
    :param skyline_buildings: draw the skyline's buildings (their corners and windows are
        features at infinity); without them the sky is plain and featureless
    """

    bands: tuple[BoardBand, ...] = field(default_factory=_default_bands)
    margin_m: float = 15.0
    route_clearance_m: float = 1.5
    texel_m: float = 0.01
    max_texels: int = 512
    blobs: tuple[int, int] = (20, 45)
    blob_radius: tuple[float, float] = (0.02, 0.06)
    square_fraction: float = 0.0
    board_gray: tuple[float, float] = (150.0, 200.0)
    building_width: tuple[float, float] = (math.radians(4.0), math.radians(16.0))
    building_height: tuple[float, float] = (math.radians(3.0), math.radians(14.0))
    building_gap: tuple[float, float] = (math.radians(2.0), math.radians(8.0))
    window_size: tuple[float, float] = (math.radians(1.2), math.radians(2.2))
    building_gray: tuple[float, float] = (150.0, 190.0)
    sky_gray: tuple[float, float] = (215.0, 185.0)
    ground_gray: float = 105.0
    ground_contrast: float = 10.0
    ground_texel_m: float = 0.05
    ground_tile_texels: int = 512
    haze_gray: float = 165.0
    haze_distance_m: float = 45.0
    kind: str = 'street'
    indoor: IndoorConfig = field(default_factory=IndoorConfig)
    skyline_buildings: bool = True

    def __post_init__(self) -> None:
        if self.kind not in WORLD_KINDS:
            raise ConfigError(f'world kind must be one of {WORLD_KINDS}, got {self.kind!r}')
        if not isinstance(self.indoor, IndoorConfig):
            raise ConfigError(f'WorldConfig.indoor must be an IndoorConfig, got '
                              f'{self.indoor!r}')
        if not self.bands or not all(isinstance(b, BoardBand) for b in self.bands):
            raise ConfigError('WorldConfig.bands must be a non-empty tuple of BoardBand')
        check_range('margin_m', self.margin_m, 0.0, 1000.0)
        check_range('route_clearance_m', self.route_clearance_m, 0.0, 100.0)
        check_range('texel_m', self.texel_m, 0.001, 1.0)
        check_range('max_texels', self.max_texels, 16, 4096)
        _check_pair('blobs', self.blobs, 0, 200)
        _check_pair('blob_radius', self.blob_radius, 0.005, 0.3)
        check_range('square_fraction', self.square_fraction, 0.0, 1.0)
        _check_pair('board_gray', self.board_gray, 0.0, 255.0)
        _check_pair('building_width', self.building_width, 1e-3, math.pi / 4)
        _check_pair('building_height', self.building_height, 1e-3, math.radians(60.0))
        _check_pair('building_gap', self.building_gap, 1e-3, math.pi / 4)
        _check_pair('window_size', self.window_size, 1e-3, math.radians(10.0))
        _check_pair('building_gray', self.building_gray, 0.0, 255.0)
        if not (isinstance(self.sky_gray, tuple) and len(self.sky_gray) == 2):
            raise ConfigError(f'sky_gray must be a (horizon, zenith) pair, got {self.sky_gray!r}')
        check_range('sky_gray[0]', self.sky_gray[0], 0.0, 255.0)
        check_range('sky_gray[1]', self.sky_gray[1], 0.0, 255.0)
        check_range('ground_gray', self.ground_gray, 0.0, 255.0)
        check_range('ground_contrast', self.ground_contrast, 0.0, 100.0)
        check_range('ground_texel_m', self.ground_texel_m, 0.001, 10.0)
        check_range('ground_tile_texels', self.ground_tile_texels, 16, 8192)
        check_range('haze_gray', self.haze_gray, 0.0, 255.0)
        check_range('haze_distance_m', self.haze_distance_m, 0.0, 1e6, low_open=True)


def world_config(kind: str = 'street') -> WorldConfig:
    """Return the contents of a world kind.

    :param kind: ``'street'`` (the default :class:`WorldConfig`: boards, posts and facades at
        every range, a skyline) or ``'indoor'`` (corridors and halls with walls 1.5-6 m from
        the route, furniture, a plain sky and no skyline: no landmark at infinity, few far)
    :raises ConfigError: for another kind
    """
    if kind == 'street':
        return WorldConfig()
    if kind == 'indoor':
        return WorldConfig(bands=_indoor_bands(), margin_m=IndoorConfig().end_wall_m,
                           route_clearance_m=1.2, kind='indoor', skyline_buildings=False)
    raise ConfigError(f'world kind must be one of {WORLD_KINDS}, got {kind!r}')


@dataclass(frozen=True, eq=False)
class Board:
    """A flat, double-sided, textured rectangle standing upright.

    Board coordinates: ``s`` along ``axis_u`` and ``v`` up, both from the centre [m]; the front
    side faces ``normal`` (= up x axis_u). Each side's texture is stored as seen by a viewer on
    that side (the back is not a mirror image of the front).

    :param id: landmark id (index in ``World.boards``)
    :param center: (3,) world position of the centre [m]
    :param axis_u: (3,) horizontal unit vector along the width
    :param width: [m]
    :param height: [m]
    :param kind: ``'board'``, ``'post'``, ``'facade'`` or ``'wall'`` (an indoor wall panel)
    :param textures: (front, back): each a tuple of mip levels, uint8, level 0 the finest
    :param features: (front, back): (k, 2) ``(s, v)`` [m] of the blob centres on that side,
        in the front side's board coordinates
    """

    id: int  # noqa: A003 (a public field: the landmark id)
    center: np.ndarray
    axis_u: np.ndarray
    width: float
    height: float
    kind: str
    textures: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]] = field(repr=False)
    features: tuple[np.ndarray, np.ndarray] = field(repr=False)

    @property
    def normal(self) -> np.ndarray:
        """(3,) horizontal unit normal of the front side."""
        return np.cross(np.array([0.0, 0.0, 1.0]), self.axis_u)

    @property
    def frame(self) -> np.ndarray:
        """(3, 3) board-from-world rotation: rows ``axis_u``, up, ``normal``."""
        return np.vstack([self.axis_u, [0.0, 0.0, 1.0], self.normal])

    def to_world(self, sv: np.ndarray, depth: float = 0.0) -> np.ndarray:
        """Return world points (k, 3) [m] of board coordinates ``(s, v)`` (k, 2)."""
        sv = np.atleast_2d(np.asarray(sv, dtype=float))
        return (self.center + sv[:, :1] * self.axis_u + sv[:, 1:2] * np.array([0.0, 0.0, 1.0])
                + depth * self.normal)

    def corners(self) -> np.ndarray:
        """(4, 3) world corners [m]."""
        w, h = self.width / 2, self.height / 2
        return self.to_world(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]))


@dataclass(frozen=True, eq=False)
class Skyline:
    """A panorama at infinity: buildings with windows under a smooth sky.

    :param image: (rows, cols) uint8; column ``c`` is azimuth ``c * resolution`` (world frame,
        counter-clockwise from +x), row ``r`` is elevation ``top - r * resolution``
    :param resolution: angular size of one panorama pixel [rad]
    :param top: elevation of row 0 [rad]
    :param features: (k, 2) ``(azimuth, elevation)`` [rad] of the buildings' corners and the
        windows' centres
    :param sky_column: (rows,) uint8 gray of the open sky in each row (no building)
    :param max_elevation: elevation above which the panorama is open sky only [rad]
    """

    image: np.ndarray = field(repr=False)
    resolution: float
    top: float
    features: np.ndarray = field(repr=False)
    sky_column: np.ndarray = field(repr=False)
    max_elevation: float


@dataclass(frozen=True, eq=False)
class Ground:
    """The ground plane z = 0: a repeating smooth texture fading into haze with distance.

    :param texture: (n, n) uint8 tile; texel ``(i, j)`` covers world ``x`` in
        ``[j, j + 1) * texel_m`` and ``y`` in ``[i, i + 1) * texel_m``, repeated
    :param texel_m: [m]
    :param haze_gray: gray at infinity [-]
    :param haze_distance_m: ground weight is ``exp(-distance / haze_distance_m)`` [m]
    """

    texture: np.ndarray = field(repr=False)
    texel_m: float
    haze_gray: float
    haze_distance_m: float


# ---------------------------------------------------------------------------- textures

def _mip_levels(texture: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return the texture and its 2x box-filtered reductions down to a few texels."""
    import cv2
    levels = [texture]
    while min(levels[-1].shape) >= 8:
        h, w = levels[-1].shape
        levels.append(cv2.resize(levels[-1], ((w + 1) // 2, (h + 1) // 2),
                                 interpolation=cv2.INTER_AREA))
    for level in levels:
        level.setflags(write=False)
    return tuple(levels)


def _blob_texture(rng: np.random.Generator, nx: int, ny: int, config: WorldConfig,
                  kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Return a texture (ny, nx) of blobs and their centres (k, 2).

    Blobs are discs and small squares, anti-aliased; the centres are continuous texel
    coordinates ``(column, row)`` from the top-left corner.

    Blobs are symmetric, so a corner detector such as FAST fires at their centres (at the
    pyramid level where they are a few pixels wide): the centres are the ground truth.
    """
    import cv2
    background = rng.uniform(*config.board_gray)
    texture = np.full((ny, nx), background, dtype=np.float32)
    shift = 4  # sub-texel drawing precision: 1/16 texel
    unit = 1 << shift
    side = min(nx, ny)
    if kind == 'post':  # a column of discs down the middle
        radius = 0.32 * nx
        count = max(1, int((ny - 2 * radius) // (3.0 * radius)))
        spacing = (ny - 2 * radius) / max(count, 1)
        centres = np.column_stack([np.full(count, nx / 2.0),
                                   radius + spacing * (np.arange(count) + 0.5)])
        radii = np.full(count, radius) * rng.uniform(0.8, 1.0, count)
        squares = np.zeros(count, dtype=bool)
    else:
        # a jittered grid: one cell per blob, kept with some probability, each blob inside its
        # own cell with a margin, so blobs never touch and no rejection loop is needed
        target = int(rng.integers(config.blobs[0], config.blobs[1] + 1))
        keep = 0.7
        cells = max(1.0, target / keep)
        columns = max(1, int(round(math.sqrt(cells * nx / ny))))
        rows = max(1, int(round(cells / columns)))
        cell_w, cell_h = nx / columns, ny / rows
        col, row = (grid.ravel() for grid in np.meshgrid(np.arange(columns), np.arange(rows)))
        present = rng.random(len(col)) < keep
        low, high = config.blob_radius
        radii = np.minimum(rng.uniform(low, high, len(col)) * side,
                           0.3 * min(cell_w, cell_h))
        square = rng.random(len(col)) < config.square_fraction
        reach = radii * np.where(square, math.sqrt(2.0), 1.0)
        room_x = np.maximum(cell_w - 2 * (reach + 0.1 * cell_w), 0.0)
        room_y = np.maximum(cell_h - 2 * (reach + 0.1 * cell_h), 0.0)
        cx = (col + 0.5) * cell_w + (rng.random(len(col)) - 0.5) * room_x
        cy = (row + 0.5) * cell_h + (rng.random(len(col)) - 0.5) * room_y
        fits = present & (radii >= 1.0)  # at least a texel
        centres = np.column_stack([cx[fits], cy[fits]]).reshape(-1, 2)
        radii = radii[fits]
        squares = square[fits]
    for (x, y), radius, square in zip(centres, radii, squares):
        gray = _contrasting_gray(rng, background)
        # cv2 draws with pixel centres at integers: texel column j spans [j, j + 1)
        px, py = (x - 0.5) * unit, (y - 0.5) * unit
        if square:
            half = radius * unit
            corners = np.array([[px - half, py - half], [px + half, py - half],
                                [px + half, py + half], [px - half, py + half]])
            cv2.fillPoly(texture, [np.rint(corners).astype(np.int32)], gray, cv2.LINE_AA, shift)
        else:
            cv2.circle(texture, (int(round(px)), int(round(py))), int(round(radius * unit)),
                       gray, -1, cv2.LINE_AA, shift)
    return np.clip(np.rint(texture), 0, 255).astype(np.uint8), centres


def _contrasting_gray(rng: np.random.Generator, background: float) -> float:
    """Return a blob gray at least 60 levels from the background: dark or bright."""
    dark = rng.uniform(15.0, 70.0)
    bright = rng.uniform(185.0, 245.0)
    choices = [g for g in (dark, bright) if abs(g - background) >= 60.0]
    return float(choices[int(rng.integers(len(choices)))]) if choices else dark


def _periodic_smooth_noise(rng: np.random.Generator, n: int, sigmas: tuple[float, ...]
                           ) -> np.ndarray:
    """Zero-mean, unit-variance smooth noise on an (n, n) torus (sum of Gaussian octaves)."""
    freq = np.fft.fftfreq(n)
    f2 = freq[:, None] ** 2 + freq[None, :] ** 2
    total = np.zeros((n, n))
    for sigma in sigmas:
        white = np.fft.fft2(rng.standard_normal((n, n)))
        octave = np.real(np.fft.ifft2(white * np.exp(-2.0 * (math.pi * sigma) ** 2 * f2)))
        total += octave / max(octave.std(), 1e-12)
    return (total - total.mean()) / max(total.std(), 1e-12)


# ---------------------------------------------------------------------------- the world

class World:
    """Boards, posts and facades along a route, a skyline and a ground, from one seed.

    Ground-truth feature arrays (one row per texture corner; the renderer checks which are
    seen):

    * ``feature_points`` (K, 3) world positions [m]; skyline rows hold unit directions
    * ``feature_landmark`` (K,) board id, or :data:`SKY` for the skyline (at infinity)
    * ``feature_side`` (K,) +1 seen from the front side, -1 from the back, 0 from both

    :param route: the route the world is built around
    :param config: contents
    :param seed: seed of the boards, skyline and ground
    """

    def __init__(self, route: Route, config: WorldConfig | None = None, seed: int = 0) -> None:
        self.route = route
        self.config = config or WorldConfig()
        self.seed = int(seed)
        streams = [np.random.default_rng(s)
                   for s in np.random.SeedSequence([self.seed, 0x5EED]).spawn(3)]
        self.floor_plan: FloorPlan | None = None  # the indoor kind's (set by _make_indoor)
        self.boards: list[Board] = self._make_boards(streams[0])
        self.skyline: Skyline = self._make_skyline(streams[1])
        self.ground: Ground = self._make_ground(streams[2])
        self._collect_features()

    @classmethod
    def from_seed(cls, seed: int, config: WorldConfig | None = None,
                  route_config: RouteConfig | None = None, route: Route | None = None) -> World:
        """Return the world (and its route) that ``seed`` makes.

        :param seed: integer seed: fixes the route (unless ``route`` is given) and the world
        :param config: contents (default :class:`WorldConfig`)
        :param route_config: route shape (default: 100 m random route)
        :param route: use this route instead of making one
        """
        if route is None:
            route = make_route(np.random.default_rng([int(seed), 0x0A7E]), route_config)
        return cls(route, config, seed)

    # ---------------------------------------------------------------- boards

    def _make_boards(self, rng: np.random.Generator) -> list[Board]:
        if self.config.kind == 'indoor':
            return self._make_indoor(rng)
        config = self.config
        route = self.route
        boards: list[Board] = []
        for band in config.bands:
            def place(s: float, side: float, lateral: float, band: Any = band) -> bool:
                foot = route.xy_at(s, extrapolate=True)
                heading = route.heading_at(s)
                normal = np.array([-math.sin(heading), math.cos(heading)])
                xy = foot + side * lateral * normal
                width = rng.uniform(*band.width_m)
                height = rng.uniform(*band.height_m)
                bottom = rng.uniform(*band.bottom_m)
                if band.face_route:
                    toward = math.atan2(foot[1] - xy[1], foot[0] - xy[0])
                    facing = toward + rng.uniform(-math.pi / 4, math.pi / 4)
                else:
                    facing = rng.uniform(-math.pi, math.pi)
                # clearance: the board's footprint must stay off the route
                _, distance = route.project(xy[None])
                if distance[0] - width / 2 < config.route_clearance_m:
                    return False
                center = np.array([xy[0], xy[1], bottom + height / 2])
                # the front normal points along `facing`: axis_u is it turned by -90 deg
                axis_u = np.array([math.sin(facing), -math.cos(facing), 0.0])
                boards.append(self._make_board(rng, len(boards), center, axis_u, width,
                                               height, band.kind))
                return True

            _place_band(rng, band, route.length, config.margin_m, place)
        return boards

    def _make_indoor(self, rng: np.random.Generator) -> list[Board]:
        """Return the walls of the floor plan, then the furniture of ``bands`` inside them."""
        config = self.config
        route = self.route
        plan = FloorPlan(route, config.indoor, rng, config.route_clearance_m)
        self.floor_plan = plan
        boards: list[Board] = []
        for panel in plan.panels:
            along = panel.b - panel.a
            width = float(np.linalg.norm(along))
            axis_u = np.array([along[0] / width, along[1] / width, 0.0])
            middle = (panel.a + panel.b) / 2
            if np.dot(np.cross([0.0, 0.0, 1.0], axis_u)[:2], panel.toward - middle) < 0:
                axis_u = -axis_u  # the front faces the route
            center = np.array([middle[0], middle[1], panel.height_m / 2])
            boards.append(self._make_board(rng, len(boards), center, axis_u, width,
                                           panel.height_m, 'wall'))
        gap = config.indoor.furniture_wall_gap_m
        for band in config.bands:
            def place(s: float, side: float, lateral: float, band: Any = band) -> bool:
                xy = plan.offset(s, side, lateral)
                width = rng.uniform(*band.width_m)
                height = rng.uniform(*band.height_m)
                bottom = rng.uniform(*band.bottom_m)
                foot = route.xy_at(s, extrapolate=True)
                facing = math.atan2(foot[1] - xy[1], foot[0] - xy[0])
                if band.face_route:
                    facing += rng.uniform(-math.pi / 4, math.pi / 4)
                else:
                    facing = rng.uniform(-math.pi, math.pi)
                axis_u = np.array([math.sin(facing), -math.cos(facing), 0.0])
                ends = np.array([xy + width / 2 * axis_u[:2], xy - width / 2 * axis_u[:2]])
                if lateral > float(plan.wall_distance(s, side)[0]) - gap \
                        or not plan.inside(ends, gap).all() \
                        or plan.footprint_clearance(ends[0], ends[1]) < config.route_clearance_m:
                    return False
                center = np.array([xy[0], xy[1], bottom + height / 2])
                boards.append(self._make_board(rng, len(boards), center, axis_u, width,
                                               height, band.kind))
                return True

            _place_band(rng, band, route.length, config.margin_m, place)
        return boards

    def _make_board(self, rng: np.random.Generator, index: int, center: np.ndarray,
                    axis_u: np.ndarray, width: float, height: float, kind: str) -> Board:
        config = self.config
        texel = max(config.texel_m, max(width, height) / config.max_texels)
        nx = max(8, int(round(width / texel)))
        ny = max(8, int(round(height / texel)))
        bottom = center[2] - height / 2
        width, height = nx * texel, ny * texel  # whole texels; the lower edge stays put
        center = np.array([center[0], center[1], bottom + height / 2])
        textures = []
        features = []
        for side in (1.0, -1.0):
            texture, centres = _blob_texture(rng, nx, ny, config, kind)
            textures.append(_mip_levels(texture))
            # texel columns count from the viewer's left, rows from the top; the front
            # viewer's left is +axis_u, the back viewer's left is -axis_u
            features.append(np.column_stack([side * (width / 2 - centres[:, 0] * texel),
                                             height / 2 - centres[:, 1] * texel]))
        return Board(id=index, center=center, axis_u=axis_u, width=width, height=height,
                     kind=kind, textures=(textures[0], textures[1]),
                     features=(features[0], features[1]))

    # ---------------------------------------------------------------- skyline and ground

    def _make_skyline(self, rng: np.random.Generator) -> Skyline:
        import cv2
        config = self.config
        resolution = math.radians(0.2)
        top = math.radians(90.0)
        bottom = -math.radians(2.0)  # a few rows below the horizon for interpolation
        cols = int(round(2 * math.pi / resolution))
        rows = int(round((top - bottom) / resolution)) + 1
        elevation = top - np.arange(rows) * resolution
        horizon_gray, zenith_gray = config.sky_gray
        sky = horizon_gray + (zenith_gray - horizon_gray) * np.sin(np.clip(elevation, 0, None))
        image: np.ndarray = np.repeat(sky[:, None], cols, axis=1).astype(np.float32)
        horizon_row = int(round(top / resolution))  # row of elevation 0
        features: list[tuple[float, float]] = []
        highest_row = horizon_row
        azimuth = rng.uniform(0.0, 2 * math.pi)
        end = azimuth + 2 * math.pi - config.building_gap[0]
        while config.skyline_buildings:
            width = rng.uniform(*config.building_width)
            if azimuth + width > end:
                break
            height = rng.uniform(*config.building_height)
            c0 = int(round(azimuth / resolution))
            c1 = int(round((azimuth + width) / resolution))
            r0 = horizon_row - int(round(height / resolution))
            gray = rng.uniform(*config.building_gray)
            block = np.arange(c0, c1) % cols
            image[r0:, block] = gray
            highest_row = min(highest_row, r0)
            # pixel (r, c) of the panorama is centred on azimuth c * resolution and elevation
            # top - r * resolution: a block of pixels reaches half a pixel beyond its centres
            a0, a1 = (c0 - 0.5) * resolution, (c1 - 0.5) * resolution
            e_top = (horizon_row - r0 + 0.5) * resolution
            features += [(a0, e_top), (a1, e_top), (a0, 0.0), (a1, 0.0)]
            # windows on a grid, each present with probability 0.6
            size = rng.uniform(*config.window_size)
            pitch_px = int(round(size * 1.8 / resolution))
            size_px = int(round(size / resolution))
            n_cols = max(0, (c1 - c0 - size_px // 2) // pitch_px)
            n_rows = max(0, (horizon_row - r0 - size_px // 2) // pitch_px)
            window_gray = _contrasting_gray(rng, gray)
            for wr in range(n_rows):
                for wc in range(n_cols):
                    if rng.random() >= 0.6:
                        continue
                    wc0 = c0 + (c1 - c0 - n_cols * pitch_px) // 2 + wc * pitch_px \
                        + (pitch_px - size_px) // 2
                    wr0 = r0 + (horizon_row - r0 - n_rows * pitch_px) // 2 + wr * pitch_px \
                        + (pitch_px - size_px) // 2
                    centre_c = wc0 + (size_px - 1) / 2.0
                    centre_r = wr0 + (size_px - 1) / 2.0
                    columns = np.arange(wc0 - 1, wc0 + size_px + 1)
                    rows_w = np.arange(wr0 - 1, wr0 + size_px + 1)
                    # an anti-aliased disc (coverage of each pixel by the window's circle)
                    distance = np.hypot(columns[None, :] - centre_c, rows_w[:, None] - centre_r)
                    cover = np.clip(size_px / 2.0 + 0.5 - distance, 0.0, 1.0)
                    patch = image[rows_w[:, None], columns[None, :] % cols]
                    image[rows_w[:, None], columns[None, :] % cols] = \
                        patch + cover * (window_gray - patch)
                    # a round window is a blob: its centre is the feature
                    features.append((centre_c * resolution, (horizon_row - centre_r) * resolution))
            azimuth += width + rng.uniform(*config.building_gap)
        # a slight blur: the panorama is sampled below its resolution near the horizon
        image = cv2.GaussianBlur(np.concatenate([image[:, -8:], image, image[:, :8]], axis=1),
                                 (0, 0), 0.5)[:, 8:-8]
        pano = np.clip(np.rint(image), 0, 255).astype(np.uint8)
        pano.setflags(write=False)
        sky_column = np.clip(np.rint(sky), 0, 255).astype(np.uint8)
        sky_column.setflags(write=False)
        feats = np.array(features, dtype=float).reshape(-1, 2)
        feats[:, 0] %= 2 * math.pi
        # open sky from a few rows above the highest roof (the blur reaches 2 rows)
        max_elevation = (horizon_row - highest_row + 3) * resolution
        return Skyline(image=pano, resolution=resolution, top=top, features=feats,
                       sky_column=sky_column, max_elevation=max_elevation)

    def _make_ground(self, rng: np.random.Generator) -> Ground:
        config = self.config
        n = int(config.ground_tile_texels)
        texel = config.ground_texel_m
        sigmas = tuple(s / texel for s in (0.3, 1.0, 3.0))  # smooth at 0.3, 1 and 3 m
        noise = _periodic_smooth_noise(rng, n, sigmas)
        texture = np.clip(np.rint(config.ground_gray + config.ground_contrast * noise), 0, 255)
        texture = texture.astype(np.uint8)
        texture.setflags(write=False)
        return Ground(texture=texture, texel_m=texel, haze_gray=config.haze_gray,
                      haze_distance_m=config.haze_distance_m)

    # ---------------------------------------------------------------- ground truth

    def _collect_features(self) -> None:
        points, landmark, side = [], [], []
        for board in self.boards:
            for which, sign in ((0, 1), (1, -1)):
                sv = board.features[which]
                if len(sv):
                    points.append(board.to_world(sv))
                    landmark.append(np.full(len(sv), board.id))
                    side.append(np.full(len(sv), sign))
            points.append(board.corners())
            landmark.append(np.full(4, board.id))
            side.append(np.zeros(4, dtype=int))
        az, el = self.skyline.features.T
        directions = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                      np.sin(el)])
        points.append(directions)
        landmark.append(np.full(len(directions), SKY))
        side.append(np.zeros(len(directions), dtype=int))
        self.feature_points: np.ndarray = np.vstack(points)
        self.feature_landmark: np.ndarray = np.concatenate(landmark).astype(np.int64)
        self.feature_side: np.ndarray = np.concatenate(side).astype(np.int8)
        for array in (self.feature_points, self.feature_landmark, self.feature_side):
            array.setflags(write=False)

    def board_centers(self) -> np.ndarray:
        """(N, 3) world positions of the board centres [m]."""
        return np.array([b.center for b in self.boards]).reshape(-1, 3)

    def summary(self) -> dict[str, Any]:
        """Return counts of what the world holds (for reports and tests)."""
        kinds: dict[str, int] = {}
        for board in self.boards:
            kinds[board.kind] = kinds.get(board.kind, 0) + 1
        return {'seed': self.seed, 'route_length_m': self.route.length, 'boards': kinds,
                'features': int(len(self.feature_points)),
                'skyline_features': int(np.sum(self.feature_landmark == SKY))}

    def __repr__(self) -> str:
        return (f'World(seed={self.seed}, route={self.route!r}, boards={len(self.boards)}, '
                f'features={len(self.feature_points)})')
