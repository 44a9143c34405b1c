"""Several servers of one model used as one: each request goes to the least busy server.

vLLM replicas (one per GPU, or one per node) serve the same model behind separate URLs. With
K frames in flight the replay has K * N chains outstanding; sending each request to the
server with the fewest outstanding ones keeps every replica's batch full without a load
balancer in front. A server whose request failed is passed over while it cools down (unless
every server is), the caller retries on another one, and each server's failures are counted
so that /diagnostics can say which one is in trouble. No ROS, no HTTP here: the pool only
chooses and counts; the backend does the requests.
"""

from __future__ import annotations

import re
import threading
import time
import urllib.parse
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

from offemma_msgs_py.diagnostics import OK, WARN

DEFAULT_COOLDOWN_S = 5.0
ERROR_CHARS = 160
_URL_SEPARATORS = re.compile(r'[\s,]+')


def split_urls(text: str) -> list[str]:
    """The URLs of a parameter value holding one or several, separated by commas or
    whitespace (a base URL has neither), e.g. 'http://a:8000/v1, http://b:8000/v1'."""
    return [url for url in _URL_SEPARATORS.split(text.strip()) if url]


def check_base_urls(value: str | Sequence[str]) -> list[str]:
    """The server URLs of an `openai.base_url` value (one string, comma- or space-separated,
    or a list), each an http(s) URL and none twice; ValueError saying what is wrong. The
    launcher asks it before any node starts, the backend again when it is built."""
    urls = split_urls(value) if isinstance(value, str) else [str(url) for url in value]
    if not urls:
        raise ValueError("openai base_url is empty: give one URL or several (e.g. "
                         "'http://127.0.0.1:8000/v1')")
    for url in urls:
        parsed = urllib.parse.urlsplit(url)
        if parsed.scheme not in ('http', 'https') or not parsed.netloc:
            raise ValueError(f'openai base_url {url!r} is not an http(s) URL '
                             "(e.g. 'http://127.0.0.1:8000/v1')")
    trimmed = [url.rstrip('/') for url in urls]
    repeated = sorted({url for url in trimmed if trimmed.count(url) > 1})
    if repeated:
        raise ValueError(f'openai base_url names a server twice: {", ".join(repeated)}')
    return trimmed


@dataclass(frozen=True)
class ServerStats:
    """One server's counters at one moment (what /diagnostics shows)."""

    url: str
    outstanding: int
    requests: int
    failures: int
    last_error: str
    failing: bool  # its last request failed (it is passed over while it cools down)


class ServerPool:
    """Chooses a server per request (fewest outstanding, then in turn) and counts outcomes.

    Thread-safe: the backend's request threads acquire and release concurrently.
    """

    def __init__(self, urls: Sequence[str], *, cooldown_s: float = DEFAULT_COOLDOWN_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        urls = tuple(urls)
        if not urls:
            raise ValueError('a server pool needs at least one URL')
        repeated = sorted({url for url in urls if urls.count(url) > 1})
        if repeated:
            raise ValueError(f'server URLs must differ; repeated: {", ".join(repeated)}')
        if cooldown_s < 0:
            raise ValueError(f'cooldown_s must be >= 0, got {cooldown_s}')
        self.urls = urls
        self.cooldown_s = float(cooldown_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._outstanding = [0] * len(urls)
        self._requests = [0] * len(urls)
        self._failures = [0] * len(urls)
        self._last_error = [''] * len(urls)
        self._failed_at: list[float | None] = [None] * len(urls)
        self._turn = 0  # where the next tie-break starts, so that equal servers take turns

    def __len__(self) -> int:
        return len(self.urls)

    def acquire(self, avoid: Collection[str] = ()) -> str:
        """The URL to send the next request to, counted as outstanding until release().

        Servers in `avoid` (those this request already failed on) and servers cooling down
        after a failure are chosen only when no other server is left.
        """
        with self._lock:
            now = self._clock()
            count = len(self.urls)

            def rank(index: int) -> tuple[bool, bool, int, int]:
                failed_at = self._failed_at[index]
                cooling = failed_at is not None and now - failed_at < self.cooldown_s
                return (self.urls[index] in avoid, cooling, self._outstanding[index],
                        (index - self._turn) % count)

            best = min(range(count), key=rank)
            self._turn = (best + 1) % count
            self._outstanding[best] += 1
            self._requests[best] += 1
            return self.urls[best]

    def release(self, url: str, error: str = '') -> None:
        """A request to url has ended; a non-empty error counts it as that server's failure."""
        index = self.urls.index(url)
        with self._lock:
            self._outstanding[index] = max(0, self._outstanding[index] - 1)
            if error:
                self._failures[index] += 1
                self._last_error[index] = ' '.join(error.split())[:ERROR_CHARS]
                self._failed_at[index] = self._clock()
            else:
                self._failed_at[index] = None

    def snapshot(self) -> list[ServerStats]:
        """Every server's counters, in the order the URLs were given."""
        with self._lock:
            return [ServerStats(url, self._outstanding[i], self._requests[i],
                                self._failures[i], self._last_error[i],
                                self._failed_at[i] is not None)
                    for i, url in enumerate(self.urls)]

    def diagnostic_values(self) -> dict[str, str]:
        """The counters as /diagnostics key-value pairs (server_<i>_...), plus the total."""
        stats = self.snapshot()
        values = {'servers': str(len(stats)),
                  'servers_failing': str(sum(server.failing for server in stats)),
                  'server_failures': str(sum(server.failures for server in stats))}
        for i, server in enumerate(stats):
            values[f'server_{i}_url'] = server.url
            values[f'server_{i}_outstanding'] = str(server.outstanding)
            values[f'server_{i}_requests'] = str(server.requests)
            values[f'server_{i}_failures'] = str(server.failures)
            values[f'server_{i}_last_error'] = server.last_error
        return values


    def diagnostic_status(self, name: str) -> dict[str, Any]:
        """A /diagnostics status of the servers: WARN while one is failing."""
        values = self.diagnostic_values()
        failing = int(values['servers_failing'])
        return {'name': name, 'level': WARN if failing else OK,
                'message': (f'{failing} of {len(self)} server(s) failing' if failing
                            else f'{len(self)} server(s) answering'),
                'hardware_id': 'openai', 'values': values}


def pool_of(backend: object) -> ServerPool | None:
    """The server pool of a backend, also behind a wrapper that keeps it as `inner` (the
    RecordingBackend); None for backends without servers."""
    for candidate in (backend, getattr(backend, 'inner', None)):
        pool = getattr(candidate, 'pool', None)
        if isinstance(pool, ServerPool):
            return pool
    return None
