"""Test-wide settings: an isolated ROS 2 domain, the path of the shared RELLIS frame and the
small generated bags that the evaluation and replay tests share (240x150 for speed)."""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_EXAMPLE = REPO.parent / 'shared' / 'data' / 'rellis3d-example'
SMALL_BAG = {'width': 240, 'height': 150}



def _claim_ros_domain() -> int:
    """A ROS domain (1-100) that no other run of this suite on the machine holds: each run
    takes an exclusive lock on one lock file per domain and keeps it until it exits."""
    domains = list(range(1, 101))
    random.Random(os.getpid()).shuffle(domains)
    for domain in domains:
        path = Path(tempfile.gettempdir()) / f'offemma-test-ros-domain-{domain}.lock'
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _HELD_DOMAIN_LOCKS.append(fd)   # released by the OS when this process ends
        return domain
    return domains[0]   # a hundred runs at once: share one


_HELD_DOMAIN_LOCKS: list[int] = []

# Every test run gets its own DDS domain (never the user's: a vehicle stack may run there)
# and discovers peers on localhost only, so parallel runs and other machines never see each
# other. Child processes inherit these.
os.environ['ROS_DOMAIN_ID'] = str(_claim_ros_domain())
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


@pytest.fixture(scope='session')
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp('bags')


@pytest.fixture(scope='session')
def small_ros1_bag(bag_dir: Path) -> Path:
    from offemma_planner.evaluation.make_bag import BagSpec, make_bag
    return make_bag(bag_dir / 'small.bag', BagSpec(fmt='ros1', frames=6, compression='lz4',
                                                   **SMALL_BAG)).path


@pytest.fixture(scope='session')
def small_mcap_bag(bag_dir: Path) -> Path:
    from offemma_planner.evaluation.make_bag import BagSpec, make_bag
    return make_bag(bag_dir / 'small_mcap', BagSpec(fmt='mcap', frames=6, **SMALL_BAG)).path
