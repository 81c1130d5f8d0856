"""Measurements behind ``ltmap bench``: whole frames, costs against route length, memory.

- :func:`frame_costs`: a whole teach frame (extraction, compass, match, acquire/insert) and a
  whole repeat frame (extraction, compass, navigator, command) on the rendered frames of a
  route, each timed beside bare ORB extraction of the same image, so that a loaded machine
  slows both alike.
- :func:`scaling`: on synthetic corridor routes (:class:`CorridorWorld`, bearings and random
  descriptors, no images) the cost of an insert as the map grows to 10000 viewframes,
  localisation top-down against a linear scan over every viewframe, and how long a 1 km map
  takes to load.
- :func:`memory`: the resident memory of a repeat controller holding a 1 km map, measured in a
  fresh interpreter, against the bytes of the map file.
- :class:`CommandLatency`: image stamps and the stamped commands that answer them (``ltmap
  bench --ros``; the ROS side is :mod:`ltmap_ros.ros.latency`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

import numpy as np

from ltmap_ros.core.viewframe import DESCRIPTOR_BYTES, Viewframe


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


# ------------------------------------------------------------------------ whole frames

@dataclass(frozen=True)
class FrameCosts:
    """Per-frame times [s] of one pass, each frame beside bare ORB on the same image.

    Every time is taken on two clocks at once: wall time (``time.perf_counter``) and the CPU
    time of the process (``time.process_time``, every thread, OpenCV's included). On a loaded
    machine the wall time of a frame grows with whatever else runs; its CPU time much less.

    :param orb: (F,) bare ORB extraction per frame, wall time.
    :param frame: (F,) the whole frame per frame, wall time.
    :param orb_cpu: (F,) bare ORB extraction per frame, CPU time.
    :param frame_cpu: (F,) the whole frame per frame, CPU time.
    """

    orb: list[float] = field(default_factory=list)
    frame: list[float] = field(default_factory=list)
    orb_cpu: list[float] = field(default_factory=list)
    frame_cpu: list[float] = field(default_factory=list)

    def time(self, baseline: Callable[[], Any], whole: Callable[[], Any]) -> None:
        """Run ``baseline()`` then ``whole()`` and append their wall and CPU times."""
        wall, cpu = time.perf_counter(), time.process_time()
        baseline()
        wall_middle, cpu_middle = time.perf_counter(), time.process_time()
        whole()
        wall_end, cpu_end = time.perf_counter(), time.process_time()
        self.orb.append(wall_middle - wall)
        self.orb_cpu.append(cpu_middle - cpu)
        self.frame.append(wall_end - wall_middle)
        self.frame_cpu.append(cpu_end - cpu_middle)

    def summary(self, clock: str = 'wall') -> dict[str, float]:
        """Return medians, p95 and max [ms] and the ratios against the median bare ORB.

        :param clock: ``'wall'`` or ``'cpu'``.
        """
        if clock not in ('wall', 'cpu'):
            raise ValueError(f"clock must be 'wall' or 'cpu', got {clock!r}")
        orb_times, frames = (self.orb, self.frame) if clock == 'wall' else \
            (self.orb_cpu, self.frame_cpu)
        orb = statistics.median(orb_times)
        return {'orb_ms': 1e3 * orb, 'median_ms': 1e3 * statistics.median(frames),
                'p95_ms': 1e3 * _percentile(frames, 95.0),
                'max_ms': 1e3 * max(frames),
                'ratio': statistics.median(frames) / orb,
                'p95_ratio': _percentile(frames, 95.0) / orb}


def _fastest(passes: list[FrameCosts]) -> FrameCosts:
    """Return per frame and clock the fastest of several passes (the least disturbed one)."""
    def least(name: str) -> list[float]:
        return [min(values) for values in zip(*(getattr(p, name) for p in passes))]

    return FrameCosts(least('orb'), least('frame'), least('orb_cpu'), least('frame_cpu'))


def _frame_figures(teach: FrameCosts, repeat: FrameCosts, clock: str) -> dict[str, Any]:
    """Return the ratios and milliseconds of the whole frames on one clock."""
    taught, repeated = teach.summary(clock), repeat.summary(clock)
    first = repeat.frame if clock == 'wall' else repeat.frame_cpu
    return {
        'teach_frame': taught['ratio'], 'repeat_frame': repeated['ratio'],
        'repeat_frame_p95': repeated['p95_ratio'],
        'ms': {'bare_orb_teach': taught['orb_ms'], 'teach_frame': taught['median_ms'],
               'teach_frame_p95': taught['p95_ms'], 'bare_orb_repeat': repeated['orb_ms'],
               'repeat_frame': repeated['median_ms'], 'repeat_frame_p95': repeated['p95_ms'],
               'repeat_frame_max': repeated['max_ms'],
               'repeat_first_frame': 1e3 * first[0]},
    }


def frame_costs(images: list[np.ndarray], yaws: list[float], repeat_images: list[np.ndarray],
                repeat_yaws: list[float], bare_orb: Callable[[np.ndarray], Any],
                make_teach: Callable[[], Any], make_repeat: Callable[[Any], Any],
                passes: int) -> tuple[dict[str, Any], Any]:
    """Return the whole-frame figures of teaching on ``images`` and repeating on the others.

    :param images: teach images along the route, in order; ``yaws`` their compass yaws [rad].
    :param repeat_images: images of a repeat run beside the route; ``repeat_yaws`` likewise.
        The controller starts by localising (the first frame's time, ``repeat_first_frame``,
        is in the median and p95 like every other).
    :param bare_orb: ``image -> anything``, the baseline.
    :param make_teach: returns a fresh ``TeachSession`` with an extractor.
    :param make_repeat: ``tree -> RepeatController`` (started, with an extractor).
    :param passes: passes over all frames; per frame and clock the fastest is kept.
    :returns: the figures in wall time (``teach_frame``, ``repeat_frame``,
        ``repeat_frame_p95``, ``ms``), the same in CPU time under ``cpu``, and the map the
        first pass taught.
    """
    teach_passes, tree = [], None
    for _ in range(passes):
        session = make_teach()
        costs = FrameCosts()
        for i, (image, yaw) in enumerate(zip(images, yaws)):
            costs.time(lambda: bare_orb(image),
                       lambda: session.add_image(image, float(i), yaw))
        session.finish()
        tree = session.tree if tree is None else tree
        teach_passes.append(costs)
    repeat_passes, states = [], []
    for _ in range(passes):
        controller = make_repeat(tree)
        costs = FrameCosts()
        for i, (image, yaw) in enumerate(zip(repeat_images, repeat_yaws)):
            costs.time(lambda: bare_orb(image),
                       lambda: controller.add_image(image, float(i), yaw))
        repeat_passes.append(costs)
        states.append(str(controller.state['state']))
    teach, repeat = _fastest(teach_passes), _fastest(repeat_passes)
    figures = {
        **_frame_figures(teach, repeat, 'wall'),
        'cpu': _frame_figures(teach, repeat, 'cpu'),
        'teach_frames': len(images), 'repeat_frames': len(repeat_images),
        'repeat_final_state': states[0],
    }
    return figures, tree


# ------------------------------------------------------------------------ synthetic routes

@dataclass(frozen=True)
class CorridorConfig:
    """A long synthetic route through landmarks, for costs that depend on the route length.

    :param spacing_m: distance between consecutive viewframes [m].
    :param near_per_m: landmarks beside the route per metre of route.
    :param near_lateral_m: (low, high) their distance from the route [m].
    :param near_range_m: they are seen up to this far along the route [m].
    :param far_per_m: far landmarks (skyline) per metre of route.
    :param far_lateral_m: (low, high) their distance from the route [m].
    :param far_range_m: they are seen up to this far along the route [m].
    :param noise_deg: bearing noise (standard deviation per axis) [deg].
    :param flipped_bits: each observation flips up to this many descriptor bits.
    :param dropout: probability that a visible landmark is not detected.
    """

    spacing_m: float = 0.7
    near_per_m: float = 8.0
    near_lateral_m: tuple[float, float] = (2.0, 12.0)
    near_range_m: float = 15.0
    far_per_m: float = 0.1
    far_lateral_m: tuple[float, float] = (80.0, 400.0)
    far_range_m: float = 400.0
    noise_deg: float = 0.2
    flipped_bits: int = 6
    dropout: float = 0.2


class CorridorWorld:
    """Landmarks along a gently winding route; views are bearings in the map frame.

    :param viewframes: how many viewframes the route holds (its length is
        ``viewframes * spacing_m``).
    :param config: the world's densities and the sensor's noise.
    :param seed: seed of the landmarks.
    """

    def __init__(self, viewframes: int, config: CorridorConfig | None = None,
                 seed: int = 0) -> None:
        self.config = config = config or CorridorConfig()
        rng = np.random.default_rng(seed)
        self.length = viewframes * config.spacing_m
        self.viewframes = viewframes
        parts = []
        for per_m, lateral, reach, height in (
                (config.near_per_m, config.near_lateral_m, config.near_range_m, (-1.0, 3.0)),
                (config.far_per_m, config.far_lateral_m, config.far_range_m, (0.0, 60.0))):
            count = int(round(per_m * (self.length + 2.0 * reach)))
            along = np.sort(rng.uniform(-reach, self.length + reach, count))
            side = rng.choice([-1.0, 1.0], count) * rng.uniform(*lateral, count)
            parts.append((along, side, rng.uniform(*height, count), reach))
        self._parts = parts
        self._codes = [rng.integers(0, 256, (len(part[0]), DESCRIPTOR_BYTES), dtype=np.uint8)
                       for part in parts]

    def _centre(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        return np.stack([s, 6.0 * np.sin(s / 40.0), np.zeros_like(s)], axis=-1)

    def view(self, s: float, rng: np.random.Generator,
             offset: tuple[float, float] = (0.0, 0.0)) -> Viewframe:
        """Return the view at arc length ``s`` [m], displaced by ``offset`` (x, y) [m].

        :param rng: draws the noise, the dropouts and the flipped bits.
        """
        config = self.config
        here = self._centre(s) + np.array([offset[0], offset[1], 0.0])
        bearings, codes = [], []
        for (along, side, height, reach), part_codes in zip(self._parts, self._codes):
            lo, hi = np.searchsorted(along, [s - reach, s + reach])
            points = self._centre(along[lo:hi])
            tangent = np.stack([np.ones(hi - lo), 0.15 * np.cos(along[lo:hi] / 40.0)], axis=1)
            normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            points[:, :2] += side[lo:hi, None] * normal
            points[:, 2] = height[lo:hi]
            seen = rng.random(hi - lo) >= config.dropout
            bearings.append(points[seen] - here)
            codes.append(part_codes[lo:hi][seen].copy())
        vectors = np.concatenate(bearings)
        vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
        vectors += rng.normal(0.0, math.radians(config.noise_deg), vectors.shape)
        vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
        descriptors = np.concatenate(codes)
        count = descriptors.shape[0]
        for _ in range(config.flipped_bits):
            flip = rng.random(count) < 0.5
            byte = np.asarray(rng.integers(0, DESCRIPTOR_BYTES, count))
            bit = np.asarray(1 << rng.integers(0, 8, count)).astype(np.uint8)
            descriptors[np.flatnonzero(flip), byte[flip]] ^= bit[flip]
        return Viewframe(vectors, descriptors, stamp=s / config.spacing_m,
                         position=here)

    def taught(self, tree_config: Any, seed: int = 1,
               timings: dict[int, float] | None = None) -> Any:
        """Return the map of one viewframe every ``spacing_m`` along the whole route.

        :param timings: when given, filled with ``{viewframes before: insert time [s]}``.
        """
        from ltmap_ros.core.tree import LandmarkTree

        rng = np.random.default_rng(seed)
        tree = LandmarkTree(tree_config)
        for i in range(self.viewframes):
            view = self.view(i * self.config.spacing_m, rng)
            start = time.perf_counter()
            tree.insert(view)
            if timings is not None:
                timings[i] = time.perf_counter() - start
        return tree


def _score(view: Viewframe, reference: Viewframe, config: Any) -> tuple[float, int]:
    """Return the navigator's localisation score of one viewframe and its match count."""
    from ltmap_ros.core.homing import pseudo_huber
    from ltmap_ros.core.matching import match_viewframes

    matches = match_viewframes(view, reference, config.max_hamming, config.localise_max_angle)
    ceiling = float(pseudo_huber(np.array(2.0 * math.sin(config.localise_max_angle / 2.0)),
                                 config.huber_b))
    if len(reference) == 0:
        return math.inf, 0
    costs = pseudo_huber(np.linalg.norm(view.bearings[matches.query] -
                                        reference.bearings[matches.reference], axis=1),
                         config.huber_b)
    return (float(np.sum(costs)) + ceiling * (len(reference) - len(matches))) / len(reference), \
        len(matches)


def linear_scan(view: Viewframe, viewframes: list[Viewframe], config: Any) -> int | None:
    """Return the viewframe a linear scan over every one picks (the navigator's score).

    :param config: the ``NavigatorConfig`` (gate, distance, Pseudo-Huber b, min_matches).
    """
    best, best_score = None, math.inf
    for index, reference in enumerate(viewframes):
        score, matched = _score(view, reference, config)
        if matched >= config.min_matches and score < best_score:
            best, best_score = index, score
    return best


def scaling(tree_config: Any, navigator_config: Any, sizes: tuple[int, int] = (100, 10000),
            trials: int = 40, scan_trials: int = 5, seed: int = 3,
            progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Return how insert and localisation costs grow with the route, and the 1 km load time.

    :param tree_config: the tree's gates (the teach parameters').
    :param navigator_config: the navigator's (the repeat parameters').
    :param sizes: (small, large) viewframe counts compared.
    :param trials: localisations from unknown places along the large route.
    :param scan_trials: how many of them also time the linear scan (it is slow).
    """
    from ltmap_ros.core.navigator import Navigator

    say = progress or (lambda _: None)
    small, large = sizes
    window = max(10, small // 2)
    world = CorridorWorld(large, seed=seed)
    timings: dict[int, float] = {}
    say(f'teaching a synthetic route of {large} viewframes')
    tree = world.taught(tree_config, seed=seed + 1, timings=timings)
    at_small = statistics.median(timings[i] for i in range(small - window, small + window))
    at_large = statistics.median(timings[i] for i in range(large - 2 * window, large))
    navigator = Navigator(tree, navigator_config)
    stored = tree.viewframes()
    rng = np.random.default_rng(seed + 2)
    say(f'localising {trials} times in {large} viewframes')
    top_down, scans, agree, nodes = [], [], 0, []
    for trial in range(trials):
        s = float(rng.uniform(0.0, world.length - world.config.spacing_m))
        offset = (float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.3, 0.3)))
        view = world.view(s, rng, offset)
        start = time.perf_counter()
        found, _ = navigator.localise(view)
        top_down.append(time.perf_counter() - start)
        nodes.append(navigator.localised_nodes)
        exhaustive, _ = navigator.localise_exhaustive(view)
        if trial < scan_trials:
            start = time.perf_counter()
            scanned = linear_scan(view, stored, navigator_config)
            scans.append(time.perf_counter() - start)
            assert scanned == exhaustive, (scanned, exhaustive)
        agree += found == exhaustive
    stats = tree.stats()
    return {
        'insert_ratio_10000_vs_100': at_large / at_small,
        'localise_speedup_10000': statistics.median(scans) / statistics.median(top_down),
        'localise_top1_agreement': agree / trials,
        'insert_ms': {str(small): 1e3 * at_small, str(large): 1e3 * at_large},
        'localise_ms': {'top_down': 1e3 * statistics.median(top_down),
                        'top_down_p95': 1e3 * _percentile(top_down, 95.0),
                        'linear_scan': 1e3 * statistics.median(scans)},
        'localise_nodes_compared': statistics.median(nodes),
        'localise_trials': trials, 'linear_scan_trials': len(scans),
        'synthetic_map': {'viewframes': stats.viewframes, 'entries': stats.entries,
                          'nodes': stats.nodes, 'depth': stats.depth},
    }


# ------------------------------------------------------------------------ a 1 km map

#: Like the maps ``ltmap teach`` makes of the rendered world with ORB (about 750 entries per
#: viewframe, a viewframe every 0.7 m, few landmarks shared): a 1 km map of the same size.
KM_CONFIG = CorridorConfig(near_per_m=40.0, near_range_m=12.0, far_per_m=0.3,
                           far_range_m=300.0, dropout=0.25)


def km_map(tree_config: Any, path: Path, seed: int = 5) -> dict[str, Any]:
    """Write a 1 km synthetic map to ``path``; return its size.

    :returns: ``viewframes``, ``entries``, ``file_bytes``.
    """
    viewframes = int(round(1000.0 / KM_CONFIG.spacing_m))
    tree = CorridorWorld(viewframes, KM_CONFIG, seed=seed).taught(tree_config, seed=seed + 1)
    tree.save(path)
    stats = tree.stats()
    return {'viewframes': stats.viewframes, 'entries': stats.entries,
            'file_bytes': path.stat().st_size}


def map_load_seconds(path: Path, repeats: int = 3) -> float:
    """Return the fastest of ``repeats`` loads (and full validation) of a map [s]."""
    from ltmap_ros.core.tree import LandmarkTree

    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        LandmarkTree.load(path)
        times.append(time.perf_counter() - start)
    return min(times)


def _resident_bytes() -> int:
    """Return this process's resident set size [bytes] (Linux /proc)."""
    with open('/proc/self/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    raise OSError('no VmRSS in /proc/self/status')


def memory_probe(path: str) -> dict[str, int]:
    """In this process: load a map into a repeat controller, step it, return the memory.

    Run by :func:`memory` in a fresh interpreter, so nothing else sits in its memory.
    """
    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.params import load_parameters
    from ltmap_ros.repeat import REPEAT_NODE_NAME, RepeatController, RepeatParameters
    from ltmap_ros.param_files import default_params_file

    params = load_parameters(RepeatParameters, default_params_file('repeat.yaml'),
                             REPEAT_NODE_NAME, {'compass': 'odometry'})
    before = _resident_bytes()
    tree = LandmarkTree.load(path)
    loaded = _resident_bytes()
    controller = RepeatController(tree, params.navigator_config(), params.repeat_config(),
                                  None, params.compass_config(), start=None)
    controller.start()
    # Localise (the first frame), then follow a stretch: every cache fills up.
    for index in range(0, min(len(tree), 40), 2):
        controller.add_viewframe(tree.viewframe(index), float(index), 0.0)
    return {'before_load': before, 'loaded': loaded, 'following': _resident_bytes(),
            'entries': tree.stats().entries}


def memory(path: Path) -> dict[str, Any]:
    """Return the resident memory of a repeat controller following the map at ``path``.

    :returns: resident bytes of the whole process while following, the part the map adds,
        and bytes per entry in memory (that part) and on disk (the file).
    """
    code = ('import json, sys; from ltmap_ros.benchmarks import memory_probe; '
            'print(json.dumps(memory_probe(sys.argv[1])))')
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1')
    result = subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True,
                            text=True, check=True, env=env,
                            cwd=str(Path(__file__).resolve().parents[1]))
    probe = json.loads(result.stdout.strip().splitlines()[-1])
    entries = probe['entries']
    added = probe['following'] - probe['before_load']
    return {'repeat_controller_rss_bytes': probe['following'],
            'map_resident_bytes': added,
            'bytes_per_entry_memory': added / entries,
            'bytes_per_entry_disk': path.stat().st_size / entries,
            'entries': entries}


def km_figures(tree_config: Any, progress: Callable[[str], None] | None = None
               ) -> tuple[float, dict[str, Any], dict[str, Any]]:
    """Return the load time [s] of a 1 km map, its size and the repeat controller's memory."""
    say = progress or (lambda _: None)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'km.ltmap'
        say('teaching a synthetic 1 km map')
        size = km_map(tree_config, path)
        load = map_load_seconds(path)
        return load, size, memory(path)


# ------------------------------------------------------------------------ through ROS

class CommandLatency:
    """Image stamps and the commands that answer them: latency and answered fraction (no ROS).

    A command answers an image when it carries the image's stamp (the repeat node stamps the
    command of each processed image so); commands with other stamps (its timer's) answer
    nothing. The first command received with a stamp counts.
    """

    def __init__(self) -> None:
        self._images: set[int] = set()
        self._answers: dict[int, int] = {}

    def image(self, stamp_ns: int) -> None:
        """Record an image taken at ``stamp_ns`` [ns]."""
        self._images.add(int(stamp_ns))

    def command(self, stamp_ns: int, received_ns: int) -> None:
        """Record a command stamped ``stamp_ns`` [ns] received at ``received_ns`` [ns]."""
        self._answers.setdefault(int(stamp_ns), int(received_ns))

    def stamps(self) -> list[int]:
        """Return the image stamps recorded so far, oldest first [ns]."""
        return sorted(self._images)

    def answered(self, stamp_ns: int) -> bool:
        """Return True if a command with the stamp ``stamp_ns`` [ns] was received."""
        return int(stamp_ns) in self._answers

    def figures(self, first_ns: int, last_ns: int) -> dict[str, Any]:
        """Return the figures over the images stamped in ``[first_ns, last_ns]``.

        :returns: ``images``, ``answered``, ``answered_fraction``, and over the answered
            images the latency (receive time minus image stamp) ``p50_ms``, ``p99_ms``,
            ``max_ms`` (NaN when none was answered).
        """
        images = [s for s in sorted(self._images) if first_ns <= s <= last_ns]
        latencies = [1e-6 * (self._answers[s] - s) for s in images if s in self._answers]
        nan = float('nan')
        return {
            'images': len(images), 'answered': len(latencies),
            'answered_fraction': len(latencies) / len(images) if images else nan,
            'p50_ms': _percentile(latencies, 50.0) if latencies else nan,
            'p99_ms': _percentile(latencies, 99.0) if latencies else nan,
            'max_ms': max(latencies) if latencies else nan,
        }
