"""A picture of a synthetic world: its floor plan with the route, and what the camera sees.

``python -m ltmap_ros.viz.world_plots --seed 0 --world indoor --out docs/world_indoor.png``
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

KIND_STYLES = {'wall': ('0.1', 1.6, 'walls'), 'board': ('tab:orange', 1.2, 'boards'),
               'post': ('tab:red', 2.0, 'posts, pillars'),
               'facade': ('tab:brown', 1.6, 'facades')}


def save_world_figure(world: Any, png: str | Path, frame_at_m: Sequence[float] = (),
                      camera: Any = None, title: str = '') -> Path:
    """Draw a world's boards and route from above and, beside it, camera frames along it.

    :param world: a :class:`~ltmap_ros.synth.world.World`
    :param png: output file
    :param frame_at_m: arc lengths [m] of the route at which to render a camera frame
    :param camera: camera model of those frames (needed when ``frame_at_m`` is not empty)
    :param title: figure title
    :returns: the PNG path
    """
    from matplotlib.figure import Figure

    frames = list(frame_at_m)
    figure = Figure(figsize=(7.0 + 3.2 * min(len(frames), 1), 7.5), dpi=110,
                    layout='constrained')
    grid = figure.add_gridspec(max(len(frames), 1), 2 if frames else 1,
                               width_ratios=[2.2, 1.0] if frames else [1.0])
    plan = figure.add_subplot(grid[:, 0])
    shown = set()
    for board in world.boards:
        colour, width, label = KIND_STYLES.get(board.kind, ('0.5', 1.0, board.kind))
        ends = board.corners()[:2, :2]
        plan.plot(ends[:, 0], ends[:, 1], '-', color=colour, lw=width,
                  label=None if board.kind in shown else label)
        shown.add(board.kind)
    route = world.route
    plan.plot(route.points[:, 0], route.points[:, 1], '-', color='tab:blue', lw=1.5,
              label=f'route ({route.length:.0f} m)')
    plan.plot(*route.points[0], 'o', color='tab:green', ms=7, label='start')
    plan.plot(*route.points[-1], 's', color='tab:purple', ms=7, label='end')
    for s in frames:
        xy = route.xy_at(s)
        plan.plot(xy[0], xy[1], 'x', color='k', ms=8, mew=2)
        plan.annotate(f'{s:g} m', xy, textcoords='offset points', xytext=(6, 4), fontsize=8)
    plan.set_aspect('equal', adjustable='datalim')
    plan.set_xlabel('x [m]')
    plan.set_ylabel('y [m]')
    plan.grid(True, alpha=0.3)
    plan.legend(loc='best', fontsize=8)
    plan.set_title(title, fontsize=10)
    if frames:
        from ltmap_ros.synth.render import Renderer

        renderer = Renderer(world, camera)
        for row, s in enumerate(frames):
            axes = figure.add_subplot(grid[row, 1])
            axes.imshow(renderer.render(route.pose_at(s)).image, cmap='gray', vmin=0, vmax=255)
            axes.set_title(f'camera at {s:g} m (up = ahead)', fontsize=8)
            axes.set_xticks([])
            axes.set_yticks([])
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(png)
    return Path(png)


def _counts(world: Any) -> str:
    kinds = world.summary()['boards']
    return ', '.join(f'{count} {kind}s' for kind, count in sorted(kinds.items()))


if __name__ == '__main__':
    import argparse

    from ltmap_ros.param_files import default_camera_yaml
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World, world_config
    from ltmap_ros.vision.camera import load_camera

    parser = argparse.ArgumentParser(description='Draw a synthetic world and its route.')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--world', default='indoor', help='street or indoor')
    parser.add_argument('--length-m', type=float, default=100.0)
    parser.add_argument('--frames', default='10,30', help='arc lengths of camera frames [m]')
    parser.add_argument('--out', type=Path, required=True)
    arguments = parser.parse_args()
    scene = World.from_seed(arguments.seed, world_config(arguments.world),
                            RouteConfig(length_m=arguments.length_m))
    at = [float(s) for s in arguments.frames.split(',') if s.strip()]
    print(save_world_figure(scene, arguments.out, at, load_camera(str(default_camera_yaml())),
                            f'{arguments.world} world, seed {arguments.seed}: '
                            f'{_counts(scene)}'))
