"""The test tiers: conftest.py marks each module ``ros`` or ``slow`` by the rule of tiers.py."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys

import pytest

from tiers import module_tiers, SLOW_MODULES

TEST_DIR = Path(__file__).resolve().parent
TIMEOUT_S = 120.0


def test_every_slow_module_exists() -> None:
    # A renamed module would silently leave the slow tier and slow down `make test-fast`.
    missing = sorted(name for name in SLOW_MODULES if not (TEST_DIR / f'{name}.py').is_file())
    assert not missing, f'SLOW_MODULES names test modules that do not exist: {missing}'


@pytest.mark.parametrize(('source', 'tiers'), [
    ('import math\n\nimport numpy as np\n', set()),
    ('def test_x():\n    from std_msgs.msg import String\n', {'ros'}),
    ('import rclpy.node\n', {'ros'}),
    ('from rcl_interfaces.srv import GetParameters\n', {'ros'}),
    ('from ltmap_ros import ros\n', {'ros'}),
    ('from ltmap_ros.ros.processes import NodeProcess\n', {'ros'}),
    ('from ros_support import Harness\n', {'ros'}),
    ('from ltmap_ros.bag.messages import decode\nfrom ltmap_ros.core import tree\n', set()),
])
def test_a_module_is_ros_when_it_imports_the_ros_runtime(
        tmp_path: Path, source: str, tiers: set[str]) -> None:
    path = tmp_path / 'test_fake.py'
    path.write_text(source, encoding='utf-8')
    assert module_tiers(path) == tiers


def test_the_real_modules_land_in_their_tiers() -> None:
    assert module_tiers(TEST_DIR / 'test_tree.py') == set()
    assert module_tiers(TEST_DIR / 'test_teach_node.py') == {'ros'}
    assert module_tiers(TEST_DIR / 'test_closed_loop.py') == {'ros', 'slow'}
    assert module_tiers(TEST_DIR / 'test_evaluate.py') == {'slow'}


def test_the_fast_selection_collects_only_the_unit_tier() -> None:
    # What `make test-fast` selects, collected by pytest itself through conftest.py's hook.
    modules = [f'test/{name}.py' for name in ('test_tree', 'test_teach_node', 'test_evaluate')]
    result = subprocess.run(
        [sys.executable, '-m', 'pytest', '-p', 'no:cacheprovider', '--collect-only', '-q',
         '-m', 'not ros and not slow', *modules], cwd=TEST_DIR.parent, capture_output=True,
        text=True, timeout=TIMEOUT_S, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    collected = [line for line in result.stdout.splitlines() if '::' in line]
    assert collected, result.stdout
    assert {line.split('::')[0] for line in collected} == {'test/test_tree.py'}, result.stdout
