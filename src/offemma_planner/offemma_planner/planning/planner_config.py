"""The planner_node's parameters as one checked dataclass.

PLANNER_PARAMETERS lists every parameter (name as in config/offemma.params.yaml, default,
description, numeric range or None) so that the node declares them with descriptions and
ranges, and `ros2 param describe` tells users what each one does. PlannerConfig.from_params
takes the flattened dotted names (what load_node_params or the node's parameters give) and
raises a ValueError naming the parameter for anything it cannot accept.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

from offemma_msgs_py import topics
from offemma_planner.backends import KNOWN_BACKENDS, parse_extra_body
from offemma_planner.core.cot_sc import FUSION_RULES
from offemma_planner.guard.plan_guard import GUARD_MODES

METHODS = ('zero-shot', 'cot', 'cot-sc', 'openemma', 'lightemma')
BACKENDS = KNOWN_BACKENDS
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
    history_wait_past_stamp: bool = False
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
    transformers_batch_frames: int = 1
    transformers_batch_window_ms: float = 50.0
    openai_base_url: str = 'http://127.0.0.1:8000/v1'
    openai_api_key_env: str = 'OPENAI_API_KEY'
    openai_timeout_s: float = 60.0
    openai_retries: int = 2
    openai_use_n: bool = True
    openai_extra_body: str = ''
    record_path: str = ''
    recorded_path: str = ''
    guard_mode: str = 'report'
    guard_file: str = 'guard.yaml'
    guard_labels_wait_s: float = 0.5

    def __post_init__(self) -> None:
        for spec in PLANNER_PARAMETERS:
            check_parameter(spec, getattr(self, _field_name(spec.name)))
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


#: The defaults, written once: PlannerConfig's field defaults.
_DEFAULTS = {f.name: f.default for f in fields(PlannerConfig)}


def _spec(name: str, description: str, value_range: tuple[float, float] | None = None
          ) -> ParameterSpec:
    """A parameter whose default is PlannerConfig's field of the same name."""
    return ParameterSpec(name, _DEFAULTS[_field_name(name)], description, value_range)


PLANNER_PARAMETERS: list[ParameterSpec] = [
    _spec('visual_prompt', f'Image given to the model: {_choices(VISUAL_PROMPTS)} (overlay: camera '
          'image blended with the label colours; mask: the colour mask alone; raw: '
          'the camera image without VP; none: text only)'),
    _spec('odometry_topic', 'nav_msgs/Odometry topic of the ego history'),
    _spec('base_frame', 'frame_id of the published Path'),
    _spec('history.step_s', 'Seconds between ego-history samples', (0.05, 10.0)),
    _spec('history.steps', 'Number of ego-history samples (the last at the stamp)', (1, 60)),
    _spec('history.min_speed_mps', 'Below this speed (m/s) the history curvature is taken as 0',
          (0.0, 10.0)),
    _spec('history.wait_s', 'How long a frame waits for odometry to cover its stamp (s)',
          (0.0, 10.0)),
    _spec('history.wait_past_stamp', 'Wait (up to history.wait_s) for odometry at or past a '
          "frame's stamp, so that its history is interpolated at the stamp, instead of "
          'planning it once odometry is within 0.1 s of it (a camera and odometry stamped by '
          'different clocks); lockstep replays set it, and max_in_flight > 1 implies it'),
    _spec('history.buffer_s', 'Seconds of odometry kept', (1.0, 3600.0)),
    _spec('method', f'Planning method: {_choices(METHODS)} (cot and zero-shot sample 1 chain)'),
    _spec('samples', 'N chains sampled per frame for cot-sc', (1, 64)),
    _spec('fusion.rule', 'COT-SC fusion: sigma (paper eq. 6-10; a plain mean for N <= 5) | '
          'robust (drops chains far from the median chain by MAD)'),
    _spec('fusion.eps', 'epsilon of the 2 sigma + eps test (m)', (0.0, 100.0)),
    _spec('fusion.mad_k', 'robust rule: MADs beyond the median distance that '
          'drop a chain', (0.1, 100.0)),
    _spec('horizon.steps', 'Number of (v, c) actions the model outputs', (1, 60)),
    _spec('horizon.dt_s', 'Seconds each action holds', (0.05, 10.0)),
    _spec('prompts_file', 'Prompt templates (a path, or relative to the config directory)'),
    _spec('legend_file', 'Colour legend explained to the model (same file as the segmenter)'),
    _spec('limits.max_speed_mps', 'A parsed speed above this fails the chain (m/s)',
          (-100.0, 100.0)),
    _spec('limits.min_speed_mps',
          'A parsed speed below this fails the chain (m/s; negative = reverse)', (-100.0, 100.0)),
    _spec('limits.max_abs_curvature', 'A parsed |curvature| above this fails the chain (1/m)',
          (0.001, 100.0)),
    _spec('backend', f'Model backend: {_choices(BACKENDS)}'),
    _spec('model', 'Model id or local directory (transformers), or served model name (openai)'),
    _spec('generation.max_new_tokens', 'Tokens generated per chain', (1, 32768)),
    _spec('generation.temperature', 'Sampling temperature (0: greedy)', (0.0, 5.0)),
    _spec('generation.top_p', 'Nucleus sampling top-p', (0.0, 1.0)),
    _spec('generation.seed', 'Random seed of the sampling', (0, 2**31 - 1)),
    _spec('transformers.dtype', f'Weights dtype: {_choices(DTYPES)}'),
    _spec('transformers.device_map', 'transformers device_map: auto | cpu | cuda | cuda:N'),
    _spec('transformers.attn_implementation',
          'Attention implementation (sdpa | eager | flash_attention_2)'),
    _spec('transformers.max_image_pixels', 'Images are resized to at most this many pixels',
          (3136, 100_000_000)),
    _spec('transformers.batch_frames', 'Frames whose chains may share one generate call when '
          'several are planned at once (max_in_flight > 1); 1 = one call per frame', (1, 64)),
    _spec('transformers.batch_window_ms', 'How long a generate call waits for other frames to '
          'join it, while fewer than batch_frames are waiting (ms)', (0.0, 10000.0)),
    _spec('openai.base_url', 'OpenAI-compatible server base URL, or several servers of the '
          'model (a list, or URLs separated by commas): each request goes to the least busy'),
    _spec('openai.api_key_env',
          'Name of the environment variable holding the API key (never the key)'),
    _spec('openai.timeout_s', 'HTTP timeout per request (s)', (0.1, 3600.0)),
    _spec('openai.retries', 'Retries of a failed request', (0, 20)),
    _spec('openai.use_n', 'Ask for n choices in one request; else concurrent requests'),
    _spec('openai.extra_body',
          'JSON object merged into every request body, e.g. {"top_k": 0} so that '
          "sampled chains differ on servers that apply a checkpoint's top_k=1; '' = none"),
    _spec('record.path', "JSONL file recording every reply; '' = off"),
    _spec('recorded.path', 'JSONL of replies to replay (backend: recorded)'),
    _spec('guard.mode', f'Plan guard, the path checked against the labels: '
          f'{_choices(GUARD_MODES)} (report: verdicts in the record and diagnostics only; '
          'chains: unsafe chains left out before fusion; stop: an unsafe fused path becomes '
          'a stop plan; steer: an unsafe fused path becomes the nearest safe chain, else '
          'the best feasible speed/curvature alternative, else a stop plan)'),
    _spec('guard.file', 'Plan guard settings: unsafe labels, footprint, range (a path, or '
          'relative to the config directory)'),
    _spec('guard.labels_wait_s', 'How long a planned frame waits for the labels of its stamp '
          '(s); without them every verdict is unseen', (0.0, 10.0)),
]

_SPEC_BY_NAME = {spec.name: spec for spec in PLANNER_PARAMETERS}
#: Parameters every rclpy node has besides its own, which are not the planner's business.
ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
_CHOICES = {'visual_prompt': VISUAL_PROMPTS, 'method': METHODS,
            'fusion.rule': FUSION_RULES, 'backend': BACKENDS,
            'transformers.dtype': DTYPES, 'guard.mode': GUARD_MODES}


# Every field has a spec and the other way round (checked at import, so they never drift).
assert [f.name for f in fields(PlannerConfig)] == [_field_name(s.name) for s in PLANNER_PARAMETERS]


def declared_value(default: Any, value: Any) -> Any:
    """An integer given for a float parameter, as that float (a params file's `wait_s: 1`
    means 1.0, which ROS would refuse); a list of strings for a string parameter, as one
    comma-separated string (`openai.base_url: [url, url]` is a server pool); a boolean for
    a string parameter, as the word YAML 1.1 read it from (`guard.mode: off` reads as
    false); any other value unchanged."""
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(default, str) and isinstance(value, (list, tuple)) \
            and all(isinstance(item, str) for item in value):
        return ', '.join(value)
    if isinstance(default, str) and isinstance(value, bool):
        return 'on' if value else 'off'
    return value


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
        return declared_value(spec.default, value)
    value = declared_value(spec.default, value)
    if not isinstance(value, str):
        raise ValueError(f'parameter {spec.name} must be a string, got {value!r}')
    return value


def check_parameter(spec: ParameterSpec, value: Any) -> None:
    """ValueError when value is not what spec declares (type, finite, range, choices)."""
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
