"""The vehicle spec: loading, refusals, stopping distance, feasibility and the feasible stop."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from offemma_planner.core.vehicle import (
    VehicleSpec,
    feasibility_problem,
    load_vehicle_spec,
    stop_actions,
    vehicle_from_mapping,
)


def test_the_config_file_loads_with_its_sections() -> None:
    spec = load_vehicle_spec()
    assert spec.half_width_m == pytest.approx(0.7)
    assert spec.half_width_with_margin_m == pytest.approx(0.9)
    assert spec.max_decel_mps2 > 0


@pytest.mark.parametrize('bad', [{'max_decel_mps2': 0}, {'half_width_m': -1},
                                 {'front_m': math.nan}, {'margin_m': True},
                                 {'max_speed_mps': 'fast'}])
def test_bad_values_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match='vehicle'):
        vehicle_from_mapping(bad)


def test_unknown_keys_are_refused(tmp_path: Path) -> None:
    path = tmp_path / 'vehicle.yaml'
    path.write_text('footprint: {half_widht_m: 0.7}\n')
    with pytest.raises(ValueError, match='half_widht_m'):
        load_vehicle_spec(path)


def test_stopping_distance_is_v_squared_over_two_a() -> None:
    spec = VehicleSpec(max_decel_mps2=2.0)
    assert spec.stopping_distance_m(4.0) == pytest.approx(4.0)
    assert spec.stopping_distance_m(-1.0) == 0.0


def test_an_instant_halt_from_speed_is_infeasible() -> None:
    spec = VehicleSpec(max_decel_mps2=2.5)
    assert 'decelerates' in feasibility_problem([(0.0, 0.0)] * 5, 1.0, 4.0, spec)
    assert feasibility_problem([(2.0, 0.0), (0.0, 0.0)], 1.0, 4.0, spec) is None


def test_sharp_turns_and_fast_curves_are_infeasible() -> None:
    spec = VehicleSpec(max_curvature_per_m=0.5, max_lateral_accel_mps2=2.0)
    assert 'curvature' in feasibility_problem([(1.0, 0.8)], 1.0, 1.0, spec)
    assert 'lateral' in feasibility_problem([(3.0, 0.4)], 1.0, 3.0, spec)
    assert feasibility_problem([(3.0, 0.1)], 1.0, 3.0, spec) is None


def test_the_feasible_stop_is_feasible_and_ends_at_rest() -> None:
    spec = VehicleSpec()
    for speed in (0.0, 1.0, 3.3, 5.0):
        actions = stop_actions(speed, 0.9, 5, 1.0, spec)
        assert feasibility_problem(actions, 1.0, speed, spec) is None
        assert actions[-1] == (0.0, 0.0)
        assert all(abs(k) <= spec.max_curvature_per_m for _, k in actions)
