"""The landmark tree drawn as in the paper's Fig. 6: entry counts per node, pruning levels marked.

Root at the top, one row per depth, leaves left to right in teach order; each node shows how
many landmark entries it stores (an empty node shows a small circle). A dashed line under depth
``k`` marks "pruned at level k" with the viewframes and entries that level keeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ltmap_ros.core.tree import LandmarkTree


@dataclass(frozen=True)
class TreeLayout:
    """Where each node of a tree is drawn (nodes in depth-first pre-order, root first).

    :param x: (M,) horizontal positions: leaf ``i`` at ``i``, inner nodes centred over their
        first and last child.
    :param depth: (M,) node depths (root 0), drawn at ``y = -depth``.
    :param parent: (M,) parent index, -1 for the root.
    :param entries: (M,) entry count per node.
    """

    x: np.ndarray
    depth: np.ndarray
    parent: np.ndarray
    entries: np.ndarray


def tree_layout(tree: LandmarkTree) -> TreeLayout:
    """Return the drawing positions of every node of ``tree``."""
    arrays = tree.to_arrays()
    parent = arrays['node_parent'].astype(np.int64)
    entries = arrays['node_count'].astype(np.int64)
    nodes = len(parent)
    depth = np.zeros(nodes, dtype=np.int64)
    for i in range(1, nodes):
        depth[i] = depth[parent[i]] + 1
    children: list[list[int]] = [[] for _ in range(nodes)]
    for i in range(1, nodes):
        children[parent[i]].append(i)
    x = np.zeros(nodes)
    leaf = 0
    for i in range(1, nodes):  # pre-order: leaves come left to right
        if not children[i]:
            x[i] = leaf
            leaf += 1
    for i in range(nodes - 1, -1, -1):  # children come after their parent
        if children[i]:
            x[i] = 0.5 * (x[children[i][0]] + x[children[i][-1]])
    return TreeLayout(x=x, depth=depth, parent=parent, entries=entries)


def draw_tree(ax: Any, tree: LandmarkTree, prune_levels: Sequence[int] = (),
              title: str | None = None, max_labelled_leaves: int = 120) -> None:
    """Draw ``tree`` into matplotlib axes ``ax``.

    :param ax: a matplotlib ``Axes``.
    :param tree: the tree to draw.
    :param prune_levels: levels to mark (each >= 1); levels deeper than the tree are skipped.
    :param title: axes title; ``None`` for a summary of the tree's size.
    :param max_labelled_leaves: with more leaves than this, nodes are drawn as dots coloured
        by their entry count instead of labelled boxes.
    """
    layout = tree_layout(tree)
    stats = tree.stats()
    leaves = max(stats.viewframes, 1)
    labelled = stats.viewframes <= max_labelled_leaves
    fontsize = float(np.clip(420.0 / leaves, 4.5, 9.0))
    y = -layout.depth.astype(np.float64)
    segments = [((layout.x[p], y[p]), (layout.x[i], y[i]))
                for i, p in enumerate(layout.parent) if p >= 0]
    if segments:
        from matplotlib.collections import LineCollection
        ax.add_collection(LineCollection(segments, colors='0.55', linewidths=0.8, zorder=1))
    empty = layout.entries == 0
    if labelled:
        for i in np.nonzero(~empty)[0]:
            ax.text(layout.x[i], y[i], str(int(layout.entries[i])), ha='center', va='center',
                    fontsize=fontsize, zorder=3,
                    bbox={'boxstyle': 'round,pad=0.25', 'facecolor': '#dbe9f6',
                          'edgecolor': '#2b6ca3', 'linewidth': 0.7})
        ax.scatter(layout.x[empty], y[empty], s=max(8.0, 2.5 * fontsize ** 2),
                   facecolors='white', edgecolors='#2b6ca3', linewidths=0.7, zorder=2)
    else:
        points = ax.scatter(layout.x[~empty], y[~empty], c=layout.entries[~empty], s=14,
                            cmap='viridis', zorder=3)
        ax.scatter(layout.x[empty], y[empty], s=6, facecolors='white', edgecolors='0.4',
                   linewidths=0.5, zorder=2)
        ax.figure.colorbar(points, ax=ax, label='entries per node', fraction=0.03, pad=0.01)
    level_stats = tree.level_stats()
    for level in sorted({int(k) for k in prune_levels}, reverse=True):
        if level < 1 or level >= stats.depth:
            continue
        kept = level_stats[level - 1]
        fraction = kept.entries / stats.entries if stats.entries else 0.0
        ax.axhline(-(level + 0.5), color='#c0392b', linestyle='--', linewidth=0.9, zorder=0)
        ax.text(1.0, -(level + 0.5), f' level {level}: {kept.viewframes} viewframes, '
                f'{kept.entries} entries ({100.0 * fraction:.1f} %)', color='#c0392b',
                fontsize=8, ha='left', va='center', transform=ax.get_yaxis_transform(),
                clip_on=False)
    ax.set_xlim(-0.8, leaves - 0.2)
    ax.set_ylim(-(stats.depth + 0.6), 0.6)
    ax.set_yticks(-np.arange(stats.depth + 1, dtype=np.float64))
    ax.set_yticklabels([str(d) for d in range(stats.depth + 1)])
    ax.set_ylabel('depth (root 0)')
    ax.set_xlabel('viewframes (leaves, in teach order)')
    ax.set_xticks([])
    for side in ('top', 'right', 'bottom'):
        ax.spines[side].set_visible(False)
    if title is None:
        title = (f'landmark tree: {stats.viewframes} viewframes, {stats.entries} entries, '
                 f'{stats.edges} edges, depth {stats.depth}')
    ax.set_title(title, fontsize=10)


def save_tree_plot(tree: LandmarkTree, path: str | Path, prune_levels: Sequence[int] = (),
                   title: str | None = None, dpi: int = 150,
                   max_labelled_leaves: int = 120) -> Path:
    """Draw ``tree`` (see :func:`draw_tree`) into a PNG file and return its path.

    The figure widens with the number of leaves (up to 40 in) and deepens with the depth of
    the tree (up to 14 in).
    """
    from matplotlib.figure import Figure

    stats = tree.stats()
    width = float(np.clip(0.28 * stats.viewframes + 3.5, 7.0, 40.0))
    height = float(np.clip(0.65 * stats.depth + 1.8, 3.0, 14.0))
    figure = Figure(figsize=(width, height), dpi=dpi, layout='constrained')
    draw_tree(figure.add_subplot(), tree, prune_levels, title, max_labelled_leaves)
    path = Path(path)
    figure.savefig(path)
    return path
