"""In-process VLM through the transformers library (Qwen2.5-VL, Llama-3.2-Vision, ...).

Any image-text-to-text checkpoint loads through the library's own code paths
(AutoProcessor + AutoModelForImageTextToText), from a hub id in the local cache or from a
directory. The N chains of one frame are sampled in ONE batched generate call
(num_return_sequences=N): the prompt and image are encoded once and the N sequences decode
side by side, which is what makes COT-SC affordable (see bench/bench_batched_sampling.py).

With batch_frames F > 1, frames planned at once (planner_node max_in_flight > 1) also share
calls: a FrameBatcher gathers the requests that arrive while a call runs, or within
batch_window_ms of the first, up to F, and runs them as ONE generate call, their prompts
left-padded into one batch and N sequences each (one call for F frames costs much less than
F calls: bench/bench_gpu_latency.py --frames). Only requests with the same sampling
settings, N and image count share a call; the call generates the longest max_new_tokens
among them and each request's rows are cut to its own. Each caller gets its own N texts,
in order. If the batched call fails (one bad image, an out-of-memory of the bigger batch),
every request of it runs alone, so an error reaches only the caller whose request causes it.

Seeding: torch's RNG draws for a whole call, so a batched call cannot reproduce what each
frame would have sampled alone. It is seeded with its first request's seed; the texts then
depend on which frames shared the call and in what order, which depends on timing, so a run
with batching is not reproducible text for text. A request served alone (batch_frames 1,
one frame at a time, or a batch of one) is the unbatched call, bit for bit: the same
generate call, seeded with its own seed.
"""

from __future__ import annotations

import gc
import logging
import os
import socket
import threading
import urllib.parse
from collections.abc import Hashable
from pathlib import Path
from typing import Any, NamedTuple

from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.frame_batcher import FrameBatcher
from offemma_planner.backends.images import DEFAULT_MAX_PIXELS, to_pil

LOGGER = logging.getLogger(__name__)

DTYPE_NAMES = {
    'bfloat16': 'bfloat16',
    'bf16': 'bfloat16',
    'float16': 'float16',
    'fp16': 'float16',
    'half': 'float16',
    'float32': 'float32',
    'fp32': 'float32',
    'float': 'float32',
}


def _offline() -> bool:
    return any(
        os.environ.get(name, '').strip().lower() in ('1', 'true', 'yes', 'on')
        for name in ('HF_HUB_OFFLINE', 'TRANSFORMERS_OFFLINE')
    )


HUB_PROBE_TIMEOUT_S = 3.0
_PROXY_VARIABLES = ('HTTPS_PROXY', 'https_proxy', 'HTTP_PROXY', 'http_proxy', 'ALL_PROXY',
                    'all_proxy')


def _hub_unreachable(endpoint: str, timeout_s: float = HUB_PROBE_TIMEOUT_S) -> str | None:
    """Why the hub at `endpoint` cannot be reached, or None when a connection opens (or a
    proxy is set, which a direct probe cannot speak for). Without this a machine with no
    network retries the hub for minutes before the same error."""
    if any(os.environ.get(name) for name in _PROXY_VARIABLES):
        return None
    url = urllib.parse.urlsplit(endpoint)
    if not url.hostname:
        return None
    port = url.port or (443 if url.scheme == 'https' else 80)
    try:
        socket.create_connection((url.hostname, port), timeout=timeout_s).close()
    except OSError as exc:
        return f'the hub at {endpoint} cannot be reached ({exc.strerror or exc})'
    return None


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split())


class _Prepared(NamedTuple):
    """A request with its images already converted (in the caller's thread)."""

    request: GenerationRequest
    images: list[Any]


def _batch_key(prepared: _Prepared) -> Hashable:
    """What must be equal for requests to share one generate call."""
    request = prepared.request
    return (request.samples, request.temperature, request.top_p,
            request.extra.get('top_k', 0), len(prepared.images))


def _looks_like_path(model: str) -> bool:
    return model.startswith(('/', './', '../', '~')) or model.count('/') > 1 or '\\' in model


def _not_local_message(model: str) -> str:
    return (
        f"weights for model '{model}' are not available locally (the hub is offline or "
        'unreachable and the hub cache has no copy). Download them on a connected machine '
        f'(e.g. `hf download {model}`) and copy the cache, or set `model` to a local '
        'directory that holds config.json, the processor/tokenizer files and the weights '
        '(a save_pretrained directory).'
    )


class TransformersBackend:
    """A transformers image-text-to-text model run in this process."""

    name = 'transformers'

    def __init__(
        self,
        model: str,
        *,
        dtype: str = 'auto',
        device_map: str = 'auto',
        attn_implementation: str = 'sdpa',
        max_image_pixels: int = DEFAULT_MAX_PIXELS,
        trust_remote_code: bool = False,
        batch_frames: int = 1,
        batch_window_ms: float = 50.0,
    ) -> None:
        if not model:
            raise BackendError('transformers backend: `model` is empty (hub id or directory)')
        if max_image_pixels <= 0:
            raise BackendError(f'max_image_pixels must be positive, got {max_image_pixels}')
        if batch_frames < 1 or batch_window_ms < 0:
            raise BackendError(f'batch_frames must be >= 1 and batch_window_ms >= 0, got '
                               f'{batch_frames} and {batch_window_ms}')
        self.model = model
        self.max_image_pixels = int(max_image_pixels)
        self._lock = threading.Lock()
        self._closed = False
        self._local_only = False   # the hub cannot be reached: load from the cache alone

        try:
            import torch  # noqa: PLC0415 - optional (torch)
            import transformers  # noqa: PLC0415 - optional (torch)
        except ImportError as exc:  # pragma: no cover - both are in requirements.txt
            raise BackendError(f'transformers backend needs torch and transformers: {exc}') from exc
        self._torch = torch

        cuda = torch.cuda.is_available()
        self.torch_dtype = self._resolve_dtype(dtype, cuda)
        self.device_map = self._resolve_device_map(device_map, cuda)
        self.attn_implementation = attn_implementation or None
        source = self._resolve_source(model)

        LOGGER.info(
            'loading %s (dtype %s, device_map %s, attention %s)',
            model,
            self.torch_dtype,
            self.device_map,
            self.attn_implementation,
        )
        try:
            self._processor = transformers.AutoProcessor.from_pretrained(
                source, trust_remote_code=trust_remote_code, local_files_only=self._local_only
            )
            self._model = self._load_model(transformers, source, trust_remote_code)
        except BackendError:
            raise
        except OSError as exc:
            cause = _one_line(exc)
            hub_trouble = _offline() or any(w in cause.lower() for w in ('offline', 'connect'))
            if hub_trouble and not Path(source).expanduser().is_dir():
                raise BackendError(f'{_not_local_message(model)} Cause: {cause}') from exc
            raise BackendError(f'cannot load model {model!r}: {cause}') from exc
        except ImportError as exc:
            raise BackendError(
                f'cannot load model {model!r}: a package it needs is missing: {_one_line(exc)}'
            ) from exc
        except Exception as exc:
            raise BackendError(
                f'cannot load model {model!r}: {type(exc).__name__}: {_one_line(exc)}'
            ) from exc
        self._model.eval()
        tokenizer = getattr(self._processor, 'tokenizer', None)
        self._tokenizer = tokenizer if tokenizer is not None else self._processor
        self._pad_token_id = self._find_pad_token_id()
        if batch_frames > 1 and getattr(self._tokenizer, 'pad_token', None) is None \
                and self._pad_token_id is not None:
            # Padding several prompts into one batch needs a pad token; a checkpoint without
            # one pads with the id generate pads with (its eos).
            self._tokenizer.pad_token_id = self._pad_token_id
        #: Gathers concurrent requests into batched calls (batch_frames 1: each alone).
        self.batcher: FrameBatcher[_Prepared, list[str]] = FrameBatcher(
            self._generate_one, self._generate_many, max_items=batch_frames,
            window_s=batch_window_ms / 1e3, key=_batch_key)

    # -- loading -------------------------------------------------------------------------------

    def _resolve_dtype(self, dtype: str, cuda: bool) -> Any:
        key = (dtype or 'auto').strip().lower()
        if key == 'auto':
            return self._torch.bfloat16 if cuda else self._torch.float32
        if key not in DTYPE_NAMES:
            raise BackendError(
                f'unknown dtype {dtype!r}: use auto, bfloat16, float16 or float32'
            )
        return getattr(self._torch, DTYPE_NAMES[key])

    @staticmethod
    def _resolve_device_map(device_map: str, cuda: bool) -> str:
        key = (device_map or 'auto').strip()
        if key == 'auto':
            return 'auto' if cuda else 'cpu'
        if key.startswith('cuda') and not cuda:
            raise BackendError(f'device_map {device_map!r} asks for CUDA but no GPU is available')
        return key

    def _resolve_source(self, model: str) -> str:
        path = Path(model).expanduser()
        if path.is_dir():
            if not (path / 'config.json').is_file():
                raise BackendError(
                    f"model directory '{path}' has no config.json: point `model` at a "
                    'save_pretrained directory (config.json, weights, processor files)'
                )
            return str(path)
        if _looks_like_path(model):
            raise BackendError(f"model directory '{path}' does not exist")
        from huggingface_hub import constants, try_to_load_from_cache  # noqa: PLC0415 - as torch

        try:
            cached = try_to_load_from_cache(repo_id=model, filename='config.json')
        except Exception as exc:  # an invalid repo id, for one
            raise BackendError(f'{_not_local_message(model)} Cause: {exc}') from exc
        if _offline():
            if not isinstance(cached, str):
                raise BackendError(_not_local_message(model))
            return model
        unreachable = _hub_unreachable(constants.ENDPOINT)
        if unreachable and not isinstance(cached, str):
            raise BackendError(f'{_not_local_message(model)} Cause: {unreachable}.')
        if unreachable:
            LOGGER.warning('%s; loading %s from the local cache', unreachable, model)
            self._local_only = True
        return model

    def _load_model(self, transformers: Any, source: str, trust_remote_code: bool) -> Any:
        auto = transformers.AutoModelForImageTextToText
        kwargs: dict[str, Any] = {'dtype': self.torch_dtype, 'trust_remote_code': trust_remote_code,
                                  'local_files_only': self._local_only}
        attn = self.attn_implementation
        try:
            return auto.from_pretrained(
                source, device_map=self.device_map, attn_implementation=attn, **kwargs
            )
        except (ValueError, ImportError, NotImplementedError, RuntimeError) as exc:
            text = str(exc).lower()
            if attn and attn != 'eager' and (attn.lower() in text or 'attn_implementation' in text):
                LOGGER.warning('%s cannot use attention %r (%s); using eager', source, attn, exc)
                self.attn_implementation = 'eager'
                return self._load_model(transformers, source, trust_remote_code)
            if 'device_map' not in text and 'accelerate' not in text:
                raise
            # accelerate's dispatch cannot apply (model class or environment): load whole and move.
            device = 'cuda' if self.device_map == 'auto' else self.device_map
            LOGGER.warning(
                'device_map %r cannot apply (%s); loading on %s', self.device_map, exc, device
            )
            model = auto.from_pretrained(source, attn_implementation=attn, **kwargs)
            self.device_map = device
            return model.to(device)

    def _find_pad_token_id(self) -> int | None:
        config = getattr(self._model, 'generation_config', None)
        for candidate in (
            getattr(config, 'pad_token_id', None),
            getattr(self._tokenizer, 'pad_token_id', None),
            getattr(config, 'eos_token_id', None),
            getattr(self._tokenizer, 'eos_token_id', None),
        ):
            value = candidate[0] if isinstance(candidate, list) and candidate else candidate
            if isinstance(value, int):
                return value
        return None

    # -- generation ----------------------------------------------------------------------------

    @property
    def hf_model(self) -> Any:
        """The loaded transformers model (for tests and diagnostics)."""
        return self._model

    @property
    def processor(self) -> Any:
        return self._processor

    def messages(self, request: GenerationRequest) -> list[dict[str, Any]]:
        """The chat: system, then user with one image part per image followed by the text.

        Content is always a list of typed parts: the form transformers' processors document
        for multimodal chats, and the one Llama-3.2-Vision's template wants even for the
        system message.
        """
        chat: list[dict[str, Any]] = []
        if request.system_prompt:
            chat.append(
                {'role': 'system', 'content': [{'type': 'text', 'text': request.system_prompt}]}
            )
        parts: list[dict[str, Any]] = [{'type': 'image'} for _ in request.images]
        parts.append({'type': 'text', 'text': request.user_prompt})
        chat.append({'role': 'user', 'content': parts})
        return chat

    def generate(self, request: GenerationRequest) -> list[str]:
        """request.samples replies from one batched generate call (one call, N sequences),
        which it may share with other frames' requests (batch_frames > 1)."""
        if request.samples < 1:
            raise BackendError(f'samples must be >= 1, got {request.samples}')
        if self._closed:
            raise BackendError(f'transformers backend for {self.model} is closed')
        images = [to_pil(image, self.max_image_pixels) for image in request.images]
        return self.batcher.submit(_Prepared(request, images))

    def _generate_one(self, prepared: _Prepared) -> list[str]:
        """One request alone: the unbatched call, its errors as BackendError."""
        with self._lock:
            if self._closed:
                raise BackendError(f'transformers backend for {self.model} is closed')
            try:
                return self._generate(prepared.request, prepared.images)
            except BackendError:
                raise
            except Exception as exc:
                if self._torch.cuda.is_available():
                    self._torch.cuda.empty_cache()  # after an out-of-memory, free what it held
                raise BackendError(
                    f'generation with {self.model} failed: {type(exc).__name__}: {_one_line(exc)}'
                ) from exc

    def _generate_many(self, batch: list[_Prepared]) -> list[list[str]]:
        """Several requests in one generate call; any error makes the batcher run each alone."""
        with self._lock:
            if self._closed:
                raise BackendError(f'transformers backend for {self.model} is closed')
            try:
                return self._generate_batch(batch)
            except Exception as exc:
                if self._torch.cuda.is_available():
                    self._torch.cuda.empty_cache()
                LOGGER.warning('one generate call for %d frames failed (%s: %s); each frame '
                               'runs alone', len(batch), type(exc).__name__, _one_line(exc))
                raise

    def _prompt(self, request: GenerationRequest) -> str:
        prompt = self._processor.apply_chat_template(
            self.messages(request), add_generation_prompt=True, tokenize=False
        )
        return prompt[0] if isinstance(prompt, list) else prompt  # type: ignore[no-any-return]

    def _sampling_kwargs(self, request: GenerationRequest) -> dict[str, Any]:
        """generate's arguments besides the inputs and max_new_tokens."""
        sampling = request.temperature > 0
        kwargs: dict[str, Any] = {
            'num_return_sequences': int(request.samples) if sampling else 1,
            'do_sample': sampling,
        }
        if sampling:
            kwargs['temperature'] = float(request.temperature)
            kwargs['top_p'] = float(request.top_p)
            # A checkpoint's own generation_config may be near-greedy (Qwen2.5-VL ships
            # top_k 1): left alone, the N chains would be one chain N times. 0 turns top-k
            # off; request.extra['top_k'] sets it.
            kwargs['top_k'] = int(request.extra.get('top_k', 0))  # type: ignore[call-overload]
        if self._pad_token_id is not None:
            kwargs['pad_token_id'] = self._pad_token_id
        return kwargs

    def _seeded_generate(self, seed: int, inputs: Any, kwargs: dict[str, Any]) -> Any:
        """model.generate under `seed`, leaving the process's own RNG state as it was."""
        torch = self._torch
        devices = list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []
        with torch.random.fork_rng(devices=devices), torch.inference_mode():
            torch.manual_seed(int(seed))
            output = self._model.generate(**inputs, **kwargs)
        return getattr(output, 'sequences', output)

    def _texts(self, request: GenerationRequest, new_tokens: Any) -> list[str]:
        """The request's replies from its rows of new tokens."""
        texts = [str(text) for text in
                 self._tokenizer.batch_decode(new_tokens, skip_special_tokens=True)]
        if request.temperature <= 0:
            # Greedy decoding has one answer; the N chains are that answer N times.
            texts = texts[:1] * int(request.samples)
        if len(texts) != request.samples:
            raise BackendError(
                f'{self.model} returned {len(texts)} sequences, expected {request.samples}'
            )
        return texts

    def _generate(self, request: GenerationRequest, images: list[Any]) -> list[str]:
        inputs = self._processor(
            text=[self._prompt(request)],
            images=images or None,
            return_tensors='pt',
            add_special_tokens=False,  # the chat template already wrote BOS where the model has one
        )
        inputs = inputs.to(self._model.device, dtype=self._model.dtype)
        kwargs = {'max_new_tokens': int(request.max_new_tokens), **self._sampling_kwargs(request)}
        sequences = self._seeded_generate(request.seed, inputs, kwargs)
        return self._texts(request, sequences[:, inputs['input_ids'].shape[1] :])

    def _generate_batch(self, batch: list[_Prepared]) -> list[list[str]]:
        """Requests of one _batch_key in one call: prompts left-padded (generation appends on
        the right), images as one list per prompt, N rows per request in request order."""
        requests = [prepared.request for prepared in batch]
        any_image = any(prepared.images for prepared in batch)
        inputs = self._processor(
            text=[self._prompt(request) for request in requests],
            images=[prepared.images for prepared in batch] if any_image else None,
            return_tensors='pt',
            padding=True,
            padding_side='left',
            add_special_tokens=False,
        )
        inputs = inputs.to(self._model.device, dtype=self._model.dtype)
        first = requests[0]
        longest = max(int(request.max_new_tokens) for request in requests)
        kwargs = {'max_new_tokens': longest, **self._sampling_kwargs(first)}
        sequences = self._seeded_generate(first.seed, inputs, kwargs)
        new_tokens = sequences[:, inputs['input_ids'].shape[1] :]
        rows = int(kwargs['num_return_sequences'])
        if new_tokens.shape[0] != rows * len(requests):
            raise BackendError(f'{self.model} returned {new_tokens.shape[0]} sequences for '
                               f'{len(requests)} requests of {rows}')
        return [self._texts(request, new_tokens[i * rows:(i + 1) * rows,
                                                : int(request.max_new_tokens)])
                for i, request in enumerate(requests)]

    def close(self) -> None:
        """Free the model; later generate calls raise BackendError."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._model = None
            self._processor = None
            self._tokenizer = None
            gc.collect()
            if self._torch.cuda.is_available():
                self._torch.cuda.empty_cache()

    def __repr__(self) -> str:
        return (
            f'TransformersBackend(model={self.model!r}, dtype={self.torch_dtype}, '
            f'device_map={self.device_map!r}, attn_implementation={self.attn_implementation!r}, '
            f'batch_frames={self.batcher.max_items})'
        )
