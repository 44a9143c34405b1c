"""A VLM behind an OpenAI-compatible chat-completions server.

vLLM, Ollama, llama.cpp's server and `transformers serve` all speak POST
{base_url}/chat/completions with image parts as data URLs. The N chains of a frame are asked
for with `n` in one request; a server that returns fewer choices (transformers serve returns
one, whatever `n` is) gets the rest as concurrent single-choice requests, each with its own
seed, so that a frame costs about one round trip either way.

The API key is read from the environment variable whose NAME is configured, at each request;
it is never stored on the object, logged, or put into an exception or a repr.

base_url may also be several servers of the same model (vLLM replicas), as a list or one
string with the URLs separated by commas or whitespace: each request goes
to the one with the fewest outstanding requests, and a request that fails on one is retried
on another (see server_pool.py).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from http.client import HTTPException
from typing import Any

from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.images import DEFAULT_MAX_PIXELS, to_data_url
from offemma_planner.backends.server_pool import ServerPool, check_base_urls

LOGGER = logging.getLogger(__name__)

BACKOFF_S = (0.25, 0.5, 1.0, 2.0)
ERROR_BODY_CHARS = 300


class _RetryableError(Exception):
    """A failure worth another try: no connection, a timeout, a 5xx or 429 answer."""


class _BadAnswerError(Exception):
    """One server's answer is unusable (not JSON, no choices, a 404): another server of the
    pool may still answer, but this one would say the same again."""


class OpenAIBackend:
    """Replies from an OpenAI-compatible /chat/completions endpoint."""

    name = 'openai'

    def __init__(
        self,
        base_url: str | Sequence[str],
        model: str,
        *,
        api_key_env: str = 'OPENAI_API_KEY',
        timeout_s: float = 60.0,
        retries: int = 2,
        use_n: bool = True,
        max_image_pixels: int = DEFAULT_MAX_PIXELS,
        image_format: str = 'png',
        max_concurrency: int = 8,
        extra_body: Mapping[str, Any] | None = None,
    ) -> None:
        try:
            urls = check_base_urls(base_url)
        except ValueError as exc:
            raise BackendError(str(exc)) from None
        if not model:
            raise BackendError('openai backend: `model` is empty (the served model name)')
        if timeout_s <= 0:
            raise BackendError(f'openai timeout_s must be positive, got {timeout_s}')
        if retries < 0:
            raise BackendError(f'openai retries must be >= 0, got {retries}')
        self.base_urls = tuple(url.rstrip('/') for url in urls)
        self.base_url = ', '.join(self.base_urls)
        endpoints = [url if url.endswith('/chat/completions') else f'{url}/chat/completions'
                     for url in self.base_urls]
        self.endpoint = ', '.join(endpoints)
        try:
            self.pool = ServerPool(endpoints)
        except ValueError as exc:
            raise BackendError(f'openai base_url: {exc}') from None
        self.model = model
        self.api_key_env = api_key_env
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.use_n = bool(use_n)
        self.max_image_pixels = int(max_image_pixels)
        self.image_format = image_format
        self.max_concurrency = max(1, int(max_concurrency))
        # Server-specific fields merged into every request, e.g. {'top_k': -1} for vLLM or
        # {'generation_config': '{"top_k": 0}'} for transformers serve (see _warn_if_collapsed).
        self.extra_body = dict(extra_body or {})
        self._warned_collapse = False
        # Set once the server has refused n > 1 (HTTP 400) or answered it with fewer choices:
        # from then on every frame sends its N single-choice requests at once, one round trip.
        self._n_unsupported = False
        self._closed = False
        self._opener = urllib.request.build_opener()

    # -- secrets -------------------------------------------------------------------------------

    def _api_key(self) -> str:
        return os.environ.get(self.api_key_env, '') if self.api_key_env else ''

    def _scrub(self, text: str) -> str:
        """text with the API key (should a server echo it) replaced."""
        key = self._api_key()
        return text.replace(key, '***') if key else text

    def __repr__(self) -> str:
        return (
            f'OpenAIBackend(base_url={self.base_url!r}, model={self.model!r}, '
            f'api_key_env={self.api_key_env!r}, timeout_s={self.timeout_s}, '
            f'retries={self.retries}, use_n={self.use_n})'
        )

    # -- requests ------------------------------------------------------------------------------

    def _body(self, request: GenerationRequest, image_urls: list[str], n: int, seed: int
              ) -> dict[str, Any]:
        content: list[dict[str, Any]] = [
            {'type': 'image_url', 'image_url': {'url': url}} for url in image_urls
        ]
        content.append({'type': 'text', 'text': request.user_prompt})
        messages: list[dict[str, Any]] = []
        if request.system_prompt:
            messages.append({'role': 'system', 'content': request.system_prompt})
        # Without an image, plain text content: what text-only servers accept too.
        messages.append({'role': 'user', 'content': content if image_urls else request.user_prompt})
        body: dict[str, Any] = {
            'model': self.model,
            'messages': messages,
            'max_tokens': int(request.max_new_tokens),
            'temperature': float(request.temperature),
            'top_p': float(request.top_p),
            'seed': int(seed),
            'stream': False,
        }
        if n > 1:
            body['n'] = n
        body.update(self.extra_body)
        return body

    def _post_once(self, payload: bytes, timeout: float, endpoint: str) -> dict[str, Any]:
        headers = {'Content-Type': 'application/json', 'Accept': 'application/json'}
        key = self._api_key()
        if key:
            headers['Authorization'] = f'Bearer {key}'
        http_request = urllib.request.Request(
            endpoint, data=payload, headers=headers, method='POST'
        )
        try:
            attempt_deadline = time.monotonic() + timeout
            with self._opener.open(http_request, timeout=timeout) as response:
                chunks = []
                # Read in pieces, so that a server trickling its answer cannot outlast timeout.
                while chunk := response.read1(65536):
                    chunks.append(chunk)
                    if time.monotonic() > attempt_deadline:
                        raise _RetryableError(f'answer not complete within {timeout:.1f} s')
                raw = b''.join(chunks)
        except urllib.error.HTTPError as exc:
            try:
                detail = exc.read(ERROR_BODY_CHARS * 4).decode('utf-8', 'replace')
            except (OSError, HTTPException):
                detail = ''
            detail = ' '.join(detail.split())[:ERROR_BODY_CHARS]
            message = f'HTTP {exc.code} {exc.reason}: {detail.strip()}'
            if exc.code >= 500 or exc.code == 429:
                raise _RetryableError(message) from None
            if exc.code != 400:   # 400: the request itself is refused, by any server alike
                raise _BadAnswerError(message) from None
            raise BackendError(self._scrub(f'{endpoint}: {message}')) from None
        except (urllib.error.URLError, HTTPException, OSError) as exc:
            reason = getattr(exc, 'reason', exc)
            if isinstance(reason, (TimeoutError, socket.timeout)):
                raise _RetryableError(f'no answer within {timeout:.1f} s') from None
            raise _RetryableError(f'{type(reason).__name__}: {reason}') from None
        try:
            data = json.loads(raw)
        except (ValueError, RecursionError) as exc:   # RecursionError: nested too deep
            raise _BadAnswerError(f'the answer is not JSON ({exc}): {raw[:120]!r}') from None
        if not isinstance(data, dict):
            raise _BadAnswerError('the answer is not a JSON object')
        return data

    def _post(self, body: dict[str, Any], deadline: float) -> list[str]:
        """One request's reply texts, with bounded retries; never runs past the deadline.

        Each attempt goes to the pool's least busy server, never back to one this request
        already failed on while another is left; with several servers each gets a try
        before the retries count. A server's unusable answer (not JSON, no choices, a 404)
        marks that server and sends the request to another; with none left it is the error,
        naming the server that gave it.
        """
        payload = json.dumps(body).encode('utf-8')
        attempts = self.retries + len(self.pool)
        failed_on: set[str] = set()
        last = 'no attempt made'
        for attempt in range(attempts):
            remaining = deadline - time.monotonic()
            if remaining <= 0.05:
                last = f'{last}; out of time'
                break
            endpoint = self.pool.acquire(failed_on)
            try:
                texts = _texts(self._post_once(payload, min(self.timeout_s, remaining),
                                               endpoint))
            except _BadAnswerError as exc:
                last = self._scrub(f'{endpoint}: {exc}')
                self.pool.release(endpoint, last)
                failed_on.add(endpoint)
                if len(failed_on) >= len(self.pool):
                    raise BackendError(last) from None
                LOGGER.warning('%s; trying another server', last)
                continue
            except _RetryableError as exc:
                last = f'{endpoint}: {self._scrub(str(exc))}'
                self.pool.release(endpoint, last)
                failed_on.add(endpoint)
                LOGGER.warning('attempt %d of %d failed: %s', attempt + 1, attempts, last)
            except BackendError as exc:
                self.pool.release(endpoint, str(exc))
                raise
            else:
                self.pool.release(endpoint)
                return texts
            if len(failed_on) < len(self.pool):
                continue  # another server is left: try it at once
            if attempt + 1 < attempts:
                pause = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
                time.sleep(max(0.0, min(pause, deadline - time.monotonic())))
        raise BackendError(
            self._scrub(
                f'OpenAI-compatible server at {self.base_url} gave no answer after '
                f'{attempts} attempt(s) ({self.timeout_s:g} s timeout each): {last}'
            )
        )

    # -- Backend -------------------------------------------------------------------------------

    def generate(self, request: GenerationRequest) -> list[str]:
        """request.samples replies: one request with n, the shortfall sent concurrently."""
        if self._closed:
            raise BackendError(f'openai backend for {self.base_url} is closed')
        wanted = int(request.samples)
        if wanted < 1:
            raise BackendError(f'samples must be >= 1, got {wanted}')
        image_urls = [
            to_data_url(image, self.max_image_pixels, self.image_format)
            for image in request.images
        ]
        deadline = time.monotonic() + self.timeout_s * (self.retries + 1)
        texts: list[str] = []
        if self.use_n and not self._n_unsupported and wanted > 1:
            try:
                texts = self._post(self._body(request, image_urls, wanted, request.seed),
                                   deadline)[:wanted]
            except BackendError as exc:
                if ': HTTP 400' not in str(exc):
                    raise
                # Some servers refuse n > 1 outright; ask for one choice per request instead.
                LOGGER.warning('%s refused n=%d (%s); sending single-choice requests',
                               self.endpoint, wanted, exc)
                self._n_unsupported = True
            if 0 < len(texts) < wanted:
                LOGGER.info('%s answered %d of n=%d choices; sending single-choice requests '
                            'from now on', self.endpoint, len(texts), wanted)
                self._n_unsupported = True
        missing = wanted - len(texts)
        if missing > 0:
            seeds = [request.seed + len(texts) + i for i in range(missing)]
            texts.extend(self._concurrent(request, image_urls, seeds, deadline))
        texts = texts[:wanted]
        self._warn_if_collapsed(request, texts)
        return texts

    def _warn_if_collapsed(self, request: GenerationRequest, texts: list[str]) -> None:
        """Warn (once) when N sampled chains came back identical.

        Servers that take their default sampling from the checkpoint's generation_config
        (vLLM by default, transformers serve) inherit Qwen2.5-VL's top_k 1, which makes every
        chain the greedy one whatever the temperature; COT-SC then fuses N copies of one chain.
        """
        if self._warned_collapse or len(texts) < 2 or request.temperature <= 0:
            return
        if len(set(texts)) == 1:
            self._warned_collapse = True
            LOGGER.warning(
                '%s: all %d sampled chains are identical at temperature %g: the server '
                "probably samples with the model's own top_k (Qwen2.5-VL ships top_k 1). "
                'Turn it off on the server (vLLM: --generation-config vllm) or per request '
                "with extra_body (vLLM: {'top_k': -1}; transformers serve: "
                '{\'generation_config\': \'{"top_k": 0}\'}).',
                self.base_url,
                len(texts),
                request.temperature,
            )

    def _concurrent(self, request: GenerationRequest, image_urls: list[str],
                    seeds: list[int], deadline: float) -> list[str]:
        """One single-choice request per seed, all in flight at once (up to max_concurrency)."""

        def one(seed: int) -> str:
            return self._post(self._body(request, image_urls, 1, seed), deadline)[0]

        if len(seeds) == 1:
            return [one(seeds[0])]
        workers = min(len(seeds), self.max_concurrency)
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix='openai-chain') as pool:
            futures = [pool.submit(one, seed) for seed in seeds]
            # in seed order; the first failure is raised (BackendError)
            return [future.result() for future in futures]

    def close(self) -> None:
        self._closed = True


def _texts(data: dict[str, Any]) -> list[str]:
    """The reply texts of a chat-completions answer, in choice order."""
    choices = data.get('choices')
    if not isinstance(choices, list) or not choices:
        error = data.get('error')
        raise _BadAnswerError('the answer has no choices'
                         + (f' (error: {str(error)[:ERROR_BODY_CHARS]})' if error else ''))
    texts = []
    for choice in sorted(choices, key=_choice_index):
        message = choice.get('message') if isinstance(choice, dict) else None
        if not isinstance(message, dict):
            raise _BadAnswerError('a choice has no message')
        texts.append(_content_text(message.get('content')))
    return texts


def _choice_index(choice: Any) -> int:
    index = choice.get('index') if isinstance(choice, dict) else None
    return index if isinstance(index, int) else 0


def _content_text(content: Any) -> str:
    """The text of a message's content: a string, a list of typed parts, or null."""
    if content is None:
        return ''
    if isinstance(content, str):
        return content
    if isinstance(content, list):
        return ''.join(
            str(part.get('text', '')) for part in content if isinstance(part, dict)
        )
    return str(content)

