"""Small generated bags shared by the replay tests (rendered at 240x150 for speed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from offemma_planner.replay.make_bag import BagSpec, make_bag

SMALL = {'width': 240, 'height': 150}


@pytest.fixture(scope='session')
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp('bags')


@pytest.fixture(scope='session')
def small_ros1_bag(bag_dir: Path) -> Path:
    return make_bag(bag_dir / 'small.bag', BagSpec(fmt='ros1', frames=6, compression='lz4',
                                                   **SMALL)).path


@pytest.fixture(scope='session')
def small_mcap_bag(bag_dir: Path) -> Path:
    return make_bag(bag_dir / 'small_mcap', BagSpec(fmt='mcap', frames=6, **SMALL)).path
