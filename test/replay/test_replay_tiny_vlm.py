"""A real VLM through the whole graph: planner_node loads a tiny random-weight Qwen2.5-VL
through the transformers backend (as it would load Qwen2.5-VL-7B-Instruct), the model's
garbage replies reach the parser, and the replay counts every frame as a parse failure:
none is skipped, none crashes a node."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from test_replay_e2e import SMALL, replay_cmd, run_replay

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.report import read_frames

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _tiny_models():
    path = Path(__file__).resolve().parents[1] / 'planner' / 'tiny_models.py'
    spec = importlib.util.spec_from_file_location('offemma_test_tiny_models', path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tiny_qwen_in_the_planner_node_counts_every_frame(tmp_path: Path) -> None:
    model_dir = _tiny_models().build_tiny_qwen2_5_vl(tmp_path / 'tiny-qwen')
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=3, rate_hz=2.0,
                                                 drive='arc', **SMALL)).path
    out = tmp_path / 'out'
    result = run_replay(replay_cmd(
        bag, out, '--backend', 'transformers', '--model', str(model_dir), '--samples', '3',
        '--set', 'planner_node:generation.max_new_tokens=16',
        '--set', 'planner_node:transformers.device_map=cpu'), timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'transformers' in result.stdout        # the printed table names the backend
    report = json.loads((out / 'report.json').read_text())
    assert report['backend'] == 'transformers'
    assert report['frames_total'] == 3
    assert report['failures'] == 3 and report['failure_rate'] == 1.0
    assert report['parse_failures'] == 3
    frames = read_frames(out / 'frames.jsonl')
    assert [f['index'] for f in frames] == [0, 1, 2]
    for frame in frames:
        assert frame['status'] == 'failure'
        assert frame['failure'].startswith('no_valid_chain'), frame['failure']
