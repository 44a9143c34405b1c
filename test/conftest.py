"""Test-wide settings: an isolated ROS 2 domain and the path of the shared RELLIS frame."""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_EXAMPLE = REPO.parent / 'shared' / 'data' / 'rellis3d-example'

# Every test run gets its own DDS domain and discovers peers on localhost only, so parallel
# runs (and other machines) never see each other. Child processes inherit these.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(1, 100)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
os.environ.setdefault('HF_HUB_OFFLINE', '1')
os.environ.setdefault('TRANSFORMERS_OFFLINE', '1')


@pytest.fixture(scope='session')
def rellis_example() -> Path:
    """The real RELLIS-3D frame and label from ../shared; skipped only where it is absent."""
    if not SHARED_EXAMPLE.is_dir():
        pytest.skip(f'shared RELLIS-3D example not present at {SHARED_EXAMPLE}')
    return SHARED_EXAMPLE


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO
