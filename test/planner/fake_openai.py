"""A loopback chat-completions server answering with a scripted function, shared by the
OpenAI backend's tests and the chained methods' tests."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

Reply = tuple[int, Any]  # (HTTP status, JSON body)


class FakeServer:
    """A loopback chat-completions server answering with a scripted function."""

    def __init__(self, answer: Callable[[dict[str, Any], int], Reply], delay_s: float = 0.0,
                 trickle_s: float = 0.0):
        self.answer = answer
        self.delay_s = delay_s
        self.trickle_s = trickle_s  # pause between body bytes: a server that never finishes
        self.bodies: list[dict[str, Any]] = []
        self.headers: list[dict[str, str]] = []
        self.active = 0
        self.max_active = 0
        self.release = threading.Event()
        self._lock = threading.Lock()
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get('Content-Length', '0'))
                body = json.loads(self.rfile.read(length))
                with fake._lock:
                    fake.bodies.append(body)
                    fake.headers.append(dict(self.headers))
                    number = len(fake.bodies)
                    fake.active += 1
                    fake.max_active = max(fake.max_active, fake.active)
                try:
                    if fake.delay_s:
                        fake.release.wait(fake.delay_s)
                    status, payload = fake.answer(body, number)
                    data = json.dumps(payload).encode() if not isinstance(payload, bytes) \
                        else payload
                    self.send_response(status)
                    self.send_header('Content-Type', 'application/json')
                    self.send_header('Content-Length', str(len(data)))
                    self.end_headers()
                    if fake.trickle_s:
                        for index in range(len(data)):
                            self.wfile.write(data[index:index + 1])
                            self.wfile.flush()
                            if fake.release.wait(fake.trickle_s):
                                break
                    else:
                        self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass
                finally:
                    with fake._lock:
                        fake.active -= 1

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(('127.0.0.1', 0), Handler)
        self.server.daemon_threads = True
        self.url = f'http://127.0.0.1:{self.server.server_address[1]}/v1'
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.05,),
                                       daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.release.set()
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def fake_server() -> Iterator[Callable[..., FakeServer]]:
    servers: list[FakeServer] = []

    def start(answer: Callable[[dict[str, Any], int], Reply], delay_s: float = 0.0,
              trickle_s: float = 0.0) -> FakeServer:
        server = FakeServer(answer, delay_s, trickle_s)
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.close()


def completion(texts: list[str]) -> dict[str, Any]:
    return {'object': 'chat.completion', 'choices': [
        {'index': i, 'message': {'role': 'assistant', 'content': t}, 'finish_reason': 'stop'}
        for i, t in enumerate(texts)]}
