"""Shared pytest set-up: isolated DDS per worker, the real data folder, fixed seeds, tiers.

Test tiers: every test gets its module's markers, set here at collection (registered in
``setup.cfg``), so that ``make test-fast`` (``-m 'not ros and not slow'``) runs the unit tier:

- ``ros``: the module imports the ROS runtime: ``rclpy``, a ROS interface package (``*_msgs``,
  ``*_srvs``, ``*_interfaces``), ``ltmap_ros.ros`` or the test helper ``ros_support``, anywhere
  in the file (read with ``ast``). These tests start nodes, DDS participants or the installed
  executables, and need ``source install/setup.bash``.
- ``slow``: the module is in ``tiers.SLOW_MODULES``: closed-loop runs, the demo, the paper's
  evaluation end to end.

``make test`` runs every tier.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tiers import module_tiers

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / 'shared' / 'data'

# Each pytest process (every xdist worker) and its children get their own DDS domain, so
# parallel workers, and other test runs on the same machine, never see each other's topics.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 200)
os.environ.setdefault('MPLBACKEND', 'Agg')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # BLAS threads on 2 busy cores: 50x slower


@pytest.fixture(scope='session')
def shared_data() -> Path:
    """Return ``../shared/data``, or skip the test where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f'real test material not present at {SHARED_DATA}')
    return SHARED_DATA


@pytest.fixture
def rng():
    """Return a numpy Generator with a fixed seed."""
    import numpy as np
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test with its module's tiers."""
    for item in items:
        for tier in sorted(module_tiers(Path(str(item.path)))):
            item.add_marker(getattr(pytest.mark, tier))
