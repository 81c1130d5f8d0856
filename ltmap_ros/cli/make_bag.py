"""``ltmap make-bag``: drive a route in a seeded synthetic world and record a rosbag2 MCAP bag.

The bag holds ``/camera/image_raw`` (``sensor_msgs/Image`` mono8, or ``CompressedImage`` with
``--compressed``), ``/odom`` (ground truth) and ``/imu``; ``camera.yaml`` and ``synthetic.yaml``
lie beside it. ``ltmap repeat-sim --seed S`` rebuilds the same world and route from the seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time
from typing import TextIO

ROUTE_CHOICES = ('random', 'straight', 's_curve')
WORLD_CHOICES = ('street', 'indoor')  # synth.world.WORLD_KINDS, without importing numpy


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap make-bag``."""
    parser.add_argument('--out', required=True, type=Path,
                        help='bag folder to create (must not exist)')
    parser.add_argument('--seed', type=int, default=0,
                        help='world and route seed (default 0)')
    parser.add_argument('--route', default='random', metavar='KIND|FILE',
                        help="route: 'random' (seeded, loop-free), 'straight', 's_curve', or a "
                             'CSV/YAML file of x, y waypoints [m] (default random)')
    parser.add_argument('--length-m', type=float, default=100.0,
                        help='route length [m] (default 100)')
    parser.add_argument('--world', choices=WORLD_CHOICES, default='street',
                        help='world kind: street (boards at every range, a skyline) or indoor '
                             '(corridors and halls, walls 1.5-6 m away, no skyline); '
                             'default street')
    parser.add_argument('--rate', type=float, default=10.0, metavar='HZ',
                        help='camera rate [Hz] (default 10)')
    parser.add_argument('--state-rate', type=float, default=50.0, metavar='HZ',
                        help='/odom and /imu rate [Hz] (default 50)')
    parser.add_argument('--speed', type=float, default=0.5, metavar='M_PER_S',
                        help='cruising speed [m/s] (default 0.5)')
    parser.add_argument('--camera', type=Path, default=None,
                        help='camera YAML (default: config/camera_catadioptric.yaml)')
    parser.add_argument('--scale', type=float, default=1.0,
                        help='resize the camera by this factor, e.g. 0.25 for small test bags')
    parser.add_argument('--compressed', action='store_true',
                        help='record sensor_msgs/CompressedImage instead of Image')
    parser.add_argument('--compression', choices=('png', 'jpeg'), default='png',
                        help='image compression with --compressed (default png, lossless)')
    parser.add_argument('--frames', type=int, default=None,
                        help='stop after this many camera frames (default: the whole route)')
    parser.add_argument('--noise', type=float, default=2.0, metavar='GRAY',
                        help='image noise standard deviation [gray levels] (default 2)')
    parser.add_argument('--blur', type=float, default=0.6, metavar='PX',
                        help='optics blur sigma [px] (default 0.6)')
    parser.add_argument('--json', action='store_true',
                        help='print a JSON summary on stdout')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


class ProgressBar:
    """A one-line progress bar on a stream (a line per 10 % when it is not a terminal).

    :param stream: where to draw (stderr)
    :param label: text before the bar
    """

    def __init__(self, stream: TextIO, label: str) -> None:
        self.stream = stream
        self.label = label
        self.tty = bool(getattr(stream, 'isatty', lambda: False)())
        self.started = time.monotonic()
        self._last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        fraction = done / total if total else 1.0
        elapsed = time.monotonic() - self.started
        eta = elapsed / fraction - elapsed if fraction > 0 else 0.0
        text = f'{self.label} {done}/{total} frames, {elapsed:.0f} s, ~{eta:.0f} s left'
        if self.tty:
            width = 30
            filled = int(round(width * fraction))
            self.stream.write(f'\r[{"#" * filled}{"." * (width - filled)}] {text}')
            if done >= total:
                self.stream.write('\n')
            self.stream.flush()
        else:
            decile = int(fraction * 10)
            if decile != self._last_decile or done >= total:
                self._last_decile = decile
                self.stream.write(f'{int(fraction * 100):3d}% {text}\n')
                self.stream.flush()


def run(args: argparse.Namespace) -> int:
    """Make the bag; return 0."""
    from ltmap_ros.core.errors import BagError
    from ltmap_ros.param_files import default_camera_yaml
    from ltmap_ros.synth.bag import SyntheticBagConfig, write_synthetic_bag

    if args.out.exists():
        raise BagError(f'{args.out} exists already; refusing to overwrite it')
    route_kind, route_file = args.route, None
    if args.route not in ROUTE_CHOICES:
        route_file = Path(args.route)
        if not route_file.is_file():
            raise BagError(f'--route {args.route!r} is neither one of {ROUTE_CHOICES} nor a '
                           'waypoint file')
        route_kind = 'random'
    config = SyntheticBagConfig(
        seed=args.seed, route_kind=route_kind,
        route_file=str(route_file) if route_file else None, length_m=args.length_m,
        rate_hz=args.rate, state_rate_hz=args.state_rate, speed_m_s=args.speed,
        compressed=args.compressed, compression=args.compression, camera_scale=args.scale,
        max_frames=args.frames, noise_std=args.noise, blur_sigma_px=args.blur,
        world=args.world)
    camera = args.camera if args.camera is not None else default_camera_yaml()
    progress = None if args.quiet else ProgressBar(sys.stderr, f'make-bag {args.out.name}:')
    summary = write_synthetic_bag(args.out, config, camera, progress)
    report = {'bag': str(summary.path), 'frames': summary.frames, 'topics': summary.counts,
              'duration_s': round(summary.duration_s, 6),
              'route_length_m': round(summary.route_length_m, 6),
              'distance_m': round(summary.distance_m, 6), 'seed': args.seed,
              'world': args.world}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        counts = ', '.join(f'{topic} {count}' for topic, count in summary.counts.items())
        print(f'wrote {summary.path}: {summary.frames} frames over {summary.distance_m:.1f} m '
              f'of a {summary.route_length_m:.1f} m route in {summary.duration_s:.1f} s '
              f'({counts})')
    return 0
