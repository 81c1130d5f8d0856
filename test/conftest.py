"""Shared pytest set-up: isolated DDS per worker, the real data folder, fixed seeds."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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
