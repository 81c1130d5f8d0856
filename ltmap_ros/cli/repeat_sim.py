"""``ltmap repeat-sim``: repeat a taught route in closed loop in the synthetic world.

One run::

    ltmap repeat-sim --map route.ltmap --seed S [--reverse] [--json FILE] [--out PNG]
                     [--prune-level K | --entries-fraction F]

``S`` is the seed ``ltmap make-bag`` was given: it fixes the world and the route. The robot
starts at the route's start (or its end with ``--reverse``, heading for the start) and is driven
by the same :class:`~ltmap_ros.repeat.RepeatController` as the ``repeat`` node.

Batch mode (the table of docs/repeat-sim.md)::

    ltmap repeat-sim --seeds 0-19 --workdir out/repeat-sim --jobs 2

makes a bag per seed (``ltmap make-bag``), teaches it (``ltmap teach``), and repeats the map
forwards and in reverse, whole and pruned to ``--entries-fraction`` of its entries; it writes
``results.json`` and ``table.md`` into the work folder.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import time
from typing import Any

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
                        help='prune the map to this tree level first (overrides prune_level)')
    parser.add_argument('--entries-fraction', type=float, default=None,
                        help='cut the map to at most this fraction of its entries, in (0, 1], '
                             'the way budget_strategy says (default: forget whole viewframes '
                             'evenly; -p budget_strategy:=levels cuts the deepest levels)')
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
    parser.add_argument('--rate', type=float, default=5.0,
                        help='camera and control rate of the simulation [Hz] (default 5)')
    parser.add_argument('--start-offset', type=float, default=0.0,
                        help='lateral offset of the start from the route [m], left positive')
    parser.add_argument('--start-yaw-deg', type=float, default=0.0,
                        help='heading offset of the start from the route direction [deg]')
    parser.add_argument('--localise', action='store_true',
                        help='let the robot localise itself in the map (default: it is told '
                             'it starts at the first viewframe, or the last with --reverse)')
    parser.add_argument('--time-factor', type=float, default=3.0,
                        help='give up after this times the route time at full speed')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    batch = parser.add_argument_group('batch mode')
    batch.add_argument('--seeds', default=None,
                       help="seeds to run, e.g. '0-19' or '1,5,7': make-bag + teach + repeat "
                            '(forward/reverse, full/pruned) for each')
    batch.add_argument('--workdir', type=Path, default=Path('out/repeat-sim'),
                       help='batch mode: folder for bags, maps, results.json and table.md')
    batch.add_argument('--jobs', type=int, default=1, help='batch mode: parallel processes')
    batch.add_argument('--bag-rate', type=float, default=None,
                       help='batch mode: --rate given to make-bag [Hz]')
    batch.add_argument('--bag-speed', type=float, default=None,
                       help='batch mode: --speed given to make-bag [m/s]')
    batch.add_argument('--teach-params', type=Path, default=None,
                       help='batch mode: teach parameter file (default config/teach.yaml)')
    batch.add_argument('-t', '--teach-set', dest='teach_overrides', action='append',
                       default=[], metavar='NAME:=VALUE',
                       help='batch mode: override a teach parameter; repeatable')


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


def simulate(map_path: Path, seed: int, reverse: bool = False, params_file: Path | None = None,
             overrides: dict[str, Any] | None = None, prune_level: int | None = None,
             entries_fraction: float | None = None, camera: str | None = None,
             length_m: float = 100.0, route_kind: str = 'random', rate: float = 5.0,
             start_offset: float = 0.0, start_yaw: float = 0.0, time_factor: float = 3.0,
             out_png: Path | None = None, progress: bool = False,
             localise: bool = False) -> dict[str, Any]:
    """Run one closed-loop repeat of a map in the world of ``seed``; return the JSON summary.

    The summary holds ``arrived``, ``goal_error_m``, ``mean_path_deviation_m``, ``frames``,
    ``lost_frames`` (see :class:`~ltmap_ros.synth.repeat_sim.RepeatSimResult`) and the map's
    size (``viewframes``, ``entries``, ``entries_fraction`` of the loaded map).

    :param localise: let the navigator localise the robot; otherwise (and unless the
        parameters name a ``start``) it is told it starts at the route's first viewframe (the
        last with ``reverse``), where the simulation puts it.
    """
    import dataclasses

    import numpy as np

    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.params import load_parameters
    from ltmap_ros.repeat import controller_from_parameters, REPEAT_NODE_NAME, RepeatParameters
    from ltmap_ros.synth.kinematics import DifferentialDrive, DriveLimits, Holonomic3D
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.repeat_sim import (plot_run, RepeatSimConfig, RepeatSimulation,
                                            start_pose)
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World
    from ltmap_ros.cli.teach import default_params_file
    from ltmap_ros.vision.camera import load_camera

    values = dict(overrides or {})
    if camera is not None:
        values['camera_yaml'] = str(camera)
    if prune_level is not None:
        values['prune_level'] = prune_level
    values['direction'] = 'reverse' if reverse else 'forward'
    params = load_parameters(RepeatParameters, params_file or default_params_file('repeat.yaml'),
                             REPEAT_NODE_NAME, values)
    full = LandmarkTree.load(map_path)
    full_entries = full.stats().entries
    tree = params.load_map(str(map_path))
    if entries_fraction is not None:
        if not 0.0 < entries_fraction <= 1.0:
            raise ConfigError(f'--entries-fraction is {entries_fraction}; allowed (0, 1]')
        tree.fit_budget(int(math.floor(entries_fraction * full_entries)),
                        strategy=params.budget_strategy)
    if not localise and params.start < 0:
        params = dataclasses.replace(params, start=len(tree) - 1 if reverse else 0)
    world = World.from_seed(seed, route_config=RouteConfig(kind=route_kind, length_m=length_m))
    params = dataclasses.replace(params,
                                 camera_yaml=str(params.resolve_camera_yaml(map_path.parent)))
    camera_model = load_camera(params.camera_yaml)
    renderer = Renderer(world, camera_model, RenderOptions(seed=seed))
    controller = controller_from_parameters(params, tree)
    sim_config = RepeatSimConfig(rate=rate, time_factor=time_factor, start_offset=start_offset,
                                 start_yaw_offset=start_yaw)
    limits = DriveLimits(max_linear_speed=params.max_linear_speed,
                         max_angular_speed=params.max_angular_speed)
    pose = start_pose(world.route, reverse, sim_config)
    robot = Holonomic3D(pose, limits) if params.drive == 'holonomic' \
        else DifferentialDrive(pose, limits)
    goal = world.route.xy_at(0.0 if reverse else world.route.length)
    simulation = RepeatSimulation(lambda p: renderer.render(p).image, controller, robot,
                                  world.route, goal, sim_config)

    def report(frame: int, limit: int, step: Any) -> None:
        if frame % 10 == 0 or step.state in ('arrived', 'lost'):
            print(f'\rrepeat-sim: frame {frame}/{limit} {step.state:10s} target '
                  f'{step.target}/{step.goal}', end='', file=sys.stderr)

    started = time.perf_counter()
    result = simulation.run(report if progress else None)
    if progress:
        print('', file=sys.stderr)
    stats = tree.stats()
    summary = result.summary()
    summary.update({'seed': seed, 'reverse': reverse, 'viewframes': int(stats.viewframes),
                    'entries': int(stats.entries),
                    'entries_fraction': float(stats.entries) / max(full_entries, 1),
                    'depth': int(stats.depth), 'budget_strategy': params.budget_strategy,
                    'wall_time_s': time.perf_counter() - started})
    if out_png is not None:
        Path(out_png).parent.mkdir(parents=True, exist_ok=True)
        leaves = np.array([leaf.position[:2] for leaf in tree.leaves()
                           if leaf.position is not None]).reshape(-1, 2)
        title = (f'seed {seed}, {"reverse" if reverse else "forward"}, '
                 f'{stats.viewframes} viewframes, {stats.entries} entries '
                 f'({100 * summary["entries_fraction"]:.0f} % of the map)')
        plot_run(world.route, result, out_png, title=title, leaves_xy=leaves,
                 board_xy=np.asarray(world.board_centers())[:, :2])
    return summary


def run(args: argparse.Namespace) -> int:
    """Run ``ltmap repeat-sim``; return the exit code (0 when the robot arrived)."""
    from ltmap_ros.cli.teach import parse_overrides

    if args.seeds is not None:
        from ltmap_ros.synth.batch import run_batch

        return run_batch(args)
    if args.map is None:
        raise ConfigError('--map is required (or --seeds for batch mode)')
    summary = simulate(args.map, args.seed, args.reverse, args.params,
                       parse_overrides(args.overrides), args.prune_level, args.entries_fraction,
                       args.camera, args.length_m, args.route, args.rate, args.start_offset,
                       math.radians(args.start_yaw_deg), args.time_factor, args.out,
                       progress=not args.quiet and sys.stderr.isatty(), localise=args.localise)
    print(f'repeat-sim: {"arrived" if summary["arrived"] else "NOT arrived"} '
          f'({summary["state"]}), goal error {summary["goal_error_m"]:.2f} m, mean deviation '
          f'{summary["mean_path_deviation_m"]:.2f} m, {summary["frames"]} frames, '
          f'{summary["lost_frames"]} lost, map {summary["viewframes"]} viewframes / '
          f'{summary["entries"]} entries')
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    return 0 if summary['arrived'] else 3
