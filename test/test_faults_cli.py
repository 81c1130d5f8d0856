"""Every refusal of an ``ltmap`` command is one line naming the input and the reason (issue 12).

Each subcommand runs as ``python -m ltmap_ros.cli ...`` in a subprocess with bad input: a
missing file, a corrupt map, a corrupt bag, a bad parameter file, bad values. It must exit
non-zero with exactly one line on stderr that names the input and says what is wrong, and no
traceback.
"""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from ltmap_ros.core import LandmarkTree, TreeConfig, Viewframe

REPO = Path(__file__).resolve().parents[1]


def ltmap(*args: str, cwd: Path = REPO, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``python -m ltmap_ros.cli ARGS``; return the finished process (text output)."""
    return subprocess.run([sys.executable, '-m', 'ltmap_ros.cli', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def files(tmp_path_factory) -> dict[str, Path]:
    """Return bad (and a few good) inputs: maps, bags, parameter files, camera files."""
    root = tmp_path_factory.mktemp('inputs')
    rng = np.random.default_rng(3)
    tree = LandmarkTree(TreeConfig(max_hamming=30, max_angle=0.05, dimension=2))
    for k in range(3):
        bearings = rng.standard_normal((8, 3))
        bearings[:, 2] = 0.0
        bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
        tree.insert(Viewframe(bearings, rng.integers(0, 256, (8, 32), dtype=np.uint8),
                              stamp=float(k), position=[float(k), 0.0, 0.0]))
    good_map = root / 'good.ltmap'
    tree.save(good_map)
    data = bytearray(good_map.read_bytes())
    data[len(data) // 2] ^= 0xFF
    paths = {'good_map': good_map, 'root': root}
    paths['corrupt_map'] = root / 'corrupt.ltmap'
    paths['corrupt_map'].write_bytes(bytes(data))
    paths['cut_map'] = root / 'cut.ltmap'
    paths['cut_map'].write_bytes(bytes(data[:100]))
    from test_faults_mapfile import members_of, npy_claiming, sealed
    bomb = members_of(tree)
    bomb['bearings'] = npy_claiming((10**13, 3), '<f4', b'\0' * 96)
    paths['bomb_map'] = root / 'bomb.ltmap'
    paths['bomb_map'].write_bytes(sealed(bomb))
    paths['text_map'] = root / 'notes.ltmap'
    paths['text_map'].write_text('not a map\n')
    paths['missing'] = root / 'missing.ltmap'
    paths['junk_mcap'] = root / 'junk.mcap'
    paths['junk_mcap'].write_bytes(b'\x89MCAP0\r\n' + bytes(range(256)) * 8)
    paths['text_bag'] = root / 'bag.txt'
    paths['text_bag'].write_text('hello\n')
    paths['empty_folder'] = root / 'empty'
    paths['empty_folder'].mkdir()
    paths['bad_metadata'] = root / 'badmeta'
    paths['bad_metadata'].mkdir()
    (paths['bad_metadata'] / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    paths['bad_yaml'] = root / 'bad.yaml'
    paths['bad_yaml'].write_text('teach:\n  ros__parameters: {max_entries: [1, 2\n')
    paths['list_yaml'] = root / 'list.yaml'
    paths['list_yaml'].write_text('- 1\n- 2\n')
    paths['bad_value_yaml'] = root / 'value.yaml'
    paths['bad_value_yaml'].write_text(
        'teach:\n  ros__parameters:\n    tree_max_angle_deg: -3.0\n')
    paths['bad_camera'] = root / 'bad_camera.yaml'
    paths['bad_camera'].write_text('model: unified\nwidth: -5\n')
    paths['nested_yaml'] = root / 'nested.yaml'
    paths['nested_yaml'].write_text('teach: ' + '[' * 100_000)
    paths['route_file'] = root / 'route.txt'
    paths['route_file'].write_text('0 0\n1 nope\n')
    return paths


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    """Return a small good recording: a few 160 x 160 px images, to give bad parameters."""
    folder = tmp_path_factory.mktemp('bag') / 'bag'
    done = ltmap('make-bag', '--out', str(folder), '--seed', '3', '--route', 'straight',
                 '--length-m', '2', '--rate', '2', '--scale', '0.25', '--quiet')
    assert done.returncode == 0, done.stderr
    return folder


NESTED = pytest.mark.xfail(strict=True, reason='the parameter, camera and route loaders '
                           '(params.py, vision/camera.py, the route file) let RecursionError '
                           'out: cli.main makes it one line, but without the file name')

# (name, arguments with {placeholders} for files, what the one line must contain)
CASES = [
    # make-bag
    ('make-bag-exists', ['make-bag', '--out', '{empty_folder}'], ['{empty_folder}', 'exists']),
    ('make-bag-camera', ['make-bag', '--out', '{root}/new1', '--camera', '{missing}'],
     ['{missing}']),
    ('make-bag-bad-camera', ['make-bag', '--out', '{root}/new2', '--camera', '{bad_camera}'],
     ['{bad_camera}', 'width']),
    ('make-bag-length', ['make-bag', '--out', '{root}/new3', '--length-m', '-1'],
     ['length']),
    ('make-bag-rate', ['make-bag', '--out', '{root}/new4', '--rate', '0'], ['rate']),
    ('make-bag-route', ['make-bag', '--out', '{root}/new5', '--route', '{route_file}'],
     ['{route_file}']),
    ('make-bag-argument', ['make-bag', '--out', '{root}/new6', '--seed', 'x'],
     ['--seed', "'x'"]),
    # bag-info
    ('bag-info-missing', ['bag-info', '{missing}'], ['{missing}', 'no such']),
    ('bag-info-junk', ['bag-info', '{junk_mcap}'], ['{junk_mcap}']),
    ('bag-info-text', ['bag-info', '{text_bag}'], ['{text_bag}', 'not a bag']),
    ('bag-info-empty', ['bag-info', '{empty_folder}'], ['{empty_folder}']),
    ('bag-info-metadata', ['bag-info', '{bad_metadata}'], ['metadata.yaml']),
    # teach
    ('teach-missing', ['teach', '{missing}', '--out', '{root}/t1.ltmap'], ['{missing}']),
    ('teach-junk', ['teach', '{junk_mcap}', '--out', '{root}/t2.ltmap',
                    '--camera', '{bag}/camera.yaml'], ['{junk_mcap}']),
    ('teach-params-missing', ['teach', '{bag}', '--out', '{root}/t3.ltmap', '--params',
                              '{missing}'], ['{missing}']),
    ('teach-params-yaml', ['teach', '{bag}', '--out', '{root}/t4.ltmap', '--params',
                           '{bad_yaml}'], ['{bad_yaml}']),
    ('teach-params-list', ['teach', '{bag}', '--out', '{root}/t5.ltmap', '--params',
                           '{list_yaml}'], ['{list_yaml}']),
    ('teach-params-value', ['teach', '{bag}', '--out', '{root}/t6.ltmap', '--params',
                            '{bad_value_yaml}'], ['tree_max_angle_deg']),
    ('teach-value', ['teach', '{bag}', '--out', '{root}/t7.ltmap', '-p',
                     'tree_max_angle_deg:=999.0'], ['tree_max_angle_deg']),
    ('teach-unknown-value', ['teach', '{bag}', '--out', '{root}/t8.ltmap', '-p',
                             'no_such_parameter:=1'], ['no_such_parameter']),
    ('teach-override-syntax', ['teach', '{bag}', '--out', '{root}/t9.ltmap', '-p', 'oops'],
     ['oops']),
    ('teach-topic', ['teach', '{bag}', '--out', '{root}/t10.ltmap', '-p', 'image_topic:=/nope'],
     ['/nope']),
    ('teach-camera', ['teach', '{bag}', '--out', '{root}/t11.ltmap', '--camera',
                      '{bad_camera}'], ['{bad_camera}']),
    ('teach-camera-size', ['teach', '{bag}', '--out', '{root}/t12.ltmap', '--camera',
                           '{package_camera}'],
     ["no image of '/camera/image_raw' could be used from {bag}",
      'is 160x160 px but the camera is 640x640 px']),
    pytest.param('teach-params-nested', ['teach', '{bag}', '--out', '{root}/t13.ltmap',
                                         '--params', '{nested_yaml}'], ['{nested_yaml}'],
                 marks=NESTED),
    pytest.param('teach-camera-nested', ['teach', '{bag}', '--out', '{root}/t14.ltmap',
                                         '--camera', '{nested_yaml}'], ['{nested_yaml}'],
                 marks=NESTED),
    pytest.param('make-bag-route-nested', ['make-bag', '--out', '{root}/new7', '--route',
                                           '{nested_yaml}'], ['{nested_yaml}'], marks=NESTED),
    ('teach-exists', ['teach', '{bag}', '--out', '{good_map}'], ['{good_map}', 'exists']),
    ('teach-out-folder', ['teach', '{bag}', '--out', '{text_bag}/x.ltmap', '--force'],
     ['{text_bag}']),
    # info
    ('info-missing', ['info', '{missing}'], ['{missing}', 'cannot read']),
    ('info-corrupt', ['info', '{corrupt_map}'], ['{corrupt_map}', 'corrupted']),
    ('info-cut', ['info', '{cut_map}'], ['{cut_map}', 'truncated']),
    ('info-text', ['info', '{text_map}'], ['{text_map}', 'not an ltmap map']),
    ('info-levels', ['info', '{good_map}', '--levels', 'a,b'], ["'a'"]),
    ('info-plot', ['info', '{good_map}', '--plot', '{text_bag}/tree.png'], ['{text_bag}']),
    ('info-bomb', ['info', '{bomb_map}'], ['{bomb_map}', "array 'bearings' claims"]),
    # prune
    ('prune-missing', ['prune', '{missing}', '--level', '2', '--out', '{root}/p1.ltmap'],
     ['{missing}']),
    ('prune-corrupt', ['prune', '{corrupt_map}', '--level', '2', '--out', '{root}/p2.ltmap'],
     ['{corrupt_map}', 'corrupted']),
    ('prune-level', ['prune', '{good_map}', '--level', '0', '--out', '{root}/p3.ltmap'],
     ['level']),
    ('prune-entries', ['prune', '{good_map}', '--max-entries', '-4', '--out',
                       '{root}/p4.ltmap'], ['entries']),
    ('prune-same', ['prune', '{good_map}', '--level', '2', '--out', '{good_map}'],
     ['{good_map}']),
    ('prune-out-folder', ['prune', '{good_map}', '--level', '2', '--out',
                          '{text_bag}/p.ltmap'], ['{text_bag}']),
    # repeat-sim
    ('repeat-sim-missing', ['repeat-sim', '--map', '{missing}', '--quiet'], ['{missing}']),
    ('repeat-sim-corrupt', ['repeat-sim', '--map', '{corrupt_map}', '--quiet'],
     ['{corrupt_map}', 'corrupted']),
    ('repeat-sim-params', ['repeat-sim', '--map', '{good_map}', '--params', '{bad_yaml}',
                           '--quiet'], ['{bad_yaml}']),
    ('repeat-sim-value', ['repeat-sim', '--map', '{good_map}', '-p', 'max_linear_speed:=-1',
                          '--quiet'], ['max_linear_speed']),
    ('repeat-sim-seeds', ['repeat-sim', '--seeds', '9-x', '--quiet'], ['9-x']),
    ('repeat-sim-workdir', ['repeat-sim', '--seeds', '0', '--workdir', '{text_bag}/w',
                            '--quiet'], ['{text_bag}/w', 'Not a directory']),
    # evaluate
    ('evaluate-seeds', ['evaluate', '--seeds', '0'], ['seeds']),
    ('evaluate-levels', ['evaluate', '--prune-levels', 'x', '--seeds', '1'], ['x']),
    ('evaluate-noise', ['evaluate', '--noise-var-deg2', '-1', '--seeds', '1'], ['noise']),
    ('evaluate-out', ['evaluate', '--seeds', '1', '--out', '{text_bag}/e', '--quiet'],
     ['{text_bag}/e', 'Not a directory']),
    # demo
    ('demo-fraction', ['demo', '--budget-fraction', '2', '--out', '{root}/d1'], ['fraction']),
    ('demo-scale', ['demo', '--scale', '-1', '--out', '{root}/d2'], ['scale']),
    ('demo-out', ['demo', '--out', '{text_bag}/d', '--quick'],
     ['{text_bag}/d', 'Not a directory']),
    # bench
    ('bench-frames', ['bench', '--frames', '0'], ['frames']),
    ('bench-camera', ['bench', '--camera', '{missing}', '--frames', '2'], ['{missing}']),
]


@pytest.mark.parametrize('name, args, needles', CASES,
                         ids=[getattr(case, 'values', case)[0] for case in CASES])
def test_a_refusal_is_one_line_naming_the_input_and_the_reason(
        files: dict[str, Path], bag: Path, name: str, args: list[str],
        needles: list[str]) -> None:
    values = {key: str(value) for key, value in files.items()}
    values['bag'] = str(bag)
    values['package_camera'] = str(REPO / 'config' / 'camera_catadioptric.yaml')
    done = ltmap(*[arg.format(**values) for arg in args])
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert 'Traceback' not in done.stderr, done.stderr
    assert done.returncode != 0, f'accepted: {done.stdout}{done.stderr}'
    assert len(lines) == 1, done.stderr
    line = lines[0]
    assert line.startswith(f'ltmap {args[0]}: '), line
    for needle in needles:
        assert needle.format(**values) in line, line
