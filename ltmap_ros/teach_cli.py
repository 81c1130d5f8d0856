"""``ltmap teach BAG --params config/teach.yaml --out route.ltmap``: teach a map from a bag.

Reads the images and the compass topic (``/odom`` or ``/imu``) of a rosbag2 bag in log-time
order, pairs every image with the latest compass message before it, and feeds them to the same
:class:`~ltmap_ros.teach.TeachSession` the ``teach`` node uses.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Any, Iterator

import numpy as np

from ltmap_ros.core.errors import BagError, ConfigError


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


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """Return ``{name: value}`` from ``NAME:=VALUE`` (or ``NAME=VALUE``) strings, YAML values.

    :raises ConfigError: for an item without ``:=`` or ``=``.
    """
    import yaml

    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition(':=')
        if not sep:
            name, sep, text = item.partition('=')
        if not sep or not name:
            raise ConfigError(f'parameter override {item!r} is not NAME:=VALUE')
        values[name.strip()] = yaml.safe_load(text)
    return values


def default_params_file(name: str) -> Path:
    """Return the package's ``config/<name>`` (source tree, else the installed share dir)."""
    here = Path(__file__).resolve().parents[1] / 'config' / name
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory('ltmap_ros')) / 'config' / name
    except Exception:  # noqa: BLE001 - not installed: report the source path
        return here


def yaw_from_quaternion(xyzw: np.ndarray) -> float:
    """Return the yaw [rad] (rotation about z, z-y-x Euler) of an ``(x, y, z, w)`` quaternion."""
    x, y, z, w = (float(v) for v in xyzw)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def bag_frames(bag: Any, image_topic: str, compass: str, odom_topic: str,
               imu_topic: str, *, expected_size: tuple[int, int] | None = None,
               skip_bad: bool = False) -> Iterator[tuple[np.ndarray, float, float | None,
                                                         np.ndarray | None]]:
    """Yield ``(gray image, stamp [s], compass yaw [rad] or None, position (3,) or None)``.

    Messages are read in log-time order; each image is paired with the latest odometry and IMU
    message logged at or before its log time (messages logged at the same time count as
    before it, whatever their order in the file). Images before the first compass message are
    skipped. The stamp is the image's log time (the teach node uses its receive time the same
    way). Images that do not decode raise :class:`BagError`, unless ``skip_bad``.

    :param bag: an open :class:`ltmap_ros.bag.reader.BagReader`.
    :param expected_size: ``(width, height)`` [px] of the camera: other images are refused
        before they are decoded.
    :param skip_bad: skip messages that do not decode and images that are refused, counting
        them in ``bag.last_read`` (see :meth:`~ltmap_ros.bag.reader.BagReader.damage`).
    """
    from ltmap_ros.bag.messages import (image_from_message, orientation_from_imu,
                                        pose_from_odometry)
    from ltmap_ros.core.errors import ImageMessageError

    if image_topic not in bag.topics:
        raise BagError(f'bag {bag.path if hasattr(bag, "path") else ""} has no topic '
                       f'{image_topic!r}; it has {sorted(bag.topics)}')
    wanted = [image_topic]
    if odom_topic in bag.topics:
        wanted.append(odom_topic)
    if compass == 'imu':
        if imu_topic not in bag.topics:
            raise BagError(f'compass imu needs topic {imu_topic!r}; the bag has '
                           f'{sorted(bag.topics)}')
        wanted.append(imu_topic)
    if compass == 'odometry' and odom_topic not in bag.topics:
        raise BagError(f'compass odometry needs topic {odom_topic!r}; the bag has '
                       f'{sorted(bag.topics)}')
    odom_yaw: float | None = None
    imu_yaw: float | None = None
    position: np.ndarray | None = None
    pending: Any = None   # the last image, emitted once every message of its log time is in

    def emit(msg: Any) -> Iterator[tuple[np.ndarray, float, float | None, np.ndarray | None]]:
        yaw = {'odometry': odom_yaw, 'imu': imu_yaw}.get(compass)
        if compass in ('odometry', 'imu') and yaw is None:
            return   # no compass yet: the frame cannot be aligned
        try:
            image = image_from_message(msg, expected_size=expected_size)
        except ImageMessageError as error:
            if not skip_bad:
                raise
            bag.last_read.reject(msg.topic, str(error))
            return
        yield image, msg.log_time_ns * 1e-9, yaw, None if position is None else position.copy()

    for msg in bag.messages(topics=wanted, skip_bad=skip_bad):
        if pending is not None and msg.log_time_ns > pending.log_time_ns:
            yield from emit(pending)
            pending = None
        if msg.topic == image_topic:
            if pending is not None:
                yield from emit(pending)
            pending = msg
        elif msg.topic == odom_topic:
            position, orientation = pose_from_odometry(msg)
            odom_yaw = yaw_from_quaternion(orientation)
        elif msg.topic == imu_topic and compass == 'imu':
            imu_yaw = yaw_from_quaternion(orientation_from_imu(msg))
    if pending is not None:
        yield from emit(pending)


def run(args: argparse.Namespace) -> int:
    """Teach a map from a bag; return the exit code."""
    from ltmap_ros.bag.reader import BagReader
    from ltmap_ros.params import load_parameters
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters, TeachSession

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
    session = TeachSession.from_parameters(params, beside=args.bag)
    progress = not args.quiet and sys.stderr.isatty()
    camera = getattr(session.extractor, 'camera', None)
    size = None if camera is None else (int(camera.width), int(camera.height))
    with BagReader(args.bag) as bag:
        total = bag.topics[params.image_topic].count if params.image_topic in bag.topics else 0
        for image, stamp, yaw, position in bag_frames(bag, params.image_topic, params.compass,
                                                      params.odom_topic, params.imu_topic,
                                                      expected_size=size, skip_bad=True):
            result = session.add_image(image, stamp, yaw, position)
            if progress and (result.frame % 20 == 0 or result.acquired):
                print(f'\rteach: frame {result.frame + 1}/{total}  viewframes '
                      f'{session.tree.stats().viewframes}', end='', file=sys.stderr)
        damage = bag.damage()
        skipped = dict(bag.last_read.skipped)
        problems = list(bag.last_read.problems)
    if session.frames == 0:
        why = f' ({damage[0]}; the first: {problems[0]})' if damage and problems else ''
        raise BagError(f'no image of {params.image_topic!r} could be used from '
                       f'{args.bag}{why}')
    if progress and damage:
        print('', file=sys.stderr)
    for line in damage:
        print(f'ltmap teach: warning: {line}', file=sys.stderr)
    session.finish()
    if params.prune_level:
        session.prune(params.prune_level)
    session.save(out)
    summary = session.summary()
    summary['map'] = str(out)
    summary['skipped'] = skipped
    if progress:
        print('', file=sys.stderr)
    print(f'teach: {summary["frames"]} frames -> {summary["viewframes"]} viewframes, '
          f'{summary["entries"]} entries, depth {summary["depth"]}, {summary["bytes"]} bytes '
          f'-> {out}')
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    return 0
