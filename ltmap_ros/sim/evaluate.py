"""The paper's Section III experiment over many seeds: teach, prune, navigate, summarise.

One seed = one random world and route: a learning walk builds the LT-Map, then the point robot
repeats the route on the full tree, on the tree pruned at each requested level and on the flat
snapshot list. Seeds run in parallel worker processes (spawn-safe); the summary follows the
JSON layout of ``ltmap evaluate --json``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.core.navigator import NavigatorConfig
from ltmap_ros.core.tree import TreeConfig
from ltmap_ros.sim.paper import (BearingSensor, LearningConfig, RunConfig, Scenario, Teaching,
                                 World, flat_map, learning_walk, make_world, navigate)

# Stream identifiers for the per-seed random generators (world+teaching, navigation runs):
# each run of a seed gets its own reproducible noise, whatever set of levels is evaluated.
_TEACH_STREAM = 0
_RUN_STREAM = 1
_FLAT_CODE = -1
_FULL_CODE = 0


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything one evaluation depends on (picklable: it travels to the worker processes).

    :param scenario: world and sensor.
    :param learning: the learning walk (acquisition rule).
    :param tree: the tree's same-element gates.
    :param navigator: the navigator's thresholds.
    :param run: step length, step budget and success radius.
    :param prune_levels: levels to evaluate, ``None`` = the full tree.
    :param seeds: number of seeds (>= 1).
    :param seed_base: first seed; seeds ``seed_base .. seed_base + seeds - 1``.
    :param flat_baseline: also navigate the flat snapshot list.
    :param localise: let the navigator localise at the start instead of giving it viewframe 0.
    :param keep_trajectories: seeds whose trajectories are kept for the pictures.
    """

    scenario: Scenario = field(default_factory=Scenario)
    learning: LearningConfig = field(default_factory=LearningConfig)
    tree: TreeConfig = field(default_factory=lambda: TreeConfig(dimension=2))
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)
    run: RunConfig = field(default_factory=RunConfig)
    prune_levels: tuple[int | None, ...] = (None, 5, 3)
    seeds: int = 50
    seed_base: int = 0
    flat_baseline: bool = True
    localise: bool = False
    keep_trajectories: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ConfigError(f'seeds must be >= 1, got {self.seeds}')
        if self.seed_base < 0:
            raise ConfigError(f'seed_base must be >= 0, got {self.seed_base}')
        if not self.prune_levels:
            raise ConfigError('prune_levels must name at least one level (or full)')
        for level in self.prune_levels:
            if level is not None and (not isinstance(level, int) or level < 1):
                raise ConfigError(f'prune levels must be integers >= 1 or full, got {level!r}')
        if len(set(self.prune_levels)) != len(self.prune_levels):
            raise ConfigError(f'prune_levels repeat a level: {self.prune_levels}')
        if self.tree.dimension != self.scenario.dim:
            raise ConfigError(f'tree dimension {self.tree.dimension} differs from the '
                              f'scenario dimension {self.scenario.dim}')

    def seed_list(self) -> list[int]:
        """Return the seeds evaluated, in order."""
        return list(range(self.seed_base, self.seed_base + self.seeds))


@dataclass(frozen=True, eq=False)
class LevelResult:
    """One navigation run of one seed on one map.

    :param prune_level: the level, ``None`` for the full tree (also used by the flat baseline).
    :param viewframes: viewframes of the map.
    :param entries: landmark entries of the map.
    :param edges: parent-child links of the map.
    :param success: ended within the success radius of the taught goal.
    :param goal_error: distance of the final position to the taught goal.
    :param mean_path_deviation: mean distance of the robot's positions to the taught path.
    :param steps: moves made.
    :param final_state: the navigator's last state.
    :param seconds: wall time of the run [s].
    :param trajectory: (T, 3) positions, or ``None`` when not kept.
    """

    prune_level: int | None
    viewframes: int
    entries: int
    edges: int
    success: bool
    goal_error: float
    mean_path_deviation: float
    steps: int
    final_state: str
    seconds: float
    trajectory: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SeedResult:
    """All runs of one seed.

    :param seed: the seed.
    :param route_length: length of the taught path.
    :param full_entries: landmark entries of the full tree.
    :param depth: depth of the full tree.
    :param level_entries: entries of the tree pruned at level ``1 .. depth``.
    :param level_viewframes: viewframes of the tree pruned at level ``1 .. depth``.
    :param levels: one result per evaluated level, in the order of the configuration.
    :param flat: the flat baseline's run, or ``None``.
    :param teach_seconds: wall time of the learning walk [s].
    """

    seed: int
    route_length: float
    full_entries: int
    depth: int
    level_entries: tuple[int, ...]
    level_viewframes: tuple[int, ...]
    levels: tuple[LevelResult, ...]
    flat: LevelResult | None
    teach_seconds: float


def seed_world(config: EvaluationConfig, seed: int) -> tuple[World, BearingSensor, Teaching]:
    """Rebuild a seed's world, sensor and teaching exactly as :func:`run_seed` does.

    :returns: ``(world, sensor, teaching)``.
    """
    rng = np.random.default_rng([seed, _TEACH_STREAM])
    world = make_world(config.scenario, rng)
    sensor = BearingSensor.for_scenario(world, config.scenario)
    teaching = learning_walk(world, sensor, config.tree, config.learning, rng)
    return world, sensor, teaching


def _run(config: EvaluationConfig, seed: int, code: int, level: int | None, tree,
         world: World, sensor: BearingSensor, teaching: Teaching, keep: bool) -> LevelResult:
    rng = np.random.default_rng([seed, _RUN_STREAM, code + 1])
    stats = tree.stats()
    start = time.perf_counter()
    run = navigate(tree, config.navigator, sensor, config.run, rng, world.start, teaching.goal,
                   teaching.route, None if config.localise else 0)
    return LevelResult(level, stats.viewframes, stats.entries, stats.edges, run.success,
                       run.goal_error, run.mean_path_deviation, run.steps, run.final_state,
                       time.perf_counter() - start, run.trajectory if keep else None)


def run_seed(config: EvaluationConfig, seed: int) -> SeedResult:
    """Teach one seed's route, then navigate every requested map (see the module docstring).

    :param config: the evaluation.
    :param seed: the seed of the world, the route and all the noise.
    """
    start = time.perf_counter()
    world, sensor, teaching = seed_world(config, seed)
    teach_seconds = time.perf_counter() - start
    tree = teaching.tree
    full = tree.stats()
    by_level = tree.level_stats()
    keep = seed in config.keep_trajectories
    levels = []
    for level in config.prune_levels:
        if level is None:
            levels.append(_run(config, seed, _FULL_CODE, None, tree, world, sensor, teaching,
                               keep))
        else:
            levels.append(_run(config, seed, level, level, tree.pruned(level), world, sensor,
                               teaching, keep))
    flat = None
    if config.flat_baseline:
        flat = _run(config, seed, _FLAT_CODE, None, flat_map(teaching.viewframes, config.tree),
                    world, sensor, teaching, keep)
    return SeedResult(seed, teaching.path_length(), full.entries, full.depth,
                      tuple(s.entries for s in by_level), tuple(s.viewframes for s in by_level),
                      tuple(levels), flat, teach_seconds)


def _run_seed_star(arguments: tuple[EvaluationConfig, int]) -> SeedResult:
    return run_seed(*arguments)


def _single_threaded_blas() -> None:
    """Ask the worker's BLAS for one thread: the workers are the parallelism."""
    for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(name, '1')


def iterate_seeds(config: EvaluationConfig, jobs: int) -> Iterator[SeedResult]:
    """Yield the seeds' results as they finish, computed by ``jobs`` spawned processes.

    :param config: the evaluation.
    :param jobs: worker processes (1: in this process).
    :raises ConfigError: if ``jobs < 1``.
    """
    if jobs < 1:
        raise ConfigError(f'jobs must be >= 1, got {jobs}')
    tasks = [(config, seed) for seed in config.seed_list()]
    if jobs == 1 or len(tasks) == 1:
        for task in tasks:
            yield _run_seed_star(task)
        return
    import multiprocessing
    saved = {name: os.environ.get(name) for name in
             ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')}
    _single_threaded_blas()  # inherited by the spawned workers
    try:
        context = multiprocessing.get_context('spawn')
        with context.Pool(min(jobs, len(tasks))) as pool:
            yield from pool.imap_unordered(_run_seed_star, tasks)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class Progress:
    """A progress line on a stream (rewritten in place on a terminal, one line per seed else).

    :param total: number of seeds.
    :param stream: where to write (default ``sys.stderr``).
    """

    def __init__(self, total: int, stream=None) -> None:
        self.total = total
        self.stream = sys.stderr if stream is None else stream
        self.done = 0
        self.failures = 0
        self.started = time.perf_counter()
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())

    def update(self, result: SeedResult) -> None:
        """Count one finished seed and rewrite the line."""
        self.done += 1
        self.failures += sum(not level.success for level in result.levels)
        elapsed = time.perf_counter() - self.started
        eta = elapsed / self.done * (self.total - self.done)
        line = (f'evaluate: {self.done}/{self.total} seeds, {self.failures} failed runs, '
                f'{elapsed:.0f} s elapsed, ~{eta:.0f} s left (seed {result.seed})')
        if self.tty:
            self.stream.write('\r' + line + ('\n' if self.done == self.total else ''))
        else:
            self.stream.write(line + '\n')
        self.stream.flush()


def evaluate(config: EvaluationConfig, jobs: int = 2,
             on_result: Callable[[SeedResult], None] | None = None) -> list[SeedResult]:
    """Run every seed and return the results sorted by seed.

    :param config: the evaluation.
    :param jobs: worker processes.
    :param on_result: called with each result as it arrives (e.g. :meth:`Progress.update`).
    """
    results = []
    for result in iterate_seeds(config, jobs):
        results.append(result)
        if on_result is not None:
            on_result(result)
    return sorted(results, key=lambda r: r.seed)


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------

def _level_summary(runs: Sequence[LevelResult], full_entries: Sequence[int],
                   level: int | None) -> dict:
    errors = np.array([r.goal_error for r in runs])
    entries = np.array([r.entries for r in runs], dtype=np.float64)
    return {
        'prune_level': level,
        'runs': len(runs),
        'success_rate': float(np.mean([r.success for r in runs])),
        'median_goal_error': float(np.median(errors)),
        'p95_goal_error': float(np.percentile(errors, 95)),
        'mean_path_deviation': float(np.mean([r.mean_path_deviation for r in runs])),
        'viewframes': float(np.mean([r.viewframes for r in runs])),
        'entries': float(np.mean(entries)),
        'edges': float(np.mean([r.edges for r in runs])),
        'entries_fraction': float(np.mean(entries / np.asarray(full_entries, dtype=np.float64))),
    }


def summarise(config: EvaluationConfig, results: Sequence[SeedResult]) -> dict:
    """Return the ``--json`` summary: scenario, one entry per level, the flat baseline.

    Means are over seeds; ``entries_fraction`` is relative to the same seed's full tree.
    """
    full_entries = [r.full_entries for r in results]
    levels = []
    for position, level in enumerate(config.prune_levels):
        levels.append(_level_summary([r.levels[position] for r in results], full_entries, level))
    flats = [r.flat for r in results if r.flat is not None]
    flat = {'entries': float(np.mean([f.entries for f in flats])) if flats else math.nan,
            'success_rate': float(np.mean([f.success for f in flats])) if flats else math.nan}
    scenario = asdict(config.scenario)
    scenario.update({
        'seeds': config.seeds, 'seed_base': config.seed_base, 'step': config.run.step,
        'success_radius': config.run.success_radius,
        'step_budget_factor': config.run.step_budget_factor,
        'localise': config.localise,
    })
    return {'scenario': scenario, 'levels': levels, 'flat_baseline': flat}


def parameters(config: EvaluationConfig) -> dict:
    """Return every tuning parameter of ``config`` (angles in degrees), for the report."""
    navigator = asdict(config.navigator)
    for name in ('homing_max_angle', 'localise_max_angle'):
        value = navigator.pop(name)
        navigator[name + '_deg'] = None if value is None else math.degrees(value)
    learning = asdict(config.learning)
    angle = learning.pop('max_angle')
    learning['max_angle_deg'] = None if angle is None else math.degrees(angle)
    return {
        'tree': {'max_hamming': config.tree.max_hamming,
                 'max_angle_deg': math.degrees(config.tree.max_angle)},
        'learning': learning,
        'navigator': navigator,
        'run': asdict(config.run),
    }
