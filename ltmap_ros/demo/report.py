"""What the demo measures and reports: map sizes by level, path deviation, summary and report.

Plain functions on maps, bags and the summary dict; no ROS.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ltmap_ros.demo.config import ODOM_TOPIC


def bag_odometry(bag: Path) -> np.ndarray:
    """Return the (N, 2) ``/odom`` positions [m] recorded in a bag, in log-time order.

    :param bag: the bag folder or file.
    :returns: the positions (the taught path).
    :raises BagError: if the bag cannot be read.
    """
    from ltmap_ros.bag.reader import BagReader

    points = []
    with BagReader(bag) as reader:
        for raw in reader.messages([ODOM_TOPIC]):
            msg = reader.decode(raw)
            points.append((msg.pose.pose.position.x, msg.pose.pose.position.y))
    return np.array(points, dtype=np.float64).reshape(-1, 2)


def level_table(tree: Any) -> list[dict[str, Any]]:
    """Return the map's size pruned at each level ``1 .. depth`` (the last row: the whole map).

    :param tree: a :class:`~ltmap_ros.core.tree.LandmarkTree`.
    :returns: ``[{"level", "viewframes", "entries", "bytes", "entries_fraction",
        "entries_at_level"}]``.
    """
    full = tree.stats()
    rows = []
    # element k - 1 is level k (its depth may be larger: prune_keeps_ends keeps the ends whole)
    for level, stats in enumerate(tree.level_stats(), start=1):
        rows.append({'level': level, 'viewframes': int(stats.viewframes),
                     'entries': int(stats.entries), 'bytes': int(stats.nbytes),
                     'entries_fraction': stats.entries / full.entries if full.entries else 1.0,
                     'entries_at_level': int(full.entries_by_level[level])})
    return rows


def choose_prune_level(table: Sequence[Mapping[str, Any]], requested: int,
                       keep_fraction: float) -> int:
    """Return the level to prune to (0: none).

    :param table: :func:`level_table` of the map.
    :param requested: a level >= 1, 0 for none, -1 for the shallowest level keeping at least
        ``keep_fraction`` of the entries.
    :param keep_fraction: see above, in (0, 1].
    :returns: the level; 0 when it would keep the whole map anyway.
    """
    depth = int(table[-1]['level']) if table else 0
    if requested == 0 or depth == 0:
        return 0
    if requested > 0:
        return 0 if requested >= depth else requested
    for row in table:
        if row['entries_fraction'] >= keep_fraction:
            return 0 if row['level'] >= depth else int(row['level'])
    return 0


def path_distances(path: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Return the distance [m] of each point of ``path`` to the nearest point of ``reference``.

    :param path: (N, 2) positions [m].
    :param reference: (M, 2) densely sampled positions [m] (the bag's odometry, 1 cm apart at
        0.5 m/s and 50 Hz: the nearest point is the lateral distance to the taught path).
    :returns: (N,) distances; empty when either is empty.
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    reference = np.asarray(reference, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0 or len(reference) == 0:
        return np.zeros(0)
    distances = []
    for chunk in np.array_split(path, max(1, len(path) // 256)):
        d2 = ((chunk[:, None, :] - reference[None, :, :]) ** 2).sum(axis=2)
        distances.append(np.sqrt(d2.min(axis=1)))
    return np.concatenate(distances)


def path_deviation(path: np.ndarray, reference: np.ndarray) -> float:
    """Return the mean distance [m] of the points of ``path`` to the dense ``reference``.

    :param path: (N, 2) positions [m].
    :param reference: (M, 2) densely sampled positions [m] (the bag's odometry).
    :returns: the mean nearest-point distance (:func:`path_distances`); NaN for an empty path.
    """
    distances = path_distances(path, reference)
    return float(distances.mean()) if distances.size else math.nan


def leaf_positions(tree: Any) -> np.ndarray:
    """Return the (V, 2) taught positions [m] of a map's viewframes (NaN where unknown)."""
    rows = [leaf.position[:2] if leaf.position is not None else (math.nan, math.nan)
            for leaf in tree.leaves()]
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def world_board_positions(seed: int, length_m: float, world_kind: str = 'street'
                          ) -> np.ndarray:
    """Return the (B, 2) board centres [m] of the demo's synthetic world (for the picture)."""
    from ltmap_ros.synth.route import RouteConfig
    from ltmap_ros.synth.world import World, world_config

    world = World.from_seed(seed, world_config(world_kind),
                            RouteConfig(kind='random', length_m=length_m))
    return np.array([board.center[:2] for board in world.boards],
                    dtype=np.float64).reshape(-1, 2)


def _json_ready(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return _json_ready(value.item())
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented strict JSON (NaN becomes null)."""
    Path(path).write_text(json.dumps(_json_ready(data), indent=2, allow_nan=False) + '\n')


def format_summary(summary: Mapping[str, Any]) -> str:
    """Return the lines ``ltmap demo`` prints at the end."""
    teach, prune = summary['teach'], summary['prune']
    full = prune['full']
    lines = [
        '',
        '== ltmap demo summary ==',
        f'bag:      {summary["bag"]["frames"]} images, {summary["bag"]["route_length_m"]:.1f} m '
        f'route, {summary["bag"]["duration_s"]:.1f} s',
        f'teach:    {teach["images_received"]}/{teach["images_sent"]} images received by the '
        f'teach node -> {full["viewframes"]} viewframes, {full["entries"]} entries, depth '
        f'{full["depth"]}, {full["nbytes"]} bytes',
        'map by level (k: viewframes / entries / bytes kept when pruned at level k):',
    ]
    for row in prune['levels']:
        lines.append(f'  {row["level"]:3d}: {row["viewframes"]:4d} / {row["entries"]:7d} / '
                     f'{row["bytes"]:9d}  ({100 * row["entries_fraction"]:5.1f} % of entries)')
    what = prune.get('what') or (f'level {prune["level"]}' if prune['level'] else
                                 'the whole map')
    lines.append(f'repeated: {what}: {prune["viewframes"]} viewframes, {prune["entries"]} '
                 f'entries ({100 * prune["entries_fraction"]:.1f} %), {prune["bytes"]} bytes')
    for name in ('forward', 'home'):
        if name in summary:
            lines.append(_leg_line(f'{name}:', summary[name]))
    level = summary.get('level')
    if level is not None:
        lines += _level_lines(level)
    phases = ', '.join(f'{k} {v:.0f} s' for k, v in summary.get('phases_s', {}).items())
    lines.append(f'time:     {summary.get("wall_s", 0):.0f} s ({phases})')
    failed = summary.get('failed_legs') or []
    lines.append(f'result:   {"SUCCESS" if summary["success"] else "FAILURE"}'
                 + (f' (did not arrive: {", ".join(failed)})' if failed else ''))
    return '\n'.join(lines)


def _leg_line(label: str, leg: Mapping[str, Any]) -> str:
    return (f'{label:9s} {leg["state"]}{" (deadline)" if leg["timed_out"] else ""}, goal '
            f'error {_fmt(leg["goal_error_m"], " m")}, {leg["images"]} images, '
            f'{leg["wall_s"]:.0f} s, mean path deviation {_fmt(leg["mean_path_deviation_m"])} m'
            + (f' (max {_fmt(leg["lateral_max_m"])} m)' if 'lateral_max_m' in leg else '')
            + f' -> {"OK" if leg["arrived"] else "FAILED"}')


def _level_lines(level: Mapping[str, Any]) -> list[str]:
    """Return the summary lines of the level run (the paper's level pruning)."""
    full = level['full']
    options = ', '.join(f'{k} {v}' for k, v in level['teach_options'].items())
    lines = [
        f'level run: {Path(level["params_file"]).name} (teach: {options})',
        f'  teach:  {level["teach"]["images_received"]}/{level["teach"]["images_sent"]} '
        f'images -> {full["viewframes"]} viewframes, {full["entries"]} entries, depth '
        f'{full["depth"]}, {full["nbytes"]} bytes; by level (k: viewframes / entries kept): '
        + ', '.join(f'{row["level"]}: {row["viewframes"]} / {row["entries"]} '
                    f'({100 * row["entries_fraction"]:.0f} %)' for row in level['levels']),
        f'  cut:    {level["what"]}: {level["viewframes"]} of {full["viewframes"]} viewframes '
        f'kept, {level["entries"]} entries ({100 * level["entries_fraction"]:.1f} %), '
        f'{level["bytes"]} bytes',
    ]
    for name in ('forward', 'home'):
        if name in level:
            lines.append(_leg_line(f'  {name}:', level[name]))
    return lines


def _fmt(value: Any, unit: str = '') -> str:
    return f'{value:.2f}{unit}' if isinstance(value, float) and math.isfinite(value) else 'n/a'


def _level_report(level: Mapping[str, Any]) -> list[str]:
    """Return the ``report.md`` section of the level run."""
    full = level['full']
    lines = ['', "## The level run: the paper's pruning", '',
             f'Taught again from the same bag with `teach.yaml` + `{level["params_file"]}` '
             '(teach: ' + ', '.join(f'`{k}: {v}`' for k, v in level['teach_options'].items())
             + f'): {full["viewframes"]} viewframes, {full["entries"]} entries, depth '
             f'{full["depth"]}. The repeat node loads that map with `repeat.yaml` + the same '
             f'file and cuts it itself: {level["what"]}; it keeps {level["viewframes"]} of '
             f'{full["viewframes"]} viewframes and {level["entries"]} entries '
             f'({100 * level["entries_fraction"]:.1f} %), {level["bytes"]} bytes. Both legs '
             'count to the result.', '',
             '| level k | viewframes | entries | bytes | share of entries |',
             '| ---: | ---: | ---: | ---: | ---: |']
    for row in level['levels']:
        mark = ' **(repeated)**' if level['cut_applies'] and \
            row['level'] == level['prune_level'] else ''
        lines.append(f'| {row["level"]}{mark} | {row["viewframes"]} | {row["entries"]} | '
                     f'{row["bytes"]} | {100 * row["entries_fraction"]:.1f} % |')
    return lines


def format_report(summary: Mapping[str, Any]) -> str:
    """Return ``report.md``: the summary, the tables and the pictures."""
    prune, c = summary['prune'], summary['config']
    lines = [
        '# ltmap demo report', '',
        f'Seed {c["seed"]}, {c["length_m"]:g} m random route, catadioptric camera scaled '
        f'x{c["camera_scale"]:g}, {c["rate_hz"]:g} Hz; ROS_DOMAIN_ID {c["domain_id"]}.',
        'Every stage ran through the installed nodes (`replay` -> `teach`; `simulate` + '
        '`repeat`); logs in `logs/`.', '',
        f'**Result: {"success" if summary["success"] else "failure"}** '
        f'(wall time {summary.get("wall_s", 0):.0f} s).', '',
        '![taught and repeated paths, memory by level](demo.png)', '',
        '## Map size by level', '',
        '| level k | viewframes | entries | bytes | share of entries |',
        '| ---: | ---: | ---: | ---: | ---: |',
    ]
    for row in prune['levels']:
        mark = ' **(repeated)**' if row['level'] == (prune['level'] or prune['full']['depth']) \
            and not prune.get('budget_cut') else ''
        lines.append(f'| {row["level"]}{mark} | {row["viewframes"]} | {row["entries"]} | '
                     f'{row["bytes"]} | {100 * row["entries_fraction"]:.1f} % |')
    lines += ['', f'Repeated: {prune.get("what") or "the whole map"}: {prune["viewframes"]} '
              f'viewframes, {prune["entries"]} entries '
              f'({100 * prune["entries_fraction"]:.1f} % of the taught map), '
              f'{prune["bytes"]} bytes.']
    lines += ['', '## Repeat', '',
              '| leg | direction | viewframes | state | goal error [m] | mean deviation [m] | '
              'max deviation [m] | images | wall [s] |',
              '| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: |']
    legs = [(name, summary[name]) for name in ('forward', 'home') if name in summary]
    level = summary.get('level')
    for name in ('forward', 'home'):
        if level is not None and name in level:
            legs.append((f'level {name}', level[name]))
    for name, leg in legs:
        lines.append(f'| {name} | {leg["direction"]} | {leg["start"]} -> {leg["goal"]} | '
                     f'{leg["state"]}{" (deadline)" if leg["timed_out"] else ""} | '
                     f'{_fmt(leg["goal_error_m"])} | {_fmt(leg["mean_path_deviation_m"])} | '
                     f'{_fmt(leg.get("lateral_max_m"))} | {leg["images"]} | '
                     f'{leg["wall_s"]:.0f} |')
    lines += ['', f'Goal tolerance {c["goal_tolerance_m"]:g} m (`/odom` against the goal '
              "viewframe's taught position)."]
    if level is not None:
        lines += _level_report(level)
    lines += ['', '## The tree', '', '![the tree](tree.png)']
    if level is not None:
        lines += ['', "The level run's tree (dashed: the cut):", '',
                  "![the level run's tree](tree_levels.png)"]
    lines += ['', '## Timing', '', '| stage | wall [s] |', '| --- | ---: |']
    lines += [f'| {k} | {v:.1f} |' for k, v in summary.get('phases_s', {}).items()]
    lines += ['', '```', format_summary(summary).strip(), '```', '']
    return '\n'.join(lines)
