"""``ltmap evaluate``: the paper's Section III experiments over many seeds, with a report.

Writes ``DIR/report.md`` with the measured table and the pictures of the paper (Fig. 5 vector
fields, Fig. 6 tree, Fig. 7 2D runs or Fig. 9 3D runs, Fig. 8 accuracy/memory), and with
``--json FILE`` the summary. Heavy imports (matplotlib) happen inside :func:`run`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import shlex
import sys
import time

from ltmap_ros.cli import write_json


def _levels(text: str) -> tuple[int | None, ...]:
    levels: list[int | None] = []
    for item in text.split(','):
        item = item.strip().lower()
        if not item:
            continue
        if item == 'full':
            levels.append(None)
            continue
        try:
            level = int(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f'prune level {item!r} is neither full nor an '
                                             f'integer') from None
        if level < 1:
            raise argparse.ArgumentTypeError(f'prune level must be >= 1, got {level}')
        levels.append(level)
    if not levels:
        raise argparse.ArgumentTypeError('give at least one prune level (e.g. full,5,3)')
    return tuple(levels)


def _boolean(text: str) -> bool:
    value = text.strip().lower()
    if value in ('true', 'yes', 'on', '1'):
        return True
    if value in ('false', 'no', 'off', '0'):
        return False
    raise argparse.ArgumentTypeError(f'expected true or false, got {text!r}')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap evaluate`` (defaults: the paper's 2D scenario)."""
    from ltmap_ros.paper.evaluate import PaperParameters
    tuned = PaperParameters()
    world = parser.add_argument_group('scenario (defaults: the paper; --dim 3 switches them)')
    world.add_argument('--dim', type=int, choices=(2, 3), default=2,
                       help='2D (500 landmarks in [-200,200]^2, 15 waypoints) or 3D (100 in '
                       '[-100,100]^3, 8 waypoints)')
    world.add_argument('--landmarks', type=int, default=None, help='number of landmarks')
    world.add_argument('--box', type=float, default=None,
                       help='half width H of the box [-H, H]^dim')
    world.add_argument('--waypoints', type=int, default=None, help='number of route waypoints')
    world.add_argument('--waypoint-margin', type=float, default=0.1,
                       help='fraction of H kept free between waypoints and the box border')
    world.add_argument('--noise-var-deg2', type=float, default=5.0,
                       help='bearing noise variance [deg^2] (paper: 5.0, sigma ~2.24 deg)')
    world.add_argument('--outliers', type=float, default=0.05,
                       help='probability of a bearing replaced by a random direction')
    world.add_argument('--max-range', type=float, default=None,
                       help='landmarks beyond this distance are not seen (default: all seen)')
    runs = parser.add_argument_group('runs')
    runs.add_argument('--prune-levels', type=_levels, default=tuned.prune_levels,
                      help='comma-separated levels to evaluate, "full" for the whole tree '
                      '(default: %(default)s)'.replace('None', 'full'))
    runs.add_argument('--seeds', type=int, default=50, help='number of seeds (worlds)')
    runs.add_argument('--seed-base', type=int, default=0,
                      help='first seed (tuning used seeds < 9000; 9000+ is held out)')
    runs.add_argument('--step', type=float, default=1.0,
                      help='step length of the learning walk and of the navigation')
    runs.add_argument('--success-radius', type=float, default=5.0,
                      help='a run succeeds when it ends this close to the taught goal')
    runs.add_argument('--steering', choices=('secant', 'epipolar'), default='secant',
                      help='move along the secant homing vector (the paper) or the epipolar '
                           'translation direction of the matched bearings')
    runs.add_argument('--step-budget-factor', type=float, default=3.0,
                      help='a run stops after factor * taught length / step moves')
    runs.add_argument('--localise', action='store_true',
                      help='let the navigator localise at the start (default: start at '
                      'viewframe 0)')
    runs.add_argument('--no-flat', action='store_true',
                      help='skip the flat snapshot-list baseline')
    runs.add_argument('--jobs', type=int, default=2, help='worker processes')
    out = parser.add_argument_group('output')
    out.add_argument('--out', type=Path, default=Path('out/evaluate'),
                     help='folder for report.md and the PNGs')
    out.add_argument('--json', type=Path, default=None, help='write the summary JSON here')
    out.add_argument('--no-plots', action='store_true', help='write report.md without PNGs')
    out.add_argument('--quiet', action='store_true', help='no progress line')
    tune = parser.add_argument_group('tuning parameters (defaults: the values tuned on seeds '
                                     '< 9000)')
    for name, meta in tuned.describe().items():
        kind = _boolean if meta['type'] is bool else meta['type']
        tune.add_argument('--' + name.replace('_', '-'), dest=name, type=kind,
                          default=None, help=f"{meta['help']} (default: {meta['default']})")


def _parameters(args: argparse.Namespace):
    from ltmap_ros.paper.evaluate import PaperParameters
    overrides = {name: getattr(args, name) for name in PaperParameters().describe()
                 if getattr(args, name, None) is not None}
    return PaperParameters(**overrides)


def build_config(args: argparse.Namespace):
    """Return the :class:`~ltmap_ros.paper.evaluate.EvaluationConfig` the options describe."""
    from ltmap_ros.core.errors import ConfigError
    from ltmap_ros.paper.evaluate import EvaluationConfig
    from ltmap_ros.paper.simulation import RunConfig, Scenario
    scenario = Scenario.paper(args.dim, landmarks=args.landmarks, box=args.box,
                              waypoints=args.waypoints, waypoint_margin=args.waypoint_margin,
                              noise_var_deg2=args.noise_var_deg2, outliers=args.outliers,
                              max_range=args.max_range)
    if args.step <= 0.0 or not math.isfinite(args.step):
        raise ConfigError(f'--step must be > 0, got {args.step}')
    tuned = _parameters(args)
    tree, learning, navigator = tuned.configs(args.dim, args.step)
    return EvaluationConfig(
        scenario=scenario, learning=learning, tree=tree, navigator=navigator,
        run=RunConfig(args.step, args.step_budget_factor, args.success_radius, args.steering),
        prune_levels=tuple(args.prune_levels), seeds=args.seeds, seed_base=args.seed_base,
        flat_baseline=not args.no_flat, localise=args.localise,
        keep_trajectories=(args.seed_base,))


def run(args: argparse.Namespace) -> int:
    """Run the evaluation, print the table, write the report (and the JSON)."""
    from ltmap_ros.paper.evaluate import Progress, evaluate, format_table, summarise, write_report
    config = build_config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    progress = None if args.quiet else Progress(config.seeds)
    started = time.perf_counter()
    results = evaluate(config, args.jobs, None if progress is None else progress.update)
    seconds = time.perf_counter() - started
    summary = summarise(config, results)
    command = 'ltmap evaluate ' + ' '.join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 1 and sys.argv[1] == 'evaluate' else 'ltmap evaluate (from Python)'
    report = write_report(config, results, summary, args.out, command, seconds,
                          jobs=args.jobs, plots=not args.no_plots)
    if args.json is not None:
        write_json(args.json, summary)
    print(format_table(summary))
    print(f'report: {report}' + (f', summary: {args.json}' if args.json else ''))
    return 0
