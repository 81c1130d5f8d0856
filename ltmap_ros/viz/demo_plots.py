"""Pictures of ``ltmap demo``.

Taught vs repeated paths (forwards and home) over the synthetic world, the map's memory by prune
level, and the landmark tree; with the level run, a second row: its taught viewframes with the
ones the level cut kept marked, its repeated paths, and its map's memory by level.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

LEG_STYLES = {'forward': ('tab:blue', 'repeat forward'), 'home': ('tab:orange', 'repeat home')}


def _figure(width_in: float, height_in: float, dpi: int) -> Any:
    from matplotlib.figure import Figure
    return Figure(figsize=(width_in, height_in), dpi=dpi, layout='constrained')


def draw_paths(ax: Any, taught: np.ndarray, repeated: Mapping[str, np.ndarray],
               full_viewframes: np.ndarray, viewframes: np.ndarray,
               boards: np.ndarray | None = None, margin_m: float = 4.0,
               kept_label: str = 'kept after pruning', title: str = '') -> None:
    """Draw the taught path, the viewframes and the repeated paths into ``ax``.

    :param ax: a matplotlib ``Axes``.
    :param taught: (N, 2) taught positions [m] (the bag's odometry).
    :param repeated: ``{'forward': (M, 2), 'home': (K, 2)}`` repeated positions [m].
    :param full_viewframes: (V, 2) positions of the whole map's viewframes [m].
    :param viewframes: (W, 2) positions of the repeated (pruned) map's viewframes [m].
    :param boards: (B, 2) landmark board centres [m] near the route, or None.
    :param margin_m: space kept around the paths [m].
    :param kept_label: legend text of the viewframes the repeated map kept.
    :param title: the panel's title ('' for none).
    """
    everything = [p for p in (taught, *repeated.values()) if len(p)]
    if everything:
        stacked = np.concatenate(everything)
        low, high = stacked.min(axis=0) - margin_m, stacked.max(axis=0) + margin_m
    else:
        low, high = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    if boards is not None and len(boards):
        inside = np.all((boards >= low) & (boards <= high), axis=1)
        ax.scatter(boards[inside, 0], boards[inside, 1], s=6, marker='s', color='0.75',
                   label='landmark boards', zorder=1)
    if len(taught):
        ax.plot(taught[:, 0], taught[:, 1], color='0.35', lw=3.0, alpha=0.5,
                label='taught path', zorder=2)
    if len(full_viewframes):
        ax.scatter(full_viewframes[:, 0], full_viewframes[:, 1], s=14, color='0.2',
                   marker='o', label=f'viewframes ({len(full_viewframes)})', zorder=3)
    if len(viewframes) and len(viewframes) != len(full_viewframes):
        ax.scatter(viewframes[:, 0], viewframes[:, 1], s=70, facecolors='none',
                   edgecolors='tab:green', lw=1.2,
                   label=f'{kept_label} ({len(viewframes)})', zorder=4)
        dropped = full_viewframes[_not_in(full_viewframes, viewframes)]
        if len(dropped):
            ax.scatter(dropped[:, 0], dropped[:, 1], s=40, marker='x', color='tab:red',
                       lw=1.0, label=f'dropped ({len(dropped)})', zorder=4)
    for name, path in repeated.items():
        color, label = LEG_STYLES.get(name, ('tab:red', name))
        if len(path):
            ax.plot(path[:, 0], path[:, 1], color=color, lw=1.4, label=label, zorder=5)
            ax.plot(path[-1, 0], path[-1, 1], marker='x', color=color, ms=9, mew=2, zorder=6)
    if len(taught):
        ax.plot(*taught[0], marker='*', ms=14, color='tab:green', zorder=7, label='start (home)')
        ax.plot(*taught[-1], marker='*', ms=14, color='tab:red', zorder=7, label='goal')
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc='best')
    if title:
        ax.set_title(title, fontsize=9)


def _not_in(points: np.ndarray, kept: np.ndarray, tolerance_m: float = 1e-6) -> np.ndarray:
    """Return the (N,) mask of ``points`` that are none of the ``kept`` positions.

    :param points: (N, 2) positions [m] (NaN rows: unknown, never dropped).
    :param kept: (K, 2) positions [m].
    :param tolerance_m: positions closer than this are the same viewframe [m].
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    kept = np.asarray(kept, dtype=np.float64).reshape(-1, 2)
    kept = kept[np.isfinite(kept).all(axis=1)]
    finite = np.all(np.isfinite(points), axis=1).astype(bool)
    mask = finite.copy()
    if finite.any() and len(kept):
        d2 = ((points[finite][:, None, :] - kept[None, :, :]) ** 2).sum(axis=2)
        mask[finite] = d2.min(axis=1) > tolerance_m ** 2
    return mask


def draw_memory(ax: Any, levels: Sequence[Mapping[str, Any]], prune_level: int,
                repeated: Mapping[str, Any] | None = None) -> None:
    """Draw the entries kept when pruned at each level (bars) and their share (line).

    :param ax: a matplotlib ``Axes``.
    :param levels: rows ``{"level", "entries", "bytes", "entries_fraction", "viewframes"}``
        (:func:`ltmap_ros.demo.report.level_table`).
    :param prune_level: the level repeated (0: the whole map, the last row).
    :param repeated: ``{"bytes", "viewframes"}`` of the map repeated when it was also cut to
        an entry budget (drawn as a dashed line); ``None`` if not.
    """
    if not levels:
        ax.text(0.5, 0.5, 'empty map', ha='center', va='center', transform=ax.transAxes)
        return
    k = np.array([row['level'] for row in levels])
    entries = np.array([row['entries'] for row in levels], dtype=np.float64)
    kbytes = np.array([row['bytes'] for row in levels], dtype=np.float64) / 1024.0
    chosen = prune_level or int(k[-1])
    colors = ['tab:green' if level == chosen else 'tab:gray' for level in k]
    ax.bar(k, kbytes, color=colors, alpha=0.8)
    for level, value, row in zip(k, kbytes, levels):
        ax.text(level, value, f'{row["viewframes"]} vf', ha='center', va='bottom', fontsize=6)
    ax.set_xlabel('prune level k (keeps tree depth <= k)')
    ax.set_ylabel('map payload [KiB]')
    ax.set_xticks(k)
    share = ax.twinx()
    share.plot(k, 100.0 * entries / entries[-1], color='tab:blue', marker='o', ms=3)
    share.set_ylabel('entries kept [%]', color='tab:blue')
    share.set_ylim(0, 105)
    if repeated is not None:
        ax.axhline(repeated['bytes'] / 1024.0, color='tab:red', ls='--', lw=1.2,
                   label=f'repeated: level {chosen} cut to the budget, '
                         f'{repeated["viewframes"]} vf')
        ax.legend(loc='upper left', fontsize=7)
    ax.set_title(f'memory by level (green: level {chosen}'
                 f'{"" if repeated is None else ", then the budget"})', fontsize=9)


def save_demo_figure(path: str | Path, taught: np.ndarray, repeated: Mapping[str, np.ndarray],
                     full_viewframes: np.ndarray, viewframes: np.ndarray,
                     levels: Sequence[Mapping[str, Any]], prune_level: int,
                     boards: np.ndarray | None = None, title: str = 'ltmap demo',
                     dpi: int = 130, repeated_map: Mapping[str, Any] | None = None,
                     level_panel: Mapping[str, Any] | None = None,
                     paths_title: str = '') -> Path:
    """Save the demo's overview PNG: paths on the left, memory by level on the right.

    :param path: the PNG to write.
    :param taught: see :func:`draw_paths`.
    :param repeated: see :func:`draw_paths`.
    :param full_viewframes: see :func:`draw_paths`.
    :param viewframes: see :func:`draw_paths`.
    :param levels: see :func:`draw_memory`.
    :param prune_level: see :func:`draw_memory`.
    :param boards: see :func:`draw_paths`.
    :param title: figure title.
    :param dpi: resolution [dots per inch].
    :param repeated_map: see ``repeated`` of :func:`draw_memory`.
    :param level_panel: the level run, drawn as a second row, or None: ``{"repeated",
        "full_viewframes", "viewframes", "levels", "prune_level", "title"}`` as the arguments
        above, for the map the level run taught and the viewframes its cut kept
        (``prune_level`` 0 when the cut kept the whole map).
    :param paths_title: the title of the (first) paths panel.
    :returns: the path written.
    """
    rows = 1 if level_panel is None else 2
    figure = _figure(12.0, 5.5 * rows, dpi)
    grid = figure.add_gridspec(rows, 2, width_ratios=(1.6, 1.0))
    draw_paths(figure.add_subplot(grid[0, 0]), taught, repeated, full_viewframes, viewframes,
               boards, title=paths_title)
    draw_memory(figure.add_subplot(grid[0, 1]), levels, prune_level, repeated_map)
    if level_panel is not None:
        kept_level = int(level_panel['prune_level'])
        draw_paths(figure.add_subplot(grid[1, 0]), taught, level_panel['repeated'],
                   level_panel['full_viewframes'], level_panel['viewframes'], boards,
                   kept_label=f'kept at level {kept_level}', title=level_panel['title'])
        draw_memory(figure.add_subplot(grid[1, 1]), level_panel['levels'], kept_level)
    figure.suptitle(title, fontsize=11)
    path = Path(path)
    figure.savefig(path)
    return path


def save_demo_tree(tree: Any, path: str | Path, prune_level: int = 0) -> Path:
    """Save the drawing of the taught tree, with the repeated prune level marked.

    :param tree: the whole taught :class:`~ltmap_ros.core.tree.LandmarkTree`.
    :param path: the PNG to write.
    :param prune_level: level to mark (0: none).
    :returns: the path written.
    """
    from ltmap_ros.viz.tree_plot import save_tree_plot

    stats = tree.stats()
    title = (f'taught tree: {stats.viewframes} viewframes, {stats.entries} entries, depth '
             f'{stats.depth}' + (f'; dashed: pruned at level {prune_level}'
                                 if prune_level else ''))
    return save_tree_plot(tree, path, prune_levels=[prune_level] if prune_level else [],
                          title=title)


__all__ = ['draw_memory', 'draw_paths', 'save_demo_figure', 'save_demo_tree']
