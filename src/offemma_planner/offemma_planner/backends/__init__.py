"""Model backends and the factory that picks one by config.

The transformers, openai and recorded backends are imported only when chosen, so that the
kinematic path (and the tests of the planner core) never need torch or an HTTP client.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import Backend, BackendError, GenerationRequest
from .kinematic import KinematicBackend

if TYPE_CHECKING:
    from ..planner_config import PlannerConfig

KNOWN_BACKENDS = ('kinematic', 'transformers', 'openai', 'recorded')

__all__ = ['KNOWN_BACKENDS', 'Backend', 'BackendError', 'GenerationRequest', 'KinematicBackend',
           'make_backend']


def _inner_backend(config: PlannerConfig) -> Backend:
    kind = config.backend
    if kind == 'kinematic':
        return KinematicBackend(horizon_steps=config.horizon_steps)
    if kind == 'transformers':
        from .transformers_backend import TransformersBackend

        return TransformersBackend(
            model=config.model, dtype=config.transformers_dtype,
            device_map=config.transformers_device_map,
            attn_implementation=config.transformers_attn_implementation,
            max_image_pixels=config.transformers_max_image_pixels)
    if kind == 'openai':
        from ..planner_config import parse_extra_body
        from .openai_backend import OpenAIBackend

        return OpenAIBackend(
            base_url=config.openai_base_url, model=config.model,
            api_key_env=config.openai_api_key_env, timeout_s=config.openai_timeout_s,
            retries=config.openai_retries, use_n=config.openai_use_n,
            max_image_pixels=config.transformers_max_image_pixels,
            extra_body=parse_extra_body(config.openai_extra_body))
    if kind == 'recorded':
        from .recorded import RecordedBackend

        return RecordedBackend(path=config.recorded_path)
    raise ValueError(f'unknown backend {kind!r}; known: {", ".join(KNOWN_BACKENDS)}')


def make_backend(config: PlannerConfig) -> Backend:
    """The backend config.backend names, wrapped in a RecordingBackend when record.path is
    set (every reply of any backend is then appended to that JSONL file)."""
    backend = _inner_backend(config)
    if config.record_path:
        from .recorded import RecordingBackend

        return RecordingBackend(backend, config.record_path)  # type: ignore[no-any-return]
    return backend
