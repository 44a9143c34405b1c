"""OpenAIBackend against loopback servers: a scripted one and the real `transformers serve`."""

from __future__ import annotations

import base64
import io
import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fake_openai import FakeServer, Reply, completion
from PIL import Image

from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.openai_backend import OpenAIBackend
from offemma_planner.backends.recorded import RecordingBackend
from offemma_planner.core.history import EgoHistory

HISTORY = EgoHistory(times=(-1.0, 0.0), speeds=(1.0, 1.2), curvatures=(0.0, 0.01), complete=True)
IMAGE = np.random.default_rng(3).integers(0, 256, size=(30, 40, 3), dtype=np.uint8)


def make_request(samples: int = 3, **overrides: Any) -> GenerationRequest:
    fields: dict[str, Any] = {
        'system_prompt': 'You drive.', 'user_prompt': 'Plan.', 'images': (IMAGE,),
        'samples': samples, 'history': HISTORY, 'stamp': 5.0, 'prompt_hash': 'h1',
        'max_new_tokens': 16, 'temperature': 0.7, 'top_p': 0.9, 'seed': 100,
    }
    fields.update(overrides)
    return GenerationRequest(**fields)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def honours_n(body: dict[str, Any], number: int) -> Reply:
    return 200, completion([f'reply {number}.{i} seed {body["seed"]}'
                            for i in range(body.get('n', 1))])


def one_choice(body: dict[str, Any], number: int) -> Reply:
    return 200, completion([f'reply {number} seed {body["seed"]}'])


def test_n_in_one_request(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n)
    backend = OpenAIBackend(server.url, 'qwen-vl', timeout_s=5, retries=0)
    texts = backend.generate(make_request(samples=4))
    assert texts == [f'reply 1.{i} seed 100' for i in range(4)]
    assert len(server.bodies) == 1
    body = server.bodies[0]
    assert body['n'] == 4 and body['model'] == 'qwen-vl' and body['max_tokens'] == 16
    assert body['temperature'] == 0.7 and body['top_p'] == 0.9 and body['seed'] == 100
    assert body['messages'][0] == {'role': 'system', 'content': 'You drive.'}
    user = body['messages'][1]
    assert user['role'] == 'user' and user['content'][-1] == {'type': 'text', 'text': 'Plan.'}
    url = user['content'][0]['image_url']['url']
    assert url.startswith('data:image/png;base64,')
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(',', 1)[1]))))
    np.testing.assert_array_equal(decoded, IMAGE)  # PNG: the label colours arrive exactly


def test_short_answer_is_completed_concurrently(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(one_choice, delay_s=0.3)
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=0)
    start = time.monotonic()
    texts = backend.generate(make_request(samples=5))
    elapsed = time.monotonic() - start
    assert len(texts) == 5 and len(server.bodies) == 5
    assert server.bodies[0]['n'] == 5
    assert all('n' not in body for body in server.bodies[1:])
    # Every chain asks with its own seed, so a server that honours seeds gives distinct chains.
    assert sorted(body['seed'] for body in server.bodies) == [100, 101, 102, 103, 104]
    assert len(set(texts)) == 5
    assert server.max_active >= 2  # the four remaining requests overlapped
    assert elapsed < 0.3 * 5 - 0.3  # well under five sequential round trips
    # The server has shown it ignores n: the next frame sends its five requests at once.
    server.max_active = 0
    assert len(backend.generate(make_request(samples=5))) == 5
    # One round: five single-choice requests (no n-request first), in flight together.
    assert all('n' not in body for body in server.bodies[5:]) and len(server.bodies) == 10
    assert server.max_active >= 3


def test_text_only_request_sends_plain_text(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n)
    OpenAIBackend(server.url, 'm').generate(make_request(samples=1, images=()))
    assert server.bodies[0]['messages'][-1] == {'role': 'user', 'content': 'Plan.'}


def test_use_n_false_sends_single_choice_requests(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n, delay_s=0.2)
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=0, use_n=False)
    texts = backend.generate(make_request(samples=3))
    assert len(texts) == 3 and len(server.bodies) == 3
    assert all('n' not in body for body in server.bodies)
    assert server.max_active >= 2


def test_nothing_listening_fails_fast() -> None:
    port = free_port()
    backend = OpenAIBackend(f'http://127.0.0.1:{port}/v1', 'm', timeout_s=2.0, retries=1)
    start = time.monotonic()
    with pytest.raises(BackendError) as caught:
        backend.generate(make_request())
    assert time.monotonic() - start < 2.0
    assert f'127.0.0.1:{port}' in str(caught.value)
    assert '2 attempt' in str(caught.value)


def test_too_slow_server_fails_within_the_bound(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n, delay_s=10.0)
    backend = OpenAIBackend(server.url, 'm', timeout_s=0.5, retries=1)
    start = time.monotonic()
    with pytest.raises(BackendError, match='no answer') as caught:
        backend.generate(make_request())
    elapsed = time.monotonic() - start
    assert elapsed < 0.5 * (1 + 1) + 0.5
    assert server.url in str(caught.value)


def test_trickling_server_fails_within_the_bound(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n, trickle_s=0.1)  # a byte every 0.1 s: never a read timeout
    backend = OpenAIBackend(server.url, 'm', timeout_s=0.6, retries=1)
    start = time.monotonic()
    with pytest.raises(BackendError, match='not complete within'):
        backend.generate(make_request())
    assert time.monotonic() - start < 0.6 * 2 + 0.6


def test_500_then_success_is_retried(fake_server: Callable[..., FakeServer]) -> None:
    def flaky(body: dict[str, Any], number: int) -> Reply:
        if number == 1:
            return 500, {'error': 'warming up'}
        return honours_n(body, number)

    server = fake_server(flaky)
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=2)
    assert backend.generate(make_request(samples=2)) == ['reply 2.0 seed 100', 'reply 2.1 seed 100']
    assert len(server.bodies) == 2


def test_client_errors_are_not_retried(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(lambda body, number: (404, {'error': 'model m not found'}))
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=3)
    with pytest.raises(BackendError, match=r'HTTP 404.*not found'):
        backend.generate(make_request(samples=1))
    assert len(server.bodies) == 1


def test_server_refusing_n_gets_single_requests(fake_server: Callable[..., FakeServer]) -> None:
    def no_n(body: dict[str, Any], number: int) -> Reply:
        if body.get('n', 1) > 1:
            return 400, {'error': 'n > 1 is not supported'}
        return one_choice(body, number)

    server = fake_server(no_n)
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=0)
    assert len(backend.generate(make_request(samples=3))) == 3
    assert len(backend.generate(make_request(samples=3))) == 3
    assert [body.get('n', 1) for body in server.bodies] == [3, 1, 1, 1, 1, 1, 1]


@pytest.mark.parametrize('payload', [b'not json', {'choices': []}, {'choices': [{'x': 1}]},
                                     [1, 2]])
def test_malformed_answers(fake_server: Callable[..., FakeServer], payload: Any) -> None:
    server = fake_server(lambda body, number: (200, payload))
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=0)
    with pytest.raises(BackendError):
        backend.generate(make_request(samples=1))


def test_content_parts_and_null_content(fake_server: Callable[..., FakeServer]) -> None:
    answer = {'choices': [{'index': 1, 'message': {'content': None}},
                          {'index': 0, 'message': {'content': [{'type': 'text', 'text': 'a'},
                                                               {'type': 'text', 'text': 'b'}]}}]}
    server = fake_server(lambda body, number: (200, answer))
    backend = OpenAIBackend(server.url, 'm', timeout_s=5, retries=0)
    assert backend.generate(make_request(samples=2)) == ['ab', '']


def test_bad_settings() -> None:
    with pytest.raises(BackendError, match='http'):
        OpenAIBackend('localhost:8000', 'm')
    with pytest.raises(BackendError, match='model'):
        OpenAIBackend('http://127.0.0.1:8000/v1', '')
    with pytest.raises(BackendError, match='timeout'):
        OpenAIBackend('http://127.0.0.1:8000/v1', 'm', timeout_s=0)
    backend = OpenAIBackend('http://127.0.0.1:8000/v1/', 'm')
    assert backend.endpoint == 'http://127.0.0.1:8000/v1/chat/completions'
    with pytest.raises(BackendError, match='samples'):
        backend.generate(make_request(samples=0))
    with pytest.raises(BackendError, match='uint8'):
        backend.generate(make_request(images=(IMAGE.astype(np.float64),)))
    backend.close()
    with pytest.raises(BackendError, match='closed'):
        backend.generate(make_request())


def test_api_key_is_sent_and_never_shown(fake_server: Callable[..., FakeServer],
                                         monkeypatch: pytest.MonkeyPatch,
                                         caplog: pytest.LogCaptureFixture,
                                         tmp_path: Path) -> None:
    secret = 'sk-test-5ec2e7-do-not-print'
    monkeypatch.setenv('OFFEMMA_TEST_KEY', secret)

    def checks_key(body: dict[str, Any], number: int) -> Reply:
        if number <= 2:  # two failures, so that retries are logged
            return 503, {'error': f'overloaded (you sent {secret})'}  # a server that echoes
        return one_choice(body, number)

    server = fake_server(checks_key)
    caplog.set_level(logging.DEBUG)
    backend = OpenAIBackend(server.url, 'm', api_key_env='OFFEMMA_TEST_KEY', timeout_s=5,
                            retries=2)
    recording = RecordingBackend(backend, tmp_path / 'replies.jsonl')
    assert len(recording.generate(make_request(samples=2))) == 2
    assert all(h.get('Authorization') == f'Bearer {secret}' for h in server.headers)
    # A failure (no retries left) with the echoing server.
    failing = fake_server(lambda body, number: (500, {'error': f'echo {secret}'}))
    broken = OpenAIBackend(failing.url, 'm', api_key_env='OFFEMMA_TEST_KEY', timeout_s=5,
                           retries=1)
    with pytest.raises(BackendError) as caught:
        broken.generate(make_request(samples=1))
    recording.close()
    assert failing.headers[0].get('Authorization') == f'Bearer {secret}'
    shown = [caplog.text, str(caught.value), repr(caught.value), repr(backend), repr(broken),
             repr(recording), str(vars(backend)), (tmp_path / 'replies.jsonl').read_text()]
    assert caplog.records  # the retries were logged ...
    for text in shown:
        assert secret not in text  # ... without the key
    assert 'OFFEMMA_TEST_KEY' in repr(backend)


def test_no_key_variable_sends_no_header(fake_server: Callable[..., FakeServer],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv('OFFEMMA_UNSET_KEY', raising=False)
    server = fake_server(honours_n)
    OpenAIBackend(server.url, 'm', api_key_env='OFFEMMA_UNSET_KEY').generate(make_request(1))
    assert 'Authorization' not in server.headers[0]


# -- the real `transformers serve` ---------------------------------------------------------


@pytest.fixture(scope='module')
def transformers_serve(tiny_qwen_dir: Path, tmp_path_factory: pytest.TempPathFactory
                       ) -> Iterator[str]:
    """`transformers serve` on a free loopback port with the tiny Qwen2.5-VL, on CPU."""
    cli = Path(sys.executable).parent / 'transformers'
    assert cli.exists(), f'the transformers CLI is missing at {cli}'
    port = free_port()
    log_path = tmp_path_factory.mktemp('serve') / 'serve.log'
    env = dict(os.environ, HF_HUB_OFFLINE='1', TRANSFORMERS_OFFLINE='1')
    with log_path.open('wb') as log:
        process = subprocess.Popen(
            [str(cli), 'serve', str(tiny_qwen_dir), '--host', '127.0.0.1', '--port', str(port),
             '--device', 'cpu', '--log-level', 'warning'],
            stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 90
        while True:
            if process.poll() is not None:
                pytest.fail(f'transformers serve exited ({process.returncode}):\n'
                            f'{log_path.read_text()[-3000:]}')
            try:
                with urllib.request.urlopen(f'http://127.0.0.1:{port}/health', timeout=1):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    pytest.fail(f'transformers serve did not answer in 90 s:\n'
                                f'{log_path.read_text()[-3000:]}')
                time.sleep(0.3)
        yield f'http://127.0.0.1:{port}/v1'
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


@pytest.mark.slow
def test_transformers_serve(transformers_serve: str, tiny_qwen_dir: Path,
                            monkeypatch: pytest.MonkeyPatch,
                            caplog: pytest.LogCaptureFixture) -> None:
    # The tiny checkpoint's generation_config has Qwen2.5-VL's top_k 1; transformers serve
    # samples with it unless the request overrides it through its `generation_config` field.
    untuned = OpenAIBackend(transformers_serve, str(tiny_qwen_dir), timeout_s=60, retries=0)
    calls: list[tuple[str, int]] = []
    post_once = untuned._post_once

    def counted(payload: bytes, timeout: float, endpoint: str) -> dict[str, Any]:
        calls.append((threading.current_thread().name, json.loads(payload).get('n', 1)))
        return post_once(payload, timeout, endpoint)

    monkeypatch.setattr(untuned, '_post_once', counted)
    caplog.set_level(logging.WARNING, logger='offemma_planner.backends.openai_backend')
    collapsed = untuned.generate(make_request(samples=3, max_new_tokens=12))
    assert len(collapsed) == 3 and all(isinstance(t, str) for t in collapsed)
    # transformers serve ignores n and answers one choice: two more requests, from the pool.
    assert [n for _, n in calls] == [3, 1, 1]
    assert all(name.startswith('openai-chain') for name, _ in calls[1:])
    assert len(set(collapsed)) == 1  # top_k 1: three seeds, one greedy chain ...
    assert 'identical' in caplog.text  # ... and the backend says so

    tuned = OpenAIBackend(transformers_serve, str(tiny_qwen_dir), timeout_s=60, retries=0,
                          extra_body={'generation_config': json.dumps({'top_k': 0})})
    texts = tuned.generate(make_request(samples=3, max_new_tokens=12))
    assert len(texts) == 3 and len(set(texts)) == 3
    assert tuned.generate(make_request(samples=3, max_new_tokens=12)) == texts  # seeded


def test_extra_body_is_merged(fake_server: Callable[..., FakeServer]) -> None:
    server = fake_server(honours_n)
    backend = OpenAIBackend(server.url, 'm', extra_body={'top_k': -1, 'max_tokens': 99})
    backend.generate(make_request(samples=2))
    assert server.bodies[0]['top_k'] == -1 and server.bodies[0]['max_tokens'] == 99


def test_factory_and_planner_with_a_dead_server(monkeypatch: pytest.MonkeyPatch) -> None:
    from offemma_msgs_py.config import load_node_params
    from offemma_planner.backends import make_backend
    from offemma_planner.planning.planner import Planner
    from offemma_planner.planning.planner_config import PlannerConfig

    port = free_port()
    params = load_node_params('planner_node')
    params.update({'backend': 'openai', 'openai.base_url': f'http://127.0.0.1:{port}/v1',
                   'model': 'qwen2.5vl:7b', 'openai.timeout_s': 1.0, 'openai.retries': 1,
                   'openai.api_key_env': 'OFFEMMA_TEST_KEY2', 'samples': 3})
    monkeypatch.setenv('OFFEMMA_TEST_KEY2', 'sk-factory-secret')
    config = PlannerConfig.from_params(params)
    backend = make_backend(config)
    assert isinstance(backend, OpenAIBackend)
    assert (backend.base_url, backend.model, backend.timeout_s, backend.retries) == (
        f'http://127.0.0.1:{port}/v1', 'qwen2.5vl:7b', 1.0, 1)
    result = Planner(config, backend).plan([IMAGE], HISTORY, 42.0)  # never raises
    assert result.trajectory is None
    assert result.failure is not None and result.failure.startswith('backend_error')
    assert f'127.0.0.1:{port}' in result.failure
    assert 'sk-factory-secret' not in result.failure
