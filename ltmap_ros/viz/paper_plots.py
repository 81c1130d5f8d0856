"""The pictures of the paper's Section III, as PNGs.

Fig. 5 (homing vector fields), Fig. 7 (2D runs), Fig. 8 (accuracy and memory against the pruning
level) and Fig. 9 (3D runs).

matplotlib is imported inside each function (Agg backend), so importing this module is cheap.
The Fig. 6 tree sketch lives in :mod:`ltmap_ros.viz.tree_plot`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ltmap_ros.paper.simulation import HomingField


@dataclass(frozen=True, eq=False)
class RunPanel:
    """One navigation run to draw.

    :param title: panel title (e.g. 'full map: 53 viewframes, 23860 entries, 100 edges').
    :param trajectory: (T, 3) positions of the repeated run.
    :param viewframes: (V, 3) positions of the map's viewframes, or ``None``.
    :param success: whether the run met the success rule (drawn in the title).
    """

    title: str
    trajectory: np.ndarray
    viewframes: np.ndarray | None = None
    success: bool | None = None


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_homing_fields(fields: Sequence[tuple[str, HomingField]], path: str | Path) -> Path:
    """Draw Fig. 5: unit homing vectors on a grid, streamlines from the border, landmarks, goal.

    :param fields: ``(title, HomingField)`` per panel (see
        :func:`ltmap_ros.paper.simulation.homing_field`).
    :param path: PNG to write.
    :returns: the PNG path.
    """
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(fields), figsize=(6.2 * len(fields), 6.0), squeeze=False)
    for axis, (title, field) in zip(axes[0], fields):
        gx, gy = np.meshgrid(field.grid_x, field.grid_y)
        axis.quiver(gx, gy, field.vectors[:, :, 0], field.vectors[:, :, 1], angles='xy',
                    scale_units='xy', scale=1.0 / (0.8 * (field.grid_x[1] - field.grid_x[0])),
                    width=0.003, color='0.35')
        for line in field.streamlines:
            axis.plot(line[:, 0], line[:, 1], '-', color='tab:blue', linewidth=1.0)
        axis.plot(field.landmarks[:, 0], field.landmarks[:, 1], '*', color='tab:green',
                  markersize=9, label='landmarks')
        axis.plot(field.goal[0], field.goal[1], 'o', color='red', markersize=10, label='goal')
        ends = (f'median distance of the streamline ends to the goal: '
                f'{float(np.median(field.final_errors)):.2f}' if field.final_errors.size else '')
        axis.set_title(f'{title}\n{ends}', fontsize=10)
        half = 0.5 * (field.grid_x[-1] - field.grid_x[0])
        axis.set_xlim(field.grid_x[0] - 0.05 * half, field.grid_x[-1] + 0.05 * half)
        axis.set_ylim(field.grid_y[0] - 0.05 * half, field.grid_y[-1] + 0.05 * half)
        axis.set_aspect('equal')
        axis.legend(loc='upper right', fontsize=8)
    figure.suptitle('Fig. 5: 2D secant-method homing vector fields')
    figure.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))
    path = Path(path)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def plot_runs_2d(landmarks: np.ndarray, waypoints: np.ndarray, taught: np.ndarray,
                 panels: Sequence[RunPanel], path: str | Path, suptitle: str = '') -> Path:
    """Draw Fig. 7: landmarks, waypoints, the taught path and each repeated path (2D).

    :param landmarks: (N, 3) landmark positions (green asterisks).
    :param waypoints: (W, 3) route waypoints (red circles).
    :param taught: (M, 3) taught path (blue line).
    :param panels: one repeated run per panel (magenta crosses).
    :param path: PNG to write.
    :param suptitle: figure title.
    :returns: the PNG path.
    """
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 6.2), squeeze=False)
    for axis, panel in zip(axes[0], panels):
        axis.plot(landmarks[:, 0], landmarks[:, 1], '*', color='tab:green', markersize=4,
                  alpha=0.6, label='landmarks')
        axis.plot(taught[:, 0], taught[:, 1], '-', color='tab:blue', linewidth=1.5,
                  label='taught path')
        axis.plot(waypoints[:, 0], waypoints[:, 1], 'o', markerfacecolor='none',
                  markeredgecolor='red', markersize=9, markeredgewidth=1.5, label='waypoints')
        trajectory = panel.trajectory
        axis.plot(trajectory[:, 0], trajectory[:, 1], 'x', color='magenta', markersize=3,
                  alpha=0.7, label='repeated path')
        if panel.viewframes is not None and len(panel.viewframes):
            axis.plot(panel.viewframes[:, 0], panel.viewframes[:, 1], 's', color='black',
                      markersize=3, label='viewframes')
        axis.plot(waypoints[-1, 0], waypoints[-1, 1], 'o', color='red', markersize=6,
                  label='goal')
        axis.plot(waypoints[0, 0], waypoints[0, 1], '^', color='black', markersize=8,
                  label='start')
        status = '' if panel.success is None else (' (reached)' if panel.success
                                                   else ' (FAILED)')
        axis.set_title(panel.title + status, fontsize=10)
        axis.set_aspect('equal')
        axis.legend(loc='lower left', fontsize=7)
    return _save(figure, path, suptitle)


def plot_runs_3d(waypoints: np.ndarray, taught: np.ndarray, panels: Sequence[RunPanel],
                 path: str | Path, suptitle: str = '') -> Path:
    """Draw Fig. 9: waypoints, the taught path and the repeated paths in 3D (no landmarks).

    :param waypoints: (W, 3) route waypoints (red circles).
    :param taught: (M, 3) taught path (blue line).
    :param panels: one repeated run per panel (magenta crosses).
    :param path: PNG to write.
    :param suptitle: figure title.
    :returns: the PNG path.
    """
    plt = _pyplot()
    figure = plt.figure(figsize=(6.5 * len(panels), 6.2))
    for index, panel in enumerate(panels):
        axis = figure.add_subplot(1, len(panels), index + 1, projection='3d')
        axis.plot(taught[:, 0], taught[:, 1], taught[:, 2], '-', color='tab:blue',
                  linewidth=1.5, label='taught path')
        axis.scatter(waypoints[:, 0], waypoints[:, 1], waypoints[:, 2], s=60,
                     facecolors='none', edgecolors='red', label='waypoints')
        trajectory = panel.trajectory
        axis.scatter(trajectory[:, 0], trajectory[:, 1], trajectory[:, 2], marker='x', s=6,
                     color='magenta', alpha=0.7, label='repeated path')
        axis.scatter([waypoints[-1, 0]], [waypoints[-1, 1]], [waypoints[-1, 2]], s=40,
                     color='red', label='goal')
        axis.scatter([waypoints[0, 0]], [waypoints[0, 1]], [waypoints[0, 2]], s=50,
                     marker='^', color='black', label='start')
        status = '' if panel.success is None else (' (reached)' if panel.success
                                                   else ' (FAILED)')
        axis.set_title(panel.title + status, fontsize=10)
        axis.legend(loc='upper left', fontsize=7)
    return _save(figure, path, suptitle)


def plot_accuracy_memory(labels: Sequence[str], deviation_mean: Sequence[float],
                         deviation_std: Sequence[float], success_rate: Sequence[float],
                         entries_mean: Sequence[float], curve_levels: Sequence[int],
                         curve_entries: Sequence[float], path: str | Path,
                         suptitle: str = '') -> Path:
    """Draw Fig. 8: path-following accuracy and stored landmark entries against prune level.

    :param labels: the evaluated levels, e.g. ``['1', '3', '5', 'full']`` (coarse to fine).
    :param deviation_mean: mean path deviation per evaluated level (mean over seeds).
    :param deviation_std: its standard deviation over seeds.
    :param success_rate: success rate per evaluated level, in [0, 1].
    :param entries_mean: mean entries per evaluated level.
    :param curve_levels: levels 1..depth of the memory curve (every level, not only evaluated).
    :param curve_entries: mean entries when pruned at each of ``curve_levels``.
    :param path: PNG to write.
    :param suptitle: figure title.
    :returns: the PNG path.
    """
    plt = _pyplot()
    figure, (left, right) = plt.subplots(1, 2, figsize=(12.0, 4.8))
    x = np.arange(len(labels))
    left.errorbar(x, deviation_mean, yerr=deviation_std, fmt='o-', color='tab:blue',
                  capsize=4, label='mean distance to taught path')
    left.set_xticks(x, labels)
    left.set_xlabel('pruning level (root = 0)')
    left.set_ylabel('mean distance of the steps to the taught path')
    twin = left.twinx()
    twin.plot(x, 100.0 * np.asarray(success_rate), 's--', color='tab:red', label='success')
    twin.set_ylabel('success rate [%]', color='tab:red')
    twin.set_ylim(0.0, 105.0)
    left.set_title('accuracy')
    handles = left.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    left.legend(handles, [h.get_label() for h in handles], loc='lower left', fontsize=8)
    right.plot(list(curve_levels), list(curve_entries), '.-', color='tab:green',
               label='entries when pruned at level (mean)')
    numeric = [(i, e) for i, (lab, e) in enumerate(zip(labels, entries_mean)) if lab != 'full']
    for (i, entries) in numeric:
        right.plot(int(labels[i]), entries, 'o', color='tab:blue', markersize=8)
    full = [e for lab, e in zip(labels, entries_mean) if lab == 'full']
    if full:
        right.axhline(full[0], color='0.5', linestyle=':', label='full map')
    right.set_xlabel('pruning level (root = 0)')
    right.set_ylabel('landmark angles stored in the LT-Map')
    right.set_title('memory')
    right.legend(loc='lower right', fontsize=8)
    return _save(figure, path, suptitle)


def _save(figure: Any, path: str | Path, suptitle: str) -> Path:
    """Title, lay out, write ``figure`` as a PNG at ``path`` and close it; return the path."""
    plt = _pyplot()
    if suptitle:
        figure.suptitle(suptitle)
    figure.tight_layout(rect=(0.0, 0.0, 1.0, 0.94 if suptitle else 1.0))
    path = Path(path)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
