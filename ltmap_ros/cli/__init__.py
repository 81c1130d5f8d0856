"""The ``ltmap`` command: offline work on maps, bags, evaluations and benchmarks.

Each subcommand lives in its own module, which exposes ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so ``ltmap --help``
stays fast and a missing optional dependency only affects the command that needs it.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
import sys
from typing import Any, Sequence

from ltmap_ros.core.errors import LtmapError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    'make-bag': ('ltmap_ros.cli.make_bag',
                 'drive a route in a synthetic world and record a rosbag2 MCAP bag'),
    'bag-info': ('ltmap_ros.cli.bag_info', 'topics, types, counts and duration of a bag'),
    'teach': ('ltmap_ros.cli.teach', 'build an LT-Map from the images in a bag'),
    'repeat-sim': ('ltmap_ros.cli.repeat_sim',
                   'repeat a taught route in closed loop in the synthetic world'),
    'info': ('ltmap_ros.cli.info', 'statistics of a map by level, and a drawing of its tree'),
    'prune': ('ltmap_ros.cli.prune', 'prune a map to a level or an entry budget'),
    'evaluate': ('ltmap_ros.cli.evaluate',
                 "the paper's Section III experiments, over many seeds, with a report"),
    'demo': ('ltmap_ros.cli.demo', 'the end-to-end demo on a synthetic world'),
    'bench': ('ltmap_ros.cli.bench',
              'per-stage cost, as ratios against a baseline in the same run'),
}


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose refusals are one line on stderr (no usage block), exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Print ``PROG: error: MESSAGE (see PROG --help)`` and exit with status 2."""
        self.exit(2, f'{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n')


def one_line(text: object) -> str:
    """Return ``text`` with every run of white space (newlines too) made one space."""
    return ' '.join(str(text).split())


def write_json(path: Path, document: Any) -> None:
    """Write ``document`` to ``path`` as the ``--json FILE`` of a subcommand, making its folder.

    :param path: the file; its parent folders are made as needed.
    :param document: anything :func:`json.dumps` takes; written indented by 2, newline-ended.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=2) + '\n', encoding='utf-8')


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``ltmap`` with every subcommand registered."""
    parser = OneLineParser(
        prog='ltmap', description='Landmark-Tree Map: teach, prune, repeat and evaluate.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name, (module_name, summary) in COMMANDS.items():
        sub = subparsers.add_parser(name, help=summary, description=summary)
        sub.set_defaults(_module=module_name)
        try:
            module = importlib.import_module(module_name)
        except ImportError as error:
            sub.set_defaults(_import_error=str(error))
            continue
        module.add_arguments(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ltmap`` with ``argv`` (default: the process arguments); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, '_import_error', None):
        print(f'ltmap {args.command}: not available: {args._import_error}', file=sys.stderr)
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except LtmapError as error:
        print(f'ltmap {args.command}: error: {one_line(error)}', file=sys.stderr)
        return 1
    except OSError as error:  # a file the command reads or writes: name it, no traceback
        where = ' -> '.join(str(name) for name in (error.filename, error.filename2) if name)
        reason = error.strerror or one_line(error)
        print(f'ltmap {args.command}: error: {where + ": " if where else ""}{reason}',
              file=sys.stderr)
        return 1
    except RecursionError:  # a loader that does not guard against absurdly nested input
        print(f'ltmap {args.command}: error: an input file is nested too deeply to be read '
              '(RecursionError)', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'ltmap {args.command}: interrupted', file=sys.stderr)
        return 130
