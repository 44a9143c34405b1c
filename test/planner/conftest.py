"""Planner-test fixtures: the tiny random-weight checkpoints, built once per session."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fake_openai import fake_server  # noqa: F401 - the fixture, for the backends and planning tests
from tiny_models import build_tiny_mllama, build_tiny_qwen2_5_vl


@pytest.fixture(scope='session')
def tiny_qwen_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A save_pretrained directory of a tiny random Qwen2.5-VL."""
    if importlib.util.find_spec('torchvision') is None:
        pytest.fail(
            'torchvision is not installed: transformers 5.27 builds every Qwen2.5-VL processor '
            'with a torchvision-backed video processor, so Qwen2.5-VL (the default model) cannot '
            'load without it. Install torchvision (0.29.2 matches torch 2.15).'
        )
    return build_tiny_qwen2_5_vl(tmp_path_factory.mktemp('tiny-qwen2_5_vl'))


@pytest.fixture(scope='session')
def tiny_mllama_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A save_pretrained directory of a tiny random Mllama (Llama-3.2-Vision)."""
    return build_tiny_mllama(tmp_path_factory.mktemp('tiny-mllama'))
