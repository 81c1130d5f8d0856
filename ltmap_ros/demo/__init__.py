"""The end-to-end demo (``ltmap demo``): the ROS nodes teach a synthetic route and repeat it.

:mod:`~ltmap_ros.demo.config` holds the settings, :mod:`~ltmap_ros.demo.run` the orchestration
(bag, replay -> teach, prune, simulate + repeat forwards and home; then the level run: teach
with ``config/demo_pruned.yaml``, repeat that map cut by its ``prune_level``),
:mod:`~ltmap_ros.demo.observe` the observer node that watches the ROS graph, and
:mod:`~ltmap_ros.demo.report` the measures, the printed summary and ``report.md``.
"""

from ltmap_ros.demo.config import DemoConfig
from ltmap_ros.demo.observe import DemoObserver, OdomTrack, StateWatch
from ltmap_ros.demo.report import (bag_odometry, choose_prune_level, format_report,
                                   format_summary, level_table, path_deviation, write_json)
from ltmap_ros.demo.run import Demo, LegResult, run_demo

__all__ = ['Demo', 'DemoConfig', 'DemoObserver', 'LegResult', 'OdomTrack', 'StateWatch',
           'bag_odometry', 'choose_prune_level', 'format_report', 'format_summary',
           'level_table', 'path_deviation', 'run_demo', 'write_json']
