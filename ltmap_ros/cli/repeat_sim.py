"""``ltmap repeat-sim``: repeat a taught route in closed loop in the synthetic world.

One run::

    ltmap repeat-sim --map route.ltmap --seed S [--reverse] [--json FILE] [--out PNG]
                     [--prune-level K | --entries-fraction F]

``S`` is the seed ``ltmap make-bag`` was given: it fixes the world and the route (``--world
street|indoor`` the world kind, as given to make-bag). The robot
starts at the route's start (or its end with ``--reverse``, heading for the start) and is driven
by the same :class:`~ltmap_ros.repeat.RepeatController` as the ``repeat`` node.

Batch mode (the table of docs/repeat-sim.md)::

    ltmap repeat-sim --seeds 0-19 --workdir out/repeat-sim --jobs 2 [--prune-levels 2,3]

makes a bag per seed (``ltmap make-bag``), teaches it (``ltmap teach``), and repeats the map
forwards and in reverse, whole, pruned to ``--entries-fraction`` of its entries and to each of
``--prune-levels``; it writes ``results.json`` and ``table.md`` into the work folder. ``-t``
overrides a teach parameter of the batch's maps. The JSON of a run (``--json``, and each
element of ``results.json``) also gives the repeated map's ``prune_level``, ``map_bytes``,
``route_length_m``, ``bytes_per_100m``, ``depth`` and ``flat_entries``, the ``world`` kind,
and ``landmark_range_m``: the true range distribution (``p10``, ``p50``, ``p90`` of the finite
ranges [m], ``sky_fraction``, ``ground_fraction``, ``count``) of the whole taught map's
landmarks, every viewframe's cast from its taught position into the world.

"Time factor" (``--give-up-factor``, old name ``--time-factor``) is only the give-up limit.
``--real-time`` is real time: each processed frame's controller cost (process CPU time, times
``--cpu-slowdown``) delays its command in the simulated clock, and images arriving while the
controller is busy are dropped; the JSON then reports ``frames_dropped``,
``answered_fraction`` and ``latency_p50_ms`` / ``latency_p99_ms``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
from typing import Any

from ltmap_ros.cli import write_json
from ltmap_ros.cli.make_bag import WORLD_CHOICES
from ltmap_ros.core.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap repeat-sim``."""
    parser.add_argument('--map', type=Path, default=None, help='the taught map (.ltmap)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed given to ltmap make-bag (fixes the world and the route)')
    parser.add_argument('--reverse', action='store_true',
                        help='start at the end of the route and drive home to its start')
    parser.add_argument('--json', type=Path, default=None, help='write the result as JSON')
    parser.add_argument('--out', type=Path, default=None,
                        help='PNG of the taught route vs the repeated path')
    parser.add_argument('--prune-level', type=int, default=None,
                        help='prune the map to this tree level first (overrides prune_level; '
                             'batch mode: the pruned variants are this level, cut further only '
                             'if --entries-fraction is given)')
    parser.add_argument('--entries-fraction', type=float, default=None,
                        help='cut the map to at most this fraction of its entries, in (0, 1], '
                             'the way budget_strategy says (default: forget whole viewframes '
                             'evenly; -p budget_strategy:=levels cuts the deepest levels; '
                             'batch mode: 0.35 unless --prune-level is given)')
    parser.add_argument('--params', type=Path, default=None,
                        help="ROS parameter file with a repeat section (default: the package's "
                             'config/repeat.yaml)')
    parser.add_argument('-p', '--set', dest='overrides', action='append', default=[],
                        metavar='NAME:=VALUE', help='override a repeat parameter; repeatable')
    parser.add_argument('--camera', default=None,
                        help="camera YAML (default: camera_yaml, else the package's default)")
    parser.add_argument('--length-m', type=float, default=100.0,
                        help='route length given to make-bag [m] (default 100)')
    parser.add_argument('--route', default='random',
                        help='route kind given to make-bag (random, straight, s_curve)')
    parser.add_argument('--world', choices=WORLD_CHOICES, default='street',
                        help='world kind given to make-bag (street or indoor; default street)')
    parser.add_argument('--rate', type=float, default=5.0,
                        help='camera and control rate of the simulation [Hz] (default 5)')
    parser.add_argument('--start-offset', type=float, default=0.0,
                        help='lateral offset of the start from the route [m], left positive')
    parser.add_argument('--start-yaw-deg', type=float, default=0.0,
                        help='heading offset of the start from the route direction [deg]')
    parser.add_argument('--start-at', default=None, metavar='FRACTION',
                        help='start at this fraction of the route, in [0, 1], not told where '
                             '(the robot localises; implies --localise); batch mode also '
                             "'random': a fraction drawn from each seed and direction")
    parser.add_argument('--odom-yaw-offset-deg', type=float, default=0.0,
                        help="turn the repeat run's odometry frame by this against the teach "
                             "run's [deg] (use -p compass:=visual)")
    parser.add_argument('--kidnap-at-m', type=float, default=None,
                        help='teleport the robot once it has driven this far [m]')
    parser.add_argument('--kidnap-by-m', type=float, default=10.0,
                        help='... this far along the route, in the direction of travel [m] '
                             '(negative: back; default 10)')
    parser.add_argument('--localise', action='store_true',
                        help='let the robot localise itself in the map (default: it is told '
                             'it starts at the first viewframe, or the last with --reverse)')
    parser.add_argument('--give-up-factor', '--time-factor', dest='time_factor', type=float,
                        default=3.0, metavar='FACTOR',
                        help='give-up limit: stop after this times the route time at full '
                             'speed, plus 30 s (default 3; --time-factor is the old name; it '
                             'does not make the run real time, --real-time does)')
    parser.add_argument('--real-time', action='store_true',
                        help='charge each processed frame its measured controller cost '
                             '(process CPU time of extraction + compass + navigator + '
                             'command, so other load on the machine does not inflate it) as '
                             'latency in the simulated clock: its command takes effect that '
                             'much after the image stamp, the previous one acts meanwhile, '
                             'and images arriving while the controller is busy are dropped '
                             '(see --busy-policy)')
    parser.add_argument('--cpu-slowdown', type=float, default=1.0, metavar='F',
                        help='with --real-time: multiply the measured cost by F, to emulate '
                             'a slower CPU (an emulation, not a measurement of one; default 1)')
    parser.add_argument('--busy-policy', choices=('drop', 'latest'), default='drop',
                        help='with --real-time: an image arriving while the controller is '
                             'busy is dropped (drop, the default), or waits as the newest '
                             'one and is processed when the controller is free (latest, a '
                             'depth-1 keep-last queue)')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    batch = parser.add_argument_group('batch mode')
    batch.add_argument('--seeds', default=None,
                       help="seeds to run, e.g. '0-19' or '1,5,7': make-bag + teach + repeat "
                            '(forward/reverse, full/pruned) for each')
    batch.add_argument('--workdir', type=Path, default=Path('out/repeat-sim'),
                       help='batch mode: folder for bags, maps, results.json and table.md')
    batch.add_argument('--jobs', type=int, default=1, help='batch mode: parallel processes')
    batch.add_argument('--prune-levels', default=None, metavar='K,K',
                       help='batch mode: also repeat the map pruned to each of these tree '
                            "levels, both ways (e.g. '2,3')")
    batch.add_argument('--whole-only', action='store_true',
                       help='batch mode: the same as --maps whole (repeat only the whole map, '
                            'forwards and in reverse)')
    batch.add_argument('--maps', choices=('both', 'whole', 'pruned'), default='both',
                       help='batch mode: repeat the whole maps, the pruned ones, or both')
    batch.add_argument('--bag-rate', type=float, default=None,
                       help='batch mode: --rate given to make-bag [Hz]')
    batch.add_argument('--bag-speed', type=float, default=None,
                       help='batch mode: --speed given to make-bag [m/s]')
    batch.add_argument('--teach-params', type=Path, default=None,
                       help='batch mode: teach parameter file (default config/teach.yaml)')
    batch.add_argument('-t', '--teach-set', dest='teach_overrides', action='append',
                       default=[], metavar='NAME:=VALUE',
                       help='batch mode: override a teach parameter; repeatable')


def start_at(text: str | None, batch: bool = False) -> float | None:
    """Return the fraction of ``--start-at`` (None for none, and for batch mode's 'random').

    :raises ConfigError: if it is neither a number nor (in batch mode) 'random'.
    """
    if text is None or (batch and text == 'random'):
        return None
    try:
        return float(text)
    except ValueError as error:
        raise ConfigError(f'--start-at {text!r}: a fraction of the route in [0, 1]'
                          + (" or 'random'" if batch else ' (random is for --seeds)')) \
            from error


def repeat_config(args: argparse.Namespace, batch: bool = False) -> Any:
    """Return the :class:`~ltmap_ros.synth.repeat_sim.RepeatSimConfig` of the per-run options.

    The same for a single run and for every run of a batch (``batch``: ``--start-at random``
    gives no fraction here, see :func:`start_at`).
    """
    from ltmap_ros.synth.repeat_sim import RepeatSimConfig

    return RepeatSimConfig(
        rate=args.rate, time_factor=args.time_factor, start_offset=args.start_offset,
        start_yaw_offset=math.radians(args.start_yaw_deg),
        start_at=start_at(args.start_at, batch=batch),
        odom_yaw_offset=math.radians(args.odom_yaw_offset_deg), kidnap_at=args.kidnap_at_m,
        kidnap_by=args.kidnap_by_m, real_time=args.real_time, cpu_slowdown=args.cpu_slowdown,
        busy_policy=args.busy_policy)


def batch_config(args: argparse.Namespace) -> Any:
    """Return the :class:`~ltmap_ros.synth.batch.BatchConfig` of the batch-mode options."""
    from ltmap_ros.param_files import parse_overrides
    from ltmap_ros.synth.batch import BatchConfig, parse_seeds

    levels = tuple(parse_seeds(args.prune_levels)) if args.prune_levels else ()
    if any(level < 1 for level in levels):
        raise ConfigError(f'--prune-levels {args.prune_levels!r}: levels are >= 1')
    if args.whole_only and levels:
        raise ConfigError('--whole-only repeats the whole map only: drop --prune-levels')
    # --prune-level alone: the pruned variants are the level cut (no 35 % cut after it)
    fraction = args.entries_fraction if args.entries_fraction is not None else \
        None if args.prune_level else 0.35
    return BatchConfig(
        length_m=args.length_m, route=args.route, world=args.world, bag_rate=args.bag_rate,
        bag_speed=args.bag_speed, teach_params=args.teach_params,
        teach_overrides=list(args.teach_overrides), params=args.params,
        overrides=parse_overrides(args.overrides), prune_level=args.prune_level,
        entries_fraction=fraction, prune_levels=levels,
        camera=args.camera, repeat=repeat_config(args, batch=True),
        random_start=args.start_at == 'random',
        maps='whole' if args.whole_only else args.maps)


def real_time_text(summary: dict[str, Any]) -> str:
    """Return the real-time part of a run's one-line report."""
    def ms(value: float | None) -> str:
        return 'n/a' if value is None else f'{value:.0f}'

    return (f', real time: {summary["frames_dropped"]} frames dropped, '
            f'{100 * summary["answered_fraction"]:.0f} % answered, latency p50 '
            f'{ms(summary["latency_p50_ms"])} ms p99 {ms(summary["latency_p99_ms"])} ms '
            f'(controller CPU p50 {ms(summary["controller_cpu_p50_ms"])} ms x '
            f'{summary["cpu_slowdown"]:g})')


def run(args: argparse.Namespace) -> int:
    """Run ``ltmap repeat-sim``; return the exit code (0 when the robot arrived)."""
    from ltmap_ros.param_files import parse_overrides
    from ltmap_ros.synth.batch import simulate_options
    from ltmap_ros.synth.repeat_sim import simulate

    if args.seeds is not None:
        from ltmap_ros.synth.batch import parse_seeds, run_batch

        return run_batch(parse_seeds(args.seeds), Path(args.workdir), batch_config(args),
                         args.jobs)
    if args.map is None:
        raise ConfigError('--map is required (or --seeds for batch mode)')
    if args.prune_levels is not None:
        raise ConfigError('--prune-levels is for batch mode (--seeds); use --prune-level')
    summary = simulate(args.map, args.seed, args.reverse, args.params,
                       parse_overrides(args.overrides), args.prune_level, args.entries_fraction,
                       args.camera, args.length_m, args.route, out_png=args.out,
                       progress=not args.quiet and sys.stderr.isatty(), localise=args.localise,
                       world_kind=args.world, **simulate_options(repeat_config(args)))
    print(f'repeat-sim: {"arrived" if summary["arrived"] else "NOT arrived"} '
          f'({summary["state"]}), goal error {summary["goal_error_m"]:.2f} m, mean deviation '
          f'{summary["mean_path_deviation_m"]:.2f} m, lateral RMS {summary["lateral_rms_m"]:.2f} '
          f'm max {summary["lateral_max_m"]:.2f} m, {summary["frames"]} frames, '
          f'{summary["lost_frames"]} lost, map {summary["viewframes"]} viewframes / '
          f'{summary["entries"]} entries'
          + ('' if summary['localised_frames'] is None else
             f', localised after {summary["localised_frames"]} frames, '
             f'{summary["localise_error_m"]:.2f} m from that viewframe')
          + ('' if summary['kidnap'] is None else f', kidnap: {summary["kidnap"]}')
          + ('' if not summary['real_time'] else real_time_text(summary)))
    if args.json is not None:
        write_json(args.json, summary)
    return 0 if summary['arrived'] else 3
