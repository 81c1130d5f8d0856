"""Render the synthetic world into any camera model, with the ground truth of what was drawn.

``Renderer(world, camera, options).render(pose)`` works from the camera's ``bearing_map()``
(computed once): the skyline is an azimuth/elevation look-up in the panorama, the ground a
ray-plane intersection into a repeating texture fading into haze, and the boards are filled as
projected polygons into an id buffer (painter's order), then textured by intersecting each
board pixel's ray with its plane and sampling a mip level (chosen by distance) of an atlas
holding every board texture, all in one ``cv2.remap``. On level poses (no roll or pitch, the
usual ground robot) the per-pixel azimuth, elevation and ground geometry are precomputed and a
frame only shifts them, so a frame costs a few passes over the image plus its board pixels.

The result carries the image, the bearing of every board drawn, and every ground-truth feature
point (texture corner) that is visible: its bearing in ``base_link``, its pixel and its id.
:func:`feature_accuracy` matches detected keypoints to those points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Callable

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.synth.kinematics import Pose
from ltmap_ros.synth.route import check_range
from ltmap_ros.synth.world import SKY, World

# Labels of the per-pixel id buffer besides board ids (>= 0).
LABEL_SKY = SKY
LABEL_GROUND = -2
LABEL_OCCLUDER = -3
LABEL_INVALID = -4

_OUTLINE_SAMPLES = 8  # samples per board edge for the projected outline polygon
_MAX_BOARD_RADIUS = math.radians(60.0)  # larger angular radius: ray-test the whole image
_SMALL_BOARD_RADIUS = math.radians(2.5)  # smaller angular radius: project the corners only


@dataclass(frozen=True)
class RenderOptions:
    """How images are made.

    :param camera_offset_m: camera centre in ``base_link`` [m] (x, y, z)
    :param noise_std: standard deviation of additive Gaussian pixel noise [gray levels], >= 0
    :param blur_sigma_px: Gaussian blur of the optics [px], >= 0 (0: none)
    :param brightness_gain: multiplies the scene's gray levels [-], > 0
    :param brightness_offset: added to the scene's gray levels [gray levels]
    :param occluders: number of occluding sectors (e.g. people next to the robot) drawn at
        random azimuths in each frame, >= 0
    :param occluder_width: azimuth width of one occluder [rad], in (0, pi]
    :param occluder_top: elevation of an occluder's top edge in ``base_link`` [rad]
    :param occluder_gray: gray of the occluders [-]
    :param max_distance_m: boards farther than this from the camera are not drawn [m]
    :param invalid_gray: gray of the pixels that see no world (mirror border, camera) [-]
    :param seed: seed of the noise and of the occluder positions
    """

    camera_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.8)
    noise_std: float = 2.0
    blur_sigma_px: float = 0.6
    brightness_gain: float = 1.0
    brightness_offset: float = 0.0
    occluders: int = 0
    occluder_width: float = math.radians(20.0)
    occluder_top: float = math.radians(35.0)
    occluder_gray: float = 35.0
    max_distance_m: float = 150.0
    invalid_gray: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        offset = tuple(float(v) for v in self.camera_offset_m)
        if len(offset) != 3 or not all(math.isfinite(v) for v in offset):
            raise ConfigError(f'camera_offset_m must be 3 finite numbers [m], got '
                              f'{self.camera_offset_m!r}')
        object.__setattr__(self, 'camera_offset_m', offset)
        check_range('noise_std', self.noise_std, 0.0, 100.0)
        check_range('blur_sigma_px', self.blur_sigma_px, 0.0, 20.0)
        check_range('brightness_gain', self.brightness_gain, 0.0, 10.0, low_open=True)
        check_range('brightness_offset', self.brightness_offset, -255.0, 255.0)
        if isinstance(self.occluders, bool) or not isinstance(self.occluders, int) \
                or not 0 <= self.occluders <= 16:
            raise ConfigError(f'occluders must be an integer in [0, 16], got {self.occluders!r}')
        check_range('occluder_width', self.occluder_width, 0.0, math.pi, low_open=True)
        check_range('occluder_top', self.occluder_top, -math.pi / 2, math.pi / 2)
        check_range('occluder_gray', self.occluder_gray, 0.0, 255.0)
        check_range('max_distance_m', self.max_distance_m, 0.0, 1e6, low_open=True)
        check_range('invalid_gray', self.invalid_gray, 0.0, 255.0)


class RenderResult:
    """One rendered frame and its ground truth.

    The feature ground truth (``feature_*``) is worked out on first access, so a closed-loop
    simulation that only needs the image does not pay for it.

    :param image: (H, W) uint8
    :param landmark_ids: (M,) ids of the boards with at least one visible pixel
    :param landmark_bearings: (M, 3) unit bearings of those boards' centres in ``base_link``
    :param landmark_distances: (M,) camera-to-centre distances [m]
    :param labels: (H, W) int16: board id, or -1 sky, -2 ground, -3 occluder, -4 no world
    :param pose: the pose rendered
    :param ground_truth: callable returning ``(feature_ids, feature_pixels, feature_bearings)``
    """

    def __init__(self, image: np.ndarray, landmark_ids: np.ndarray,
                 landmark_bearings: np.ndarray, landmark_distances: np.ndarray,
                 labels: np.ndarray, pose: Pose,
                 ground_truth: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]],
                 feature_landmarks: np.ndarray) -> None:
        self.image = image
        self.landmark_ids = landmark_ids
        self.landmark_bearings = landmark_bearings
        self.landmark_distances = landmark_distances
        self.labels = labels
        self.pose = pose
        self._ground_truth = ground_truth
        self._all_landmarks = feature_landmarks
        self._features: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _computed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._features is None:
            self._features = self._ground_truth()
        return self._features

    @property
    def feature_ids(self) -> np.ndarray:
        """(K,) indices into ``world.feature_points`` of the visible corners."""
        return self._computed()[0]

    @property
    def feature_pixels(self) -> np.ndarray:
        """(K, 2) pixels (u, v) of the visible corners [px]."""
        return self._computed()[1]

    @property
    def feature_bearings(self) -> np.ndarray:
        """(K, 3) unit bearings of the visible corners in ``base_link``."""
        return self._computed()[2]

    @property
    def feature_landmark(self) -> np.ndarray:
        """(K,) board id of each visible corner, or ``SKY`` (-1) for the skyline's."""
        return self._all_landmarks[self.feature_ids]

    def __repr__(self) -> str:
        return (f'RenderResult(image={self.image.shape}, landmarks={len(self.landmark_ids)}, '
                f'pose={self.pose!r})')


class Renderer:
    """Draws a :class:`~ltmap_ros.synth.world.World` as seen by a camera on the robot.

    :param world: what to draw
    :param camera: any camera model with ``bearing_map()``, ``valid_mask()``,
        ``bearing_to_pixel()`` and ``base_from_camera`` (see ``ltmap_ros.vision.camera``)
    :param options: image options
    """

    def __init__(self, world: World, camera: Any, options: RenderOptions | None = None) -> None:
        import cv2

        self._cv2 = cv2
        self.world = world
        self.camera = camera
        self.options = options or RenderOptions()
        self.height, self.width = int(camera.height), int(camera.width)
        mask = np.asarray(camera.valid_mask()) > 0
        bearings_cam = np.asarray(camera.bearing_map(), dtype=float)
        self._base_from_camera = np.asarray(camera.base_from_camera, dtype=float)
        base = bearings_cam @ self._base_from_camera.T
        base[~mask] = (1.0, 0.0, 0.0)  # any unit vector: these pixels are masked at the end
        self._valid = mask
        self._mask_u8 = mask.astype(np.uint8)
        self._invalid_image = np.full((self.height, self.width),
                                      int(round(self.options.invalid_gray)), dtype=np.uint8)
        self._base = base.astype(np.float32)  # (H, W, 3) base_link direction of each pixel
        self._offset = np.array(self.options.camera_offset_m)
        self._pixel_angle = self._pixel_angles(base, mask)
        self._rng = np.random.default_rng(self.options.seed)
        self._noise = self._noise_bank()
        self._valid_index = np.flatnonzero(mask.reshape(-1))
        self._invalid_index = np.flatnonzero(~mask.reshape(-1))
        sky = world.skyline
        # the panorama twice over (plus a column) so that azimuth + yaw, shifted by one turn,
        # always falls inside it: remap's in-range path is many times faster than its wrap
        self._sky_twice = np.ascontiguousarray(
            np.concatenate([sky.image, sky.image, sky.image[:, :1]], axis=1))
        # the ground tile with its first row and column repeated after the last (periodic
        # bilinear interpolation after a modulo)
        self._ground_tile = np.ascontiguousarray(
            np.pad(world.ground.texture, ((0, 1), (0, 1)), mode='wrap'))
        self._prepare_level(base.reshape(-1, 3)[self._valid_index])
        self._valid_flat = mask.reshape(-1)
        self._base_flat = self._base.reshape(-1, 3)
        self._base_columns = tuple(np.ascontiguousarray(self._base_flat[:, i]) for i in range(3))
        self._azimuth = np.full(mask.shape, np.nan)  # base-frame azimuth (occluders) [rad]
        self._azimuth.reshape(-1)[self._valid_index] = np.arctan2(
            base.reshape(-1, 3)[self._valid_index, 1], base.reshape(-1, 3)[self._valid_index, 0])
        self._prepare_boards()

    # ---------------------------------------------------------------- set-up

    @staticmethod
    def _pixel_angles(base: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(H, W) angle between each pixel's bearing and its right/lower neighbour's [rad]."""
        right = np.einsum('ijk,ijk->ij', base[:, :-1], base[:, 1:])
        down = np.einsum('ijk,ijk->ij', base[:-1], base[1:])
        angle = np.full(mask.shape, np.nan)
        angle[:, :-1] = np.arccos(np.clip(right, -1.0, 1.0))
        angle[:-1] = np.fmax(angle[:-1], np.arccos(np.clip(down, -1.0, 1.0)))
        angle[~mask] = np.nan
        fill = np.nanmedian(angle) if np.isfinite(angle).any() else 1e-3
        return np.where(np.isfinite(angle), angle, fill)

    def _noise_bank(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Return noise larger than the frame, as its positive and negative parts.

        Both are uint8, for two saturating adds; each frame uses a random crop of them.
        """
        if self.options.noise_std <= 0:
            return None
        pad = 64
        noise = np.rint(self._rng.normal(0.0, self.options.noise_std,
                                         (self.height + pad, self.width + pad)))
        noise = np.clip(noise, -255, 255)
        return (np.maximum(noise, 0).astype(np.uint8), np.maximum(-noise, 0).astype(np.uint8))

    def _prepare_boards(self) -> None:
        boards = self.world.boards
        n = len(boards)
        self._board_centers = np.array([b.center for b in boards]).reshape(n, 3)
        self._board_radius = np.array([math.hypot(b.width, b.height) / 2 for b in boards])
        self._board_half = np.array([[b.width / 2, b.height / 2] for b in boards]).reshape(n, 2)
        ts = np.linspace(0.0, 1.0, _OUTLINE_SAMPLES, endpoint=False)
        outline = []
        for board in boards:
            c = board.corners()
            edges = [c[i] + ts[:, None] * (c[(i + 1) % 4] - c[i]) for i in range(4)]
            outline.append(np.vstack(edges + [board.center[None]]))
        self._outline = np.array(outline).reshape(n, 4 * _OUTLINE_SAMPLES + 1, 3)
        # for each outline sample, the corner that starts its edge (the centre stays itself)
        self._corner_sample = np.append(
            np.repeat(np.arange(4) * _OUTLINE_SAMPLES, _OUTLINE_SAMPLES), 4 * _OUTLINE_SAMPLES)
        self._frames = np.array([b.frame for b in boards]).reshape(n, 3, 3)
        self._build_atlas()

    def _build_atlas(self) -> None:
        """Pack every mip level of every board side into one image.

        Each has a 2-texel replicated border, so that all boards are sampled by a single
        ``cv2.remap``.
        """
        cv2 = self._cv2
        boards = self.world.boards
        depth = max((len(b.textures[side]) for b in boards for side in (0, 1)), default=1)
        # table[board, side, level] = (x0, y0, nx, ny) of the level inside the atlas (no border)
        table = np.zeros((len(boards), 2, depth, 4), dtype=np.float64)
        levels = np.zeros((len(boards), 2), dtype=np.int64)
        items = []
        for b in boards:
            for side in (0, 1):
                levels[b.id, side] = len(b.textures[side])
                for level, texture in enumerate(b.textures[side]):
                    items.append((texture.shape[0] + 4, texture.shape[1] + 4, b.id, side, level))
        items.sort(key=lambda item: -item[0])
        atlas_width = 4096
        x = y = shelf = 0
        placed = []
        for h, w, index, side, level in items:  # shelf packing, tallest first
            if x + w > atlas_width:
                x, y, shelf = 0, y + shelf, 0
            placed.append((x, y, h, w, index, side, level))
            x += w
            shelf = max(shelf, h)
        atlas = np.zeros((max(1, y + shelf), atlas_width), dtype=np.uint8)
        for x0, y0, h, w, index, side, level in placed:
            texture = boards[index].textures[side][level]
            atlas[y0:y0 + h, x0:x0 + w] = cv2.copyMakeBorder(texture, 2, 2, 2, 2,
                                                             cv2.BORDER_REPLICATE)
            table[index, side, level] = (x0 + 2, y0 + 2, w - 4, h - 4)
        if atlas.shape[0] > 32000:
            raise ConfigError(f'board textures need a {atlas.shape[0]} px tall atlas; '
                              'lower WorldConfig.max_texels or the board counts')
        self._atlas = atlas
        self._atlas_table = table
        self._atlas_levels = levels

    # ---------------------------------------------------------------- rendering

    def render(self, pose: Pose | Any) -> RenderResult:
        """Render the view from ``pose``.

        :param pose: a :class:`~ltmap_ros.synth.kinematics.Pose`, ``(x, y, z, yaw)``,
            ``(x, y, yaw)``, ``(x, y, z, roll, pitch, yaw)`` or ``(position, rotation)``
        :returns: the image and its ground truth
        """
        pose = Pose.coerce(pose)
        options = self.options
        rotation = pose.rotation
        camera_position = pose.position + rotation @ self._offset
        level = pose.is_level(1e-12)
        height, width = self.height, self.width
        labels = np.empty((height, width), dtype=np.int16)
        image = self._background(pose, camera_position, level, labels)
        pixel = self._draw_boards(image, labels, rotation, camera_position, level)
        if options.occluders:
            self._draw_occluders(image, labels)
        image = self._finish(image)
        owners = labels.reshape(-1)[pixel]
        drawn = np.flatnonzero(np.bincount(owners[owners >= 0].astype(np.intp),
                                           minlength=len(self.world.boards)))
        vectors = (self._board_centers[drawn] - camera_position) @ rotation
        distances = np.linalg.norm(vectors, axis=1)
        bearings = vectors / np.maximum(distances[:, None], 1e-12)
        labels.setflags(write=False)
        return RenderResult(
            image=image, landmark_ids=drawn, landmark_bearings=bearings,
            landmark_distances=distances, labels=labels, pose=pose,
            ground_truth=lambda: self._visible_features(labels, drawn, rotation,
                                                        camera_position.copy()),
            feature_landmarks=self.world.feature_landmark)

    def _prepare_level(self, base: np.ndarray) -> None:
        """Precompute, for level poses, everything a pixel's sky and ground depend on.

        :param base: (P, 3) base-frame bearings of the valid pixels
        """
        sky = self.world.skyline
        index = self._valid_index
        azimuth = np.arctan2(base[:, 1], base[:, 0])
        elevation = np.arcsin(np.clip(base[:, 2], -1.0, 1.0))
        is_sky = base[:, 2] >= 0.0
        row = (sky.top - elevation) / sky.resolution
        # the open sky above the roofs depends on elevation only: draw it once
        base_image = np.full(self.height * self.width, int(round(self.options.invalid_gray)),
                             dtype=np.uint8)
        rows = np.arange(len(sky.sky_column))
        base_image[index[is_sky]] = np.rint(np.interp(row[is_sky], rows, sky.sky_column))
        base_image[index[~is_sky]] = int(round(self.world.ground.haze_gray))
        self._level_image = base_image.reshape(self.height, self.width)
        labels = np.full(self.height * self.width, LABEL_INVALID, dtype=np.int16)
        labels[index[is_sky]] = LABEL_SKY
        labels[index[~is_sky]] = LABEL_GROUND
        self._level_labels = labels.reshape(self.height, self.width)
        band = is_sky & (elevation <= sky.max_elevation)
        self._band_index = index[band]
        self._band_x0 = ((azimuth[band] + math.pi) / sky.resolution).astype(np.float32)
        self._band_y = row[band].astype(np.float32)
        ground = ~is_sky & (base[:, 2] < -1e-4)
        per_height = 1.0 / -base[ground, 2]  # ground distance along the ray per metre of height
        self._ground_index = index[ground]
        self._ground_dx = (base[ground, 0] * per_height).astype(np.float32)
        self._ground_dy = (base[ground, 1] * per_height).astype(np.float32)
        self._ground_rho = np.hypot(self._ground_dx, self._ground_dy).astype(np.float32)
        self._haze_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray,
                                            np.ndarray]] = {}

    def _remap_flat(self, source: np.ndarray, map_x: np.ndarray,
                    map_y: np.ndarray) -> np.ndarray:
        """Bilinear samples of ``source`` at (N,) coordinates (as 2-D maps < 32767 wide)."""
        cv2 = self._cv2
        count = len(map_x)
        if count == 0:
            return np.zeros(0, dtype=source.dtype)
        columns = 4096
        rows = -(-count // columns)
        padded_x = np.zeros(rows * columns, dtype=np.float32)
        padded_y = np.zeros(rows * columns, dtype=np.float32)
        padded_x[:count] = map_x
        padded_y[:count] = map_y
        values = cv2.remap(source, padded_x.reshape(rows, columns),
                           padded_y.reshape(rows, columns), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        return values.reshape(-1)[:count]

    def _background(self, pose: Pose, camera_position: np.ndarray, level: bool,
                    labels: np.ndarray) -> np.ndarray:
        """Sky and ground for every valid pixel; fills ``labels`` with sky/ground/invalid."""
        world = self.world
        ground = world.ground
        sky = world.skyline
        height = max(float(camera_position[2]), 0.0)
        if level:
            image = self._level_image.copy()
            labels[...] = self._level_labels
            yaw_wrapped = (pose.yaw + math.pi) % (2 * math.pi)  # band_x0 spans [0, cols)
            band_index = self._band_index
            map_x = self._band_x0 + np.float32(yaw_wrapped / sky.resolution)
            map_y = self._band_y
            c, s = math.cos(pose.yaw) * height, math.sin(pose.yaw) * height
            ground_index, dx, dy, weights = self._haze_weights(height)
            gdx = dx * np.float32(c) - dy * np.float32(s)
            gdy = dx * np.float32(s) + dy * np.float32(c)
        else:
            image = np.full(self.height * self.width, int(round(self.options.invalid_gray)),
                            dtype=np.uint8).reshape(self.height, self.width)
            labels[...] = LABEL_INVALID
            flat_labels = labels.reshape(-1)
            valid = self._valid_index
            directions = self._base_flat[valid] @ pose.rotation.T.astype(np.float32)
            dz = directions[:, 2]
            is_sky = (dz >= 0.0) | (height <= 0.0)  # below the ground plane: no ground
            elevation = np.arcsin(np.clip(dz[is_sky], -1.0, 1.0))
            row = (sky.top - elevation) / sky.resolution
            rows = np.arange(len(sky.sky_column))
            image.reshape(-1)[valid[is_sky]] = np.rint(np.interp(row, rows, sky.sky_column))
            flat_labels[valid[is_sky]] = LABEL_SKY
            flat_labels[valid[~is_sky]] = LABEL_GROUND
            band = elevation <= sky.max_elevation
            band_index = valid[is_sky][band]
            azimuth = np.arctan2(directions[is_sky, 1], directions[is_sky, 0])[band]
            map_x = (np.mod(azimuth, 2 * math.pi) / sky.resolution).astype(np.float32)
            map_y = row[band].astype(np.float32)
            down = ~is_sky & (dz < -1e-4)
            ground_index = valid[down]
            along = height / -dz[down]
            gdx = (directions[down, 0] * along).astype(np.float32)
            gdy = (directions[down, 1] * along).astype(np.float32)
            weights = np.exp(-np.hypot(gdx, gdy) / ground.haze_distance_m).astype(np.float32)
            image.reshape(-1)[valid[~is_sky]] = int(round(ground.haze_gray))
        flat = image.reshape(-1)
        flat[band_index] = self._remap_flat(self._sky_twice, map_x, map_y)
        # ground texture coordinates, wrapped into the tile (texel centres at integers)
        texel = ground.texel_m
        n = ground.texture.shape[0]
        gx = gdx * np.float32(1.0 / texel) + np.float32((camera_position[0] / texel - 0.5) % n)
        gy = gdy * np.float32(1.0 / texel) + np.float32((camera_position[1] / texel - 0.5) % n)
        gx -= np.floor(gx * np.float32(1.0 / n)) * np.float32(n)
        gy -= np.floor(gy * np.float32(1.0 / n)) * np.float32(n)
        texture = self._remap_flat(self._ground_tile, gx, gy).astype(np.float32)
        haze = np.float32(ground.haze_gray)
        flat[ground_index] = np.rint(haze + (texture - haze) * weights).astype(np.uint8)
        return image

    def _haze_weights(self, camera_height: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the ground pixels seen through the haze by a level camera.

        For a level camera at ``camera_height`` [m]: the ground pixels that still show the
        ground through the haze (weight >= 1/512), their ground offsets per metre of height
        (x, y) and their ground weights (cached: the camera height rarely changes).
        """
        cached = self._haze_cache.get(camera_height)
        if cached is None:
            weights = np.exp(-self._ground_rho * np.float32(
                camera_height / self.world.ground.haze_distance_m))
            index = np.flatnonzero(weights >= 1.0 / 512.0)
            cached = (self._ground_index[index], self._ground_dx[index], self._ground_dy[index],
                      weights[index].astype(np.float32))
            if len(self._haze_cache) > 8:
                self._haze_cache.clear()
            self._haze_cache[camera_height] = cached
        return cached

    def _draw_boards(self, image: np.ndarray, labels: np.ndarray, rotation: np.ndarray,
                     camera_position: np.ndarray, level: bool) -> np.ndarray:
        """Draw every board in range into ``image`` and its id into ``labels``.

        Return the flat indices of the board pixels.

        Coverage: each board's outline (corners and edge samples) is projected through the
        camera and filled as a polygon into the id buffer, far boards first (painter's order by
        the distance to the board's nearest point). A board whose projected outline is not a
        simple curve (it wraps around a panorama seam, or surrounds the camera's pole) is
        ray-tested on every pixel instead. Texture: every board pixel's ray is intersected
        with its board's plane, and all boards are sampled by one remap from the atlas.
        """
        cv2 = self._cv2
        boards = self.world.boards
        nothing = np.zeros(0, dtype=np.intp)
        if not boards:
            return nothing
        offsets = self._board_centers - camera_position
        distance = np.linalg.norm(offsets, axis=1)
        candidates = np.flatnonzero(distance - self._board_radius <= self.options.max_distance_m)
        if not len(candidates):
            return nothing
        height, width = self.height, self.width
        frames_world = self._frames[candidates]
        origin = np.einsum('cij,cj->ci', frames_world, camera_position
                           - self._board_centers[candidates])  # camera in board coordinates
        half = self._board_half[candidates]
        nearest = np.linalg.norm(np.column_stack([
            np.maximum(np.abs(origin[:, 0]) - half[:, 0], 0.0),
            np.maximum(np.abs(origin[:, 1]) - half[:, 1], 0.0), origin[:, 2]]), axis=1)
        camera_from_world = (rotation @ self._base_from_camera).T
        angular_radius = np.arcsin(np.clip(self._board_radius[candidates]
                                           / np.maximum(distance[candidates], 1e-9), 0.0, 1.0))
        # small boards: their edges are straight enough in the image to need the corners only
        # (the outline's samples then repeat each corner along its edge)
        small = angular_radius < _SMALL_BOARD_RADIUS
        samples = np.where(small[:, None], self._corner_sample[None, :],
                           np.arange(self._outline.shape[1])[None, :])
        wanted = np.zeros((len(candidates), self._outline.shape[1]), dtype=bool)
        wanted[np.arange(len(candidates))[:, None], samples] = True
        points = (self._outline[candidates][wanted] - camera_position) @ camera_from_world.T
        projected = self._project(points / np.linalg.norm(points, axis=1, keepdims=True))
        uv = np.full((len(candidates), self._outline.shape[1], 2), np.nan)
        uv[wanted] = projected
        uv = np.take_along_axis(uv, samples[..., None], axis=1)
        ring = uv[:, :-1]  # the outline, without the centre sample
        finite = np.isfinite(ring).all(axis=(1, 2))
        # a panorama seam shows as a jump between neighbouring outline samples (small boards
        # repeat their corners, so theirs are corner-to-corner, and they are small)
        with np.errstate(invalid='ignore'):
            jump = np.linalg.norm(ring - np.roll(ring, 1, axis=1), axis=2).max(axis=1)
        simple = finite & (jump < max(width, height) / 3) & (angular_radius < _MAX_BOARD_RADIUS)
        fixed = np.zeros(ring.shape, dtype=np.int32)
        fixed[simple] = np.rint(ring[simple] * 256.0).astype(np.int32)  # 8 fractional bits
        for k in np.argsort(-nearest, kind='stable'):
            if abs(origin[k, 2]) < 1e-6:
                continue  # seen exactly edge-on
            if simple[k]:
                cv2.fillPoly(labels, [fixed[k]], int(candidates[k]), lineType=cv2.LINE_8,
                             shift=8)
            else:
                labels.reshape(-1)[self._ray_test(candidates[k], rotation,
                                                  camera_position)] = candidates[k]
        flat_labels = labels.reshape(-1)
        pixel = np.flatnonzero(flat_labels >= 0)
        outside = ~self._valid_flat[pixel]
        flat_labels[pixel[outside]] = LABEL_INVALID  # polygons may cover masked pixels
        pixel = pixel[~outside]
        if not len(pixel):
            return nothing
        # texture coordinates: ray-plane intersection in board coordinates
        slot = np.full(len(boards), -1, dtype=np.intp)
        slot[candidates] = np.arange(len(candidates))
        owner = slot[flat_labels[pixel]]
        frames = (frames_world @ rotation).astype(np.float32)  # (C, 3, 3) board from base
        bx, by, bz = (self._base_columns[i][pixel] for i in range(3))
        if level:  # board axes are horizontal, its v axis is up: fewer terms
            d_s = frames[:, 0, 0][owner] * bx + frames[:, 0, 1][owner] * by
            d_v = bz
            d_n = frames[:, 2, 0][owner] * bx + frames[:, 2, 1][owner] * by
        else:
            rows = frames.reshape(-1, 9)[owner]
            d_s = rows[:, 0] * bx + rows[:, 1] * by + rows[:, 2] * bz
            d_v = rows[:, 3] * bx + rows[:, 4] * by + rows[:, 5] * bz
            d_n = rows[:, 6] * bx + rows[:, 7] * by + rows[:, 8] * bz
        origin32 = origin.astype(np.float32)
        # a pixel inside the polygon but beside the true outline gets a point a little off the
        # board; the atlas' border texels absorb that (no clipping needed)
        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            t = -origin32[owner, 2] / d_n
            s = origin32[owner, 0] + t * d_s
            v = origin32[owner, 1] + t * d_v
        half32 = half.astype(np.float32)
        # side seen and mip level (by the pixel footprint at the board's distance)
        front = origin[:, 2] > 0
        side = np.where(front, 0, 1)
        centre = uv[:, -1]
        centre = np.where(np.isfinite(centre), centre, 0.0)
        centre_px = np.clip(np.rint(centre), 0, [width - 1, height - 1]).astype(np.intp)
        footprint = distance[candidates] * self._pixel_angle[centre_px[:, 1], centre_px[:, 0]]
        footprint /= np.maximum(np.abs(origin[:, 2]) / np.maximum(distance[candidates], 1e-9),
                                0.3)
        texel = 2 * half[:, 0] / self._atlas_table[candidates, side, 0, 2]  # level 0 [m]
        level = np.floor(np.log2(np.maximum(footprint / texel, 1e-9)))
        level = np.clip(level, 0, self._atlas_levels[candidates, side] - 1).astype(np.intp)
        entry = self._atlas_table[candidates, side, level]  # (C, 4): x0, y0, nx, ny
        scale_x = (entry[:, 2] / (2 * half[:, 0])).astype(np.float32)
        scale_y = (entry[:, 3] / (2 * half[:, 1])).astype(np.float32)
        mirror = np.where(front, -1.0, 1.0).astype(np.float32)  # front: columns grow with -s
        start_x = (entry[:, 0] - 0.5).astype(np.float32)
        start_y = (entry[:, 1] - 0.5).astype(np.float32)
        with np.errstate(invalid='ignore', over='ignore'):
            map_x = (start_x + half32[:, 0] * scale_x)[owner] + s * (mirror * scale_x)[owner]
            map_y = (start_y + half32[:, 1] * scale_y)[owner] - v * scale_y[owner]
        # keep each sample within its own texture's border (a ray grazing an edge-on board)
        limit_x0 = (entry[:, 0] - 1.5).astype(np.float32)
        limit_x1 = (entry[:, 0] + entry[:, 2] + 0.5).astype(np.float32)
        bad = ~((map_x >= limit_x0[owner]) & (map_x <= limit_x1[owner]))
        if bad.any():
            map_x[bad] = (entry[owner[bad], 0] + entry[owner[bad], 2] / 2).astype(np.float32)
            map_y[bad] = (entry[owner[bad], 1] + entry[owner[bad], 3] / 2).astype(np.float32)
        image.reshape(-1)[pixel] = self._remap_flat(self._atlas, map_x, map_y)
        return pixel

    def _project(self, bearings_camera: np.ndarray) -> np.ndarray:
        """Return the (N, 2) pixels of camera-frame directions.

        Without the mask test when the camera offers that (``project``), else through
        ``bearing_to_pixel``.
        """
        project = getattr(self.camera, 'project', None)
        if project is not None:
            return project(bearings_camera)[0]
        return self.camera.bearing_to_pixel(bearings_camera)[0]

    def _ray_test(self, index: int, rotation: np.ndarray,
                  camera_position: np.ndarray) -> np.ndarray:
        """Flat indices of the valid pixels whose ray hits board ``index`` (any distance)."""
        board = self.world.boards[index]
        frame = self._frames[index]
        origin = (frame @ (camera_position - board.center)).astype(np.float32)
        valid = self._valid_index
        directions = self._base_flat[valid] @ (frame @ rotation).T.astype(np.float32)
        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            t = -origin[2] / directions[:, 2]
            s = origin[0] + t * directions[:, 0]
            v = origin[1] + t * directions[:, 1]
            hit = (t > 0) & (np.abs(s) <= board.width / 2) & (np.abs(v) <= board.height / 2)
        return valid[hit]

    def _draw_occluders(self, image: np.ndarray, labels: np.ndarray) -> None:
        """Occluding sectors at random base-frame azimuths (0.5 m from the camera)."""
        options = self.options
        elevation_ok = self._base[..., 2] <= math.sin(options.occluder_top)
        for centre in self._rng.uniform(-math.pi, math.pi, options.occluders):
            difference = np.abs((self._azimuth - centre + math.pi) % (2 * math.pi) - math.pi)
            sector = (difference <= options.occluder_width / 2) & elevation_ok & self._valid
            image[sector] = int(round(options.occluder_gray))
            labels[sector] = LABEL_OCCLUDER

    def _finish(self, image: np.ndarray) -> np.ndarray:
        """Brightness, optics blur, sensor noise; pixels that see no world get their gray."""
        cv2 = self._cv2
        options = self.options
        if options.brightness_gain != 1.0 or options.brightness_offset != 0.0:
            image = cv2.convertScaleAbs(image, alpha=options.brightness_gain,
                                        beta=options.brightness_offset)
        if options.blur_sigma_px > 0:
            image = cv2.GaussianBlur(image, (0, 0), options.blur_sigma_px)
        if self._noise is not None:
            dy, dx = self._rng.integers(0, 64, 2)
            positive, negative = self._noise
            image = cv2.add(image, positive[dy:dy + self.height, dx:dx + self.width])
            image = cv2.subtract(image, negative[dy:dy + self.height, dx:dx + self.width])
        result = self._invalid_image.copy()
        cv2.copyTo(image, self._mask_u8, result)
        return result

    # ---------------------------------------------------------------- ground truth

    def _visible_features(self, labels: np.ndarray, drawn: np.ndarray,
                          rotation: np.ndarray, camera_position: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ids, pixels and base-frame bearings of the feature points that are seen.

        A corner counts as seen when it projects into the valid image, lies on the side of its
        board that faces the camera, and its own board (or the sky) is drawn on one of the
        3 x 3 pixels around its projection.
        """
        world = self.world
        landmark = world.feature_landmark
        shown = np.zeros(len(world.boards) + 1, dtype=bool)  # index 0: the sky (id -1)
        shown[0] = True
        shown[drawn + 1] = True
        ids = np.flatnonzero(shown[landmark + 1])
        points = world.feature_points[ids]
        owners = landmark[ids]
        at_infinity = owners == SKY
        vectors = np.where(at_infinity[:, None], points, points - camera_position)
        base = vectors @ rotation  # world -> base_link
        distance = np.linalg.norm(base, axis=1)
        base /= np.maximum(distance[:, None], 1e-12)
        board = np.maximum(owners, 0)
        normal_offset = np.einsum('ij,ij->i', self._frames[board, 2],
                                  camera_position - self._board_centers[board]) \
            if len(self._frames) else np.zeros(len(ids))
        sides = world.feature_side[ids]
        side_ok = at_infinity | (sides == 0) | (sides == np.where(normal_offset >= 0, 1, -1))
        ids, base, owners = ids[side_ok], base[side_ok], owners[side_ok]
        uv, valid = self.camera.bearing_to_pixel(base @ self._base_from_camera)
        ids, uv, base, owners = ids[valid], uv[valid], base[valid], owners[valid]
        if not len(ids):
            return ids, uv.reshape(0, 2), base.reshape(0, 3)
        offsets = np.array([-1, 0, 1])
        rows = np.clip(np.rint(uv[:, 1]).astype(np.intp)[:, None, None] + offsets[None, :, None],
                       0, self.height - 1)
        cols = np.clip(np.rint(uv[:, 0]).astype(np.intp)[:, None, None] + offsets[None, None, :],
                       0, self.width - 1)
        label = labels[rows, cols].reshape(len(ids), 9)
        # a blob centre must show its own board on its own pixel; a board or roof corner lies
        # on the outline, so one of its 3 x 3 neighbours showing the board suffices
        corner = world.feature_side[ids] == 0
        seen = (label[:, 4] == owners) | (corner & (label == owners[:, None]).any(axis=1))
        return ids[seen], uv[seen], base[seen]


# ---------------------------------------------------------------------------- accuracy check

@dataclass(frozen=True)
class FeatureAccuracy:
    """Keypoints matched to the nearest visible ground-truth corner.

    :param keypoints: keypoints checked
    :param matched: keypoints with a ground-truth corner within the gate
    :param median_error: median angular error of the matched keypoints [rad]
    :param p90_error: 90th percentile of it [rad]
    :param errors: (matched,) the angular errors [rad]
    """

    keypoints: int
    matched: int
    median_error: float
    p90_error: float
    errors: np.ndarray = field(repr=False)

    @property
    def matched_fraction(self) -> float:
        """The fraction of keypoints matched: matched / keypoints (0 when there are none)."""
        return self.matched / self.keypoints if self.keypoints else 0.0


def feature_accuracy(result: RenderResult, keypoint_pixels: np.ndarray,
                     keypoint_bearings: np.ndarray, gate_px: float = 4.0) -> FeatureAccuracy:
    """Match keypoints to the nearest projected ground-truth corner and measure the angle.

    :param result: the frame the keypoints were found in
    :param keypoint_pixels: (N, 2) keypoint pixels [px]
    :param keypoint_bearings: (N, 3) their unit bearings in ``base_link`` (from the camera model)
    :param gate_px: a keypoint farther than this from every corner is unmatched [px]
    :returns: counts and the angular error statistics of the matched keypoints
    """
    pixels = np.asarray(keypoint_pixels, dtype=float).reshape(-1, 2)
    bearings = np.asarray(keypoint_bearings, dtype=float).reshape(-1, 3)
    truth = result.feature_pixels
    if not len(pixels) or not len(truth):
        return FeatureAccuracy(len(pixels), 0, math.nan, math.nan, np.zeros(0))
    nearest = np.empty(len(pixels), dtype=np.intp)
    gap = np.empty(len(pixels))
    for start in range(0, len(pixels), 512):
        d2 = ((pixels[start:start + 512, None, :] - truth[None]) ** 2).sum(axis=2)
        nearest[start:start + 512] = np.argmin(d2, axis=1)
        gap[start:start + 512] = np.sqrt(d2[np.arange(len(d2)), nearest[start:start + 512]])
    matched = gap <= gate_px
    cosine = np.einsum('ij,ij->i', bearings[matched], result.feature_bearings[nearest[matched]])
    errors = np.arccos(np.clip(cosine, -1.0, 1.0))
    if not len(errors):
        return FeatureAccuracy(len(pixels), 0, math.nan, math.nan, errors)
    return FeatureAccuracy(len(pixels), int(matched.sum()), float(np.median(errors)),
                           float(np.percentile(errors, 90)), errors)


# ---------------------------------------------------------------------------- benchmark

def measure(seed: int = 3, camera_yaml: str | None = None, step_m: float = 2.0,
            gate_px: float = 3.0, threads: int | None = 1) -> dict[str, Any]:
    """Time rendering against the ORB extraction it feeds, and check ORB's bearings.

    Frames every ``step_m`` along the seed's route are rendered (default options) and handed
    to the default :class:`~ltmap_ros.vision.orb.OrbLandmarkExtractor`; both are timed in CPU
    time of this process, interleaved, so machine load hits both alike.

    :param seed: world seed
    :param camera_yaml: camera file (default: the package's catadioptric camera)
    :param step_m: spacing of the frames along the route [m]
    :param gate_px: keypoint-to-corner gate of the accuracy check [px]
    :param threads: OpenCV threads (``None``: leave OpenCV's setting)
    :returns: frames, median (and mean, max) render and extraction CPU times [ms], the ratio
        of the medians, keypoints, matched fraction, median and 90th percentile angular error
        [deg]
    """
    import time

    import cv2

    from ltmap_ros.vision.camera import load_camera
    from ltmap_ros.vision.orb import OrbConfig, OrbLandmarkExtractor

    if threads is not None:
        cv2.setNumThreads(threads)
    if camera_yaml is None:
        from ltmap_ros.param_files import default_camera_yaml
        camera_yaml = str(default_camera_yaml())
    camera = load_camera(camera_yaml)
    world = World.from_seed(seed)
    renderer = Renderer(world, camera)
    extractor = OrbLandmarkExtractor(camera, OrbConfig(n_features=500))
    render_s, extract_s, errors = [], [], []
    keypoints = matched = 0
    for pose in world.route.poses_along(step_m):
        start = time.process_time()
        result = renderer.render(pose)
        render_s.append(time.process_time() - start)
        start = time.process_time()
        viewframe, points = extractor.extract_with_keypoints(result.image)
        extract_s.append(time.process_time() - start)
        accuracy = feature_accuracy(result, points.uv, viewframe.bearings, gate_px)
        errors.append(accuracy.errors)
        keypoints += accuracy.keypoints
        matched += accuracy.matched
    error = np.degrees(np.concatenate(errors)) if errors else np.zeros(0)
    render_ms = float(np.median(render_s) * 1e3)
    extract_ms = float(np.median(extract_s) * 1e3)
    return {
        'seed': seed, 'camera': str(camera_yaml), 'frames': len(render_s),
        'opencv_threads': cv2.getNumThreads(), 'render_ms': round(render_ms, 3),
        'extract_ms': round(extract_ms, 3),
        'render_over_extract': round(render_ms / extract_ms, 3) if extract_ms else None,
        'render_mean_ms': round(float(np.mean(render_s) * 1e3), 3),
        'extract_mean_ms': round(float(np.mean(extract_s) * 1e3), 3),
        'render_max_ms': round(float(np.max(render_s) * 1e3), 3),
        'keypoints': keypoints, 'matched_fraction': round(matched / max(keypoints, 1), 4),
        'median_error_deg': round(float(np.median(error)), 4) if len(error) else None,
        'p90_error_deg': round(float(np.percentile(error, 90)), 4) if len(error) else None,
        'gate_px': gate_px,
    }


if __name__ == '__main__':  # python -m ltmap_ros.synth.render [--seed S] [--step M] [--json]
    import argparse
    import json

    parser = argparse.ArgumentParser(description=(measure.__doc__ or '').split('\n')[0])
    parser.add_argument('--seed', type=int, default=3)
    parser.add_argument('--camera', default=None)
    parser.add_argument('--step', type=float, default=2.0, help='frame spacing [m]')
    parser.add_argument('--threads', type=int, default=1, help='OpenCV threads (0: default)')
    arguments = parser.parse_args()
    print(json.dumps(measure(arguments.seed, arguments.camera, arguments.step,
                             threads=arguments.threads or None), indent=2))
