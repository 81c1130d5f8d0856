"""``ltmap make-bag`` and ``ltmap bag-info`` as a user runs them."""

from __future__ import annotations

from collections import Counter
import io
import json
from pathlib import Path

import pytest

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.cli import main
from ltmap_ros.cli.make_bag import ProgressBar, WORLD_CHOICES
from ltmap_ros.param_files import default_camera_yaml

SMALL = ['--route', 'straight', '--length-m', '1.5', '--rate', '4', '--state-rate', '10',
         '--scale', '0.25', '--quiet']


def run_json(capsys: pytest.CaptureFixture, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_make_bag_then_bag_info(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / 'bag'
    made = run_json(capsys, ['make-bag', '--out', str(out), '--seed', '3', '--json'] + SMALL)
    assert (out / 'metadata.yaml').is_file() and (out / 'camera.yaml').is_file()
    assert len(list(out.glob('*.mcap'))) == 1
    info = run_json(capsys, ['bag-info', str(out), '--json'])
    assert set(info) == {'messages', 'duration_s', 'topics'}
    assert info['topics']['/camera/image_raw'] == {'type': 'sensor_msgs/msg/Image',
                                                   'count': made['frames']}
    assert info['topics']['/odom']['type'] == 'nav_msgs/msg/Odometry'
    assert info['topics']['/imu']['type'] == 'sensor_msgs/msg/Imu'
    with BagReader(out) as reader:  # the counts bag-info prints are the iterated ones
        counted = Counter(m.topic for m in reader.messages())
    assert {name: t['count'] for name, t in info['topics'].items()} == dict(counted)
    assert info['messages'] == sum(counted.values())
    assert info['duration_s'] == pytest.approx(made['duration_s'])
    # the human table lists every topic
    assert main(['bag-info', str(out)]) == 0
    table = capsys.readouterr().out
    assert all(topic in table for topic in counted) and 'duration:' in table


def test_make_bag_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / 'bag').mkdir()
    assert main(['make-bag', '--out', str(tmp_path / 'bag')] + SMALL) == 1
    assert 'refusing to overwrite' in capsys.readouterr().err
    assert list((tmp_path / 'bag').iterdir()) == []


def test_make_bag_compressed_and_route_file(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    route = tmp_path / 'route.csv'
    route.write_text('0, 0\n1, 0\n2, 0.5\n')
    out = tmp_path / 'bag'
    made = run_json(capsys, ['make-bag', '--out', str(out), '--compressed', '--json',
                             '--route', str(route), '--length-m', '1.0', '--rate', '4',
                             '--state-rate', '10', '--scale', '0.25', '--quiet'])
    assert made['route_length_m'] == pytest.approx(1.0)
    info = run_json(capsys, ['bag-info', str(out), '--json'])
    assert info['topics']['/camera/image_raw']['type'] == 'sensor_msgs/msg/CompressedImage'
    assert main(['make-bag', '--out', str(tmp_path / 'other'), '--route', 'nowhere.csv']) == 1
    assert 'neither' in capsys.readouterr().err


def test_make_bag_indoor_world(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import numpy as np
    import yaml

    from ltmap_ros.bag.messages import image_from_message
    from ltmap_ros.synth.world import WORLD_KINDS

    assert WORLD_CHOICES == WORLD_KINDS
    first = {}
    for world in ('street', 'indoor'):
        out = tmp_path / world
        made = run_json(capsys, ['make-bag', '--out', str(out), '--seed', '3', '--json',
                                 '--world', world] + SMALL)
        assert made['world'] == world
        assert yaml.safe_load((out / 'synthetic.yaml').read_text())['world'] == world
        with BagReader(out) as reader:
            message = next(m for m in reader.messages() if m.topic == '/camera/image_raw')
            first[world] = image_from_message(message, message.type)
    assert first['street'].shape == first['indoor'].shape
    assert np.mean(first['street'] != first['indoor']) > 0.2   # another scene, not noise
    with pytest.raises(SystemExit) as refused:
        main(['make-bag', '--out', str(tmp_path / 'cave'), '--world', 'cave'])
    assert refused.value.code == 2 and 'invalid choice' in capsys.readouterr().err


def test_bag_info_on_the_shared_bags(shared_data: Path, capsys: pytest.CaptureFixture) -> None:
    info = run_json(capsys, ['bag-info', str(shared_data / 'bags' / 'nav2_turtlebot'),
                             '--json'])
    assert {name: t['count'] for name, t in info['topics'].items()} == {
        '/odom': 2639, '/tf': 5422, '/tf_static': 1, '/amcl_pose': 135}
    assert info['messages'] == 8197
    for name in ('split_bag', 'many_types_dummy_images', 'cdr_test'):
        assert main(['bag-info', str(shared_data / 'bags' / name), '--count']) == 0
    assert 'counted' in capsys.readouterr().out


def test_bag_info_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(['bag-info', str(tmp_path / 'missing')]) == 1
    assert 'no such bag' in capsys.readouterr().err


def test_progress_bar_lines() -> None:
    stream = io.StringIO()
    bar = ProgressBar(stream, 'x:')
    for done in range(1, 21):
        bar(done, 20)
    lines = stream.getvalue().splitlines()
    assert lines[-1].startswith('100%') and '20/20' in lines[-1]
    assert 5 <= len(lines) <= 12  # about one line per 10 % when not on a terminal
    assert default_camera_yaml().name == 'camera_catadioptric.yaml'
