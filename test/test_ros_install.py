"""The colcon install layout, and every node started as ``ros2 run`` starts it.

Each executable is run from ``install/ltmap_ros/lib/ltmap_ros`` (found through the ament index)
with ``--ros-args --params-file share/ltmap_ros/config/<exe>.yaml``; the test waits for its
latched ``~/state``, checks through the parameter services that the node declared exactly the
parameters of its file with the file's values, and stops it with SIGINT (exit code 0).
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
from typing import Any

import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.parameter import parameter_value_to_python
from std_msgs.msg import String
import yaml

from ros_support import (Collector, config_file, executable, NodeProcess, package_prefix, ros_args,
                         RosTestContext, write_string_bag)

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ('teach', 'repeat', 'simulate', 'replay')
DEADLINE_S = 30.0
# parameters rclpy declares on every node, which no parameter file needs to mention
IMPLICIT_PARAMETERS = {'use_sim_time', 'start_type_description_service'}


def node_written(exe: str) -> bool:
    """Return True if the node module of ``exe`` exists in this checkout."""
    return (REPO / 'ltmap_ros' / 'ros' / f'{exe}_node.py').is_file()


def file_parameters(path: Path, node_name: str) -> dict[str, Any]:
    """Return the ``ros__parameters`` a parameter file gives ``node_name`` (flattened)."""
    document = yaml.safe_load(path.read_text())
    values: dict[str, Any] = {}
    for section in ('/**', node_name, '/' + node_name):
        body = document.get(section) if isinstance(document, dict) else None
        if body is not None:
            values.update(_flatten(body['ros__parameters']))
    return values


def _flatten(mapping: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def overrides_for(exe: str, tmp_path: Path) -> dict[str, str]:
    """Return the ``-p`` overrides a node needs to start in a test (paths into tmp_path)."""
    if exe == 'replay':
        bag = write_string_bag(tmp_path / 'bag', {'/chatter': 20})
        return {'bag': str(bag), 'loop': 'true', 'rate': '5.0'}
    if exe == 'teach':
        return {'map_path': str(tmp_path / 'taught.ltmap')}
    if exe == 'repeat':
        return {'map_path': str(small_map(tmp_path / 'route.ltmap'))}
    return {}


def small_map(path: Path) -> Path:
    """Save a one-viewframe map at ``path`` (enough for the repeat node to start) and return it."""
    from ltmap_ros.core.tree import LandmarkTree
    from ltmap_ros.core.viewframe import normalize_bearings, Viewframe

    rng = np.random.default_rng(0)
    tree = LandmarkTree()
    tree.insert(Viewframe(normalize_bearings(rng.normal(size=(50, 3))),
                          rng.integers(0, 256, (50, 32), dtype=np.uint8)))
    tree.save(path)
    return path


def test_package_prefix_comes_from_the_ament_index() -> None:
    prefix = package_prefix()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'ltmap_ros').is_file()
    assert (prefix / 'share' / 'ltmap_ros' / 'package.xml').is_file()
    assert prefix.resolve() == (REPO / 'install' / 'ltmap_ros').resolve()


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_executable_is_installed(exe: str) -> None:
    path = executable(exe)
    assert path.is_file(), f'{path} missing: run make build'
    assert os.access(path, os.X_OK)


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_parameter_file_is_installed(exe: str) -> None:
    installed = config_file(f'{exe}.yaml')
    assert installed.is_file(), f'{installed} missing: add config/{exe}.yaml and run make build'
    assert installed.read_text() == (REPO / 'config' / f'{exe}.yaml').read_text()
    values = file_parameters(installed, exe)
    assert values, f'{installed} gives node {exe!r} no parameters'


def _call(ros: RosTestContext, client: Any, request: Any) -> Any:
    assert client.wait_for_service(timeout_sec=DEADLINE_S), f'{client.srv_name} never appeared'
    future = client.call_async(request)
    assert ros.wait_for_future(future, DEADLINE_S), f'{client.srv_name} did not answer'
    return future.result()


def _same(expected: Any, actual: Any) -> bool:
    if isinstance(expected, list):
        return list(actual) == expected
    if isinstance(expected, float):
        return isinstance(actual, float) and actual == expected
    return type(actual) is type(expected) and actual == expected


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_node_starts_with_its_parameter_file_and_stops_on_sigint(exe: str,
                                                                 tmp_path: Path) -> None:
    if not node_written(exe):
        pytest.skip(f'ltmap_ros/ros/{exe}_node.py is not written yet (second wave)')
    params_file = config_file(f'{exe}.yaml')
    overrides = overrides_for(exe, tmp_path)
    expected = file_parameters(params_file, exe)
    with RosTestContext() as ros, \
            NodeProcess(exe, ros_args(params_file, overrides), tmp_path) as child:
        probe = ros.node('install_probe')
        state = Collector(probe, String, f'/{exe}/state', _latched())
        assert state.wait(1, DEADLINE_S), f'no /{exe}/state; output:\n{child.output()}'
        listed = _call(ros, probe.create_client(ListParameters, f'/{exe}/list_parameters'),
                       ListParameters.Request())
        declared = set(listed.result.names) - IMPLICIT_PARAMETERS
        assert declared == set(expected), (
            f'declared but not in the file: {sorted(declared - set(expected))}; '
            f'in the file but not declared: {sorted(set(expected) - declared)}')
        names = sorted(expected)
        got = _call(ros, probe.create_client(GetParameters, f'/{exe}/get_parameters'),
                    GetParameters.Request(names=names))
        values = dict(zip(names, (parameter_value_to_python(v) for v in got.values)))
        for name in names:
            if name in overrides:
                continue
            assert _same(expected[name], values[name]), \
                f'{name}: file says {expected[name]!r}, node has {values[name]!r}'
        assert child.running(), child.output()
        code = child.stop()
    output = child.output()
    assert code == 0, f'exit code {code}; output:\n{output}'
    assert 'Traceback' not in output, output


def test_replay_exits_cleanly_on_sigterm(tmp_path: Path) -> None:
    bag = write_string_bag(tmp_path / 'bag', {'/chatter': 20})
    args = ros_args(config_file('replay.yaml'), {'bag': str(bag), 'loop': 'true'})
    with RosTestContext() as ros, NodeProcess('replay', args, tmp_path) as child:
        probe = ros.node('sigterm_probe')
        state = Collector(probe, String, '/replay/state', _latched())
        assert state.wait(1, DEADLINE_S), child.output()
        child.process.send_signal(signal.SIGTERM)
        code = child.process.wait(timeout=DEADLINE_S)
    assert code == 0, child.output()
    assert 'Traceback' not in child.output()


def test_replay_refuses_to_start_without_a_bag(tmp_path: Path) -> None:
    with NodeProcess('replay', ros_args(config_file('replay.yaml')), tmp_path) as child:
        code = child.process.wait(timeout=DEADLINE_S)
    assert code == 1
    assert "parameter 'bag' is empty" in child.output()
    assert 'Traceback' not in child.output()


def _latched() -> Any:
    from ltmap_ros.ros.qos import latched_qos
    return latched_qos()
