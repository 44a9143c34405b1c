"""The vehicle spec, read once: the footprint rectangle and the limits a plan must respect.

The plan guard, the scenario scorer and the guard's stop plan used to each have a footprint
of their own (a rectangle of 0.9 m a side, a disc of 1.0 m) and nothing said what a vehicle
can do, so an instant halt from 5 m/s counted as a plan. `VehicleSpec` says both once
(config/vehicle.yaml); `feasibility_problem` says why a plan breaks the limits, and
`stop_actions` is the feasible stop: the hardest deceleration the vehicle allows.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from offemma_msgs_py.config import load_yaml

DEFAULT_VEHICLE_FILE = 'vehicle.yaml'


@dataclass(frozen=True)
class VehicleSpec:
    """Footprint (metres on base_link) and limits (SI units); margin is added on all sides."""

    front_m: float = 0.76
    rear_m: float = 0.76
    half_width_m: float = 0.7
    margin_m: float = 0.2
    max_speed_mps: float = 5.0
    max_decel_mps2: float = 2.5
    max_accel_mps2: float = 1.5
    max_curvature_per_m: float = 0.5
    max_lateral_accel_mps2: float = 2.5
    tolerance: float = 0.1

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f'vehicle {item.name} must be a finite number, got {value!r}')
            if value < 0 or (value == 0 and item.name not in ('margin_m', 'rear_m',
                                                               'tolerance')):
                raise ValueError(f'vehicle {item.name} must be > 0, got {value!r}')

    @property
    def half_width_with_margin_m(self) -> float:
        return self.half_width_m + self.margin_m

    @property
    def front_with_margin_m(self) -> float:
        return self.front_m + self.margin_m

    @property
    def rear_with_margin_m(self) -> float:
        return self.rear_m + self.margin_m

    def stopping_distance_m(self, speed_mps: float) -> float:
        """How far the vehicle rolls from `speed_mps` braking at max_decel_mps2."""
        speed = max(0.0, float(speed_mps))
        return speed * speed / (2.0 * self.max_decel_mps2)

    def as_dict(self) -> dict[str, float]:
        return {item.name: float(getattr(self, item.name)) for item in fields(self)}


def vehicle_from_mapping(data: Mapping[str, Any]) -> VehicleSpec:
    """A VehicleSpec from config/vehicle.yaml's two sections (or a flat mapping, as the
    manifest records it); unknown keys are refused, so a typo is never silently ignored."""
    if not isinstance(data, Mapping):
        raise ValueError(f'vehicle spec must be a mapping, got {type(data).__name__}')
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if key in ('footprint', 'limits') and isinstance(value, Mapping):
            flat.update(value)
        else:
            flat[key] = value
    known = {item.name for item in fields(VehicleSpec)}
    unknown = sorted(set(flat) - known)
    if unknown:
        raise ValueError(f'vehicle spec: unknown key(s) {", ".join(map(str, unknown))} '
                         f'(known: {", ".join(sorted(known))})')
    return VehicleSpec(**flat)


def load_vehicle_spec(name: str | os.PathLike[str] = DEFAULT_VEHICLE_FILE) -> VehicleSpec:
    """config/vehicle.yaml (or the file named); every problem is one ValueError line."""
    data = load_yaml(name)
    try:
        return vehicle_from_mapping(data or {})
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name}: {exc}') from exc


def feasibility_problem(actions: Sequence[tuple[float, float]], dt_s: float,
                        speed_now_mps: float, vehicle: VehicleSpec) -> str | None:
    """Why a plan of (speed, curvature) actions, each held dt_s from a vehicle now at
    speed_now_mps, breaks the vehicle's limits; None when it does not.

    The speed is taken to change linearly between the action's values (first from the
    current speed), so a step from 4 to 0 m/s in one 1 s action needs 4 m/s^2.
    """
    slack = 1.0 + vehicle.tolerance
    previous = max(0.0, float(speed_now_mps))
    for index, action in enumerate(actions):
        speed, curvature = float(action[0]), float(action[1])
        if not (math.isfinite(speed) and math.isfinite(curvature)):
            return f'action {index}: not a finite number'
        if speed > vehicle.max_speed_mps * slack:
            return f'action {index}: speed {speed:.2f} m/s above {vehicle.max_speed_mps:g}'
        change = (speed - previous) / dt_s
        if change < -vehicle.max_decel_mps2 * slack:
            return (f'action {index}: decelerates at {-change:.2f} m/s^2 '
                    f'(limit {vehicle.max_decel_mps2:g})')
        if change > vehicle.max_accel_mps2 * slack:
            return (f'action {index}: accelerates at {change:.2f} m/s^2 '
                    f'(limit {vehicle.max_accel_mps2:g})')
        if abs(speed) > 0.05 and abs(curvature) > vehicle.max_curvature_per_m * slack:
            return (f'action {index}: curvature {curvature:.3f} 1/m beyond '
                    f'{vehicle.max_curvature_per_m:g}')
        if speed * speed * abs(curvature) > vehicle.max_lateral_accel_mps2 * slack:
            return (f'action {index}: lateral acceleration '
                    f'{speed * speed * abs(curvature):.2f} m/s^2 beyond '
                    f'{vehicle.max_lateral_accel_mps2:g}')
        previous = speed
    return None


def stop_actions(speed_now_mps: float, curvature: float, steps: int, dt_s: float,
                 vehicle: VehicleSpec) -> list[tuple[float, float]]:
    """The feasible stop: each action's speed max_decel_mps2 * dt_s lower than the last, down
    to 0, keeping the current curvature while moving, clipped to the vehicle's curvature and
    lateral-acceleration limits at each speed."""
    limit = vehicle.max_curvature_per_m
    kappa = max(-limit, min(limit, float(curvature))) if math.isfinite(curvature) else 0.0
    speed = max(0.0, float(speed_now_mps)) if math.isfinite(speed_now_mps) else 0.0
    out: list[tuple[float, float]] = []
    for _ in range(steps):
        speed = max(0.0, speed - vehicle.max_decel_mps2 * dt_s)
        if speed <= 0.0:
            out.append((0.0, 0.0))
            continue
        bound = min(limit, vehicle.max_lateral_accel_mps2 / (speed * speed))
        out.append((speed, max(-bound, min(bound, kappa))))
    return out
