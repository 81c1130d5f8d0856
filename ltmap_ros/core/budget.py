"""Memory budgets for a landmark tree: cut levels, forget viewframes, trim leaves, or mix.

The policies that make a :class:`~ltmap_ros.core.tree.LandmarkTree` fit a budget of landmark
entries. The tree's methods (:meth:`LandmarkTree.fit_budget`, :meth:`LandmarkTree.thin`, ...)
are the public entry points and call these functions; the data structure itself (insert,
prune at a level, read-back, files) stays in :mod:`ltmap_ros.core.tree`.
"""

from __future__ import annotations

import math
import numbers
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ltmap_ros.core.errors import ConfigError

if TYPE_CHECKING:
    from ltmap_ros.core.tree import LandmarkTree, TreeNode

#: How :func:`fit_budget` makes a map fit: cut the deepest tree levels (the paper), forget
#: whole viewframes evenly along the route (:func:`thin`), forget landmarks of every leaf
#: (:func:`trim`), or both (``mixed``: thin to :data:`MIXED_THIN_FACTOR` times the budget,
#: then trim).
BUDGET_STRATEGIES = ('levels', 'viewframes', 'landmarks', 'mixed')

#: ``mixed`` budgets first forget whole viewframes until the map holds this many times the
#: budget, then trim every leaf's own landmarks to fit: with a 35 % budget about half the
#: viewframes stay, each with about two thirds of its own landmarks.
MIXED_THIN_FACTOR = 1.5


def check_budget(max_entries: object) -> int:
    """Return ``max_entries`` as an int.

    :param max_entries: budget of landmark entries.
    :raises ConfigError: if it is not an integer >= 0 (a bool is not one).
    """
    if (not isinstance(max_entries, numbers.Integral) or isinstance(max_entries, bool)
            or max_entries < 0):
        raise ConfigError(f'max_entries must be an integer >= 0, got {max_entries!r}')
    return int(max_entries)


def spread(bearings: npt.NDArray[np.float64], count: int) -> npt.NDArray[np.intp]:
    """Return the indices of ``count`` bearings spread over the sphere (farthest-point order).

    :param bearings: (k, 3) unit vectors.
    :param count: how many to choose, in [0, k].
    :returns: (count,) sorted indices, starting from index 0.
    """
    if count <= 0:
        return np.zeros(0, dtype=np.intp)
    chosen = np.zeros(count, dtype=np.intp)
    nearest = bearings @ bearings[0]  # cosine to the nearest chosen bearing
    for i in range(1, count):
        chosen[i] = int(np.argmin(nearest))
        np.maximum(nearest, bearings @ bearings[chosen[i]], out=nearest)
    return np.sort(chosen)


def budget_level(tree: LandmarkTree, max_entries: int) -> int | None:
    """Return the deepest prune level whose tree holds <= ``max_entries`` entries.

    :param tree: the tree (unchanged).
    :param max_entries: budget of landmark entries, >= 0.
    :returns: ``None`` if the whole tree fits; otherwise the level, or 0 if even level 1
        holds more than ``max_entries``.
    :raises ConfigError: if ``max_entries`` is not an integer >= 0.
    """
    max_entries = check_budget(max_entries)
    stats = tree.stats()
    if stats.entries <= max_entries:
        return None
    cumulative = np.cumsum(stats.entries_by_level)
    fitting = np.nonzero(cumulative[1:] <= max_entries)[0]
    return int(fitting[-1]) + 1 if len(fitting) else 0


def fit_budget(tree: LandmarkTree, max_entries: int, strict: bool = False,
               strategy: str = 'levels') -> int | None:
    """Cut ``tree`` until it holds at most ``max_entries`` entries, in place.

    ``strategy='levels'`` (the paper's pruning) cuts the deepest levels: cost O(nodes), so
    a teach session may call it after every insert; the map keeps growing along the route
    under a fixed budget, losing local detail first. Level 1 (the root's children) is never
    cut: if it alone exceeds the budget, the tree is pruned to level 1 and stays over
    budget (``strict=False``; check :meth:`LandmarkTree.stats`), or nothing changes and
    :class:`ConfigError` is raised (``strict=True``).

    ``strategy='viewframes'`` forgets whole viewframes evenly along the route instead (see
    :func:`thin`); the first and the last viewframe are never forgotten, and ``strict`` is
    about those two the same way. ``strategy='landmarks'`` keeps every viewframe and
    forgets landmarks of the leaves (see :func:`trim`). ``strategy='mixed'`` thins to
    :data:`MIXED_THIN_FACTOR` times the budget, then trims (``strict`` is about trimming).

    :param tree: the tree to cut.
    :param max_entries: budget of landmark entries, >= 0.
    :param strict: raise instead of staying over budget.
    :param strategy: one of :data:`BUDGET_STRATEGIES`.
    :returns: ``None`` if the tree fitted already; else the level pruned at (``'levels'``),
        the number of viewframes forgotten (``'viewframes'``, ``'mixed'``) or the most
        entries a leaf keeps (``'landmarks'``).
    :raises ConfigError: if ``max_entries`` or ``strategy`` is invalid, or ``strict`` and
        the smallest tree that can be kept does not fit.
    """
    if strategy not in BUDGET_STRATEGIES:
        raise ConfigError(f'budget strategy must be one of {", ".join(BUDGET_STRATEGIES)}, '
                          f'got {strategy!r}')
    if strategy == 'levels':
        return _prune_to_budget(tree, max_entries, strict)
    if tree.stats().entries <= check_budget(max_entries):
        return None
    if strategy == 'landmarks':
        return trim(tree, max_entries, strict)
    before = len(tree)
    if strategy == 'viewframes':
        thin(tree, max_entries, strict)
    else:  # mixed; on a copy, so that a strict refusal changes nothing
        candidate = tree.copy()
        thin(candidate, int(math.floor(MIXED_THIN_FACTOR * max_entries)))
        trim(candidate, max_entries, strict)
        tree._root = candidate._root
        tree._recount()
    return before - len(tree)


def _prune_to_budget(tree: LandmarkTree, max_entries: int, strict: bool) -> int | None:
    """Cut the deepest levels until the tree fits (``fit_budget``'s ``'levels'``)."""
    level = budget_level(tree, max_entries)
    if level is None:
        return None
    if level == 0:
        if strict:
            first = tree.stats().entries_by_level[1]
            raise ConfigError(f'max_entries {max_entries} is below the {first} entries '
                              f'of level 1, the smallest tree that can be kept')
        level = 1
    tree.prune(level)
    return level


def _forget_leaf(leaf: TreeNode) -> int:
    """Detach a leaf and every ancestor only it used; return the entries freed."""
    freed = 0
    node = leaf
    while node._parent is not None and not node._children:
        parent = node._parent
        parent._children.remove(node)
        node._parent = None
        freed += len(node)
        node = parent
    return freed


def _merge_single_children(tree: LandmarkTree) -> None:
    """Merge every non-root node that has one child with that child (same paths)."""
    stack = list(tree._root._children)
    while stack:
        node = stack.pop()
        while len(node._children) == 1:
            child = node._children[0]
            node._set_entries(np.concatenate([node._bearings, child._bearings]),
                              np.concatenate([node._descriptors, child._descriptors]))
            node._children = []
            for grandchild in child._children:
                node._append(grandchild)
            if not node._children:
                node._take_pose_from(child)
            child._parent = None
        stack.extend(node._children)


def thin(tree: LandmarkTree, max_entries: int, strict: bool = False) -> list[int]:
    """Forget whole viewframes, evenly along the route, until <= ``max_entries`` remain.

    Depth pruning (:meth:`LandmarkTree.prune`) assumes the tree is wide; with real features
    that stay shared over a whole route (a skyline) Algorithm 1 nests the route into a deep
    chain whose oldest viewframes are deepest, and cutting levels then deletes whole stretches
    of the early route. Thinning keeps the viewframes it keeps exactly as they were (every
    landmark of their paths) and forgets the others: a forgotten viewframe's leaf and the
    nodes no kept viewframe uses. It keeps as many viewframes as fit, spread evenly in
    teach order (where viewframes were taught densely, e.g. in turns, they stay denser).
    The first and the last viewframe (the route's start and goal) are always kept. Nodes
    left with one child are merged with it. Cost O(nodes log V).

    :param tree: the tree to thin, in place.
    :param max_entries: budget of landmark entries, >= 0.
    :param strict: raise (changing nothing) if even the first and last viewframe alone do
        not fit, instead of keeping those two over budget.
    :returns: for each former viewframe index, its index after thinning (a forgotten
        viewframe maps to the next kept one, the way a route is followed).
    :raises ConfigError: if ``max_entries`` is invalid, or ``strict`` and the first and
        last viewframe do not fit.
    """
    max_entries = check_budget(max_entries)
    leaves = list(tree._index.leaves)
    count = len(leaves)
    entries = tree.stats().entries
    if entries <= max_entries or count <= 2:
        if strict and entries > max_entries:
            raise ConfigError(f'max_entries {max_entries} is below the {entries} entries '
                              f'of the first and last viewframe, the smallest map that '
                              f'can be kept')
        return list(range(count))
    index = tree._index
    sequence = np.array([leaf._sequence for leaf in leaves], dtype=np.float64)

    def select(kept_count: int) -> npt.NDArray[np.bool_]:
        targets = np.linspace(sequence[0], sequence[-1], kept_count)
        right = np.clip(np.searchsorted(sequence, targets), 1, count - 1)
        nearer_left = targets - sequence[right - 1] <= sequence[right] - targets
        chosen = np.zeros(count, dtype=bool)
        chosen[np.where(nearer_left, right - 1, right)] = True
        chosen[[0, -1]] = True
        return chosen

    def kept_entries(chosen: npt.NDArray[np.bool_]) -> int:
        before = np.concatenate([[0], np.cumsum(chosen)])
        used = before[index.leaf_stop] > before[index.leaf_start]
        used[0] = True
        return int(index.counts[used].sum())

    low, high = 2, count  # select(low) is the smallest map; select(high) does not fit
    if strict and kept_entries(select(low)) > max_entries:
        raise ConfigError(f'max_entries {max_entries} is below the '
                          f'{kept_entries(select(low))} entries of the first and last '
                          f'viewframe, the smallest map that can be kept')
    while high - low > 1:
        middle = (low + high) // 2
        if kept_entries(select(middle)) <= max_entries:
            low = middle
        else:
            high = middle
    kept = select(low)
    while low > 2 and kept_entries(kept) > max_entries:
        low -= 1
        kept = select(low)
    for leaf, keep in zip(leaves, kept):
        if not keep:
            _forget_leaf(leaf)
    _merge_single_children(tree)
    tree._recount()
    mapping = [0] * count
    following = int(sum(kept))
    for i in range(count - 1, -1, -1):
        following -= int(kept[i])
        mapping[i] = following
    return mapping


def thinned(tree: LandmarkTree, max_entries: int) -> tuple[LandmarkTree, list[int]]:
    """Return a thinned copy (see :func:`thin`) and the viewframe mapping; ``tree`` stays."""
    copy = tree.copy()
    mapping = thin(copy, max_entries)
    return copy, mapping


def trim(tree: LandmarkTree, max_entries: int, strict: bool = False) -> int:
    """Forget landmarks of the leaves until at most ``max_entries`` entries remain.

    Every viewframe stays, with every shared (upper) landmark of its path; each leaf, the
    landmarks only its own viewframe has, keeps at most the same number ``m`` of them
    (the largest that fits), chosen spread over the sphere of bearings (farthest-point
    order, from the leaf's first entry) so that homing still sees every direction.

    :param tree: the tree to trim, in place.
    :param max_entries: budget of landmark entries, >= 0.
    :param strict: raise (changing nothing) if the inner nodes alone do not fit, instead of
        emptying every leaf and staying over budget.
    :returns: ``m``, the most entries a leaf keeps (-1 if the tree fitted already).
    :raises ConfigError: if ``max_entries`` is invalid, or ``strict`` and the inner nodes
        do not fit.
    """
    max_entries = check_budget(max_entries)
    index = tree._index
    entries = tree.stats().entries
    if entries <= max_entries:
        return -1
    leaves = [leaf for leaf in index.leaves if len(leaf)]
    sizes = np.sort(np.array([len(leaf) for leaf in leaves], dtype=np.int64))
    inner = entries - int(sizes.sum())
    if inner > max_entries and strict:
        raise ConfigError(f'max_entries {max_entries} is below the {inner} entries of the '
                          f'inner nodes, the smallest map trimming can keep')
    if not leaves:
        return 0
    # Entries kept with at most m per leaf: inner + sum(min(size, m)); the largest m fits.
    low, high = 0, int(sizes[-1])
    while high - low > 1:
        middle = (low + high) // 2
        if inner + int(np.minimum(sizes, middle).sum()) <= max_entries:
            low = middle
        else:
            high = middle
    keep = low
    for leaf in leaves:
        if len(leaf) > keep:
            chosen = spread(leaf._bearings, keep)
            leaf._set_entries(leaf._bearings[chosen], leaf._descriptors[chosen])
    tree._changed()
    return keep
