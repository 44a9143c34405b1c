"""A small source bag and a small suite built from it, shared by the scenario tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.scenario.cli import main as scenario_main


@pytest.fixture(scope='session')
def source_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An arc drive (3 m/s, 0.05 1/m), 20 frames at 10 Hz, 240x150, as the sample bag is."""
    out = tmp_path_factory.mktemp('scenario_source') / 'arc.bag'
    return make_bag(out, BagSpec(fmt='ros1', frames=20, compression='lz4', width=240,
                                 height=150, seed=3)).path


@pytest.fixture(scope='session')
def suite(tmp_path_factory: pytest.TempPathFactory, source_bag: Path) -> Path:
    """One case of each scene type (procedural sprites), built through the CLI."""
    out = tmp_path_factory.mktemp('suite') / 'suite'
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--cases-per-type',
                          '1', '--seed', '7']) == 0
    return out


@pytest.fixture(scope='session')
def straight_suite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Static cases on a straight drive: the obstacle stands straight ahead, wholly in view."""
    folder = tmp_path_factory.mktemp('straight')
    bag = make_bag(folder / 'straight.bag', BagSpec(fmt='ros1', frames=12, compression='lz4',
                                                    width=240, height=150, drive='straight',
                                                    seed=5)).path
    out = folder / 'suite'
    assert scenario_main(['build', str(out), '--from', str(bag), '--types', 'static,sudden',
                          '--cases-per-type', '2', '--seed', '3', '--frames', '6',
                          '--format', 'mcap']) == 0
    return out
