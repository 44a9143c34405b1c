"""ServerPool on its own (choice, cool-down, counters) and inside OpenAIBackend against
real loopback stand-in servers: load spread over replicas, a dead one retried elsewhere."""

from __future__ import annotations

import socket
import sys
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.kinematic import KinematicBackend
from offemma_planner.backends.openai_backend import OpenAIBackend
from offemma_planner.backends.recorded import RecordingBackend
from offemma_planner.backends.server_pool import ServerPool, pool_of, split_urls
from offemma_planner.core.history import EgoHistory
from offemma_planner.core.parsing import parse_actions

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / 'bench'))

from fake_openai import FakeServer, Reply
from standin_server import StandinServer

HISTORY = EgoHistory(times=(-1.0, 0.0), speeds=(1.0, 1.2), curvatures=(0.0, 0.01), complete=True)
IMAGE = np.zeros((24, 32, 3), dtype=np.uint8)


def make_request(samples: int = 5) -> GenerationRequest:
    return GenerationRequest(system_prompt='You drive.', user_prompt='Plan.', images=(IMAGE,),
                             samples=samples, history=HISTORY, stamp=1.0, prompt_hash='h',
                             max_new_tokens=16, seed=7)


def dead_url() -> str:
    """A loopback URL where nothing listens (the port was free a moment ago)."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        port = sock.getsockname()[1]
    return f'http://127.0.0.1:{port}/v1'


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def servers() -> Iterator[Callable[..., StandinServer]]:
    started: list[StandinServer] = []

    def start(delay_s: float, status: int = 200) -> StandinServer:
        server = StandinServer(delay_s=delay_s, status=status).__enter__()
        started.append(server)
        return server

    yield start
    for server in started:
        server.close()


def test_fewest_outstanding_first_and_ties_in_turn() -> None:
    pool = ServerPool(['a', 'b', 'c'])
    assert [pool.acquire() for _ in range(3)] == ['a', 'b', 'c']  # equal load: in turn
    pool.release('b')
    assert pool.acquire() == 'b'  # the only one with nothing outstanding
    pool.release('a')
    pool.release('c')
    assert {pool.acquire(), pool.acquire()} == {'a', 'c'}
    assert [s.outstanding for s in pool.snapshot()] == [1, 1, 1]
    assert [s.requests for s in pool.snapshot()] == [2, 2, 2]


def test_avoided_and_cooling_servers_come_last() -> None:
    clock = FakeClock()
    pool = ServerPool(['a', 'b'], cooldown_s=5.0, clock=clock)
    assert pool.acquire(avoid={'a'}) == 'b'
    pool.release('b', 'ConnectionRefusedError: refused')
    # b failed and cools down: a is chosen even though b has nothing outstanding either
    assert [pool.acquire() for _ in range(2)] == ['a', 'a']
    # both avoided: the healthy one, however busy, before the one cooling down
    assert pool.acquire(avoid={'a', 'b'}) == 'a'
    for _ in range(3):
        pool.release('a')
    clock.now += 5.0
    assert pool.acquire() == 'b'  # cooled down: back in turn
    assert pool.acquire() == 'a'  # b now has one outstanding
    pool.release('a')
    assert pool.acquire() == 'a'
    assert pool.snapshot()[1].failing  # b's last request so far failed
    pool.release('b')
    stats = {s.url: s for s in pool.snapshot()}
    assert (stats['b'].failures, stats['b'].last_error) == (1, 'ConnectionRefusedError: refused')
    assert not stats['b'].failing  # its last request succeeded
    assert stats['a'].failures == 0


def test_diagnostic_values_name_each_server() -> None:
    pool = ServerPool(['http://x/v1', 'http://y/v1'])
    pool.release(pool.acquire(), 'HTTP 500\n  Internal   error')
    values = pool.diagnostic_values()
    assert values['servers'] == '2' and values['server_failures'] == '1'
    assert values['servers_failing'] == '1'
    assert values['server_0_url'] == 'http://x/v1'
    assert values['server_0_last_error'] == 'HTTP 500 Internal error'  # one line
    assert (values['server_1_requests'], values['server_1_failures']) == ('0', '0')
    status = pool.diagnostic_status('planner_node: model servers')
    assert (status['level'], status['message']) == (1, '1 of 2 server(s) failing')  # WARN
    pool.release(pool.acquire(avoid={'http://y/v1'}))  # x answers again
    assert pool.diagnostic_status('s')['message'] == '2 server(s) answering'


@pytest.mark.parametrize('urls', [[], ['a', 'b', 'a']])
def test_bad_pools(urls: list[str]) -> None:
    with pytest.raises(ValueError, match=r'at least one|repeated: a'):
        ServerPool(urls)


def test_requests_spread_over_replicas(servers: Callable[..., StandinServer]) -> None:
    """Eight frames at once, N = 5 single-choice chains each, over two replicas: each replica
    gets half the requests, and the whole lot takes about what one batch of them takes."""
    first, second = servers(0.3), servers(0.3)
    backend = OpenAIBackend([first.base_url, second.base_url], 'standin', use_n=False,
                            max_concurrency=5, timeout_s=10, retries=0)
    with ThreadPoolExecutor(max_workers=8) as frames:
        replies = list(frames.map(lambda _: backend.generate(make_request()), range(8)))
    assert all(len(texts) == 5 for texts in replies)
    assert all(parse_actions(text, 5).ok for texts in replies for text in texts)
    assert first.requests + second.requests == 40
    assert abs(first.requests - second.requests) <= 4  # fewest outstanding: about half each
    assert first.max_active > 1 and second.max_active > 1
    assert [s.outstanding for s in backend.pool.snapshot()] == [0, 0]


def test_dead_and_broken_servers_are_retried_on_another(
        servers: Callable[..., StandinServer]) -> None:
    alive, broken = servers(0.0), servers(0.0, status=500)
    dead = dead_url()
    backend = OpenAIBackend([dead, broken.base_url, alive.base_url], 'standin', timeout_s=5,
                            retries=0)
    for _ in range(3):
        texts = backend.generate(make_request(samples=3))
        assert len(texts) == 3 and all(parse_actions(t, 5).ok for t in texts)
    stats = {s.url.split('/chat')[0]: s for s in backend.pool.snapshot()}
    # the first frame tried all three; afterwards the two failed ones cool down
    assert stats[dead].failures == 1 and 'Connection' in stats[dead].last_error
    assert stats[broken.base_url].failures == 1
    assert 'HTTP 500' in stats[broken.base_url].last_error
    assert (stats[alive.base_url].requests, stats[alive.base_url].failures) == (3, 0)
    assert alive.requests == 3 and broken.requests == 1
    assert backend.pool.diagnostic_values()['server_failures'] == '2'


BAD_ANSWERS: dict[str, Reply] = {
    'no choices': (200, {'choices': []}),
    'not JSON': (200, b'<html>proxy error</html>'),
    'not found': (404, {'error': 'no such route'}),
}


@pytest.mark.parametrize('kind', sorted(BAD_ANSWERS))
def test_a_bad_answer_marks_its_server_and_another_answers(
        kind: str, servers: Callable[..., StandinServer],
        fake_server: Callable[..., FakeServer]) -> None:
    """One server of two answering nonsense costs no frame: the request goes to the healthy
    one, and only the bad server's counters say it failed."""
    bad = fake_server(lambda body, number: BAD_ANSWERS[kind])
    alive = servers(0.0)
    backend = OpenAIBackend([bad.url, alive.base_url], 'standin', timeout_s=5, retries=0,
                            use_n=False, max_concurrency=1)
    for _ in range(10):
        texts = backend.generate(make_request(samples=1))
        assert len(texts) == 1 and parse_actions(texts[0], 5).ok
    stats = {s.url.split('/chat')[0]: s for s in backend.pool.snapshot()}
    assert stats[bad.url].failures >= 1 and stats[alive.base_url].failures == 0
    assert alive.requests == 10


@pytest.mark.parametrize('kind', sorted(BAD_ANSWERS))
def test_with_no_server_left_the_error_names_the_bad_one(
        kind: str, fake_server: Callable[..., FakeServer]) -> None:
    bad = fake_server(lambda body, number: BAD_ANSWERS[kind])
    backend = OpenAIBackend(bad.url, 'standin', timeout_s=5, retries=2, use_n=False)
    with pytest.raises(BackendError) as caught:
        backend.generate(make_request(samples=1))
    assert str(caught.value).startswith(bad.url)
    assert len(bad.bodies) == 1   # the same answer again would tell nothing new


def test_every_server_down_is_one_backend_error() -> None:
    backend = OpenAIBackend([dead_url(), dead_url()], 'standin', timeout_s=2, retries=1)
    with pytest.raises(BackendError, match=r'gave no answer after 3 attempt\(s\)'):
        backend.generate(make_request(samples=2))
    assert sum(s.failures for s in backend.pool.snapshot()) == 3


@pytest.mark.parametrize('base_url', [[], ['http://127.0.0.1:1/v1', 'ftp://x'],
                                      ['http://127.0.0.1:1/v1', 'http://127.0.0.1:1/v1/']])
def test_bad_url_lists(base_url: list[str]) -> None:
    with pytest.raises(BackendError, match='base_url'):
        OpenAIBackend(base_url, 'standin')


def test_one_url_behaves_as_before(servers: Callable[..., StandinServer]) -> None:
    server = servers(0.0)
    backend = OpenAIBackend(server.base_url, 'standin')
    assert backend.base_url == server.base_url
    assert backend.endpoint == f'{server.base_url}/chat/completions'
    assert len(backend.generate(make_request())) == 5
    assert server.requests == 1  # n = 5 in one request


def test_pool_is_thread_safe() -> None:
    pool = ServerPool(['a', 'b', 'c', 'd'])
    barrier = threading.Barrier(8)

    def work() -> None:
        barrier.wait()
        for _ in range(500):
            pool.release(pool.acquire())

    threads = [threading.Thread(target=work) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    stats = pool.snapshot()
    assert sum(s.requests for s in stats) == 4000
    assert all(s.outstanding == 0 for s in stats)


def test_pool_of_finds_the_pool_behind_a_recording(tmp_path: Path) -> None:
    backend = OpenAIBackend(['http://127.0.0.1:1/v1', 'http://127.0.0.1:2/v1'], 'standin')
    assert pool_of(backend) is backend.pool
    recording = RecordingBackend(backend, tmp_path / 'replies.jsonl')
    assert pool_of(recording) is backend.pool
    assert pool_of(KinematicBackend()) is None
    recording.close()


@pytest.mark.parametrize(('text', 'urls'), [
    ('http://a:8000/v1', ['http://a:8000/v1']),
    ('http://a:8000/v1, http://b:8000/v1', ['http://a:8000/v1', 'http://b:8000/v1']),
    (' http://a/v1\n http://b/v1 ,http://c/v1 ', ['http://a/v1', 'http://b/v1', 'http://c/v1']),
    ('', []),
])
def test_split_urls(text: str, urls: list[str]) -> None:
    assert split_urls(text) == urls


def test_a_string_of_several_urls_is_a_pool() -> None:
    backend = OpenAIBackend('http://127.0.0.1:1/v1, http://127.0.0.1:2/v1/', 'standin')
    assert backend.base_urls == ('http://127.0.0.1:1/v1', 'http://127.0.0.1:2/v1')
    assert len(backend.pool) == 2
    with pytest.raises(BackendError, match='base_url is empty'):
        OpenAIBackend(' , ', 'standin')
