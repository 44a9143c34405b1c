"""TransformersBackend on tiny random-weight Qwen2.5-VL and Mllama checkpoints (real loading)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offemma_msgs_py.config import load_node_params
from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.transformers_backend import TransformersBackend
from offemma_planner.history import EgoHistory
from offemma_planner.planner import Planner
from offemma_planner.planner_config import PlannerConfig

HISTORY = EgoHistory(
    times=(-4.0, -3.0, -2.0, -1.0, 0.0),
    speeds=(2.0, 2.1, 2.2, 2.3, 2.4),
    curvatures=(0.0, 0.01, 0.01, 0.0, -0.01),
    complete=True,
)


def make_request(samples: int = 5, **overrides: Any) -> GenerationRequest:
    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, size=(60, 80, 3), dtype=np.uint8)
    fields: dict[str, Any] = {
        'system_prompt': 'You drive an off-road vehicle.',
        'user_prompt': 'Plan the next 5 s as [(v, c), ...].',
        'images': (image,),
        'samples': samples,
        'history': HISTORY,
        'stamp': 12.5,
        'prompt_hash': 'abc123',
        'max_new_tokens': 24,
        'temperature': 0.7,
        'top_p': 0.9,
        'seed': 3,
    }
    fields.update(overrides)
    return GenerationRequest(**fields)


class CountingGenerate:
    """Wraps a model's generate to count calls and keep their keyword arguments."""

    def __init__(self, model: Any) -> None:
        self.inner = model.generate
        self.calls: list[dict[str, Any]] = []

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls.append(kwargs)
        return self.inner(*args, **kwargs)


@pytest.fixture(scope='module')
def qwen_backend(tiny_qwen_dir: Path) -> Any:
    backend = TransformersBackend(str(tiny_qwen_dir))
    yield backend
    backend.close()


@pytest.fixture(scope='module')
def mllama_backend(tiny_mllama_dir: Path) -> Any:
    backend = TransformersBackend(str(tiny_mllama_dir))
    yield backend
    backend.close()


@pytest.fixture(params=['qwen', 'mllama'])
def backend(request: pytest.FixtureRequest) -> Any:
    return request.getfixturevalue(f'{request.param}_backend')


def test_loads_real_classes(qwen_backend: TransformersBackend,
                            mllama_backend: TransformersBackend) -> None:
    assert type(qwen_backend.hf_model).__name__ == 'Qwen2_5_VLForConditionalGeneration'
    assert type(qwen_backend.processor).__name__ == 'Qwen2_5_VLProcessor'
    assert type(mllama_backend.hf_model).__name__ == 'MllamaForConditionalGeneration'
    assert type(mllama_backend.processor).__name__ == 'MllamaProcessor'
    assert qwen_backend.name == 'transformers'
    assert str(qwen_backend.hf_model.device) == 'cpu'
    assert qwen_backend.torch_dtype is not None and str(qwen_backend.torch_dtype) == 'torch.float32'


def test_n_chains_in_one_batched_call(backend: TransformersBackend,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(backend.hf_model)
    monkeypatch.setattr(backend.hf_model, 'generate', counter)
    texts = backend.generate(make_request(samples=5))
    assert len(counter.calls) == 1
    call = counter.calls[0]
    assert call['num_return_sequences'] == 5
    assert call['do_sample'] is True
    assert call['temperature'] == 0.7 and call['top_p'] == 0.9
    # The tiny checkpoints ship a near-greedy generation_config (top_k 1) as Qwen2.5-VL does;
    # the backend turns top-k off so that the N chains differ.
    assert call['top_k'] == 0
    assert call['max_new_tokens'] == 24
    assert 'pixel_values' in call  # the image reached the model
    assert len(texts) == 5 and all(isinstance(t, str) for t in texts)
    # Only the new tokens are decoded: no chat-template text comes back.
    assert not any('Plan the next 5 s' in t for t in texts)
    assert len(set(texts)) > 1  # independent samples


def test_same_seed_same_texts_other_seed_other_texts(backend: TransformersBackend) -> None:
    first = backend.generate(make_request(samples=3, seed=11))
    again = backend.generate(make_request(samples=3, seed=11))
    other = backend.generate(make_request(samples=3, seed=12))
    assert first == again
    assert first != other


def test_top_k_from_request_extra(qwen_backend: TransformersBackend,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(qwen_backend.hf_model)
    monkeypatch.setattr(qwen_backend.hf_model, 'generate', counter)
    texts = qwen_backend.generate(make_request(samples=3, extra={'top_k': 1}))
    assert counter.calls[0]['top_k'] == 1
    assert len(set(texts)) == 1  # top-k 1 is greedy: the collapse the default avoids


def test_greedy_gives_n_copies_from_one_call(qwen_backend: TransformersBackend,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(qwen_backend.hf_model)
    monkeypatch.setattr(qwen_backend.hf_model, 'generate', counter)
    texts = qwen_backend.generate(make_request(samples=4, temperature=0.0))
    assert len(counter.calls) == 1
    assert counter.calls[0]['do_sample'] is False
    assert len(texts) == 4 and len(set(texts)) == 1


def test_two_images_in_one_prompt(backend: TransformersBackend,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(backend.hf_model)
    monkeypatch.setattr(backend.hf_model, 'generate', counter)
    rng = np.random.default_rng(2)
    images = tuple(rng.integers(0, 256, size=(50, 70, 3), dtype=np.uint8) for _ in range(2))
    assert len(backend.generate(make_request(samples=2, images=images))) == 2
    assert len(counter.calls) == 1
    prompt_ids = counter.calls[0]['input_ids'][0].tolist()
    # One image marker per image: Qwen opens each with <|vision_start|>, Mllama has <|image|>.
    config = backend.hf_model.config
    marker = getattr(config, 'vision_start_token_id', None) or config.image_token_index
    assert prompt_ids.count(marker) == 2


def test_text_only_request(qwen_backend: TransformersBackend) -> None:
    texts = qwen_backend.generate(make_request(samples=2, images=()))
    assert len(texts) == 2


def test_large_image_is_resized_before_the_processor(
        tiny_qwen_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    backend = TransformersBackend(str(tiny_qwen_dir), max_image_pixels=40 * 30)
    seen: list[tuple[int, int]] = []
    processor = backend.processor
    original_call = type(processor).__call__

    def spy(self: Any, *args: Any, **kwargs: Any) -> Any:
        seen.extend(image.size for image in kwargs.get('images') or [])
        return original_call(self, *args, **kwargs)

    monkeypatch.setattr(type(processor), '__call__', spy)
    big = np.zeros((300, 400, 3), dtype=np.uint8)
    assert len(backend.generate(make_request(samples=2, images=(big,)))) == 2
    assert seen and seen[0][0] * seen[0][1] <= 40 * 30
    assert abs(seen[0][0] / seen[0][1] - 4 / 3) < 0.1
    backend.close()


def test_generation_error_becomes_backend_error(qwen_backend: TransformersBackend,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(**_: Any) -> Any:
        raise RuntimeError('CUDA out of memory (simulated)')

    monkeypatch.setattr(qwen_backend.hf_model, 'generate', broken)
    with pytest.raises(BackendError, match='out of memory'):
        qwen_backend.generate(make_request(samples=2))


def test_bad_image_is_a_backend_error(qwen_backend: TransformersBackend) -> None:
    with pytest.raises(BackendError, match='uint8'):
        qwen_backend.generate(make_request(images=(np.zeros((8, 8, 3), dtype=np.float32),)))
    with pytest.raises(BackendError, match='HxWx3'):
        qwen_backend.generate(make_request(images=(np.zeros((8, 8), dtype=np.uint8),)))
    with pytest.raises(BackendError, match='samples'):
        qwen_backend.generate(make_request(samples=0))


def test_hub_id_not_cached_offline(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv('HF_HUB_OFFLINE', '1')
    monkeypatch.setenv('HF_HOME', str(tmp_path / 'hf-home'))
    with pytest.raises(BackendError) as caught:
        TransformersBackend('Qwen/Qwen2.5-VL-7B-Instruct')
    message = str(caught.value)
    assert 'not available locally' in message
    assert 'Qwen/Qwen2.5-VL-7B-Instruct' in message
    assert 'local directory' in message


def test_bad_model_paths_and_settings(tmp_path: Path, tiny_qwen_dir: Path) -> None:
    with pytest.raises(BackendError, match='does not exist'):
        TransformersBackend(str(tmp_path / 'no' / 'such' / 'model'))
    with pytest.raises(BackendError, match=r'config\.json'):
        TransformersBackend(str(tmp_path))
    with pytest.raises(BackendError, match='dtype'):
        TransformersBackend(str(tiny_qwen_dir), dtype='int3')
    with pytest.raises(BackendError, match='empty'):
        TransformersBackend('')


def test_broken_checkpoint_is_a_backend_error(tmp_path: Path, tiny_qwen_dir: Path) -> None:
    broken = tmp_path / 'broken'
    broken.mkdir()
    for item in tiny_qwen_dir.iterdir():
        if item.name != 'model.safetensors':
            (broken / item.name).write_bytes(item.read_bytes())
    (broken / 'model.safetensors').write_bytes(b'not a safetensors file')
    with pytest.raises(BackendError, match='cannot load model'):
        TransformersBackend(str(broken))
    (broken / 'model.safetensors').unlink()  # a directory without weights
    with pytest.raises(BackendError, match='cannot load model') as caught:
        TransformersBackend(str(broken))
    assert 'not available locally' not in str(caught.value)


def test_missing_package_is_named(tiny_qwen_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import transformers

    def needs_torchvision(*_: Any, **__: Any) -> Any:
        raise ImportError('Qwen2VLVideoProcessor requires the Torchvision library but it was\n'
                          'not found in your environment.')

    monkeypatch.setattr(transformers.AutoProcessor, 'from_pretrained', needs_torchvision)
    with pytest.raises(BackendError, match=r'package it needs is missing: .*Torchvision library'
                       r' but it was not found'):
        TransformersBackend(str(tiny_qwen_dir))


def test_close_frees_and_refuses(tiny_mllama_dir: Path) -> None:
    backend = TransformersBackend(str(tiny_mllama_dir))
    backend.close()
    backend.close()  # idempotent
    with pytest.raises(BackendError, match='closed'):
        backend.generate(make_request(samples=1))


@pytest.mark.parametrize('which', ['qwen', 'mllama'])
def test_planner_counts_garbage_as_parse_failures(which: str, request: pytest.FixtureRequest,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    backend: TransformersBackend = request.getfixturevalue(f'{which}_backend')
    counter = CountingGenerate(backend.hf_model)
    monkeypatch.setattr(backend.hf_model, 'generate', counter)
    params = load_node_params('planner_node')
    params.update({'backend': 'transformers', 'model': backend.model, 'samples': 3,
                   'generation.max_new_tokens': 24})
    config = PlannerConfig.from_params(params)
    planner = Planner(config, backend)
    rgb = np.random.default_rng(1).integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    result = planner.plan([rgb], HISTORY, 100.25)
    assert len(counter.calls) == 1
    assert result.trajectory is None
    assert result.failure is not None and result.failure.startswith('no_valid_chain')
    assert len(result.chains) == 3
    assert all(chain.failure for chain in result.chains)
    assert not any(str(chain.failure).startswith('backend_error') for chain in result.chains)
    assert result.backend == 'transformers'


@pytest.mark.parametrize(('which', 'method', 'calls'), [('qwen', 'openemma', 4),
                                                    ('mllama', 'lightemma', 3)])
def test_a_chained_method_is_one_generate_call_per_call(
        which: str, method: str, calls: int, request: pytest.FixtureRequest,
        monkeypatch: pytest.MonkeyPatch) -> None:
    backend: TransformersBackend = request.getfixturevalue(f'{which}_backend')
    counter = CountingGenerate(backend.hf_model)
    monkeypatch.setattr(backend.hf_model, 'generate', counter)
    params = load_node_params('planner_node')
    params.update({'backend': 'transformers', 'model': backend.model, 'method': method,
                   'generation.max_new_tokens': 8, 'visual_prompt': 'raw'})
    planner = Planner(PlannerConfig.from_params(params), backend)
    rgb = np.random.default_rng(2).integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    result = planner.plan([rgb], HISTORY, 7.0)
    assert len(counter.calls) == calls  # each call of the chain went through the model
    (chain,) = result.chains
    assert len(chain.calls) == calls and chain.text == chain.calls[-1][1]
    assert result.failure is not None and result.failure.startswith('no_valid_chain')
    assert set(result.timings_ms) >= {f'generate.{name}' for name, _ in chain.calls}


def test_loading_falls_back_when_device_map_or_attention_cannot_apply(
        tiny_qwen_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import transformers

    auto = transformers.AutoModelForImageTextToText
    original = auto.from_pretrained
    calls: list[dict[str, Any]] = []

    def picky(source: str, **kwargs: Any) -> Any:
        calls.append(kwargs)
        if kwargs.get('attn_implementation') == 'sdpa':
            raise ValueError('this model does not support attn_implementation="sdpa" yet')
        if 'device_map' in kwargs:
            raise ValueError('Using a `device_map` requires `accelerate`')
        return original(source, **kwargs)

    monkeypatch.setattr(auto, 'from_pretrained', picky)
    backend = TransformersBackend(str(tiny_qwen_dir), device_map='cpu')
    assert backend.attn_implementation == 'eager' and backend.device_map == 'cpu'
    assert [c.get('attn_implementation') for c in calls] == ['sdpa', 'eager', 'eager']
    assert 'device_map' not in calls[-1]
    assert len(backend.generate(make_request(samples=2))) == 2
    backend.close()
