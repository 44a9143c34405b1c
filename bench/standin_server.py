#!/usr/bin/env python3
"""A stand-in for a model server: OpenAI-compatible /chat/completions on loopback that answers
every request after a fixed delay, at any concurrency, with a valid four-step reply.

It stands for a serving engine whose batch is never full (vLLM at a small batch takes about
as long for one sequence as for several): each request costs the same delay however many
are in flight, so replay throughput against it measures how well the replay keeps the
server busy, not the model. It honours `n` (one choice per chain, as vLLM does). Used by
bench/bench_in_flight.py and the server-pool tests; run alone for a manual check:

    .venv/bin/python bench/standin_server.py --delay 1.0 --port 8000
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from offemma_planner.core.parsing import format_actions

STEPS = 5  # the horizon of config/offemma.params.yaml (5 s at 1 s steps)


def four_step_reply(seed: int) -> str:
    """Scene, objects, intent, then a motion list the planner's parser accepts."""
    curvature = 0.01 * ((seed % 5) - 2) / 2  # chains differ a little, as sampled ones do
    actions = [(2.0 + 0.1 * step, curvature) for step in range(STEPS)]
    return ('1. Scene: a dirt trail through grass, trees on both sides.\n'
            '2. Critical objects: none on the trail ahead.\n'
            '3. Intent: keep to the trail at a steady speed.\n'
            f'4. Motion: {format_actions(actions)}')


class StandinServer:
    """The server on 127.0.0.1 in a background thread; use as a context manager.

    status: the HTTP status every request gets (200, or e.g. 500 for a broken replica).
    """

    def __init__(self, delay_s: float = 1.0, port: int = 0, status: int = 200) -> None:
        self.delay_s = float(delay_s)
        self.status = int(status)
        self.requests = 0
        self.active = 0
        self.max_active = 0
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = 'HTTP/1.1'

            def do_POST(self) -> None:
                length = int(self.headers.get('Content-Length', '0'))
                try:
                    body = json.loads(self.rfile.read(length))
                except ValueError:
                    body = None
                with server._lock:
                    server.requests += 1
                    server.active += 1
                    server.max_active = max(server.max_active, server.active)
                try:
                    time.sleep(server.delay_s)
                    self._answer(body)
                finally:
                    with server._lock:
                        server.active -= 1

            def _answer(self, body: Any) -> None:
                if server.status != 200 or not isinstance(body, dict):
                    code = server.status if server.status != 200 else 400
                    self._send(code, {'error': {'message': f'stand-in answers {code}'}})
                    return
                n = int(body.get('n', 1) or 1)
                seed = int(body.get('seed', 0) or 0)
                choices = [{'index': i, 'finish_reason': 'stop',
                            'message': {'role': 'assistant', 'content': four_step_reply(seed + i)}}
                           for i in range(n)]
                self._send(200, {'id': 'standin', 'object': 'chat.completion',
                                 'model': body.get('model', ''), 'choices': choices})

            def _send(self, code: int, payload: dict[str, Any]) -> None:
                data = json.dumps(payload).encode('utf-8')
                self.send_response(code)
                self.send_header('Content-Type', 'application/json')
                self.send_header('Content-Length', str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args: Any) -> None:
                """Quiet: a bench prints its own table."""

        self._httpd = ThreadingHTTPServer(('127.0.0.1', port), Handler)
        self._httpd.daemon_threads = True
        self.port = int(self._httpd.server_address[1])
        self.base_url = f'http://127.0.0.1:{self.port}/v1'
        # A short poll, so that close() returns at once.
        self._thread = threading.Thread(target=self._httpd.serve_forever, args=(0.05,),
                                        daemon=True, name=f'standin-{self.port}')

    def __enter__(self) -> StandinServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--delay', type=float, default=1.0, help='seconds per request (1.0)')
    parser.add_argument('--port', type=int, default=8000, help='loopback port (8000)')
    args = parser.parse_args(argv)
    if args.delay < 0:
        parser.error('--delay must be >= 0')
    try:
        server = StandinServer(args.delay, args.port)
    except OSError as exc:
        print(f'standin_server: cannot listen on 127.0.0.1:{args.port}: {exc}', file=sys.stderr)
        return 2
    with server:
        print(f'stand-in server at {server.base_url}, {args.delay:g} s per request; '
              'Ctrl-C stops it', flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()
    return 0


if __name__ == '__main__':
    sys.exit(main())
