"""Issue 12, classes 2 and 6: refusals at start-up, a save that fails late, unknown parameters.

Every refusal of an installed node executable at start-up is one line that names the input
and the reason, a non-zero exit code and no traceback. Before issue 12: an invalid topic name
or an unreadable ``--params-file`` gave a traceback; a ``map_path`` in a missing folder was
accepted (and the map lost at shutdown); a typo in a parameter file passed silently.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
from typing import Any, Iterator

from nav_msgs.msg import Odometry  # noqa: F401 - the ROS tier (installed executables)
import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import String

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.cli import main as ltmap
from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.ros.conversions import parse_json_message
from ltmap_ros.ros.qos import latched_qos
from ltmap_ros.ros.teach_node import image_qos
from ros_support import (Collector, executable, NodeProcess, ros_args, RosTestContext, wait_for,
                         write_string_bag)

DEADLINE_S = 60.0
START_S = 30.0      # a refusal comes within seconds; a node that runs instead is killed


@pytest.fixture(scope='module')
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp('startup')
    bag = write_string_bag(folder / 'strings', {'/a': 3})
    typo = folder / 'typo.yaml'
    typo.write_text('teach:\n  ros__parameters:\n    prune_levle: 3\n    compass: none\n'
                    '    map_frmae: map\n')
    directory = folder / 'a_folder'
    directory.mkdir()
    return {'folder': folder, 'bag': bag, 'typo': typo, 'directory': directory}


def refusal(name: str, args: list[str]) -> tuple[int, str]:
    """Run the installed executable ``name``; return its exit code and its output."""
    try:
        done = subprocess.run([str(executable(name)), *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                              timeout=START_S, text=True)
    except subprocess.TimeoutExpired as expired:
        pytest.fail(f'{name} {args} started instead of refusing: {expired.output!r}')
    return done.returncode, done.stdout


CASES = [
    # (executable, arguments (files: {name} from the fixture), words the one line must hold)
    ('teach', ['-p', 'map_path:={folder}/missing/route.ltmap'],
     ["'map_path'", 'missing', 'does not exist']),
    ('teach', ['-p', 'map_path:={directory}'], ["'map_path'", 'is a folder']),
    ('teach', ['-p', 'map_path:={folder}/route.ltmap', '-p', 'image_topic:=/cam era'],
     ["'image_topic'", "'/cam era'", 'not a valid topic name']),
    ('teach', ['-p', 'map_path:={folder}/route.ltmap', '-p', 'odom_topic:=2odom'],
     ["'odom_topic'", "'2odom'", 'must not start with a number']),
    ('teach', ['--params-file', '{folder}/nope.yaml'], ['--params-file', 'nope.yaml',
                                                        'does not exist']),
    ('teach', ['--params-file', '{directory}'], ['--params-file', 'is not a file']),
    ('teach', ['-p', 'map_path:={folder}/route.ltmap', '-p', 'camera_yaml:={folder}/cam.yaml'],
     ['cam.yaml', 'cannot read']),
    ('teach', ['-p', 'map_path:={folder}/route.ltmap', '-p', 'prune_level:=-3'],
     ["'prune_level'"]),
    ('repeat', ['-p', 'cmd_vel_topic:=cmd vel'], ["'cmd_vel_topic'", 'not a valid topic name']),
    ('repeat', ['-p', 'map_path:={folder}/none.ltmap'], ['none.ltmap', 'cannot read']),
    ('repeat', ['--params-file', '{folder}/nope.yaml'], ['--params-file', 'does not exist']),
    ('replay', ['-p', 'bag:={folder}/no_bag'], ['no_bag']),
    ('replay', ['-p', 'bag:={bag}', '-p', "remap:=['/a:=/a/{{x']"],
     ["'remap'", "'/a/{x'", 'not a valid topic name']),
    ('simulate', ['--params-file', '{folder}/nope.yaml'], ['--params-file', 'does not exist']),
]


@pytest.mark.parametrize('name, args, words', CASES,
                         ids=[f'{c[0]}-{i}' for i, c in enumerate(CASES)])
def test_a_refusal_at_start_up_is_one_line_naming_the_input(
        files: dict[str, Path], name: str, args: list[str], words: list[str]) -> None:
    args = ['--ros-args', *(a.format(**files) for a in args)]
    code, output = refusal(name, args)
    lines = [line for line in output.splitlines() if line.strip()]
    assert code != 0, output
    assert 'Traceback' not in output, output
    assert len(lines) == 1 and 'cannot start' in lines[0], output
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_unknown_parameters_are_warned_about_one_by_one(files: dict[str, Path],
                                                        tmp_path: Path) -> None:
    args = ['--params-file', str(files['typo']), '-p', f'map_path:={tmp_path / "m.ltmap"}']
    with RosTestContext() as ros:
        states = Collector(ros.node('typo_client'), String, '/teach/state', latched_qos())
        with NodeProcess('teach', ['--ros-args', *args], tmp_path) as teach:
            state = states.wait_until(lambda m: True, DEADLINE_S)
            assert state is not None, teach.output()
            assert parse_json_message(state)['unknown_parameters'] == ['map_frmae',
                                                                       'prune_levle']
            assert teach.stop() == 0
    warnings = [line for line in teach.output().splitlines() if 'unknown parameter' in line]
    assert len(warnings) == 2, teach.output()
    assert "'prune_levle'" in warnings[1] and "did you mean 'prune_level'" in warnings[1]
    assert "'map_frmae'" in warnings[0] and "'map_frame'" in warnings[0]


@pytest.fixture(scope='module')
def images(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    """Return the camera and the first images of a small generated bag (half-size camera)."""
    from rclpy.serialization import deserialize_message
    bag = tmp_path_factory.mktemp('fallback') / 'bag'
    assert ltmap(['make-bag', '--out', str(bag), '--seed', '4', '--route', 'straight',
                  '--length-m', '3', '--rate', '2.5', '--scale', '0.5', '--quiet']) == 0
    with BagReader(bag) as reader:
        return bag / 'camera.yaml', [deserialize_message(raw.data, Image)
                                     for raw in reader.messages(topics=['/camera/image_raw'])][:4]


@pytest.fixture
def ros() -> Iterator[RosTestContext]:
    with RosTestContext() as context:
        yield context


def test_a_save_that_fails_at_shutdown_goes_to_a_fallback_path(
        images: tuple[Path, list[Any]], ros: RosTestContext, tmp_path: Path) -> None:
    camera, frames = images
    out = tmp_path / 'out'
    out.mkdir()
    rescue = tmp_path / 'rescue'
    rescue.mkdir()
    args = ros_args(parameters={'map_path': str(out / 'route.ltmap'), 'compass': 'none',
                                'camera_yaml': str(camera),
                                'image_reliability': 'reliable', 'orb_n_features': 300,
                                'orb_edge_threshold': 15, 'orb_patch_size': 15})
    helper = ros.node('fallback_feeder')
    states = Collector(helper, String, '/teach/state', latched_qos())
    publisher = helper.create_publisher(Image, '/camera/image_raw', image_qos('reliable'))
    with NodeProcess('teach', args, tmp_path, env={'ROS_HOME': str(rescue)}) as teach:
        assert wait_for(lambda: publisher.get_subscription_count() > 0, DEADLINE_S), \
            teach.output()
        for msg in frames:
            publisher.publish(msg)
        assert states.wait_until(lambda m: parse_json_message(m)['frames'] == len(frames),
                                 DEADLINE_S) is not None, (states.last(), teach.output())
        shutil.rmtree(out)
        out.write_text('the folder is gone: a file stands in its place\n')
        assert teach.stop() == 0, teach.output()
    rescued = sorted(rescue.glob('route.rescued-*.ltmap'))
    assert len(rescued) == 1, (os.listdir(rescue), teach.output())
    assert LandmarkTree.load(rescued[0]).stats().viewframes >= 1
    errors = [line for line in teach.output().splitlines() if 'saved it to' in line]
    assert len(errors) == 1 and str(rescued[0]) in errors[0] and \
        str(out / 'route.ltmap') in errors[0], teach.output()
