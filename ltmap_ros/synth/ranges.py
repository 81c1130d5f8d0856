"""True ranges of landmarks in the synthetic world: how far away is what the camera stores.

The renderer knows every surface, so the range of a landmark seen along a bearing from a known
camera position is where that ray first meets the world: a board (or wall), the ground, or
nothing (the sky: infinitely far).

    ranges, labels = ray_ranges(world, origins, directions)
    ranges, labels = map_landmark_ranges(tree, world)   # every viewframe's landmarks
    range_summary(ranges, labels)                       # {'count', 'p10', 'p50', 'p90', ...}

``ltmap repeat-sim --json`` reports :func:`range_summary` of the taught map as
``landmark_range_m``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ltmap_ros.synth.world import SKY, World

LABEL_GROUND = -2  # ray_ranges' label of a ray that meets the ground (as the renderer's)


def ray_ranges(world: World, origins: np.ndarray, directions: np.ndarray,
               chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Return where rays first meet the world: range and what they hit.

    :param world: the world
    :param origins: (N, 3) or (3,) ray origins in the world frame [m]
    :param directions: (N, 3) directions in the world frame (normalised here)
    :param chunk: rays tested against every board at once
    :returns: ranges (N,) [m] (``inf`` for the sky) and labels (N,): the board id, ``SKY``
        (-1) or :data:`LABEL_GROUND` (-2)
    """
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    origins = np.broadcast_to(np.asarray(origins, dtype=float), directions.shape)
    directions = directions / np.maximum(np.linalg.norm(directions, axis=1, keepdims=True),
                                         1e-12)
    count = len(directions)
    ranges = np.full(count, np.inf)
    labels = np.full(count, SKY, dtype=np.int64)
    with np.errstate(divide='ignore', invalid='ignore'):
        ground = np.where((directions[:, 2] < 0) & (origins[:, 2] > 0),
                          -origins[:, 2] / directions[:, 2], np.inf)
    hit_ground = np.isfinite(ground)
    ranges[hit_ground] = ground[hit_ground]
    labels[hit_ground] = LABEL_GROUND
    boards = world.boards
    if not boards or not count:
        return ranges, labels
    frames = np.array([b.frame for b in boards])  # (B, 3, 3) board from world
    centres = np.array([b.center for b in boards])
    half = np.array([[b.width / 2, b.height / 2] for b in boards])
    for start in range(0, count, chunk):
        o = origins[start:start + chunk]
        d = directions[start:start + chunk]
        local_o = np.einsum('bij,kbj->kbi', frames, o[:, None, :] - centres[None])  # (K, B, 3)
        local_d = np.einsum('bij,kj->kbi', frames, d)
        with np.errstate(divide='ignore', invalid='ignore'):
            t = -local_o[..., 2] / local_d[..., 2]
            s = local_o[..., 0] + t * local_d[..., 0]
            v = local_o[..., 1] + t * local_d[..., 1]
        hit = (t > 0) & (np.abs(s) <= half[None, :, 0]) & (np.abs(v) <= half[None, :, 1])
        t = np.where(hit, t, np.inf)
        nearest = np.argmin(t, axis=1)
        best = t[np.arange(len(t)), nearest]
        closer = best < ranges[start:start + chunk]
        ranges[start:start + chunk][closer] = best[closer]
        labels[start:start + chunk][closer] = nearest[closer]
    return ranges, labels


def map_landmark_ranges(tree: Any, world: World, camera_height_m: float = 0.8
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Return the true range of every landmark of every viewframe of a taught map.

    Each viewframe's landmarks (its root-to-leaf path, as repeat sees it) are cast from its
    taught position, raised by the camera's height. The map's bearings must be in the world
    frame, as a synthetic bag's odometry (or IMU) compass makes them; viewframes without a
    position are skipped.

    :param tree: a :class:`~ltmap_ros.core.tree.LandmarkTree`
    :param world: the world the map was taught in
    :param camera_height_m: camera centre above the stored positions [m]
    :returns: ranges (M,) [m] (``inf``: sky) and labels (M,) as :func:`ray_ranges`
    """
    origins, directions = [], []
    for index in range(len(tree)):
        viewframe = tree.viewframe(index)
        if viewframe.position is None or not len(viewframe.bearings):
            continue
        origin = np.asarray(viewframe.position, dtype=float).reshape(3) \
            + np.array([0.0, 0.0, camera_height_m])
        origins.append(np.broadcast_to(origin, (len(viewframe.bearings), 3)))
        directions.append(np.asarray(viewframe.bearings, dtype=float))
    if not origins:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    return ray_ranges(world, np.vstack(origins), np.vstack(directions))


def range_summary(ranges: np.ndarray, labels: np.ndarray | None = None) -> dict[str, Any]:
    """Return the range distribution of landmarks as JSON-ready numbers.

    :param ranges: (M,) ranges [m], ``inf`` for landmarks at infinity (the sky)
    :param labels: (M,) what each ray met (:func:`ray_ranges`), for ``ground_fraction``
    :returns: ``count``; ``p10``, ``p50``, ``p90``: percentiles of the finite ranges [m]
        (None without any); ``sky_fraction``: the part at infinity; ``ground_fraction``
        (with labels): the part on the ground
    """
    ranges = np.asarray(ranges, dtype=float).reshape(-1)
    finite = ranges[np.isfinite(ranges)]
    summary: dict[str, Any] = {'count': int(len(ranges))}
    for name, q in (('p10', 10), ('p50', 50), ('p90', 90)):
        summary[name] = round(float(np.percentile(finite, q)), 3) if len(finite) else None
    summary['sky_fraction'] = round(1.0 - len(finite) / len(ranges), 4) if len(ranges) \
        else None
    if labels is not None:
        labels = np.asarray(labels).reshape(-1)
        summary['ground_fraction'] = round(float(np.mean(labels == LABEL_GROUND)), 4) \
            if len(labels) else None
    return summary


def range_histogram(ranges: np.ndarray,
                    edges_m: tuple[float, ...] = (0.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 150.0)
                    ) -> dict[str, float]:
    """Return the fraction of landmarks in each range bin (and at infinity).

    :param ranges: (M,) ranges [m], ``inf`` for the sky
    :param edges_m: bin edges [m]; ranges beyond the last finite edge fall in ``'>LAST'``
    :returns: ``{'0-2': fraction, ..., '>150': fraction, 'inf': fraction}``
    """
    ranges = np.asarray(ranges, dtype=float).reshape(-1)
    total = max(len(ranges), 1)
    bins = list(edges_m) + [math.inf]
    out = {}
    for low, high in zip(bins[:-1], bins[1:]):
        name = f'>{low:g}' if math.isinf(high) else f'{low:g}-{high:g}'
        out[name] = round(float(np.sum((ranges >= low) & (ranges < high))) / total, 4)
    out['inf'] = round(float(np.sum(np.isinf(ranges))) / total, 4)
    return out


def map_ranges_report(map_path: str, seed: int, world_kind: str = 'street',
                      length_m: float = 100.0, route_kind: str = 'random',
                      camera_height_m: float = 0.8) -> dict[str, Any]:
    """Return :func:`range_summary` and :func:`range_histogram` of a taught map's landmarks.

    :param map_path: the map (.ltmap), taught from ``ltmap make-bag --seed SEED --world KIND``
    :param seed: the bag's seed
    :param world_kind: the bag's world kind
    :param length_m: the bag's route length [m]
    :param route_kind: the bag's route kind
    :param camera_height_m: the bag's camera height [m]
    """
    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import world_config

    world = World.from_seed(seed, world_config(world_kind),
                            RouteConfig(kind=route_kind, length_m=length_m))
    ranges, labels = map_landmark_ranges(LandmarkTree.load(map_path), world, camera_height_m)
    return {'map': str(map_path), 'seed': seed, 'world': world_kind,
            'landmark_range_m': range_summary(ranges, labels),
            'histogram': range_histogram(ranges)}


if __name__ == '__main__':  # python -m ltmap_ros.synth.ranges MAP --seed S [--world indoor]
    import argparse
    import json

    parser = argparse.ArgumentParser(
        description="The true range distribution of a taught map's landmarks.")
    parser.add_argument('map', help='the taught map (.ltmap)')
    parser.add_argument('--seed', type=int, required=True, help='seed given to make-bag')
    parser.add_argument('--world', default='street', help='world kind given to make-bag')
    parser.add_argument('--length-m', type=float, default=100.0, help='route length [m]')
    parser.add_argument('--route', default='random', help='route kind given to make-bag')
    arguments = parser.parse_args()
    print(json.dumps(map_ranges_report(arguments.map, arguments.seed, arguments.world,
                                       arguments.length_m, arguments.route), indent=2))
