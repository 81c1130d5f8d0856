"""The test tiers (markers ``ros`` and ``slow``) of a test module; conftest.py applies them."""

from __future__ import annotations

import ast
import functools
from pathlib import Path


#: Test modules of the ``slow`` tier: closed loops through the nodes or the synthetic world, the
#: demo, the paper's evaluation run end to end (seconds to minutes each).
SLOW_MODULES = frozenset({'test_closed_loop', 'test_demo', 'test_evaluate', 'test_repeat_sim'})

#: First components of imports that mean a module needs the ROS runtime (besides any
#: ``*_msgs``, ``*_srvs`` and ``*_interfaces`` package).
ROS_IMPORTS = frozenset({'rclpy', 'ros_support'})


def _is_ros_import(name: str) -> bool:
    top = name.partition('.')[0]
    return (top in ROS_IMPORTS or top.endswith(('_msgs', '_srvs', '_interfaces'))
            or name == 'ltmap_ros.ros' or name.startswith('ltmap_ros.ros.'))


@functools.lru_cache(maxsize=None)
def module_tiers(path: Path) -> frozenset[str]:
    """Return the tier markers of the test module at ``path`` (see the module docstring).

    :param path: a test module.
    :returns: a subset of ``{'ros', 'slow'}``.
    """
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f'{node.module}.{alias.name}' for alias in node.names)
    tiers = set()
    if any(_is_ros_import(name) for name in names):
        tiers.add('ros')
    if path.stem in SLOW_MODULES:
        tiers.add('slow')
    return frozenset(tiers)
