"""``ltmap bag-info``: the topics, types, message counts and duration of a rosbag2 bag.

Counts come from the bag's own MCAP summary statistics where present and are otherwise counted
by reading the file (see :mod:`ltmap_ros.bag.reader`). ``--json`` prints
``{"messages": int, "duration_s": float, "topics": {"/name": {"type": str, "count": int}}}``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap bag-info``."""
    parser.add_argument('path', type=Path,
                        help='bag folder (metadata.yaml optional), .mcap file or .db3 file')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    parser.add_argument('--count', action='store_true',
                        help='also count every message by reading the whole bag, and fail '
                             '(exit 1) if that disagrees with the stored counts')


def bag_info(path: str | Path, count: bool = False) -> dict[str, Any]:
    """Return the bag-info document of a bag.

    :param path: bag folder or file
    :param count: also count by iterating and add ``"counted"`` per topic (messages whose
        bytes do not decode are not counted; what was skipped or missing joins the warnings)
    :returns: ``{"messages", "duration_s", "topics": {name: {"type", "count"}}}`` plus
        ``"storage"``, ``"files"``, ``"start_ns"``, ``"end_ns"`` and ``"warnings"``
    :raises BagError: not a readable bag
    """
    from ltmap_ros.bag.reader import BagReader

    with BagReader(path) as reader:
        topics = {name: {'type': info.type, 'count': info.count}
                  for name, info in sorted(reader.topics.items())}
        damage: list[str] = []
        if count:
            counted = dict.fromkeys(topics, 0)
            for message in reader.messages(skip_bad=True):  # malformed ones are not counted
                counted[message.topic] = counted.get(message.topic, 0) + 1
            damage = reader.damage()
            for name, value in counted.items():
                topics.setdefault(name, {'type': '', 'count': 0})['counted'] = value
        return {
            'messages': reader.message_count,
            'duration_s': reader.duration_s,
            'topics': topics,
            'storage': reader.storage,
            'files': [str(f) for f in reader.files],
            'start_ns': reader.start_ns,
            'end_ns': reader.end_ns,
            'warnings': list(reader.warnings) + damage,
        }


def format_table(info: dict[str, Any], path: str | Path) -> str:
    """Return the human-readable table of a :func:`bag_info` document."""
    topics = info['topics']
    name_width = max([len('topic')] + [len(n) for n in topics])
    type_width = max([len('type')] + [len(t['type']) for t in topics.values()])
    counted = any('counted' in t for t in topics.values())
    lines = [
        f'bag:       {path}',
        f'storage:   {info["storage"]}, {len(info["files"])} file(s)',
        f'duration:  {info["duration_s"]:.3f} s',
        f'messages:  {info["messages"]}',
        '',
        f'{"topic":<{name_width}}  {"type":<{type_width}}  {"count":>8}'
        + ('  counted' if counted else ''),
    ]
    for name, topic in topics.items():
        line = f'{name:<{name_width}}  {topic["type"]:<{type_width}}  {topic["count"]:>8}'
        if counted:
            line += f'  {topic.get("counted", 0):>7}'
        lines.append(line)
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Print the bag's topics; return 0 (1 with ``--count`` if the counts disagree)."""
    info = bag_info(args.path, count=args.count)
    for warning in info['warnings']:
        print(f'ltmap bag-info: warning: {warning}', file=sys.stderr)
    if args.json:
        document = {'messages': info['messages'], 'duration_s': info['duration_s'],
                    'topics': {name: {'type': t['type'], 'count': t['count']}
                               for name, t in info['topics'].items()}}
        print(json.dumps(document, indent=2))
    else:
        print(format_table(info, args.path))
    if args.count:
        bad = [name for name, t in info['topics'].items() if t.get('counted') != t['count']]
        if bad:
            print(f'ltmap bag-info: counted messages differ from the stored counts on '
                  f'{", ".join(bad)}', file=sys.stderr)
            return 1
    return 0
