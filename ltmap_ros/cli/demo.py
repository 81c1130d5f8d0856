"""``ltmap demo``: the end-to-end demo through the installed ROS nodes.

Make a bag, replay it into teach, prune and cut the map to a budget, then simulate + repeat
forwards and home; then the level run (a map taught with config/demo_pruned.yaml, cut by its
prune_level) forwards and home; print a summary, write a report.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys

from ltmap_ros.cli.make_bag import WORLD_CHOICES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap demo``."""
    parser.add_argument('--out', type=Path, default=Path('out/demo'),
                        help='output folder: bag, maps, logs/, report.md, PNGs (default '
                             'out/demo; its old demo files are replaced)')
    parser.add_argument('--seed', type=int, default=None,
                        help='world and route seed (default 1)')
    parser.add_argument('--world', choices=WORLD_CHOICES, default=None,
                        help='world kind: street (default) or indoor')
    parser.add_argument('--length-m', type=float, default=None,
                        help='route length [m] (default 15; 8 with --quick)')
    parser.add_argument('--scale', type=float, default=None,
                        help='camera scale of the 640x640 catadioptric camera (default 0.5: '
                             '320x320 images)')
    parser.add_argument('--rate', type=float, default=None, metavar='HZ',
                        help='camera and simulation rate [Hz] (default 5)')
    parser.add_argument('--prune-level', type=int, default=None,
                        help='prune the repeated map to this level; 0 (default): repeat the '
                             'whole map; -1: the shallowest level keeping --keep-fraction')
    parser.add_argument('--keep-fraction', type=float, default=None,
                        help='with --prune-level -1: share of entries kept at least '
                             '(default 0.8)')
    parser.add_argument('--budget-fraction', type=float, default=None,
                        help='cut the repeated map to this share of the entries by forgetting '
                             'whole viewframes evenly, then landmarks of the leaves (default '
                             '0.35; 0: repeat it whole)')
    parser.add_argument('--level-params', type=Path, default=None, metavar='YAML',
                        help='overlay parameter file of the level run (teach and repeat '
                             'sections, given after teach.yaml / repeat.yaml; default: the '
                             "installed config/demo_pruned.yaml: the paper's level pruning)")
    parser.add_argument('--no-level-run', action='store_true',
                        help='skip the level run (teach with the overlay, repeat the map cut '
                             'by its prune_level, forwards and home)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the nodes (default: $ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--quick', action='store_true',
                        help='a shorter route (8 m) and tighter deadlines')
    parser.add_argument('--json', type=Path, default=None,
                        help='also write the summary JSON here (always in OUT/summary.json)')


def _clear_previous(out: Path) -> None:
    """Remove the files a previous demo wrote into ``out``.

    Only those, and only when its ``summary.json`` or ``logs/commands.txt`` shows a demo wrote
    there; otherwise an existing ``bag`` folder makes the demo stop with an error rather than
    delete it.
    """
    import shutil

    if not ((out / 'summary.json').is_file() or (out / 'logs' / 'commands.txt').is_file()):
        return
    for name in ('bag', 'logs'):
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    for pattern in ('route*.ltmap', 'summary.json', 'report.md', 'demo.png', 'tree.png',
                    'tree_levels.png'):
        for path in out.glob(pattern):
            path.unlink()


def run(args: argparse.Namespace) -> int:
    """Run the demo; print its summary; return 0 on success, 3 if a leg failed."""
    from ltmap_ros.demo import DemoConfig, format_summary, run_demo, write_json

    overrides = {name: value for name, value in (
        ('seed', args.seed), ('world', args.world), ('length_m', args.length_m),
        ('camera_scale', args.scale),
        ('rate_hz', args.rate), ('prune_level', args.prune_level),
        ('keep_fraction', args.keep_fraction), ('budget_fraction', args.budget_fraction))
        if value is not None}
    if args.level_params is not None:
        overrides['level_params'] = str(args.level_params)
    if args.no_level_run:
        overrides['level_run'] = False
    domain = args.domain_id if args.domain_id is not None else \
        int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    overrides['domain_id'] = domain
    config = DemoConfig.quick(**overrides) if args.quick else DemoConfig(**overrides)
    _clear_previous(args.out)
    summary = run_demo(config, args.out)
    print(format_summary(summary))
    print(f'report:   {summary["report"]}; pictures: {", ".join(summary["plots"])}')
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_json(args.json, summary)
    sys.stdout.flush()
    return 0 if summary['success'] else 3
