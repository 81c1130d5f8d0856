"""``ltmap bench``: what each stage of teach and repeat costs, against bare ORB extraction.

Every figure is measured in the same run on the same frames, and printed as a ratio against
the baseline (OpenCV's ``ORB.detectAndCompute`` on the camera image inside the mirror mask, with
the same ORB settings), so the numbers mean the same on a fast and a slow machine::

    ltmap bench [--seed S] [--frames N] [--repeats R] [--json FILE]
                [--frame-route-m M] [--frame-spacing-m D] [--scaling-viewframes V]
                [--ros [--ros-seconds T] [--ros-route-m M] [--ros-rate HZ] [--ros-busy-cores N]]

Stages: rendering the synthetic world (the simulator must be cheaper than what it feeds), ORB
landmark extraction with bearings, one teach step (match against the last viewframe, acquire,
insert), one repeat step (navigator + command), localisation top-down in the tree against a
linear scan over every viewframe, and saving / loading the map.

Whole frames (``frame_ratios``): on the rendered frames of a ``--frame-route-m`` route, a whole
teach frame (image in, extraction, compass, match, acquire/insert) and a whole repeat frame
(image in, extraction, compass, navigator, command) from poses beside the taught ones, starting
by localising; median and p95 over the frames, each frame timed right after bare ORB on the same
image. Costs against the route length (``scaling``) and memory (``memory``) on synthetic
corridor routes: see :mod:`ltmap_ros.benchmarks`.

Two clocks, read in the same passes: the keys ``ratios``, ``seconds`` and ``frame_ratios`` are
wall time (``time.perf_counter``); ``ratios_cpu``, ``seconds_cpu`` and ``frame_ratios_cpu``
(same layout) the CPU time of the process (``time.process_time``: every thread, OpenCV's
included). On a machine shared with other work the wall-time ratios move with the load (20-30 %
between runs); the CPU-time ratios are the costs to compare between runs and branches.

Through ROS (``--ros``, key ``ros``): a ``--ros-route-m`` route of the ``--seed`` world is
recorded (``ltmap make-bag``, 640x640 camera at 2.5 Hz) and taught (``ltmap teach``); then the
installed ``simulate`` (that world, the camera at ``--ros-rate``) and ``repeat`` (that map,
localising from the first image) run for ``--ros-seconds`` and every image's stamp is matched
with the ``/cmd_vel`` that answers it: p50 and p99 latency, and the fraction of images answered
(:mod:`ltmap_ros.ros.latency`; needs ``install/setup.bash`` sourced).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import statistics
import sys
import time
from typing import Any, Callable

from ltmap_ros.cli import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``ltmap bench``."""
    parser.add_argument('--seed', type=int, default=1, help='world and route seed (default 1)')
    parser.add_argument('--length-m', type=float, default=40.0,
                        help='route length [m] (default 40)')
    parser.add_argument('--frames', type=int, default=60,
                        help='frames along the route (default 60)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='times each stage runs over all frames; the median is kept')
    parser.add_argument('--camera', type=Path, default=None,
                        help="camera YAML (default: the package's catadioptric camera)")
    parser.add_argument('--json', type=Path, default=None, help='write the figures as JSON')
    parser.add_argument('--frame-route-m', type=float, default=100.0,
                        help='route length of the whole-frame figures [m] (default 100)')
    parser.add_argument('--frame-spacing-m', type=float, default=0.5,
                        help='distance between the frames of the whole-frame figures [m] '
                             '(default 0.5)')
    parser.add_argument('--scaling-viewframes', type=int, default=10000,
                        help='viewframes of the long synthetic route of the scaling figures '
                             '(default 10000; 0: no scaling and memory figures)')
    parser.add_argument('--localise-trials', type=int, default=20,
                        help='localisations in the long route (default 20)')
    parser.add_argument('--ros', action='store_true',
                        help='also measure image stamp to /cmd_vel latency through the '
                             'installed simulate and repeat nodes')
    parser.add_argument('--ros-seconds', type=float, default=30.0,
                        help='--ros: how long the images are counted [s] (default 30)')
    parser.add_argument('--ros-route-m', type=float, default=30.0,
                        help='--ros: length of the taught route [m] (default 30)')
    parser.add_argument('--ros-rate', type=float, default=10.0,
                        help='--ros: camera rate of the simulator [Hz] (default 10)')
    parser.add_argument('--ros-busy-cores', type=int, default=0,
                        help='--ros: keep this many cores busy (python busy loops) while '
                             'measuring (default 0)')


def _median_per_call(function: Callable[[Any], Any], inputs: list[Any],
                     repeats: int) -> tuple[float, float]:
    """Return the median over ``repeats`` passes of the mean time of one call [s].

    :returns: ``(wall, cpu)``: wall time (``time.perf_counter``) and CPU time of the process
        (``time.process_time``), medians of the same passes' per-clock means.
    """
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for item in inputs:
            function(item)
        count = max(len(inputs), 1)
        walls.append((time.perf_counter() - wall) / count)
        cpus.append((time.process_time() - cpu) / count)
    return statistics.median(walls), statistics.median(cpus)


def run(args: argparse.Namespace) -> int:
    """Measure every stage and print the table; return 0."""
    import tempfile

    import cv2
    import numpy as np

    from ltmap_ros.core.errors import ConfigError
    from ltmap_ros.core.homing import similarity
    from ltmap_ros.core.matching import match_viewframes
    from ltmap_ros.core.navigator import Navigator
    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.param_files import default_params_file
    from ltmap_ros.params import load_parameters
    from ltmap_ros.repeat import REPEAT_NODE_NAME, RepeatController, RepeatParameters
    from ltmap_ros.synth.render import Renderer
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters, TeachSession
    from ltmap_ros.vision.camera import load_camera

    if args.frames < 2 or args.repeats < 1:
        raise ConfigError('--frames must be >= 2 and --repeats >= 1')
    teach_params = load_parameters(TeachParameters, default_params_file('teach.yaml'),
                                   TEACH_NODE_NAME, {'compass': 'odometry'})
    repeat_params = load_parameters(RepeatParameters, default_params_file('repeat.yaml'),
                                    REPEAT_NODE_NAME, {'compass': 'odometry'})
    camera = load_camera(args.camera or teach_params.resolve_camera_yaml())
    world = World.from_seed(args.seed, route_config=RouteConfig(length_m=args.length_m))
    renderer = Renderer(world, camera)
    route = world.route
    poses = [route.pose_at(s) for s in np.linspace(0.0, route.length, args.frames)]
    print(f'ltmap bench: {args.frames} frames along a {route.length:.0f} m route, camera '
          f'{camera.width}x{camera.height}, {args.repeats} passes per stage', file=sys.stderr)

    images = [renderer.render(pose).image for pose in poses]
    orb_config = teach_params.orb_config()
    orb = cv2.ORB.create(nfeatures=orb_config.n_features, scaleFactor=orb_config.scale_factor,
                         nlevels=orb_config.n_levels, edgeThreshold=orb_config.edge_threshold,
                         fastThreshold=orb_config.fast_threshold,
                         patchSize=orb_config.patch_size)
    mask = camera.valid_mask()
    extractor = teach_params.make_extractor()
    views = [extractor.extract(image, stamp=float(i)) for i, image in enumerate(images)]
    yaws = [pose.yaw for pose in poses]

    figures: dict[str, float] = {}        # wall time [s]
    cpu_figures: dict[str, float] = {}    # CPU time of the process [s], the same passes

    def measure(key: str, function: Callable[[Any], Any], inputs: list[Any],
                per: int = 1) -> None:
        figures[key], cpu_figures[key] = (
            value / per for value in _median_per_call(function, inputs, args.repeats))

    measure('bare_orb', lambda image: orb.detectAndCompute(image, mask), images)
    measure('render', renderer.render, poses)
    measure('extract', extractor.extract, images)

    def teach_pass(_: Any) -> TeachSession:
        session = TeachSession(None, teach_params.tree_config(), teach_params.teach_config(),
                               teach_params.compass_config())
        for i, (view, yaw) in enumerate(zip(views, yaws)):
            session.add_viewframe(view, float(i), yaw)
        session.finish()
        return session

    measure('teach_step', teach_pass, [None], len(views))
    tree = teach_pass(None).tree

    def repeat_pass(_: Any) -> None:
        controller = RepeatController(tree, repeat_params.navigator_config(),
                                      repeat_params.repeat_config(), None,
                                      repeat_params.compass_config(), start=0)
        controller.start()
        for i, (view, yaw) in enumerate(zip(views, yaws)):
            controller.add_viewframe(view, float(i), yaw)

    measure('repeat_step', repeat_pass, [None], len(views))

    navigator = Navigator(tree, repeat_params.navigator_config())
    aligned = [view.rotated(np.array([[np.cos(y), -np.sin(y), 0.0], [np.sin(y), np.cos(y), 0.0],
                                      [0.0, 0.0, 1.0]])) for view, y in zip(views, yaws)]
    navigator_config = repeat_params.navigator_config()
    stored = tree.viewframes()

    def linear_scan(view: Any) -> int:
        scores = []
        for reference in stored:
            matches = match_viewframes(view, reference, navigator_config.max_hamming,
                                       navigator_config.localise_max_angle)
            scores.append(similarity(reference.bearings[matches.reference],
                                     view.bearings[matches.query], navigator_config.huber_b)
                          if len(matches) >= navigator_config.min_matches else np.inf)
        return int(np.argmin(scores))

    measure('localise_top_down', navigator.localise, aligned)
    measure('localise_linear_scan', linear_scan, aligned)

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'bench.ltmap'
        measure('map_save', lambda _: tree.save(path), [None])
        measure('map_load', lambda _: LandmarkTree.load(path), [None])
    stats = tree.stats()
    report_extra = _whole_frame_figures(args, teach_params, repeat_params, camera, orb, mask)
    if args.ros:
        report_extra['ros'] = _ros_figures(args)
    baseline, cpu_baseline = figures['bare_orb'], cpu_figures['bare_orb']
    rows = [
        ('bare_orb', 'bare ORB detectAndCompute (baseline)'),
        ('render', 'render one synthetic frame'),
        ('extract', 'ORB landmarks with bearings (extractor)'),
        ('teach_step', 'teach step on landmarks (match, acquire, insert)'),
        ('repeat_step', 'repeat step on landmarks (navigator, command)'),
        ('localise_top_down', 'localise: top-down in the tree'),
        ('localise_linear_scan', 'localise: linear scan over every viewframe'),
        ('map_save', 'save the map (atomic)'),
        ('map_load', 'load and validate the map'),
    ]
    print(f'map: {stats.viewframes} viewframes, {stats.entries} entries, depth {stats.depth}, '
          f'{stats.nbytes} bytes')
    print(f'{"stage":52s} {"x bare ORB":>10s} {"(CPU time)":>10s}')
    for key, label in rows:
        print(f'{label:52s} {figures[key] / baseline:10.3f} '
              f'{cpu_figures[key] / cpu_baseline:10.3f}')
    print(f'(baseline measured here: {baseline * 1e3:.1f} ms per frame wall, '
          f'{cpu_baseline * 1e3:.1f} ms CPU; ratios are the figures)')
    _print_extra(report_extra)
    if args.json:
        report = {
            'baseline': 'bare_orb',
            'frames': args.frames,
            'camera': {'width': camera.width, 'height': camera.height},
            'map': {'viewframes': stats.viewframes, 'entries': stats.entries,
                    'depth': stats.depth, 'nbytes': stats.nbytes},
            'ratios': {key: figures[key] / baseline for key, _ in rows},
            'seconds': figures,
            'ratios_cpu': {key: cpu_figures[key] / cpu_baseline for key, _ in rows},
            'seconds_cpu': cpu_figures,
            **report_extra,
        }
        write_json(args.json, report)
    return 0


def _whole_frame_figures(args: argparse.Namespace, teach_params: Any, repeat_params: Any,
                         camera: Any, orb: Any, mask: Any) -> dict[str, Any]:
    """Return ``frame_ratios`` and, unless switched off, ``scaling`` and ``memory``."""
    import numpy as np

    from ltmap_ros import benchmarks
    from ltmap_ros.repeat import RepeatController
    from ltmap_ros.synth.kinematics import Pose
    from ltmap_ros.synth.render import Renderer
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World
    from ltmap_ros.teach import TeachSession

    def say(text: str) -> None:
        print(f'ltmap bench: {text}', file=sys.stderr)

    world = World.from_seed(args.seed, route_config=RouteConfig(length_m=args.frame_route_m))
    renderer = Renderer(world, camera)
    route = world.route
    teach_poses = route.poses_along(args.frame_spacing_m)
    repeat_poses = []
    for s in np.arange(0.5 * args.frame_spacing_m, route.length, args.frame_spacing_m):
        heading = route.heading_at(float(s))
        x, y = route.xy_at(float(s)) + 0.15 * np.array([-math.sin(heading), math.cos(heading)])
        repeat_poses.append(Pose.planar(float(x), float(y), heading + 0.05))
    say(f'whole frames: {len(teach_poses)} teach and {len(repeat_poses)} repeat frames along '
        f'a {route.length:.0f} m route')
    teach_images = [renderer.render(pose).image for pose in teach_poses]
    repeat_images = [renderer.render(pose).image for pose in repeat_poses]
    extractor = teach_params.make_extractor()

    def make_teach() -> TeachSession:
        return TeachSession(extractor, teach_params.tree_config(), teach_params.teach_config(),
                            teach_params.compass_config())

    def make_repeat(tree: Any) -> RepeatController:
        controller = RepeatController(tree, repeat_params.navigator_config(),
                                      repeat_params.repeat_config(), extractor,
                                      repeat_params.compass_config(), start=None)
        controller.start()
        return controller

    frames, taught = benchmarks.frame_costs(
        teach_images, [pose.yaw for pose in teach_poses], repeat_images,
        [pose.yaw for pose in repeat_poses], lambda image: orb.detectAndCompute(image, mask),
        make_teach, make_repeat, args.repeats)
    stats = taught.stats()
    frames['map'] = {'viewframes': stats.viewframes, 'entries': stats.entries}
    cpu = frames.pop('cpu')
    extra: dict[str, Any] = {'frame_ratios': frames,
                             'frame_ratios_cpu': {**cpu, 'map': frames['map'],
                                                  'teach_frames': frames['teach_frames'],
                                                  'repeat_frames': frames['repeat_frames']}}
    if args.scaling_viewframes > 0:
        scaling = benchmarks.scaling(teach_params.tree_config(),
                                     repeat_params.navigator_config(),
                                     sizes=(100, args.scaling_viewframes),
                                     trials=args.localise_trials, progress=say)
        load, size, memory = benchmarks.km_figures(teach_params.tree_config(), progress=say)
        scaling['map_load_s_1km'] = load
        scaling['km_map'] = size
        extra['scaling'] = scaling
        extra['memory'] = memory
    return extra


def _ros_figures(args: argparse.Namespace) -> dict[str, Any]:
    """Teach a short route and measure the latency through the installed nodes."""
    import tempfile

    from ltmap_ros.cli import main as ltmap
    from ltmap_ros.ros.latency import LatencyRun, measure_command_latency

    def say(text: str) -> None:
        print(f'ltmap bench --ros: {text}', file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix='ltmap_bench_ros_') as folder:
        bag, route_map = Path(folder) / 'bag', Path(folder) / 'route.ltmap'
        say(f'teaching a {args.ros_route_m:g} m route (seed {args.seed})')
        if ltmap(['make-bag', '--out', str(bag), '--seed', str(args.seed), '--route', 'random',
                  '--length-m', str(args.ros_route_m), '--rate', '2.5', '--quiet',
                  *(['--camera', str(args.camera)] if args.camera else [])]) != 0 or \
                ltmap(['teach', str(bag), '--out', str(route_map), '--quiet']) != 0:
            raise RuntimeError('ltmap make-bag / teach failed')
        return measure_command_latency(LatencyRun(
            route_map, bag / 'camera.yaml', args.seed, 'random', args.ros_route_m,
            rate_hz=args.ros_rate, seconds=args.ros_seconds,
            log_dir=Path(folder) / 'logs', busy_cores=args.ros_busy_cores), say)


def _print_extra(extra: dict[str, Any]) -> None:
    """Print the whole-frame, scaling and memory figures."""
    frames = extra['frame_ratios']
    print(f'whole frames on a {frames["map"]["viewframes"]}-viewframe map '
          f'({frames["teach_frames"]} teach, {frames["repeat_frames"]} repeat frames), '
          f'wall time and CPU time:')
    for clock, figures in (('wall', frames), ('CPU ', extra['frame_ratios_cpu'])):
        ms = figures['ms']
        print(f'{"teach frame (image in: ORB, compass, match, insert)":52s} '
              f'{figures["teach_frame"]:10.3f}  {clock} ({ms["teach_frame"]:.1f} ms, bare ORB '
              f'{ms["bare_orb_teach"]:.1f} ms)')
        print(f'{"repeat frame (image in: ORB, compass, navigator)":52s} '
              f'{figures["repeat_frame"]:10.3f}  {clock} ({ms["repeat_frame"]:.1f} ms, '
              f'bare ORB {ms["bare_orb_repeat"]:.1f} ms)')
        print(f'{"repeat frame p95":52s} {figures["repeat_frame_p95"]:10.3f}  {clock} '
              f'({ms["repeat_frame_p95"]:.1f} ms; max {ms["repeat_frame_max"]:.1f} ms, first '
              f'frame, localising, {ms["repeat_first_frame"]:.1f} ms)')
    if 'ros' in extra:
        ros = extra['ros']
        print(f'through ROS (simulate + repeat, camera at {ros["rate_hz"]:g} Hz, '
              f'{ros["images"]} images in {ros["seconds"]:.0f} s): image stamp to /cmd_vel '
              f'p50 {ros["p50_ms"]:.1f} ms, p99 {ros["p99_ms"]:.1f} ms (max '
              f'{ros["max_ms"]:.0f} ms); {100 * ros["answered_fraction"]:.1f} % of the images '
              f'answered; repeat {ros["final_state"]}; {ros.get("busy_cores", 0)} cores kept '
              f'busy')
        node = ros.get('node', {})
        if node:
            times = {key: math.nan if value is None else value
                     for key, value in node.get('image_times', {}).items()}
            print(f'  repeat node: {node["images"]} images received, {node["processed"]} '
                  f'processed, {node.get("superseded", 0)} superseded; from the stamp to '
                  f'the start of processing p50 '
                  f'{times.get("wait_p50_ms", math.nan):.1f} / p99 '
                  f'{times.get("wait_p99_ms", math.nan):.1f} ms, processing p50 '
                  f'{times.get("processing_p50_ms", math.nan):.1f} / p99 '
                  f'{times.get("processing_p99_ms", math.nan):.1f} ms')
    if 'scaling' in extra:
        scaling, memory = extra['scaling'], extra['memory']
        print(f'scaling (synthetic routes, {scaling["synthetic_map"]["viewframes"]} viewframes):')
        print(f'  insert at {scaling["synthetic_map"]["viewframes"]} / at 100 viewframes: '
              f'{scaling["insert_ratio_10000_vs_100"]:.2f}  ({scaling["insert_ms"]})')
        print(f'  localise: top-down {scaling["localise_ms"]["top_down"]:.0f} ms, linear scan '
              f'{scaling["localise_ms"]["linear_scan"]:.0f} ms: '
              f'{scaling["localise_speedup_10000"]:.1f}x faster, same top-1 in '
              f'{100 * scaling["localise_top1_agreement"]:.0f} % of '
              f'{scaling["localise_trials"]} trials')
        print(f'  load a 1 km map ({scaling["km_map"]["viewframes"]} viewframes, '
              f'{scaling["km_map"]["entries"]} entries): {scaling["map_load_s_1km"]:.2f} s')
        print(f'memory: repeat controller with the 1 km map '
              f'{memory["repeat_controller_rss_bytes"] / 2 ** 20:.0f} MiB resident (map '
              f'{memory["map_resident_bytes"] / 2 ** 20:.0f} MiB); bytes per entry '
              f'{memory["bytes_per_entry_memory"]:.0f} in memory, '
              f'{memory["bytes_per_entry_disk"]:.0f} on disk')
