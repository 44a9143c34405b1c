"""TransformersBackend on tiny random-weight Qwen2.5-VL and Mllama checkpoints (real loading)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offemma_msgs_py.config import load_node_params
from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.transformers_backend import TransformersBackend
from offemma_planner.core.history import EgoHistory
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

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


# Frames in flight: up to 3 requests per generate call. The window is long so that the first
# caller waits for the others (it stops waiting once 3 are in); tests of fewer callers set
# batcher.max_items or window_s.
@pytest.fixture(scope='module')
def qwen_batching(tiny_qwen_dir: Path) -> Any:
    backend = TransformersBackend(str(tiny_qwen_dir), batch_frames=3, batch_window_ms=10_000)
    yield backend
    backend.close()


@pytest.fixture(scope='module')
def mllama_batching(tiny_mllama_dir: Path) -> Any:
    backend = TransformersBackend(str(tiny_mllama_dir), batch_frames=3, batch_window_ms=10_000)
    yield backend
    backend.close()


@pytest.fixture(params=['qwen', 'mllama'])
def pair(request: pytest.FixtureRequest) -> tuple[TransformersBackend, TransformersBackend]:
    """(one call per frame, batching) backends of the same checkpoint."""
    return (request.getfixturevalue(f'{request.param}_backend'),
            request.getfixturevalue(f'{request.param}_batching'))


def generate_at_once(backend: TransformersBackend, requests: list[GenerationRequest]
                     ) -> list[Any]:
    """Each request's texts (or its error), every request from its own thread, all at once."""
    outcomes: list[Any] = [None] * len(requests)
    barrier = threading.Barrier(len(requests))

    def call(i: int) -> None:
        barrier.wait()
        try:
            outcomes[i] = backend.generate(requests[i])
        except BackendError as exc:
            outcomes[i] = exc

    threads = [threading.Thread(target=call, args=(i,)) for i in range(len(requests))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert not any(thread.is_alive() for thread in threads)
    return outcomes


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


def test_hub_id_not_cached_and_hub_unreachable_fails_in_seconds(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Not offline by the environment (ros2 launch does not set HF_HUB_OFFLINE), but the hub
    cannot be reached: one error at once, not minutes of the hub client's retries."""
    import socket
    import time

    from huggingface_hub import constants

    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        dead = f'http://127.0.0.1:{sock.getsockname()[1]}'
    for name in ('HF_HUB_OFFLINE', 'TRANSFORMERS_OFFLINE', 'HTTPS_PROXY', 'https_proxy',
                 'HTTP_PROXY', 'http_proxy', 'ALL_PROXY', 'all_proxy'):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(constants, 'HF_HUB_OFFLINE', False)
    monkeypatch.setattr(constants, 'ENDPOINT', dead)
    monkeypatch.setenv('HF_HOME', str(tmp_path / 'hf-home'))
    started = time.monotonic()
    with pytest.raises(BackendError) as caught:
        TransformersBackend('Qwen/Qwen2.5-VL-7B-Instruct')
    assert time.monotonic() - started < 10
    message = str(caught.value)
    assert 'not available locally' in message and f'{dead} cannot be reached' in message
    assert '\n' not in message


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


def three_frames(**overrides: Any) -> list[GenerationRequest]:
    """Three frames that differ in prompt, image and max_new_tokens."""
    rng = np.random.default_rng(5)
    return [make_request(user_prompt=prompt, max_new_tokens=tokens,
                         images=(rng.integers(0, 256, size=size, dtype=np.uint8),), **overrides)
            for prompt, tokens, size in (
                ('Plan the next 5 s.', 6, (60, 80, 3)),
                ('The trail bends left past a puddle; plan the next 5 s as [(v, c), ...].', 10,
                 (90, 60, 3)),
                ('Grass ahead.', 14, (48, 64, 3)))]


def test_frames_in_flight_share_one_call_and_each_gets_its_own_texts(
        pair: tuple[TransformersBackend, TransformersBackend],
        monkeypatch: pytest.MonkeyPatch) -> None:
    alone, batching = pair
    frames = three_frames(samples=2, temperature=0.0)  # greedy: the batch must match each alone
    expected = [alone.generate(frame) for frame in frames]
    counter = CountingGenerate(batching.hf_model)
    monkeypatch.setattr(batching.hf_model, 'generate', counter)
    got = generate_at_once(batching, frames)
    assert len(counter.calls) == 1
    call = counter.calls[0]
    assert call['input_ids'].shape[0] == 3  # three prompts, left-padded into one batch
    assert call['max_new_tokens'] == 14  # the longest; each frame's rows cut to its own
    assert got == expected
    assert len({texts[0] for texts in got}) == 3


def test_sampled_frames_in_flight_get_n_chains_each_from_one_call(
        pair: tuple[TransformersBackend, TransformersBackend],
        monkeypatch: pytest.MonkeyPatch) -> None:
    _, batching = pair
    counter = CountingGenerate(batching.hf_model)
    monkeypatch.setattr(batching.hf_model, 'generate', counter)
    got = generate_at_once(batching, three_frames(samples=4))
    assert len(counter.calls) == 1
    call = counter.calls[0]
    assert call['num_return_sequences'] == 4 and call['do_sample'] is True
    assert call['top_k'] == 0
    assert all(isinstance(texts, list) and len(texts) == 4 for texts in got)
    assert len({text for texts in got for text in texts}) > 4  # independent samples


def test_requests_of_other_settings_do_not_share_a_call(
        qwen_batching: TransformersBackend, monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(qwen_batching.hf_model)
    monkeypatch.setattr(qwen_batching.hf_model, 'generate', counter)
    monkeypatch.setattr(qwen_batching.batcher, 'window_s', 0.5)
    frames = three_frames(samples=2)
    frames[1] = make_request(samples=3)  # another N: its own call
    got = generate_at_once(qwen_batching, frames)
    assert [len(texts) for texts in got] == [2, 3, 2]
    assert sorted(call['input_ids'].shape[0] for call in counter.calls) == [1, 2]


@pytest.mark.parametrize(('which', 'bad'), [
    ('qwen', {'images': (np.zeros((2, 600, 3), dtype=np.uint8),)}),  # Qwen refuses ratio 300
    ('mllama', {'user_prompt': 'Plan past the <|image|> marker.'}),  # two image markers, 1 image
])
def test_a_bad_frame_fails_only_its_own_caller(
        which: str, bad: dict[str, Any], request: pytest.FixtureRequest,
        monkeypatch: pytest.MonkeyPatch) -> None:
    alone: TransformersBackend = request.getfixturevalue(f'{which}_backend')
    batching: TransformersBackend = request.getfixturevalue(f'{which}_batching')
    frames = three_frames(samples=2)
    frames[1] = make_request(samples=2, **bad)
    with pytest.raises(BackendError) as solo_error:
        alone.generate(frames[1])
    expected = [alone.generate(frames[0]), alone.generate(frames[2])]
    counter = CountingGenerate(batching.hf_model)
    monkeypatch.setattr(batching.hf_model, 'generate', counter)
    fallbacks = batching.batcher.fallbacks
    got = generate_at_once(batching, frames)
    assert isinstance(got[1], BackendError) and str(got[1]) == str(solo_error.value)
    # after the batch failed, each frame ran alone: the good ones as if never batched
    assert [got[0], got[2]] == expected
    assert batching.batcher.fallbacks == fallbacks + 1


def test_one_frame_at_a_time_is_the_unbatched_call(
        pair: tuple[TransformersBackend, TransformersBackend],
        monkeypatch: pytest.MonkeyPatch) -> None:
    alone, batching = pair
    monkeypatch.setattr(batching.batcher, 'window_s', 0.0)
    frames = three_frames(samples=3)
    expected = [alone.generate(frame) for frame in frames]
    counter = CountingGenerate(batching.hf_model)
    monkeypatch.setattr(batching.hf_model, 'generate', counter)
    assert [batching.generate(frame) for frame in frames] == expected  # same seeds, same texts
    assert [call['input_ids'].shape[0] for call in counter.calls] == [1, 1, 1]


def test_planners_of_frames_in_flight_share_the_backend_call(
        qwen_batching: TransformersBackend, monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingGenerate(qwen_batching.hf_model)
    monkeypatch.setattr(qwen_batching.hf_model, 'generate', counter)
    monkeypatch.setattr(qwen_batching.batcher, 'max_items', 2)
    params = load_node_params('planner_node')
    params.update({'backend': 'transformers', 'model': qwen_batching.model, 'samples': 3,
                   'generation.max_new_tokens': 12, 'transformers.batch_frames': 2})
    config = PlannerConfig.from_params(params)
    rng = np.random.default_rng(4)
    results: dict[float, Any] = {}
    barrier = threading.Barrier(2)

    def plan(stamp: float) -> None:  # one worker of max_in_flight 2, with its own Planner
        rgb = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
        barrier.wait()
        results[stamp] = Planner(config, qwen_batching).plan([rgb], HISTORY, stamp)

    threads = [threading.Thread(target=plan, args=(stamp,)) for stamp in (1.0, 2.0)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert len(counter.calls) == 1 and counter.calls[0]['input_ids'].shape[0] == 2
    assert counter.calls[0]['num_return_sequences'] == 3
    for result in results.values():
        assert len(result.chains) == 3
        assert not any(str(chain.failure).startswith('backend_error') for chain in result.chains)
