"""offemma-segment on good and broken files, as a user runs it (the console script)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from offemma_msgs_py.legend import load_legend

from .conftest import make_scene

SCRIPT = Path(sys.executable).with_name('offemma-segment')


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, '-m',
                                                      'offemma_segment.cli']
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=120,
                          check=False)


def test_good_and_broken_files(tmp_path: Path) -> None:
    good = tmp_path / 'scene.png'
    cv2.imwrite(str(good), cv2.cvtColor(make_scene().rgb, cv2.COLOR_RGB2BGR))
    also_good = tmp_path / 'other.jpg'
    cv2.imwrite(str(also_good), cv2.cvtColor(make_scene(seed=2).rgb, cv2.COLOR_RGB2BGR))
    broken = tmp_path / 'broken.jpg'
    broken.write_bytes(b'\xff\xd8\xff\xe0 this is not really a jpeg')
    missing = tmp_path / 'missing.png'
    out = tmp_path / 'out'
    proc = run_cli(str(good), str(broken), str(missing), str(also_good), '--out', str(out))
    assert proc.returncode == 1, proc.stderr
    assert 'broken.jpg' in proc.stderr and 'missing.png' in proc.stderr
    assert 'scene.png' not in proc.stderr
    legend = load_legend('legend.yaml')
    for stem in ('scene', 'other'):
        labels = cv2.imread(str(out / f'{stem}_labels.png'), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(out / f'{stem}_mask.png'))[:, :, ::-1]
        overlay = cv2.imread(str(out / f'{stem}_overlay.png'))
        assert labels.shape == (300, 480) and labels.dtype == np.uint8
        assert np.array_equal(mask, legend.colorize(labels))
        assert overlay.shape == (300, 480, 3)
        assert {legend.by_id(int(i)).name for i in np.unique(labels)} >= {
            'sky', 'grass', 'dirt_mud', 'puddle', 'obstacle'}
    assert not list(out.glob('broken_*')) and not list(out.glob('missing_*'))


def test_all_good_exits_zero(tmp_path: Path) -> None:
    good = tmp_path / 'a.png'
    cv2.imwrite(str(good), make_scene(width=160, height=100).rgb)
    proc = run_cli(str(good), '--out', str(tmp_path / 'o'), '--quiet')
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / 'o' / 'a_overlay.png').is_file()


def test_bad_params_is_a_clear_error(tmp_path: Path) -> None:
    params = tmp_path / 'p.yaml'
    params.write_text("segment_node:\n  ros__parameters:\n    stage1.backend: segformer\n"
                      "    stage1.weights: /nonexistent/model\n")
    proc = run_cli(str(tmp_path / 'x.png'), '--out', str(tmp_path), '--params', str(params))
    assert proc.returncode == 2
    assert 'stage1.weights' in proc.stderr and '/nonexistent/model' in proc.stderr


def test_directory_input_and_unwritable_out(tmp_path: Path) -> None:
    good = tmp_path / 'a.png'
    cv2.imwrite(str(good), make_scene(width=96, height=64).rgb)
    proc = run_cli(str(tmp_path), str(good), '--out', str(tmp_path / 'o'), '--quiet')
    assert proc.returncode == 1 and 'is a directory' in proc.stderr
    assert (tmp_path / 'o' / 'a_labels.png').is_file()
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    proc = run_cli(str(good), '--out', str(blocker / 'sub'))
    assert proc.returncode == 2 and 'cannot create --out' in proc.stderr


def test_a_legend_without_a_needed_label_is_a_clear_error(tmp_path: Path) -> None:
    legend = tmp_path / 'legend.yaml'
    legend.write_text('labels:\n  - {id: 0, name: unknown, color: [0, 0, 0]}\n'
                      '  - {id: 1, name: sky, color: [0, 0, 255], group: sky}\n')
    params = tmp_path / 'p.yaml'
    params.write_text(f'segment_node:\n  ros__parameters:\n    legend_file: {legend}\n')
    proc = run_cli(str(tmp_path / 'x.png'), '--out', str(tmp_path), '--params', str(params))
    assert proc.returncode == 2 and "no label 'other_traversable'" in proc.stderr
