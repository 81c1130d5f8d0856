"""Batch mode of ``ltmap repeat-sim``: make a bag, teach it, repeat it (4 ways) over many seeds.

For every seed: :func:`~ltmap_ros.synth.bag.write_synthetic_bag` records the bag of the seed's
route (as ``ltmap make-bag`` does), :func:`~ltmap_ros.bag.frames.teach_from_bag` builds its map
(as ``ltmap teach`` does: the same code path as the teach node), and the map is repeated
forwards and in reverse, whole and pruned to ``entries_fraction`` (default 0.35) of its entries,
and pruned to each of ``prune_levels`` (the paper's pruning by tree level).
Results go to ``WORKDIR/results.json`` (every run) and ``WORKDIR/table.md`` (the summary table).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import json
import multiprocessing
from pathlib import Path
import sys
import time
from typing import Any

from ltmap_ros.core.errors import ConfigError, LtmapError
from ltmap_ros.synth.repeat_sim import RepeatSimConfig

#: A run of a seed: ``(name, reverse, pruned)`` (see :func:`variants`).
Variant = tuple[str, bool, str | int | None]

VARIANTS: tuple[Variant, ...] = (
    ('forward', False, None), ('forward, pruned', False, 'fraction'),
    ('reverse', True, None), ('reverse, pruned', True, 'fraction'))


#: ``BatchConfig.maps``: which of :data:`VARIANTS` run.
MAPS = ('both', 'whole', 'pruned')

#: ``BatchConfig.repeat`` by default: :class:`~ltmap_ros.synth.repeat_sim.RepeatSimConfig`'s
#: defaults at simulate's (and ``ltmap repeat-sim``'s) 5 Hz.
DEFAULT_REPEAT = RepeatSimConfig(rate=5.0)

#: The fields of RepeatSimConfig that :func:`~ltmap_ros.synth.repeat_sim.simulate` does not
#: take (it keeps their defaults), and those it names differently.
_NOT_SIMULATED = ('min_time', 'success_radius')
_SIMULATE_NAMES = {'start_yaw_offset': 'start_yaw'}


def variants(config: BatchConfig) -> list[Variant]:
    """Return the runs of a seed: :data:`VARIANTS`, then each of ``config.prune_levels``.

    ``config.maps`` ``whole`` keeps only the whole-map variants, ``pruned`` only the
    fraction-pruned ones.

    :returns: ``(name, reverse, pruned)``; ``pruned`` is None (whole map), ``'fraction'`` or
        a prune level.
    """
    levels: list[Variant] = [(f'{way}, level {level}', way == 'reverse', level)
                             for level in config.prune_levels for way in ('forward', 'reverse')]
    kept = [v for v in VARIANTS if config.maps == 'both' or
            (v[2] is None) == (config.maps == 'whole')]
    return kept + levels


def start_fraction(seed: int, reverse: bool) -> float:
    """Return the random start point of ``--start-at random``: a fraction of the route.

    Uniform in [0, 1), drawn from the seed and the direction (whole and pruned maps of a seed
    and direction start at the same point).
    """
    import numpy as np

    return float(np.random.default_rng([seed, int(reverse), 11]).uniform(0.0, 1.0))


def _variant_order(name: str) -> tuple[bool, int]:
    # Table rows: forward before reverse; whole, fraction-pruned, then by prune level.
    kind = name.partition(', ')[2]
    rank = -2 if not kind else -1 if kind == 'pruned' else int(kind.rsplit(' ', 1)[-1])
    return name.startswith('reverse'), rank


def _by_variant(results: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Return the runs of each variant (results without one left out), in table row order."""
    names = sorted({r['variant'] for r in results if 'variant' in r}, key=_variant_order)
    return [(name, [r for r in results if r.get('variant') == name]) for name in names]


def _markdown(columns: list[str], rows: list[str]) -> str:
    """Return a Markdown table: the header of ``columns``, its rule line, then ``rows``.

    :param columns: the header cells.
    :param rows: the body lines, each a whole ``| ... |`` row.
    """
    header = '| ' + ' | '.join(columns) + ' |'
    return '\n'.join([header, '|' + '---|' * len(columns), *rows]) + '\n'


@dataclass(frozen=True)
class BatchConfig:
    """What every seed of a batch does (the ``ltmap repeat-sim`` batch-mode options).

    :param length_m: route length of the bags [m].
    :param route: route kind of the bags (``random``, ``straight``, ``s_curve``).
    :param world: world kind of the bags and the repeats (``street``, ``indoor``).
    :param bag_rate: camera rate of the bags [Hz] (None: make-bag's default).
    :param bag_speed: cruising speed of the bags [m/s] (None: make-bag's default).
    :param teach_params: teach parameter file (None: the package's config/teach.yaml).
    :param teach_overrides: teach parameter overrides, ``NAME:=VALUE`` strings.
    :param params: repeat parameter file (None: the package's config/repeat.yaml).
    :param overrides: repeat parameter overrides ``{name: value}``.
    :param prune_level: the pruned variants: prune to this level (then cut to
        ``entries_fraction`` if that is not None).
    :param entries_fraction: the pruned variants: fraction of the map's entries kept, (0, 1];
        None: no fraction cut (with ``prune_level``: the level cut alone; without: the
        pruned variants are refused).
    :param prune_levels: also run the map pruned to each of these levels (>= 1), both ways.
    :param camera: camera YAML of the repeat (None: the bag's camera.yaml).
    :param repeat: how every run is simulated (rate, give-up factor, start, odometry offset,
        kidnap, real time: :class:`~ltmap_ros.synth.repeat_sim.RepeatSimConfig`, handed to
        :func:`~ltmap_ros.synth.repeat_sim.simulate` by :func:`simulate_options`). Its
        ``min_time`` and ``success_radius`` stay at their defaults (simulate takes neither).
    :param random_start: start at a random fraction of the route instead of
        ``repeat.start_at``, per seed and direction (:func:`start_fraction`), and localise.
    :param maps: which variants run: ``both`` (whole and pruned maps), ``whole`` or
        ``pruned`` (see :func:`variants`).
    """

    length_m: float = 100.0
    route: str = 'random'
    world: str = 'street'
    bag_rate: float | None = None
    bag_speed: float | None = None
    teach_params: Path | None = None
    teach_overrides: list[str] = field(default_factory=list)
    params: Path | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    prune_level: int | None = None
    entries_fraction: float | None = 0.35
    prune_levels: tuple[int, ...] = ()
    camera: str | None = None
    repeat: RepeatSimConfig = DEFAULT_REPEAT
    random_start: bool = False
    maps: str = 'both'

    def __post_init__(self) -> None:
        if self.maps not in MAPS:
            raise ConfigError(f'maps is {self.maps!r}; allowed: {"|".join(MAPS)}')
        if self.entries_fraction is None and self.prune_level is None and self.maps != 'whole':
            raise ConfigError('the pruned variants need prune_level or entries_fraction')
        if self.random_start and self.repeat.start_at is not None:
            raise ConfigError('random_start and start_at exclude each other')
        for name in _NOT_SIMULATED:
            if getattr(self.repeat, name) != getattr(DEFAULT_REPEAT, name):
                raise ConfigError(f'repeat.{name} is {getattr(self.repeat, name)}: the batch '
                                  f'runs keep the default {getattr(DEFAULT_REPEAT, name)}')


def simulate_options(repeat: RepeatSimConfig) -> dict[str, Any]:
    """Return ``repeat`` as keyword arguments of :func:`~ltmap_ros.synth.repeat_sim.simulate`.

    Every field of :class:`~ltmap_ros.synth.repeat_sim.RepeatSimConfig` but ``min_time`` and
    ``success_radius`` (simulate keeps their defaults), under simulate's name for it
    (``start_yaw_offset`` is ``start_yaw``); a new field reaches the batch and the CLI's single
    run without a change here.
    """
    return {_SIMULATE_NAMES.get(option.name, option.name): getattr(repeat, option.name)
            for option in dataclasses.fields(repeat) if option.name not in _NOT_SIMULATED}


def parse_seeds(text: str) -> list[int]:
    """Return the seeds of ``'0-19'``, ``'3'`` or ``'1,5,7-9'``.

    :raises ConfigError: for anything else.
    """
    seeds: list[int] = []
    try:
        for part in text.split(','):
            if '-' in part.strip()[1:]:
                low, high = part.split('-', 1)
                seeds.extend(range(int(low), int(high) + 1))
            else:
                seeds.append(int(part))
    except ValueError as error:
        raise ConfigError(f'--seeds {text!r} is not like 0-19 or 1,5,7') from error
    if not seeds:
        raise ConfigError(f'--seeds {text!r} names no seed')
    return seeds


def make_bag(bag: Path, seed: int, config: BatchConfig) -> None:
    """Record the synthetic bag of ``seed`` into ``bag`` (as ``ltmap make-bag`` would)."""
    from ltmap_ros.param_files import default_camera_yaml
    from ltmap_ros.synth.bag import SyntheticBagConfig, write_synthetic_bag

    options: dict[str, Any] = {}
    if config.bag_rate is not None:
        options['rate_hz'] = config.bag_rate
    if config.bag_speed is not None:
        options['speed_m_s'] = config.bag_speed
    write_synthetic_bag(bag, SyntheticBagConfig(seed=seed, route_kind=config.route,
                                                length_m=config.length_m, world=config.world,
                                                **options),
                        default_camera_yaml())


def teach_map(bag: Path, map_path: Path, summary_path: Path, config: BatchConfig) -> None:
    """Teach ``bag`` into ``map_path`` and its JSON summary (as ``ltmap teach`` would)."""
    from ltmap_ros.bag.frames import teach_from_bag
    from ltmap_ros.param_files import default_params_file, parse_overrides
    from ltmap_ros.params import load_parameters
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters

    params = load_parameters(TeachParameters,
                             config.teach_params or default_params_file('teach.yaml'),
                             TEACH_NODE_NAME, parse_overrides(config.teach_overrides))
    session = teach_from_bag(bag, params)
    map_path.parent.mkdir(parents=True, exist_ok=True)
    session.save(map_path)
    summary = session.summary()
    summary['map'] = str(map_path)
    summary_path.write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')


def _seed_job(job: tuple[int, str, BatchConfig]) -> list[dict[str, Any]]:
    """Make the bag and the map of one seed and run every variant; return the summaries."""
    from ltmap_ros.synth.repeat_sim import simulate

    seed, folder, config = job
    workdir = Path(folder)
    bag = workdir / f'bag_{seed}'
    map_path = workdir / f'route_{seed}.ltmap'
    started = time.perf_counter()
    for step, done, action in (
            ('make-bag', bag, lambda: make_bag(bag, seed, config)),
            ('teach', map_path, lambda: teach_map(bag, map_path,
                                                  workdir / f'route_{seed}.json', config))):
        if done.exists():
            continue
        try:
            action()
        except LtmapError as error:
            print(f'seed {seed}: {step} failed: {error}', file=sys.stderr, flush=True)
            return [{'seed': seed, 'error': f'{step} failed'}]
    prepared = time.perf_counter() - started
    results = []
    for name, reverse, pruned in variants(config):
        slug = name.replace(', ', '_').replace(' ', '')
        level = pruned if isinstance(pruned, int) else config.prune_level if pruned else None
        options = simulate_options(config.repeat)
        if config.random_start:
            options['start_at'] = start_fraction(seed, reverse)
        summary = simulate(map_path, seed, reverse, config.params, config.overrides, level,
                           config.entries_fraction if pruned == 'fraction' else None,
                           config.camera, config.length_m, config.route,
                           out_png=workdir / f'run_{seed}_{slug}.png', world_kind=config.world,
                           **options)
        summary.update({'variant': name, 'prepare_s': prepared})
        results.append(summary)
        print(f'seed {seed} {name}: {"arrived" if summary["arrived"] else "FAILED"} '
              f'goal error {summary["goal_error_m"]:.2f} m, deviation '
              f'{summary["mean_path_deviation_m"]:.2f} m, lateral RMS '
              f'{summary["lateral_rms_m"]:.2f} m max {summary["lateral_max_m"]:.2f} m, '
              f'{summary["frames"]} frames, '
              f'entries {100 * summary["entries_fraction"]:.0f} %'
              + (_real_time_note(summary) if summary.get('real_time') else ''),
              file=sys.stderr, flush=True)
    return results


def _real_time_note(summary: dict[str, Any]) -> str:
    """Return the real-time part of a run's progress line."""
    p50, p99 = summary['latency_p50_ms'], summary['latency_p99_ms']
    return (f', {summary["frames_dropped"]} dropped, '
            f'{100 * summary["answered_fraction"]:.0f} % answered, latency p50 '
            f'{"n/a" if p50 is None else f"{p50:.0f}"} ms p99 '
            f'{"n/a" if p99 is None else f"{p99:.0f}"} ms')


def real_time_table(results: list[dict[str, Any]]) -> str:
    """Return the Markdown table of the real-time figures (empty if no run was real time)."""
    import numpy as np

    timed = [r for r in results if r.get('real_time')]
    if not timed:
        return ''
    lines = []
    for name, runs in _by_variant(timed):
        answered = np.array([r['answered_fraction'] for r in runs])
        p50 = [r['latency_p50_ms'] for r in runs if r['latency_p50_ms'] is not None]
        p99 = [r['latency_p99_ms'] for r in runs if r['latency_p99_ms'] is not None]
        cpu = [r['controller_cpu_p50_ms'] for r in runs
               if r['controller_cpu_p50_ms'] is not None]
        lines.append(
            f'| {name} | {len(runs)} | {np.mean([r["frames_dropped"] for r in runs]):.1f} | '
            f'{100 * np.mean(answered):.0f} % / {100 * np.min(answered):.0f} % | '
            + (f'{np.median(p50):.0f}' if p50 else '') + ' | '
            + (f'{np.median(p99):.0f} / {np.max(p99):.0f}' if p99 else '') + ' | '
            + (f'{np.median(cpu):.0f}' if cpu else '') + ' | '
            + ', '.join(sorted({f'{r["cpu_slowdown"]:g}' for r in runs})) + ' |')
    return _markdown(['run', 'seeds', 'frames dropped (mean)', 'answered (mean / worst)',
                      'latency p50 [ms] (median)', 'latency p99 [ms] (median / worst)',
                      'controller CPU p50 [ms] (median)', 'CPU slowdown'], lines)


def _lateral_cells(runs: list[dict[str, Any]]) -> str:
    """Return the lateral-error cells of a table row (blank for results without them)."""
    import numpy as np

    if not all('lateral_rms_m' in r for r in runs):
        return ' | | | | | | '
    rms = np.array([r['lateral_rms_m'] for r in runs])
    peak = np.array([r['lateral_max_m'] for r in runs])
    p95 = np.array([r['lateral_p95_m'] for r in runs])
    held = int(np.sum((rms <= 0.15) & (peak <= 0.5)))
    recovered = sum(1 for r in runs if r.get('recovered_after_m') is not None and
                    r['recovered_after_m'] <= 5.0)
    tried = [r for r in runs if r.get('localised_frames') is not None or
             r.get('start_at') is not None]
    localised = sum(1 for r in tried if localised_within(r))
    kidnapped = [r['kidnap'] for r in runs if r.get('kidnap')]
    handled = sum(1 for k in kidnapped if kidnap_handled(k))
    return (f'{np.median(rms):.2f} / {np.max(rms):.2f} | {np.median(peak):.2f} / '
            f'{np.max(peak):.2f} | {np.median(p95):.2f} | {held}/{len(runs)} | '
            f'{recovered}/{len(runs)} | ' + (f'{localised}/{len(tried)}' if tried else '')
            + ' | ' + (f'{handled}/{len(kidnapped)}' if kidnapped else ''))


def kidnap_handled(kidnap: dict[str, Any], frames: int = 3) -> bool:
    """Return whether a kidnapped robot said it was lost or relocalised within ``frames``.

    ... and never drove on the old belief: no frame with a non-zero command towards a target
    more than 3 m away (``blind_frames`` 0).
    """
    noticed = [kidnap.get(key) for key in ('said_lost_frames', 'relocalised_frames')]
    return any(n is not None and n <= frames for n in noticed) and \
        kidnap.get('blind_frames', 1) == 0


def localised_within(run: dict[str, Any], frames: int = 3, radius: float = 1.0) -> bool:
    """Return whether a run localised itself within ``frames`` and ``radius`` [m]."""
    return run.get('localised_frames') is not None and run['localised_frames'] <= frames and \
        run.get('localise_error_m') is not None and run['localise_error_m'] <= radius


def scenario_lines(results: list[dict[str, Any]], radius: float) -> list[str]:
    """Return one line per variant with the figures the scenario targets ask for.

    Start offsets (``recovered_after_m`` <= 5 m), start anywhere (localised within 3 frames and
    1 m *and* arrived; the fractions started at), a turned odometry frame (the compass offset
    the localisation found), a kidnap (:func:`kidnap_handled`, and arrived).
    """
    import numpy as np

    lines = []
    for name, runs in _by_variant(results):
        arrived = [r['arrived'] and r['goal_error_m'] <= radius for r in runs]
        parts = []
        if any(r.get('start_offset_m') or r.get('start_yaw_deg') for r in runs):
            back = [r.get('recovered_after_m') for r in runs]
            done = [b for b in back if b is not None and b <= 5.0]
            first = [r.get('first_recovered_m') for r in runs]
            early = [f for f in first if f is not None and f <= 5.0]
            parts.append(f'back within 0.15 m after <= 5 m {len(done)}/{len(runs)} (median '
                         f'{np.median(done) if done else float("nan"):.2f} m), first back '
                         f'within 5 m {len(early)}/{len(runs)}')
        starts = [r['start_at'] for r in runs if r.get('start_at') is not None]
        if starts:
            both = sum(1 for r, ok in zip(runs, arrived) if ok and localised_within(r))
            parts.append(f'start at {min(starts):.2f}-{max(starts):.2f} of the route: '
                         f'localised within 1 m in <= 3 frames and arrived {both}/{len(runs)}')
        if any(r.get('odom_yaw_offset_deg') for r in runs):
            offsets = [r['compass_offset_deg'] for r in runs if 'compass_offset_deg' in r]
            if offsets:
                parts.append(f'compass turned by {min(offsets):.1f} to {max(offsets):.1f} deg')
        kidnapped = [(r, ok) for r, ok in zip(runs, arrived) if r.get('kidnap')]
        if kidnapped:
            handled = sum(1 for r, ok in kidnapped if kidnap_handled(r['kidnap']))
            blind = [r['kidnap'].get('blind_frames', 0) for r, _ in kidnapped]
            parts.append(f'kidnap noticed or relocalised within 3 frames with no blind frame '
                         f'{handled}/{len(kidnapped)}, and arrived '
                         f'{sum(1 for r, ok in kidnapped if ok and kidnap_handled(r["kidnap"]))}'
                         f'/{len(kidnapped)} (blind frames max {max(blind)})')
        if parts:
            lines.append(f'- {name}: arrived {sum(arrived)}/{len(runs)}; ' + '; '.join(parts))
    return lines


def table(results: list[dict[str, Any]], radius: float) -> str:
    """Return the Markdown summary table of a batch (one row per variant)."""
    import numpy as np

    lines = []
    for name, runs in _by_variant(results):
        ok = [r for r in runs if r['arrived'] and r['goal_error_m'] <= radius]
        errors = np.array([r['goal_error_m'] for r in runs])
        lines.append(
            f'| {name} | {len(runs)} | {len(ok)}/{len(runs)} ({100 * len(ok) / len(runs):.0f} %)'
            f' | {np.median(errors):.2f} | {np.percentile(errors, 90):.2f} | '
            f'{np.mean([r["mean_path_deviation_m"] for r in runs]):.2f} | '
            f'{100 * np.mean([r["entries_fraction"] for r in runs]):.0f} % | '
            f'{np.mean([r["viewframes"] for r in runs]):.1f} | '
            f'{np.mean([r["lost_frames"] for r in runs]):.1f} | {_lateral_cells(runs)} |')
    failed = [f'seed {r["seed"]} {r["variant"]} ({r["state"]}, {r["goal_error_m"]:.2f} m)'
              for r in results if 'variant' in r and not
              (r['arrived'] and r['goal_error_m'] <= radius)]
    broken = [f'seed {r["seed"]}: {r["error"]}' for r in results if 'error' in r]
    text = _markdown([
        'run', 'seeds', f'arrived (goal error <= {radius:.1f} m)', 'median goal error [m]',
        'p90 goal error [m]', 'mean path deviation [m]', 'map entries kept', 'viewframes',
        'lost frames', 'lateral RMS [m] (median / worst)', 'lateral max [m] (median / worst)',
        'lateral p95 [m] (median)', 'RMS <= 0.15 m and max <= 0.5 m',
        'back within 0.15 m after <= 5 m', 'localised in <= 3 frames, <= 1 m',
        'kidnap noticed in <= 3 frames, 0 blind'], lines)
    scenarios = scenario_lines(results, radius)
    if scenarios:
        text += '\n' + '\n'.join(scenarios) + '\n'
    if failed:
        text += '\nNot arrived: ' + '; '.join(failed) + '\n'
    if broken:
        text += '\nErrors: ' + '; '.join(broken) + '\n'
    return text


def map_table(results: list[dict[str, Any]]) -> str:
    """Return the Markdown table of the repeated maps and their landmarks' true ranges.

    One row per variant: the repeated map's mean viewframes and entries, its entries as a part
    of a flat list of its viewframes, its depth, its payload per 100 m of route, and the range
    distribution of the whole taught map's landmarks (``landmark_range_m``: the median over
    the seeds of each percentile, the mean sky fraction). Blank where the results lack them.
    """
    import numpy as np

    def mean(runs: list[dict[str, Any]], key: str, scale: float = 1.0) -> str:
        values = [r[key] * scale for r in runs if r.get(key) is not None]
        return f'{np.mean(values):.0f}' if values else ''

    lines = []
    for name, runs in _by_variant(results):
        flat = [r['entries'] / r['flat_entries'] for r in runs if r.get('flat_entries')]
        depth = [r['depth'] for r in runs if r.get('depth') is not None]
        ranges = [r['landmark_range_m'] for r in runs if r.get('landmark_range_m')]
        percentiles = ' / '.join(
            f'{np.median(values):.1f}' if values else '-' for values in
            ([x[key] for x in ranges if x.get(key) is not None] for key in ('p10', 'p50', 'p90')))
        sky = [x['sky_fraction'] for x in ranges if x.get('sky_fraction') is not None]
        lines.append(
            f'| {name} | {len(runs)} | {mean(runs, "viewframes")} | {mean(runs, "entries")} | '
            + (f'{100 * np.mean(flat):.1f} %' if flat else '') + ' | '
            + (f'{np.median(depth):.0f} / {np.max(depth)}' if depth else '') + ' | '
            + f'{mean(runs, "bytes_per_100m", 1e-3)} | ' + (percentiles if ranges else '')
            + ' | ' + (f'{100 * np.mean(sky):.1f} %' if sky else '') + ' |')
    return _markdown(['run', 'seeds', 'viewframes (mean)', 'entries (mean)',
                      'of a flat list (mean)', 'depth (median / max)',
                      'payload per 100 m [kB] (mean)',
                      'landmark range p10 / p50 / p90 [m] (median)',
                      'landmarks at infinity (mean)'], lines)


def _cell(value: float | None, form: str) -> str:
    return 'inf' if value is None else format(value, form)


def maps_table(results: list[dict[str, Any]]) -> str:
    """Return the Markdown table of the seeds' whole maps: shape, ranges per depth, levels.

    One row per seed, from its whole-map forward run (``map_ranges`` of
    :func:`~ltmap_ros.synth.repeat_sim.simulate`); empty when no run carries them. "inf" is
    a median that is the sky (infinitely far).
    """
    rows = {}
    for result in results:
        if result.get('variant') == 'forward' and 'map_ranges' in result:
            rows[result['seed']] = result
    if not rows:
        return ''
    lines = []
    for seed in sorted(rows):
        run = rows[seed]
        ranges = run['map_ranges']
        per_depth = ', '.join(
            f'{_cell(median, ".1f")} ({100 * sky:.0f})' for median, sky in
            zip(ranges['range_median_by_depth_m'], ranges['range_sky_fraction_by_depth']))
        levels = ', '.join(f'{100 * f:.1f}' for f in ranges['level_entries_fraction'])
        shared = run['entries'] / run['flat_entries'] if run.get('flat_entries') else 1.0
        lines.append(
            f'| {seed} | {run["depth"]} | {run["viewframes"]} | {run["entries"]} | '
            f'{100 * shared:.0f} % | {_cell(ranges["range_median_upper_m"], ".1f")} / '
            f'{_cell(ranges["range_median_leaves_m"], ".1f")} | '
            f'{_cell(ranges["range_ratio"], ".2f")} | {per_depth} | {levels} |')
    return _markdown(['seed', 'depth', 'viewframes', 'entries', 'of flat',
                      'median range depth <= 2 / leaves [m]', 'ratio',
                      'median range per depth [m] (sky %)', 'entries kept per level [%]'],
                     lines)


def run_batch(seeds: list[int], workdir: Path, config: BatchConfig, jobs: int = 1) -> int:
    """Run ``config`` for every seed, ``jobs`` seeds in parallel; return 0.

    Bags and maps already in ``workdir`` are reused; ``results.json`` and ``table.md`` are
    rewritten after every seed, so an interrupted batch keeps what it measured.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    work = [(seed, str(workdir), config) for seed in seeds]
    started = time.perf_counter()
    results: list[dict[str, Any]] = []

    def record(chunk: list[dict[str, Any]]) -> None:
        # Written after every seed, so an interrupted batch keeps what it measured.
        results.extend(chunk)
        results.sort(key=lambda r: (r['seed'], r.get('variant', '')))
        (workdir / 'results.json').write_text(json.dumps(results, indent=1) + '\n',
                                              encoding='utf-8')
        done = len({r['seed'] for r in results})
        text = table(results, 0.5)
        timing = real_time_table(results)
        text += f'\nReal time (simulated clock):\n\n{timing}' if timing else ''
        text += '\nThe repeated maps (world: ' + ', '.join(sorted(
            {str(r.get('world', 'street')) for r in results if 'variant' in r})) + '):\n\n'
        text += map_table(results)
        maps = maps_table(results)
        if maps:
            text += '\nWhole maps (ground-truth range of the stored entries):\n\n' + maps
        text += (f'\n{done} of {len(seeds)} seeds, {time.perf_counter() - started:.0f} s '
                 'wall time.\n')
        (workdir / 'table.md').write_text(text, encoding='utf-8')

    if jobs > 1:
        with multiprocessing.get_context('spawn').Pool(jobs) as pool:
            for chunk in pool.imap_unordered(_seed_job, work):
                record(chunk)
    else:
        for job in work:
            record(_seed_job(job))
    print((workdir / 'table.md').read_text(encoding='utf-8'))
    return 0
