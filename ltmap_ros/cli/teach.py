"""``ltmap teach BAG --params config/teach.yaml --out route.ltmap``: teach a map from a bag.

Reads the images and the compass topic (``/odom`` or ``/imu``) of a rosbag2 bag in log-time
order, pairs every image with the latest compass message before it, and feeds them to the same
:class:`~ltmap_ros.teach.TeachSession` the ``teach`` node uses
(:func:`ltmap_ros.bag.frames.teach_from_bag`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Any

from ltmap_ros.cli import write_json
from ltmap_ros.core.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap teach``."""
    parser.add_argument('bag', help='rosbag2 bag folder, .mcap or .db3 file')
    parser.add_argument('--params', type=Path, default=None,
                        help='ROS parameter file with a teach section (default: the '
                             "package's config/teach.yaml)")
    parser.add_argument('--out', type=Path, default=None,
                        help='map file to write (default: the map_path parameter)')
    parser.add_argument('--camera', default=None, help='camera YAML (overrides camera_yaml; '
                        'default: camera.yaml beside the bag)')
    parser.add_argument('--compass', choices=('odometry', 'imu', 'visual', 'none'), default=None,
                        help='override the compass parameter')
    parser.add_argument('--prune-level', type=int, default=None,
                        help='prune the finished map to this level (overrides prune_level)')
    parser.add_argument('--max-entries', type=int, default=None,
                        help='entry budget kept while teaching (overrides max_entries)')
    parser.add_argument('-p', '--set', dest='overrides', action='append', default=[],
                        metavar='NAME:=VALUE', help='override any teach parameter '
                        '(YAML value), e.g. -p tree_max_angle_deg:=3.0; repeatable')
    parser.add_argument('--json', type=Path, default=None,
                        help='write a JSON summary (map size by level, frames, viewframes)')
    parser.add_argument('--force', action='store_true', help='overwrite an existing map file')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')


def run(args: argparse.Namespace) -> int:
    """Teach a map from a bag; return the exit code."""
    from ltmap_ros.bag.frames import BagDamage, teach_from_bag
    from ltmap_ros.param_files import default_params_file, parse_overrides
    from ltmap_ros.params import load_parameters
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters

    overrides = parse_overrides(args.overrides)
    if args.camera is not None:
        overrides['camera_yaml'] = str(args.camera)
    if args.compass is not None:
        overrides['compass'] = args.compass
    if args.prune_level is not None:
        overrides['prune_level'] = args.prune_level
    if args.max_entries is not None:
        overrides['max_entries'] = args.max_entries
    params_file = args.params or default_params_file('teach.yaml')
    params = load_parameters(TeachParameters, params_file, TEACH_NODE_NAME, overrides)
    out = args.out or Path(params.map_path)
    if out.exists() and not args.force:
        raise ConfigError(f'{out} exists; pass --force to overwrite it')
    try:  # before teaching, not after: a folder that cannot be made would lose the map
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f'{out}: cannot make its folder {out.parent}: '
                          f'{error.strerror or error}') from error
    progress = not args.quiet and sys.stderr.isatty()

    def report(result: Any, total: int, session: Any) -> None:
        if progress and (result.frame % 20 == 0 or result.acquired):
            print(f'\rteach: frame {result.frame + 1}/{total}  viewframes '
                  f'{session.tree.stats().viewframes}', end='', file=sys.stderr)

    damage = BagDamage()
    session = teach_from_bag(args.bag, params, report, damage)
    if progress:
        print('', file=sys.stderr)
    for line in damage.lines:
        print(f'ltmap teach: warning: {line}', file=sys.stderr)
    session.save(out)
    summary = session.summary()
    summary['map'] = str(out)
    summary['skipped'] = dict(damage.skipped)
    print(f'teach: {summary["frames"]} frames -> {summary["viewframes"]} viewframes, '
          f'{summary["entries"]} entries, depth {summary["depth"]}, {summary["bytes"]} bytes '
          f'-> {out}')
    if args.json is not None:
        write_json(args.json, summary)
    return 0
