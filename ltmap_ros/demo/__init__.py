"""The end-to-end demo (``ltmap demo``): the ROS nodes teach a synthetic route and repeat it."""

from ltmap_ros.demo.run import (bag_odometry, choose_prune_level, Demo, DemoConfig, DemoObserver,
                                format_report, format_summary, LegResult, level_table, OdomTrack,
                                path_deviation, run_demo, StateWatch, write_json)

__all__ = ['Demo', 'DemoConfig', 'DemoObserver', 'LegResult', 'OdomTrack', 'StateWatch',
           'bag_odometry', 'choose_prune_level', 'format_report', 'format_summary',
           'level_table', 'path_deviation', 'run_demo', 'write_json']
