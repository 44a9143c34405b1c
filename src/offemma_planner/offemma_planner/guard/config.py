"""config/guard.yaml, read and checked once: the footprint check, the memory, the tracker and
the steer fan. Every wrong key or value is one ValueError line that names it."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from offemma_msgs_py.config import load_yaml
from offemma_planner.core.vehicle import DEFAULT_VEHICLE_FILE, load_vehicle_spec

DEFAULT_GUARD_FILE = 'guard.yaml'


@dataclass(frozen=True)
class MemoryConfig:
    """The bird's-eye memory (guard/memory.py): a square grid centred on the vehicle in the
    odometry frame. A cell seen unsafe `min_unsafe_samples` times in one frame is unsafe at
    once; each frame that sees it free takes one from its confidence (at most
    `confidence_cap`); a cell not seen for `fade_s` is forgotten."""

    enabled: bool = True
    size_m: float = 40.0
    resolution_m: float = 0.2
    fade_s: float = 10.0
    confidence_cap: int = 3
    min_unsafe_samples: int = 1

    def check(self, source: str) -> None:
        _positive(source, 'memory', self, ('size_m', 'resolution_m', 'fade_s'))
        if self.size_m / self.resolution_m > 2000:
            raise ValueError(f'{source}: memory.size_m / resolution_m must be <= 2000 cells')
        for name in ('confidence_cap', 'min_unsafe_samples'):
            if getattr(self, name) < 1:
                raise ValueError(f'{source}: memory.{name} must be >= 1')


@dataclass(frozen=True)
class TrackingConfig:
    """Obstacle regions tracked in the memory (guard/tracking.py). A region is `tracked` once
    seen `min_hits` times over at least `min_track_s`; before that it may move at
    `worst_case_speed_mps` in any direction. A tracked one moves at its estimated velocity,
    give or take `speed_uncertainty_mps`; slower than `static_speed_mps` it is left to the
    memory as static ground."""

    enabled: bool = True
    labels: tuple[str, ...] = ('obstacle',)
    worst_case_speed_mps: float = 1.5
    max_speed_mps: float = 5.0
    speed_uncertainty_mps: float = 0.3
    static_speed_mps: float = 0.3
    margin_m: float = 0.2
    gate_m: float = 1.5
    min_hits: int = 3
    min_track_s: float = 0.5
    keep_s: float = 3.0
    history: int = 6
    step_s: float = 0.25

    def check(self, source: str) -> None:
        _positive(source, 'tracking', self, ('max_speed_mps', 'gate_m', 'keep_s', 'step_s'))
        _non_negative(source, 'tracking', self, (
            'worst_case_speed_mps', 'speed_uncertainty_mps', 'static_speed_mps', 'margin_m',
            'min_track_s'))
        if self.worst_case_speed_mps > self.max_speed_mps:
            raise ValueError(f'{source}: tracking.worst_case_speed_mps must be <= '
                             f'max_speed_mps')
        if self.min_hits < 2 or self.history < 2:
            raise ValueError(f'{source}: tracking.min_hits and history must be >= 2')


@dataclass(frozen=True)
class SteerConfig:
    """guard.mode=steer's fan: (speed, curvature) plans around the fused one, each speed
    factor times each curvature offset (1/m) added to the fused plan's mean curvature."""

    curvature_offsets: tuple[float, ...] = (-0.3, -0.15, -0.08, 0.08, 0.15, 0.3)
    speed_factors: tuple[float, ...] = (1.0, 0.5)

    def check(self, source: str) -> None:
        if not self.curvature_offsets or not self.speed_factors:
            raise ValueError(f'{source}: steer.curvature_offsets and speed_factors must not '
                             f'be empty')
        if not all(math.isfinite(v) for v in self.curvature_offsets):
            raise ValueError(f'{source}: steer.curvature_offsets must be finite')
        if not all(math.isfinite(v) and 0 < v <= 1 for v in self.speed_factors):
            raise ValueError(f'{source}: steer.speed_factors must be in (0, 1]')


@dataclass(frozen=True)
class GuardConfig:
    """config/guard.yaml, checked. Distances in metres."""

    unsafe_labels: tuple[str, ...] = ('non_traversable', 'obstacle')
    unseen_labels: tuple[str, ...] = ('unknown', 'sky')
    # the footprint rectangle, from the vehicle spec (vehicle_file), said once for the
    # guard, the scenario scorer and the feasible stop
    half_width_m: float = 0.7
    front_m: float = 0.76
    margin_m: float = 0.2
    vehicle_file: str = DEFAULT_VEHICLE_FILE
    max_range_m: float = 30.0
    step_m: float = 0.25
    lateral_points: int = 7
    min_unsafe_samples: int = 2
    max_unseen_fraction: float = 0.5
    camera_mount: Mapping[str, float] = field(
        default_factory=lambda: {'x': 0.3, 'y': 0.0, 'z': 0.7, 'pitch': 0.0})
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    steer: SteerConfig = field(default_factory=SteerConfig)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = 'guard config'
                     ) -> GuardConfig:
        """Build from the YAML's tree; a wrong key or value is a ValueError naming it."""
        known = {'unsafe_labels', 'unseen_labels', 'vehicle_file', 'max_range_m', 'sampling',
                 'min_unsafe_samples', 'max_unseen_fraction', 'camera_mount', 'memory',
                 'tracking', 'steer'}
        if 'footprint' in data:
            raise ValueError(f'{source}: footprint is read from the vehicle spec now '
                             '(config/vehicle.yaml, named by vehicle_file), the one the '
                             'guard, the scenario scorer and the stop plan share; remove it')
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'{source}: unknown key(s) {", ".join(unknown)} '
                             f'(known: {", ".join(sorted(known))})')
        vehicle_file = str(data.get('vehicle_file', DEFAULT_VEHICLE_FILE))
        try:
            vehicle = load_vehicle_spec(vehicle_file)
        except (FileNotFoundError, ValueError) as exc:
            raise ValueError(f'{source}: vehicle_file: {exc}') from None
        sampling = _section(data, 'sampling', source)
        mount = _section(data, 'camera_mount', source)
        default = cls()
        try:
            config = cls(
                unsafe_labels=_names(data.get('unsafe_labels', default.unsafe_labels)),
                unseen_labels=_names(data.get('unseen_labels', default.unseen_labels)),
                half_width_m=vehicle.half_width_m, front_m=vehicle.front_m,
                margin_m=vehicle.margin_m, vehicle_file=vehicle_file,
                max_range_m=float(data.get('max_range_m', default.max_range_m)),
                step_m=float(sampling.get('step_m', default.step_m)),
                lateral_points=int(sampling.get('lateral_points', default.lateral_points)),
                min_unsafe_samples=int(data.get('min_unsafe_samples',
                                                default.min_unsafe_samples)),
                max_unseen_fraction=float(data.get('max_unseen_fraction',
                                                   default.max_unseen_fraction)),
                camera_mount={**default.camera_mount,
                              **{str(k): float(v) for k, v in mount.items()}},
                memory=_sub(MemoryConfig, _section(data, 'memory', source), 'memory'),
                tracking=_sub(TrackingConfig, _section(data, 'tracking', source), 'tracking'),
                steer=_sub(SteerConfig, _section(data, 'steer', source), 'steer'))
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{source}: {exc}') from exc
        config.check(source)
        return config

    def check(self, source: str = 'guard config') -> None:
        """Raise ValueError for a value the guard cannot work with."""
        positive = {'footprint.half_width_m': self.half_width_m,
                    'max_range_m': self.max_range_m, 'sampling.step_m': self.step_m}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{source}: {name} must be > 0, got {value!r}')
        for name, value in {'footprint.front_m': self.front_m,
                            'footprint.margin_m': self.margin_m}.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'{source}: {name} must be >= 0, got {value!r}')
        if self.lateral_points < 2:
            raise ValueError(f'{source}: sampling.lateral_points must be >= 2 (both edges), '
                             f'got {self.lateral_points}')
        if self.min_unsafe_samples < 1:
            raise ValueError(f'{source}: min_unsafe_samples must be >= 1')
        if not 0.0 <= self.max_unseen_fraction <= 1.0:
            raise ValueError(f'{source}: max_unseen_fraction must be in [0, 1]')
        both = sorted(set(self.unsafe_labels) & set(self.unseen_labels))
        if both:
            raise ValueError(f'{source}: {", ".join(both)} both unsafe and unseen')
        self.memory.check(source)
        self.tracking.check(source)
        self.steer.check(source)


def _sub(kind: Any, data: Mapping[str, Any], name: str) -> Any:
    """A section's dataclass from its mapping; values converted to the defaults' types."""
    default = kind()
    types = {item.name: type(getattr(default, item.name)) for item in fields(kind)}
    unknown = sorted(set(data) - set(types))
    if unknown:
        raise ValueError(f'{name}: unknown key(s) {", ".join(map(str, unknown))} '
                         f'(known: {", ".join(sorted(types))})')
    values: dict[str, Any] = {}
    for key, value in data.items():
        wanted = types[key]
        if wanted is tuple:
            items = _names(value) if name == 'tracking' else _numbers(value)
            values[key] = items
        elif wanted is bool:
            if not isinstance(value, bool):
                raise ValueError(f'{name}.{key} must be true or false, got {value!r}')
            values[key] = value
        else:
            values[key] = wanted(value)
    return kind(**values)


def _positive(source: str, section: str, config: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(config, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f'{source}: {section}.{name} must be > 0, got {value!r}')


def _non_negative(source: str, section: str, config: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(config, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f'{source}: {section}.{name} must be >= 0, got {value!r}')


def _section(data: Mapping[str, Any], key: str, source: str) -> Mapping[str, Any]:
    value = data.get(key) or {}
    if not isinstance(value, Mapping):
        raise ValueError(f'{source}: {key} must be a mapping, got {value!r}')
    return value


def _names(value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ValueError(f'expected a list of label names, got {value!r}')
    return tuple(str(v) for v in value)


def _numbers(value: Any) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f'expected a list of numbers, got {value!r}')
    return tuple(float(v) for v in value)


def load_guard_config(path: str | os.PathLike[str] = DEFAULT_GUARD_FILE) -> GuardConfig:
    """Read config/guard.yaml (or another file); errors name the file."""
    data = load_yaml(path) or {}
    if not isinstance(data, Mapping):
        raise ValueError(f'{path}: the guard config is a mapping of settings')
    return GuardConfig.from_mapping(data, source=str(path))


__all__ = ['DEFAULT_GUARD_FILE', 'GuardConfig', 'MemoryConfig', 'SteerConfig',
           'TrackingConfig', 'load_guard_config']
