"""The GPU latency bench's CPU path: scaled-down Qwen2.5-VL and Mllama through the real
TransformersBackend, one short N = 5 plan each, and a table whose figures hang together."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest
import torch

from offemma_planner.backends.images import DEFAULT_MAX_PIXELS, fitted_size


def load_bench(repo_root: Path) -> ModuleType:
    """The script as a module, in this process (transformers is imported once per session)."""
    path = repo_root / 'bench' / 'bench_gpu_latency.py'
    spec = importlib.util.spec_from_file_location('bench_gpu_latency', path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_smoke_shape_plans_with_both_families(repo_root: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    if torch.cuda.is_available():
        pytest.skip('this test checks the CPU smoke path; on CUDA the bench runs full size')
    bench = load_bench(repo_root)
    out = tmp_path / 'figures.json'
    # N = 2 and no warm-up keep it short on a shared CPU; the full run's N = 5 is the default
    assert bench.main(['--samples', '2', '--new-tokens', '2', '--repeats', '1', '--warmups', '0',
                       '--frames', '2', '--json', str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    table = [line for line in printed if line.startswith('| ') and '(smoke)' in line]
    assert [line.split('|')[1].strip() for line in table] == [
        'Qwen2.5-VL-7B (smoke)', 'Llama-3.2-11B-Vision (smoke)']
    across = [line for line in printed if line.startswith('| ') and line.endswith('x |')]
    assert len(across) == 2  # the frames-in-one-call table, a row per model
    figures = json.loads(out.read_text())
    assert (figures['shape'], figures['samples'], figures['dtype']) == ('smoke', 2, 'float32')
    sent = list(fitted_size(1920, 1200, DEFAULT_MAX_PIXELS))
    for row in figures['rows']:
        assert row['image_sent'] == sent  # the frame as the backend cuts it
        assert row['prompt_tokens'] > 100  # the project's cot-sc prompt, not a stub
        assert 0 < row['params_b'] < 0.01  # scaled down
        assert row['prefill_ms'][0] > 0 and row['plan_ms'][0] > 0
        assert len(row['batched_ms']) == 1 and row['batched_ms'][0] > 0


def test_full_shape_is_refused_without_cuda(repo_root: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    if torch.cuda.is_available():
        pytest.skip('CUDA is present: full size is allowed')
    bench = load_bench(repo_root)
    with pytest.raises(SystemExit) as exit_info:
        bench.main(['--shape', 'full'])
    assert exit_info.value.code == 2
    assert 'needs a CUDA GPU' in capsys.readouterr().err


def test_full_shapes_are_the_released_sizes(repo_root: Path, tmp_path: Path) -> None:
    """The full configs, instantiated without memory (meta device), have the released models'
    parameter counts: about 8.3 B (Qwen2.5-VL-7B) and 10.7 B (Llama-3.2-11B-Vision)."""
    bench = load_bench(repo_root)
    counts = {}
    for family, write in (('qwen2_5_vl', bench.write_qwen), ('mllama', bench.write_mllama)):
        directory = tmp_path / family
        directory.mkdir()
        write(directory, 'full')
        config = bench.transformers.AutoConfig.from_pretrained(directory)
        with torch.device('meta'):
            model = bench.transformers.AutoModelForImageTextToText.from_config(config)
        counts[family] = sum(p.numel() for p in model.parameters()) / 1e9
    assert 8.2 < counts['qwen2_5_vl'] < 8.4
    assert 10.5 < counts['mllama'] < 10.8
