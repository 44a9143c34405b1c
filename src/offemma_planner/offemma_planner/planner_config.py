"""The planner_node's parameters as one checked dataclass.

PLANNER_PARAMETERS lists every parameter (name as in config/offemma.params.yaml, default,
description, numeric range or None) so that the node declares them with descriptions and
ranges, and `ros2 param describe` tells users what each one does. PlannerConfig.from_params
takes the flattened dotted names (what load_node_params or the node's parameters give) and
raises a ValueError naming the parameter for anything it cannot accept.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

from offemma_msgs_py import topics

from .cot_sc import FUSION_RULES

METHODS = ('zero-shot', 'cot', 'cot-sc', 'openemma', 'lightemma')
BACKENDS = ('transformers', 'openai', 'kinematic', 'recorded')
VISUAL_PROMPTS = ('overlay', 'mask', 'raw', 'none')
DTYPES = ('auto', 'bfloat16', 'float16', 'float32')


class ParameterSpec(NamedTuple):
    """One planner_node parameter: unpacks as (name, default, description, range)."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None


def _choices(values: tuple[str, ...]) -> str:
    return ' | '.join(values)


PLANNER_PARAMETERS: list[ParameterSpec] = [
    ParameterSpec('visual_prompt', 'overlay',
                  f'Image given to the model: {_choices(VISUAL_PROMPTS)} (overlay: camera '
                  'image blended with the label colours; mask: the colour mask alone; raw: '
                  'the camera image without VP; none: text only)', None),
    ParameterSpec('odometry_topic', topics.ODOMETRY,
                  'nav_msgs/Odometry topic of the ego history', None),
    ParameterSpec('base_frame', topics.BASE_FRAME, 'frame_id of the published Path', None),
    ParameterSpec('history.step_s', 1.0, 'Seconds between ego-history samples', (0.05, 10.0)),
    ParameterSpec('history.steps', 5, 'Number of ego-history samples (the last at the stamp)',
                  (1, 60)),
    ParameterSpec('history.min_speed_mps', 0.3,
                  'Below this speed (m/s) the history curvature is taken as 0', (0.0, 10.0)),
    ParameterSpec('history.wait_s', 0.5,
                  'How long a frame waits for odometry to cover its stamp (s)', (0.0, 10.0)),
    ParameterSpec('history.buffer_s', 30.0, 'Seconds of odometry kept', (1.0, 3600.0)),
    ParameterSpec('method', 'cot-sc',
                  f'Planning method: {_choices(METHODS)} (cot and zero-shot sample 1 chain)',
                  None),
    ParameterSpec('samples', 5, 'N chains sampled per frame for cot-sc', (1, 64)),
    ParameterSpec('fusion.rule', 'sigma',
                  'COT-SC fusion: sigma (paper eq. 6-10; a plain mean for N <= 5) | robust '
                  '(drops chains far from the median chain by MAD)', None),
    ParameterSpec('fusion.eps', 0.01, 'epsilon of the 2 sigma + eps test (m)', (0.0, 100.0)),
    ParameterSpec('fusion.mad_k', 3.0, 'robust rule: MADs beyond the median distance that '
                  'drop a chain', (0.1, 100.0)),
    ParameterSpec('horizon.steps', 5, 'Number of (v, c) actions the model outputs', (1, 60)),
    ParameterSpec('horizon.dt_s', 1.0, 'Seconds each action holds', (0.05, 10.0)),
    ParameterSpec('prompts_file', 'prompts/offroad.yaml',
                  'Prompt templates (a path, or relative to the config directory)', None),
    ParameterSpec('legend_file', 'legend.yaml',
                  'Colour legend explained to the model (same file as the segmenter)', None),
    ParameterSpec('limits.max_speed_mps', 15.0,
                  'A parsed speed above this fails the chain (m/s)', (-100.0, 100.0)),
    ParameterSpec('limits.min_speed_mps', -3.0,
                  'A parsed speed below this fails the chain (m/s; negative = reverse)',
                  (-100.0, 100.0)),
    ParameterSpec('limits.max_abs_curvature', 1.0,
                  'A parsed |curvature| above this fails the chain (1/m)', (0.001, 100.0)),
    ParameterSpec('backend', 'kinematic', f'Model backend: {_choices(BACKENDS)}', None),
    ParameterSpec('model', 'Qwen/Qwen2.5-VL-7B-Instruct',
                  'Model id or local directory (transformers), or served model name (openai)',
                  None),
    ParameterSpec('generation.max_new_tokens', 512, 'Tokens generated per chain', (1, 32768)),
    ParameterSpec('generation.temperature', 0.7, 'Sampling temperature (0: greedy)',
                  (0.0, 5.0)),
    ParameterSpec('generation.top_p', 0.9, 'Nucleus sampling top-p', (0.0, 1.0)),
    ParameterSpec('generation.seed', 0, 'Random seed of the sampling', (0, 2**31 - 1)),
    ParameterSpec('transformers.dtype', 'auto', f'Weights dtype: {_choices(DTYPES)}', None),
    ParameterSpec('transformers.device_map', 'auto',
                  'transformers device_map: auto | cpu | cuda | cuda:N', None),
    ParameterSpec('transformers.attn_implementation', 'sdpa',
                  'Attention implementation (sdpa | eager | flash_attention_2)', None),
    ParameterSpec('transformers.max_image_pixels', 1003520,
                  'Images are resized to at most this many pixels', (3136, 100_000_000)),
    ParameterSpec('openai.base_url', 'http://127.0.0.1:8000/v1',
                  'OpenAI-compatible server base URL', None),
    ParameterSpec('openai.api_key_env', 'OPENAI_API_KEY',
                  'Name of the environment variable holding the API key (never the key)', None),
    ParameterSpec('openai.timeout_s', 60.0, 'HTTP timeout per request (s)', (0.1, 3600.0)),
    ParameterSpec('openai.retries', 2, 'Retries of a failed request', (0, 20)),
    ParameterSpec('openai.use_n', True,
                  'Ask for n choices in one request; else concurrent requests', None),
    ParameterSpec('openai.extra_body', '',
                  'JSON object merged into every request body, e.g. {"top_k": 0} so that '
                  "sampled chains differ on servers that apply a checkpoint's top_k=1; '' = none",
                  None),
    ParameterSpec('record.path', '', "JSONL file recording every reply; '' = off", None),
    ParameterSpec('recorded.path', '', 'JSONL of replies to replay (backend: recorded)', None),
]

_SPEC_BY_NAME = {spec.name: spec for spec in PLANNER_PARAMETERS}
#: Parameters every rclpy node has besides its own, which are not the planner's business.
ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
_CHOICES = {'visual_prompt': VISUAL_PROMPTS, 'method': METHODS,
            'fusion.rule': FUSION_RULES, 'backend': BACKENDS,
            'transformers.dtype': DTYPES}


def _field_name(param: str) -> str:
    return param.replace('.', '_')


@dataclass(frozen=True)
class PlannerConfig:
    """Every planner_node parameter; field names are the dotted names with '_' for '.'."""

    visual_prompt: str = 'overlay'
    odometry_topic: str = topics.ODOMETRY
    base_frame: str = topics.BASE_FRAME
    history_step_s: float = 1.0
    history_steps: int = 5
    history_min_speed_mps: float = 0.3
    history_wait_s: float = 0.5
    history_buffer_s: float = 30.0
    method: str = 'cot-sc'
    samples: int = 5
    fusion_rule: str = 'sigma'
    fusion_eps: float = 0.01
    fusion_mad_k: float = 3.0
    horizon_steps: int = 5
    horizon_dt_s: float = 1.0
    prompts_file: str = 'prompts/offroad.yaml'
    legend_file: str = 'legend.yaml'
    limits_max_speed_mps: float = 15.0
    limits_min_speed_mps: float = -3.0
    limits_max_abs_curvature: float = 1.0
    backend: str = 'kinematic'
    model: str = 'Qwen/Qwen2.5-VL-7B-Instruct'
    generation_max_new_tokens: int = 512
    generation_temperature: float = 0.7
    generation_top_p: float = 0.9
    generation_seed: int = 0
    transformers_dtype: str = 'auto'
    transformers_device_map: str = 'auto'
    transformers_attn_implementation: str = 'sdpa'
    transformers_max_image_pixels: int = 1003520
    openai_base_url: str = 'http://127.0.0.1:8000/v1'
    openai_api_key_env: str = 'OPENAI_API_KEY'
    openai_timeout_s: float = 60.0
    openai_retries: int = 2
    openai_use_n: bool = True
    openai_extra_body: str = ''
    record_path: str = ''
    recorded_path: str = ''

    def __post_init__(self) -> None:
        for spec in PLANNER_PARAMETERS:
            _check(spec, getattr(self, _field_name(spec.name)))
        if self.limits_min_speed_mps > self.limits_max_speed_mps:
            raise ValueError(f'parameter limits.min_speed_mps ({self.limits_min_speed_mps}) '
                             f'must not exceed limits.max_speed_mps ({self.limits_max_speed_mps})')
        if self.backend == 'recorded' and not self.recorded_path:
            raise ValueError("parameter recorded.path must be set when backend is 'recorded'")

    @property
    def effective_samples(self) -> int:
        """Chains sampled per frame: N for cot-sc, 1 for cot and zero-shot."""
        return self.samples if self.method == 'cot-sc' else 1

    @property
    def uses_legend(self) -> bool:
        """Whether the image carries the label colours, so the prompt explains them."""
        return self.visual_prompt in ('overlay', 'mask')

    def get(self, name: str) -> Any:
        """A parameter's value by its dotted name."""
        if name not in _SPEC_BY_NAME:
            raise KeyError(f'no planner parameter {name!r}')
        return getattr(self, _field_name(name))

    def to_params(self) -> dict[str, Any]:
        """The dotted-name parameters (the inverse of from_params)."""
        return {spec.name: self.get(spec.name) for spec in PLANNER_PARAMETERS}

    @staticmethod
    def unknown_params(params: Mapping[str, Any]) -> list[str]:
        """Names in params that are no planner parameter (typos, for a warning)."""
        return sorted(name for name in params if name not in _SPEC_BY_NAME
                      and name not in ROS_OWN_PARAMETERS and not name.startswith('qos_overrides.'))

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, strict: bool = False) -> PlannerConfig:
        """Build from dotted names; missing ones take their defaults. Unknown names are
        ignored (see unknown_params) unless strict, where they raise ValueError."""
        if strict:
            unknown = cls.unknown_params(params)
            if unknown:
                raise ValueError(f'unknown planner parameter(s): {", ".join(unknown)}')
        values = {}
        for spec in PLANNER_PARAMETERS:
            if spec.name in params:
                values[_field_name(spec.name)] = _coerce(spec, params[spec.name])
        return cls(**values)


# Every field has a spec and the other way round (checked at import, so they never drift).
assert [f.name for f in fields(PlannerConfig)] == [_field_name(s.name) for s in PLANNER_PARAMETERS]


def _coerce(spec: ParameterSpec, value: Any) -> Any:
    """The value in the type of the parameter's default (ints are fine for floats)."""
    expected = type(spec.default)
    if expected is bool:
        if not isinstance(value, bool):
            raise ValueError(f'parameter {spec.name} must be true or false, got {value!r}')
        return value
    if expected is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f'parameter {spec.name} must be an integer, got {value!r}')
        return value
    if expected is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'parameter {spec.name} must be a number, got {value!r}')
        return float(value)
    if not isinstance(value, str):
        raise ValueError(f'parameter {spec.name} must be a string, got {value!r}')
    return value


def _check(spec: ParameterSpec, value: Any) -> None:
    _coerce(spec, value)
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f'parameter {spec.name} must be finite, got {value!r}')
    if spec.range is not None:
        low, high = spec.range
        if not low <= value <= high:
            raise ValueError(f'parameter {spec.name} = {value!r} outside [{low}, {high}]')
    choices = _CHOICES.get(spec.name)
    if choices is not None and value not in choices:
        raise ValueError(f'parameter {spec.name} = {value!r} is not one of '
                         f'{", ".join(choices)}')
    if spec.name == 'openai.extra_body' and value:
        parse_extra_body(value)
    # The other positive parameters have ranges starting above 0; top_p's closed range
    # (what ROS declares) must start at 0.
    if spec.name == 'generation.top_p' and value <= 0:
        raise ValueError(f'parameter {spec.name} must be positive, got {value!r}')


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
