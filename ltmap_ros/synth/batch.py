"""Batch mode of ``ltmap repeat-sim``: make-bag -> teach -> repeat (4 ways) over many seeds.

For every seed: ``ltmap make-bag`` writes the bag of the seed's route, ``ltmap teach`` builds
its map (the same code path as the teach node), and the map is repeated forwards and in reverse,
whole and pruned to ``--entries-fraction`` (default 0.35) of its entries. Results go to
``WORKDIR/results.json`` (every run) and ``WORKDIR/table.md`` (the summary table).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
from pathlib import Path
import sys
import time
from typing import Any

VARIANTS = (('forward', False, None), ('forward, pruned', False, 'fraction'),
            ('reverse', True, None), ('reverse, pruned', True, 'fraction'))


def _seed_job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """Make the bag and the map of one seed and run every variant; return the summaries."""
    from ltmap_ros.cli import main
    from ltmap_ros.cli.repeat_sim import simulate

    seed = job['seed']
    workdir = Path(job['workdir'])
    bag = workdir / f'bag_{seed}'
    map_path = workdir / f'route_{seed}.ltmap'
    started = time.perf_counter()
    if not bag.exists():
        argv = ['make-bag', '--out', str(bag), '--seed', str(seed),
                '--length-m', str(job['length_m']), '--route', job['route']]
        if job['bag_rate'] is not None:
            argv += ['--rate', str(job['bag_rate'])]
        if job['bag_speed'] is not None:
            argv += ['--speed', str(job['bag_speed'])]
        if job['quiet']:
            argv += ['--quiet']
        if main(argv) != 0:
            return [{'seed': seed, 'error': 'make-bag failed'}]
    if not map_path.exists():
        argv = ['teach', str(bag), '--out', str(map_path), '--quiet',
                '--json', str(workdir / f'route_{seed}.json')]
        if job['teach_params'] is not None:
            argv += ['--params', str(job['teach_params'])]
        for item in job['teach_overrides']:
            argv += ['-p', item]
        if main(argv) != 0:
            return [{'seed': seed, 'error': 'teach failed'}]
    prepared = time.perf_counter() - started
    results = []
    for name, reverse, pruned in VARIANTS:
        slug = name.replace(', ', '_')
        summary = simulate(map_path, seed, reverse, job['params'], job['overrides'],
                           job['prune_level'] if pruned else None,
                           job['entries_fraction'] if pruned else None, job['camera'],
                           job['length_m'], job['route'], job['rate'], job['start_offset'],
                           job['start_yaw'], job['time_factor'],
                           workdir / f'run_{seed}_{slug}.png')
        summary.update({'variant': name, 'prepare_s': prepared})
        results.append(summary)
        print(f'seed {seed} {name}: {"arrived" if summary["arrived"] else "FAILED"} '
              f'goal error {summary["goal_error_m"]:.2f} m, deviation '
              f'{summary["mean_path_deviation_m"]:.2f} m, {summary["frames"]} frames, '
              f'entries {100 * summary["entries_fraction"]:.0f} %', file=sys.stderr,
              flush=True)
    return results


def table(results: list[dict[str, Any]], radius: float) -> str:
    """Return the Markdown summary table of a batch (one row per variant)."""
    lines = ['| run | seeds | arrived (goal error <= %.1f m) | median goal error [m] | '
             'p90 goal error [m] | mean path deviation [m] | map entries kept | '
             'viewframes | lost frames |' % radius,
             '|---|---|---|---|---|---|---|---|---|']
    import numpy as np

    for name, _, _ in VARIANTS:
        runs = [r for r in results if r.get('variant') == name]
        if not runs:
            continue
        ok = [r for r in runs if r['arrived'] and r['goal_error_m'] <= radius]
        errors = np.array([r['goal_error_m'] for r in runs])
        lines.append(
            f'| {name} | {len(runs)} | {len(ok)}/{len(runs)} ({100 * len(ok) / len(runs):.0f} %)'
            f' | {np.median(errors):.2f} | {np.percentile(errors, 90):.2f} | '
            f'{np.mean([r["mean_path_deviation_m"] for r in runs]):.2f} | '
            f'{100 * np.mean([r["entries_fraction"] for r in runs]):.0f} % | '
            f'{np.mean([r["viewframes"] for r in runs]):.1f} | '
            f'{np.mean([r["lost_frames"] for r in runs]):.1f} |')
    failed = [f'seed {r["seed"]} {r["variant"]} ({r["state"]}, {r["goal_error_m"]:.2f} m)'
              for r in results if 'variant' in r and not
              (r['arrived'] and r['goal_error_m'] <= radius)]
    errors = [f'seed {r["seed"]}: {r["error"]}' for r in results if 'error' in r]
    text = '\n'.join(lines) + '\n'
    if failed:
        text += '\nNot arrived: ' + '; '.join(failed) + '\n'
    if errors:
        text += '\nErrors: ' + '; '.join(errors) + '\n'
    return text


def run_batch(args: argparse.Namespace) -> int:
    """Run the batch described by the ``ltmap repeat-sim --seeds`` options; return 0."""
    from ltmap_ros.cli.repeat_sim import parse_seeds
    from ltmap_ros.cli.teach import parse_overrides

    seeds = parse_seeds(args.seeds)
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    jobs = [{'seed': seed, 'workdir': str(workdir), 'length_m': args.length_m,
             'route': args.route, 'bag_rate': args.bag_rate, 'bag_speed': args.bag_speed,
             'quiet': True, 'teach_params': args.teach_params,
             'teach_overrides': list(args.teach_overrides), 'params': args.params,
             'overrides': parse_overrides(args.overrides), 'prune_level': args.prune_level,
             'entries_fraction': args.entries_fraction or 0.35, 'camera': args.camera,
             'rate': args.rate, 'start_offset': args.start_offset,
             'start_yaw': math.radians(args.start_yaw_deg), 'time_factor': args.time_factor}
            for seed in seeds]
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
        text += (f'\n{done} of {len(seeds)} seeds, {time.perf_counter() - started:.0f} s '
                 'wall time.\n')
        (workdir / 'table.md').write_text(text, encoding='utf-8')

    if args.jobs > 1:
        with multiprocessing.get_context('spawn').Pool(args.jobs) as pool:
            for chunk in pool.imap_unordered(_seed_job, jobs):
                record(chunk)
    else:
        for job in jobs:
            record(_seed_job(job))
    print((workdir / 'table.md').read_text(encoding='utf-8'))
    return 0
