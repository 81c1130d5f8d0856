"""The paper's Section III experiment over many seeds: teach, prune, navigate, summarise.

One seed = one random world and route: a learning walk builds the LT-Map, then the point robot
repeats the route on the full tree, on the tree pruned at each requested level and on the flat
snapshot list. Seeds run in parallel worker processes (spawn-safe); the summary follows the
JSON layout of ``ltmap evaluate --json``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
import math
import os
import sys
import time
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.core.navigator import NavigatorConfig
from ltmap_ros.core.tree import TreeConfig
from ltmap_ros.paper.simulation import (BearingSensor, flat_map, learning_walk, LearningConfig,
                                        make_world, navigate, PAPER_NAVIGATOR, PAPER_TREE,
                                        RunConfig, Scenario, Teaching, World)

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
    tree: TreeConfig = field(default_factory=lambda: PAPER_TREE)
    navigator: NavigatorConfig = field(default_factory=lambda: PAPER_NAVIGATOR)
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
    :param max_path_deviation: largest distance of a robot position to the taught path.
    :param max_corner_cut: the largest corner cut of the run (see
        :func:`~ltmap_ros.paper.simulation.corner_cuts`).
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
    max_path_deviation: float = 0.0
    max_corner_cut: float = 0.0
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
                   teaching.path, None if config.localise else 0)
    return LevelResult(level, stats.viewframes, stats.entries, stats.edges, run.success,
                       run.goal_error, run.mean_path_deviation, run.steps, run.final_state,
                       time.perf_counter() - start, run.max_path_deviation, run.max_corner_cut,
                       run.trajectory if keep else None)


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


def iterate_seeds(config: EvaluationConfig, jobs: int,
                  in_process: bool = False) -> Iterator[SeedResult]:
    """Yield the seeds' results as they finish, computed by ``jobs`` spawned processes.

    Worker processes are used even for one job: they start with a single-threaded BLAS
    (the environment variable must be set before numpy loads), and on a busy machine a
    multi-threaded BLAS makes the small matrix products of descriptor matching several
    times slower.

    :param config: the evaluation.
    :param jobs: worker processes.
    :param in_process: compute in this process instead (debugging, quick tests).
    :raises ConfigError: if ``jobs < 1``.
    """
    if jobs < 1:
        raise ConfigError(f'jobs must be >= 1, got {jobs}')
    tasks = [(config, seed) for seed in config.seed_list()]
    if in_process:
        for task in tasks:
            yield _run_seed_star(task)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    saved = {name: os.environ.get(name) for name in
             ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')}
    _single_threaded_blas()  # inherited by the spawned workers
    try:
        # An executor, not a Pool: a worker that dies raises BrokenProcessPool instead of
        # leaving the caller waiting for ever.
        with ProcessPoolExecutor(min(jobs, len(tasks)),
                                 mp_context=multiprocessing.get_context('spawn')) as pool:
            futures = [pool.submit(_run_seed_star, task) for task in tasks]
            try:
                for future in as_completed(futures):
                    yield future.result()
            finally:
                for future in futures:
                    future.cancel()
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
             on_result: Callable[[SeedResult], None] | None = None,
             in_process: bool = False) -> list[SeedResult]:
    """Run every seed and return the results sorted by seed.

    :param config: the evaluation.
    :param jobs: worker processes.
    :param on_result: called with each result as it arrives (e.g. :meth:`Progress.update`).
    :param in_process: compute in this process (see :func:`iterate_seeds`).
    """
    results = []
    for result in iterate_seeds(config, jobs, in_process):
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
    cuts = np.array([r.max_corner_cut for r in runs])
    return {
        'prune_level': level,
        'runs': len(runs),
        'success_rate': float(np.mean([r.success for r in runs])),
        'median_goal_error': float(np.median(errors)),
        'p95_goal_error': float(np.percentile(errors, 95)),
        'mean_path_deviation': float(np.mean([r.mean_path_deviation for r in runs])),
        'max_path_deviation': float(np.max([r.max_path_deviation for r in runs])),
        'median_corner_cut': float(np.median(cuts)),
        'max_corner_cut': float(np.max(cuts)),
        'viewframes': float(np.mean([r.viewframes for r in runs])),
        'entries': float(np.mean(entries)),
        'edges': float(np.mean([r.edges for r in runs])),
        'entries_fraction': float(np.mean(entries / np.asarray(full_entries, dtype=np.float64))),
    }


def summarise(config: EvaluationConfig, results: Sequence[SeedResult]) -> dict:
    """Return the ``--json`` summary: scenario, one entry per level, the flat baseline.

    Means are over seeds; ``entries_fraction`` is relative to the same seed's full tree;
    ``max_path_deviation`` is the largest distance of any run's position to its taught path;
    ``median_corner_cut`` / ``max_corner_cut`` are the median and the largest over the runs
    of each run's largest corner cut (:func:`~ltmap_ros.paper.simulation.corner_cuts`).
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
        navigator[name + '_deg'] = None if value is None else round(math.degrees(value), 6)
    learning = asdict(config.learning)
    angle = learning.pop('max_angle')
    learning['max_angle_deg'] = None if angle is None else round(math.degrees(angle), 6)
    return {
        'tree': {'max_hamming': config.tree.max_hamming,
                 'max_angle_deg': round(math.degrees(config.tree.max_angle), 6)},
        'learning': learning,
        'navigator': navigator,
        'run': asdict(config.run),
    }


# --------------------------------------------------------------------------------------------
# The tuned parameter set (the defaults of ``ltmap evaluate``)
# --------------------------------------------------------------------------------------------

def _p(default: Any, help_text: str) -> Any:
    return field(default=default, metadata={'help': help_text})


@dataclass(frozen=True)
class PaperParameters:
    """The one parameter set used for every seed and level, tuned on seeds below 9000.

    Angles are in degrees here (it is the command line's face); :meth:`configs` turns them into
    the radians of the core's configurations.
    """

    max_hamming: int = _p(40, 'descriptor match limit [bits] (tree, learning, navigator)')
    tree_max_angle_deg: float = _p(5.0, "tree's same-element bearing gate [deg]")
    acquisition_threshold: float = _p(
        0.004, 'learning walk (2D): acquire a viewframe when the similarity to the last one '
        'exceeds this')
    acquire_at_waypoints: bool = _p(
        True, 'learning walk: also acquire a viewframe where the route turns (at each inner '
        'waypoint)')
    acquisition_threshold_3d: float = _p(
        0.008, 'the same in 3D, where two noise axes double the similarity noise floor')
    huber_b: float = _p(0.05, 'Pseudo-Huber b of the similarity [chord]')
    homing_max_angle_deg: float = _p(
        30.0, 'angular gate of the matches used for similarity and homing [deg]')
    arrival_threshold: float = _p(0.0025, 'navigator: a target counts as reached below this')
    goal_threshold: float = _p(0.002, 'navigator: the goal counts as reached below this')
    advance_patience: int = _p(3, 'navigator: frames without progress before moving on')
    goal_patience: int = _p(12, 'navigator: final-approach stall frames before arriving')
    min_improvement: float = _p(0.02, 'navigator: relative drop that counts as progress')
    circling_resultant: float = _p(0.5, 'navigator: mean resultant below which it circles')
    min_matches: int = _p(8, 'navigator: fewer matches make a weak frame')
    max_weak_frames: int = _p(10, 'navigator: consecutive weak frames before lost')
    lookahead: int = _p(1, 'navigator: viewframes beyond the target tested for skipping')
    skip_margin: float = _p(0.5, 'navigator: skip when similarity < margin * target')
    skip_sparse: bool = _p(
        True, 'navigator: step over viewframes with fewer than min_matches entries (a level '
        'cut leaves some with 3-4)')
    localise_max_angle_deg: float = _p(20.0, 'navigator: localisation gate [deg]')
    prune_levels: tuple[int | None, ...] = (None, 5, 3)

    def describe(self) -> dict[str, dict]:
        """Return ``name -> {type, default, help}`` of the command-line parameters."""
        from dataclasses import fields
        out = {}
        for item in fields(self):
            if item.name == 'prune_levels':
                continue
            value = getattr(self, item.name)
            out[item.name] = {'type': type(value), 'default': value,
                              'help': item.metadata.get('help', '')}
        return out

    def configs(self, dim: int, step: float = 1.0
                ) -> tuple[TreeConfig, LearningConfig, NavigatorConfig]:
        """Return the tree, learning-walk and navigator configurations for ``dim``.

        :param dim: 2 or 3.
        :param step: the learning walk's step length.
        :raises ConfigError: if a value is out of its range.
        """
        gate = math.radians(self.homing_max_angle_deg)
        tree = replace(PAPER_TREE, max_hamming=self.max_hamming,
                       max_angle=math.radians(self.tree_max_angle_deg), dimension=dim)
        threshold = self.acquisition_threshold_3d if dim == 3 else self.acquisition_threshold
        learning = LearningConfig(step=step, acquisition_threshold=threshold,
                                  huber_b=self.huber_b, max_hamming=self.max_hamming,
                                  max_angle=gate,
                                  acquire_at_waypoints=self.acquire_at_waypoints)
        navigator = replace(
            PAPER_NAVIGATOR, max_hamming=self.max_hamming, homing_max_angle=gate,
            huber_b=self.huber_b,
            arrival_threshold=self.arrival_threshold, goal_threshold=self.goal_threshold,
            advance_patience=self.advance_patience, goal_patience=self.goal_patience,
            min_improvement=self.min_improvement, circling_resultant=self.circling_resultant,
            min_matches=self.min_matches, max_weak_frames=self.max_weak_frames,
            lookahead=self.lookahead, skip_margin=self.skip_margin, skip_sparse=self.skip_sparse,
            localise_max_angle=math.radians(self.localise_max_angle_deg))
        return tree, learning, navigator


# --------------------------------------------------------------------------------------------
# Table and report
# --------------------------------------------------------------------------------------------

def _level_name(level: int | None) -> str:
    return 'full' if level is None else str(level)


def format_table(summary: dict) -> str:
    """Return the summary's levels and flat baseline as a Markdown table."""
    lines = ['| map | runs | success | median goal error | p95 goal error | mean path '
             'deviation | max path deviation | corner cut median / max | viewframes | entries '
             '| edges | entries fraction |',
             '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
    for level in summary['levels']:
        name = 'full tree' if level['prune_level'] is None else f"level {level['prune_level']}"
        lines.append(
            f"| {name} | {level['runs']} | {100.0 * level['success_rate']:.1f} %"
            f" | {level['median_goal_error']:.2f} | {level['p95_goal_error']:.2f}"
            f" | {level['mean_path_deviation']:.2f} | {level['max_path_deviation']:.1f}"
            f" | {level['median_corner_cut']:.1f} / {level['max_corner_cut']:.1f}"
            f" | {level['viewframes']:.1f}"
            f" | {level['entries']:.0f} | {level['edges']:.1f}"
            f" | {100.0 * level['entries_fraction']:.1f} % |")
    flat = summary['flat_baseline']
    if not math.isnan(flat['entries']):
        full = next((lv for lv in summary['levels'] if lv['prune_level'] is None), None)
        runs = str(summary['levels'][0]['runs'])
        fraction = f"{100.0 * flat['entries'] / full['entries']:.1f} %" if full else ''
        lines.append(f"| flat snapshot list | {runs} | {100.0 * flat['success_rate']:.1f} % "
                     f"| | | | | | | {flat['entries']:.0f} | | {fraction} |")
    return '\n'.join(lines)


def _targets(config: EvaluationConfig, summary: dict) -> list[str]:
    """Return the issue's targets for this scenario, each marked met or NOT met."""
    levels = summary['levels']
    full = next((lv for lv in levels if lv['prune_level'] is None), None)
    out = []

    def mark(ok: bool) -> str:
        return 'met' if ok else 'NOT met'
    if config.scenario.dim == 2:
        if full is not None:
            out.append(f"- full map success >= 98 %: {100 * full['success_rate']:.1f} % "
                       f"({mark(full['success_rate'] >= 0.98)})")
            out.append(f"- full map median goal error <= 2: {full['median_goal_error']:.2f} "
                       f"({mark(full['median_goal_error'] <= 2.0)})")
        small = [lv for lv in levels if lv['prune_level'] is not None
                 and lv['entries_fraction'] <= 0.15]
        good = [lv for lv in small if lv['success_rate'] >= 0.95]
        if good:
            best = min(good, key=lambda lv: lv['entries_fraction'])
            out.append(f'- a level keeping <= 15 % of the entries succeeds >= 95 %: level '
                       f"{best['prune_level']} keeps {100 * best['entries_fraction']:.1f} % and "
                       f"succeeds {100 * best['success_rate']:.1f} % (met)")
        elif small:
            best = max(small, key=lambda lv: lv['success_rate'])
            out.append(f'- a level keeping <= 15 % of the entries succeeds >= 95 %: best is '
                       f"level {best['prune_level']} ({100 * best['entries_fraction']:.1f} %, "
                       f"{100 * best['success_rate']:.1f} %) (NOT met)")
        else:
            out.append('- a level keeping <= 15 % of the entries succeeds >= 95 %: no evaluated '
                       'level keeps <= 15 % (NOT met)')
    elif full is not None:
        out.append(f"- 3D full map success >= 95 %: {100 * full['success_rate']:.1f} % "
                   f"({mark(full['success_rate'] >= 0.95)})")
    return out


def _plot_order(config: EvaluationConfig) -> list[int]:
    """Return the positions of the evaluated levels ordered coarse (level 1) to full."""
    ranks = [math.inf if level is None else level for level in config.prune_levels]
    return sorted(range(len(ranks)), key=ranks.__getitem__)


def write_plots(config: EvaluationConfig, results: Sequence[SeedResult], out_dir,
                summary: dict) -> list[str]:
    """Write the PNGs of the paper's figures into ``out_dir``; return their file names.

    The runs drawn are those of the first seed (its trajectories are kept by the workers);
    its world and tree are rebuilt here, deterministically, from the seed.
    """
    from pathlib import Path

    from ltmap_ros.paper.simulation import homing_field
    from ltmap_ros.viz.paper_plots import (RunPanel, plot_accuracy_memory, plot_homing_fields,
                                           plot_runs_2d, plot_runs_3d)
    from ltmap_ros.viz.tree_plot import save_tree_plot
    out_dir = Path(out_dir)
    names = []
    seed = config.seed_base
    field_rng = np.random.default_rng([seed, 7])
    fields = [('(a) error-free: variance 0, no outliers',
               homing_field(config.scenario, np.random.default_rng([seed, 7]), True)),
              (f'(b) realistic: variance {config.scenario.noise_var_deg2:g} deg^2, '
               f'{100 * config.scenario.outliers:g} % outliers',
               homing_field(config.scenario, field_rng, False))]
    plot_homing_fields(fields, out_dir / 'fig5_vector_fields.png')
    names.append('fig5_vector_fields.png')

    first = next((r for r in results if r.seed == seed), None)
    if first is not None and any(level.trajectory is not None for level in first.levels):
        world, _, teaching = seed_world(config, seed)
        tree = teaching.tree
        numeric = [lv for lv in config.prune_levels if lv is not None]
        save_tree_plot(tree, out_dir / 'fig6_tree.png', prune_levels=numeric,
                       title=f'Fig. 6: landmark tree of seed {seed} (entries per node) and '
                       f'the pruning levels')
        names.append('fig6_tree.png')
        panels = []
        for level in first.levels:
            if level.trajectory is None:
                continue
            pruned = tree if level.prune_level is None else tree.pruned(level.prune_level)
            positions = np.array([vf.position for vf in pruned.viewframes()
                                  if vf.position is not None])
            fraction = level.entries / first.full_entries
            name = 'full LT-Map' if level.prune_level is None else \
                f'pruned at level {level.prune_level}'
            panels.append(RunPanel(
                f'{name}: {level.viewframes} viewframes, {level.entries} entries '
                f'({100 * fraction:.1f} %), {level.edges} edges\n'
                f'goal error {level.goal_error:.2f}, mean deviation '
                f'{level.mean_path_deviation:.2f}, corner cut {level.max_corner_cut:.1f}',
                level.trajectory, positions, level.success))
        if config.scenario.dim == 2:
            plot_runs_2d(world.landmarks, world.waypoints, teaching.path, panels,
                         out_dir / 'fig7_runs_2d.png',
                         f'Fig. 7: 2D navigation, seed {seed}, noise variance '
                         f'{config.scenario.noise_var_deg2:g} deg^2, '
                         f'{100 * config.scenario.outliers:g} % outliers')
            names.append('fig7_runs_2d.png')
        else:
            plot_runs_3d(world.waypoints, teaching.path, panels, out_dir / 'fig9_runs_3d.png',
                         f'Fig. 9: 3D navigation, seed {seed}, noise variance '
                         f'{config.scenario.noise_var_deg2:g} deg^2, '
                         f'{100 * config.scenario.outliers:g} % outliers')
            names.append('fig9_runs_3d.png')

    order = _plot_order(config)
    labels = [_level_name(config.prune_levels[i]) for i in order]
    deviation = [[r.levels[i].mean_path_deviation for r in results] for i in order]
    depth = max(r.depth for r in results)
    curve = np.array([[r.level_entries[k] if k < len(r.level_entries) else r.full_entries
                       for k in range(depth)] for r in results], dtype=np.float64)
    plot_accuracy_memory(
        labels, [float(np.mean(d)) for d in deviation], [float(np.std(d)) for d in deviation],
        [summary['levels'][i]['success_rate'] for i in order],
        [summary['levels'][i]['entries'] for i in order], list(range(1, depth + 1)),
        list(curve.mean(axis=0)), out_dir / 'fig8_accuracy_memory.png',
        f'Fig. 8: accuracy and memory against the pruning level ({len(results)} seeds)')
    names.append('fig8_accuracy_memory.png')
    return names


def write_report(config: EvaluationConfig, results: Sequence[SeedResult], summary: dict,
                 out_dir, command: str, seconds: float, jobs: int, plots: bool = True):
    """Write ``out_dir/report.md`` (and the PNGs unless ``plots`` is False); return its path."""
    import json
    from pathlib import Path
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = write_plots(config, results, out_dir, summary) if plots else []
    scenario = config.scenario
    teach = float(np.mean([r.teach_seconds for r in results]))
    navigation = float(np.mean([sum(lv.seconds for lv in r.levels) +
                                (r.flat.seconds if r.flat else 0.0) for r in results]))
    states = {}
    for position, level in enumerate(config.prune_levels):
        counts: dict[str, int] = {}
        for r in results:
            counts[r.levels[position].final_state] = \
                counts.get(r.levels[position].final_state, 0) + 1
        states[_level_name(level)] = counts
    failed = {_level_name(level): [r.seed for r in results if not r.levels[i].success]
              for i, level in enumerate(config.prune_levels)}
    lines = [
        f"# LT-Map evaluation: the paper's Section III, {scenario.dim}D",
        '',
        f'Command: `{command}`',
        '',
        f'{config.seeds} seeds ({config.seed_base} .. {config.seed_base + config.seeds - 1}); '
        f'{scenario.landmarks} landmarks in [-{scenario.box:g}, {scenario.box:g}]^{scenario.dim}, '
        f'{scenario.waypoints} waypoints, bearing noise variance {scenario.noise_var_deg2:g} '
        f'deg^2, {100 * scenario.outliers:g} % outliers, step {config.run.step:g}. A run '
        f'succeeds when it ends within {config.run.success_radius:g} of the taught goal within '
        f'{config.run.step_budget_factor:g} x (taught length / step) steps. Mean taught path '
        f'length {np.mean([r.route_length for r in results]):.0f}.',
        '',
        format_table(summary),
        '',
        "Means over seeds; entries fraction relative to the same seed's full tree.",
        '',
        '## Targets',
        '',
        *_targets(config, summary),
        '',
        '## Final navigator states',
        '',
        *[f'- {name}: {counts}; failed seeds: {failed[name] or "none"}'
          for name, counts in states.items()],
        '',
        '## Parameters (one set for every seed and level)',
        '',
        '```json',
        json.dumps(parameters(config), indent=2),
        '```',
        '',
        f'Wall time {seconds:.0f} s with {jobs} job(s): per seed {teach:.1f} s teaching and '
        f'{navigation:.1f} s navigating (all maps), in one worker.',
        '',
    ]
    if names:
        lines += ['## Figures', ''] + [f'![{name}]({name})' for name in names] + ['']
    path = out_dir / 'report.md'
    path.write_text('\n'.join(lines))
    return path
