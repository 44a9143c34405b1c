"""The built-in segmenter on the real RELLIS-3D frame: IoU floors it really reaches.

Measured (python -m offemma_segment.evaluate on frame000104): sky 0.955, traversable 0.871,
non_traversable 0.810, obstacle 0.000 (a camouflaged person: colour rules cannot see it);
grass 0.627, dirt_mud 0.068, puddle 0.506. The floors are those minus a margin of 0.05.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from offemma_segment.class_map import load_class_map
from offemma_segment.evaluate import evaluate_frame, main
from offemma_segment.pipeline import VisualPromptPipeline

STEM = 'frame000104-1581624663_149'
GROUP_FLOORS = {'sky': 0.90, 'traversable': 0.82, 'non_traversable': 0.76}
SURFACE_FLOORS = {'grass': 0.57, 'puddle': 0.45}


@pytest.fixture(scope='module')
def scores(rellis_example: Path):
    pipeline = VisualPromptPipeline()
    frame_scores, _ = evaluate_frame(pipeline, rellis_example / f'{STEM}.jpg',
                                          rellis_example / f'{STEM}.png',
                                          load_class_map('rellis_to_groups.yaml'))
    return frame_scores


@pytest.mark.parametrize(('group', 'floor'), GROUP_FLOORS.items())
def test_group_iou_floor(scores, group: str, floor: float) -> None:
    assert scores.groups[group] >= floor


@pytest.mark.parametrize(('surface', 'floor'), SURFACE_FLOORS.items())
def test_surface_iou_floor(scores, surface: str, floor: float) -> None:
    assert scores.surfaces[surface] >= floor


def test_means_and_absent_classes(scores) -> None:
    assert scores.mean(scores.groups) >= 0.60
    # the frame has no asphalt or concrete, and we predict none either
    assert scores.surfaces['other_traversable'] is None
    assert scores.surfaces['dirt_mud'] is not None
    assert scores.stage1_name == 'builtin heuristic (no trained weights)'


def test_evaluate_script_prints_the_table(rellis_example: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    overlay = tmp_path / 'overlay.png'
    code = main([str(rellis_example / f'{STEM}.jpg'), str(rellis_example / f'{STEM}.png'),
                 '--overlay', str(overlay), '--overlay-width', '320',
                 '--overlay-colours', '64', '--oracle-stage1'])
    out = capsys.readouterr().out
    assert code == 0
    assert '| group sky |' in out and '| surface puddle |' in out
    assert 'builtin heuristic (no trained weights)' in out
    # the oracle run: stage 1 from the label itself, so its groups are nearly exact (the
    # work runs at 320 px wide, so thin structures are lost in the upsampling)
    oracle = out.split('ground-truth groups (oracle stage 1)')[1]
    sky = float(oracle.split('| group sky |')[1].split('|')[0])
    assert sky > 0.95
    assert overlay.is_file() and overlay.stat().st_size > 1000
    from PIL import Image

    with Image.open(overlay) as written:
        assert written.size == (320, 200) and written.mode == 'P'


def test_evaluate_script_reports_bad_label(rellis_example: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / 'broken.png'
    broken.write_bytes(b'not a png')
    assert main([str(rellis_example / f'{STEM}.jpg'), str(broken)]) == 1
    assert 'broken.png' in capsys.readouterr().err
