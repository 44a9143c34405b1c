"""Model backends and the one mapping from a backend's name to its factory.

The transformers, openai and recorded modules are imported by their factories, only when
chosen, so that the kinematic path (and the tests of the planner core) never load torch
glue or an HTTP client.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from offemma_planner.backends.base import Backend, BackendError, GenerationRequest
from offemma_planner.backends.kinematic import KinematicBackend

if TYPE_CHECKING:
    from offemma_planner.planning.planner_config import PlannerConfig

__all__ = ['BACKEND_FACTORIES', 'KNOWN_BACKENDS', 'Backend', 'BackendError',
           'GenerationRequest', 'KinematicBackend', 'make_backend', 'parse_extra_body']


def parse_extra_body(text: str) -> dict[str, Any] | None:
    """The openai.extra_body parameter as a dict (None when empty); ValueError when it is not
    a JSON object. JSON is parsed, never evaluated."""
    if not text:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f'parameter openai.extra_body is not JSON: {exc}') from exc
    if not isinstance(value, dict):
        raise ValueError('parameter openai.extra_body must be a JSON object')
    return value


def _transformers(config: PlannerConfig) -> Backend:
    from offemma_planner.backends.transformers_backend import TransformersBackend  # noqa: PLC0415 - optional (torch)

    return TransformersBackend(
        model=config.model, dtype=config.transformers_dtype,
        device_map=config.transformers_device_map,
        attn_implementation=config.transformers_attn_implementation,
        max_image_pixels=config.transformers_max_image_pixels,
        batch_frames=config.transformers_batch_frames,
        batch_window_ms=config.transformers_batch_window_ms)


def _openai(config: PlannerConfig) -> Backend:
    from offemma_planner.backends.openai_backend import OpenAIBackend  # noqa: PLC0415 - only when chosen

    return OpenAIBackend(
        base_url=config.openai_base_url, model=config.model,
        api_key_env=config.openai_api_key_env, timeout_s=config.openai_timeout_s,
        retries=config.openai_retries, use_n=config.openai_use_n,
        max_image_pixels=config.transformers_max_image_pixels,
        extra_body=parse_extra_body(config.openai_extra_body))


def _kinematic(config: PlannerConfig) -> Backend:
    return KinematicBackend(horizon_steps=config.horizon_steps)


def _recorded(config: PlannerConfig) -> Backend:
    from offemma_planner.backends.recorded import RecordedBackend  # noqa: PLC0415 - only when chosen

    return RecordedBackend(path=config.recorded_path)


#: The backend parameter's values, each with the factory that builds it from the config.
BACKEND_FACTORIES: dict[str, Callable[[PlannerConfig], Backend]] = {
    'kinematic': _kinematic,
    'transformers': _transformers,
    'openai': _openai,
    'recorded': _recorded,
}
KNOWN_BACKENDS = tuple(BACKEND_FACTORIES)


def make_backend(config: PlannerConfig) -> Backend:
    """The backend config.backend names, wrapped in a RecordingBackend when record.path is
    set (every reply of any backend is then appended to that JSONL file)."""
    factory = BACKEND_FACTORIES.get(config.backend)
    if factory is None:
        raise ValueError(f'unknown backend {config.backend!r}; known: '
                         f'{", ".join(KNOWN_BACKENDS)}')
    backend = factory(config)
    if config.record_path:
        from offemma_planner.backends.recorded import RecordingBackend  # noqa: PLC0415 - only when chosen

        return RecordingBackend(backend, config.record_path)  # type: ignore[no-any-return]
    return backend
