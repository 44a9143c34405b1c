"""guard.mode=steer and the feasible stop: the safe plan nearest to an unsafe fused path (a
chain, else the fan within the vehicle spec, else braking at the vehicle's limit); chains mode
re-checks the path it fuses again; a camera_info the guard cannot trust is refused."""

from __future__ import annotations

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY, plan_of

from offemma_msgs_py.diagnostics import ERROR, WARN
from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.vehicle import VehicleSpec, feasibility_problem
from offemma_planner.guard.config import GuardConfig, SteerConfig
from offemma_planner.guard.plan_guard import PlanGuard, Verdict
from offemma_planner.guard.steer import actions_of, fan
from offemma_planner.planning.guarded_plan import TALLY_KEYS, GuardTally, guard_plan
from offemma_planner.planning.planner import PlanResult
from offemma_planner.planning.planner_config import PlannerConfig

CAMERA = CameraModel.rellis(960, 600)
STRAIGHT = [(3.0, 0.0)] * 5
LEFT = [(3.0, 0.08)] * 5


@pytest.fixture(scope='module')
def guard() -> PlanGuard:
    return PlanGuard(GuardConfig(), load_legend())


def labels_with(*blocks: tuple[float, float, float, float]) -> np.ndarray:
    x, y, on_ground = ground_under_pixels(CAMERA)
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    for x0, x1, y0, y1 in blocks:
        labels[on_ground & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)] = OBSTACLE
    return labels


AHEAD = labels_with((9.0, 10.0, -1.0, 1.0))       # on the straight path, room on both sides


def run(plan: PlanResult, guard: PlanGuard, mode: str, labels: np.ndarray | None = AHEAD,
        camera: CameraModel = CAMERA, **extra: object):
    return guard_plan(plan, guard, mode, labels=labels, camera=camera,
                      config=PlannerConfig(method='cot-sc', samples=len(plan.chains)),
                      **extra)  # type: ignore[arg-type]


def test_steer_takes_the_safe_chain_nearest_to_the_fused_path(guard: PlanGuard) -> None:
    plan = plan_of([STRAIGHT] * 5 + [LEFT, [(3.0, -0.2)] * 5])
    guarded = run(plan, guard, 'steer')
    assert guarded.fused is not None and guarded.fused.verdict is Verdict.UNSAFE
    assert (guarded.action, guarded.outcome) == ('steered', 'steered')
    # both bending chains leave the view in their last step (unseen, not unsafe); the one
    # nearer to the fused path is taken
    assert guarded.steered_from == 'chain 5 (unseen)'
    assert guarded.chains[6] is not None and guarded.chains[6].verdict is Verdict.UNSEEN
    np.testing.assert_allclose(guarded.plan.trajectory, plan.chains[5].trajectory)
    assert guarded.published_result is guarded.chains[5]
    record = guarded.to_record()
    assert record['outcome'] == 'steered' and record['published']['verdict'] == 'unseen'
    assert record['verdict'] == 'unsafe'                 # the model's own path, as before


def test_without_a_safe_chain_steer_picks_a_feasible_plan_of_the_fan(guard: PlanGuard) -> None:
    plan = plan_of([STRAIGHT] * 5)
    vehicle = VehicleSpec()
    guarded = run(plan, guard, 'steer', vehicle=vehicle, speed_now_mps=3.0)
    assert guarded.action == 'steered' and guarded.steered_from.startswith('fan: ')
    assert guarded.alternatives_checked == 12
    assert guarded.published_result is not None
    assert guarded.published_result.verdict is Verdict.OK   # the fan's must be seen safe
    actions = actions_of(guarded.plan.trajectory, 1.0)
    assert feasibility_problem(actions, 1.0, 3.0, vehicle) is None
    # the nearest of the safe ones: the smallest bend that clears the block
    assert abs(actions[0][1]) < 0.2


def test_the_fan_stays_within_the_vehicle_spec() -> None:
    vehicle = VehicleSpec(max_curvature_per_m=0.2, max_lateral_accel_mps2=1.0)
    path = integrate_actions([(4.0, 0.05)] * 5, 1.0)
    alternatives = fan(path, 1.0, 1.0, vehicle, SteerConfig())
    assert len(alternatives) == 12
    for alternative in alternatives:
        assert feasibility_problem(alternative.actions, 1.0, 1.0, vehicle) is None
        assert all(abs(c) <= 0.2 + 1e-9 for _, c in alternative.actions)
    assert fan(np.zeros((5, 2)), 1.0, 0.0, vehicle, SteerConfig()) == []


def test_boxed_in_steer_and_stop_brake_at_the_vehicles_limit(guard: PlanGuard) -> None:
    boxed = labels_with((9.0, 10.0, -30.0, 30.0))
    plan = plan_of([[(5.0, 0.0)] * 5] * 3)
    vehicle = VehicleSpec()
    for mode in ('steer', 'stop'):
        guarded = run(plan, guard, mode, boxed, vehicle=vehicle, speed_now_mps=5.0)
        assert (guarded.action, guarded.outcome) == ('stop', 'stopped')
        assert guarded.stopped
        points = guarded.plan.trajectory
        # 5 -> 2.5 -> 0 m/s: 2.5 m in the first second, then standing; not an instant halt
        np.testing.assert_allclose(points, [[2.5, 0.0]] * 5, atol=1e-9)
        assert feasibility_problem(actions_of(points, 1.0), 1.0, 5.0, vehicle) is None
        assert guarded.published_result is not None


def test_the_feasible_stop_keeps_the_curvature_the_vehicle_drives(guard: PlanGuard) -> None:
    """From odometry, not from the model's plan: a plan that swerves hard at its first step
    would otherwise make the stop turn where the vehicle does not (issue 26)."""
    boxed = labels_with((9.0, 10.0, -30.0, 30.0))
    plan = plan_of([[(5.0, 0.02)] * 5] * 3)    # bends too little to miss the block
    vehicle = VehicleSpec()
    on_line = run(plan, guard, 'stop', boxed, vehicle=vehicle, speed_now_mps=5.0,
                  curvature_now_per_m=0.0)
    assert on_line.action == 'stop'
    np.testing.assert_allclose(on_line.plan.trajectory, [[2.5, 0.0]] * 5, atol=1e-9)
    planned = run(plan, guard, 'stop', boxed, vehicle=vehicle, speed_now_mps=5.0)
    assert planned.action == 'stop'
    assert planned.plan.trajectory[0][1] > 0.05     # the plan's own first curvature, as before


def test_chains_mode_stops_when_the_path_fused_again_is_unsafe(guard: PlanGuard) -> None:
    # the fused path runs into the block; left and right chains avoid it, but their mean
    # (fused again) goes straight through it again
    wide = [[(3.0, 0.12)] * 5, [(3.0, -0.12)] * 5, STRAIGHT]
    guarded = run(plan_of(wide), guard, 'chains', labels_with((6.5, 7.5, -1.0, 1.0)))
    assert guarded.dropped == (2,)
    assert guarded.refused is not None and guarded.refused.verdict is Verdict.UNSAFE
    assert guarded.action == 'stop' and 'fused again' in (guarded.steered_from or '')


def test_the_tally_counts_kept_steered_and_stopped(guard: PlanGuard) -> None:
    tally = GuardTally()
    tally.add(run(plan_of([LEFT] * 3), guard, 'steer'))
    tally.add(run(plan_of([STRAIGHT, LEFT]), guard, 'steer'))
    level, message, _ = tally.status()
    assert level == WARN and message.startswith('steered to chain 1')
    tally.add(run(plan_of([STRAIGHT] * 2), guard, 'stop'))
    assert tally.status()[0] == ERROR
    assert set(TALLY_KEYS) >= {'frames_kept', 'frames_steered', 'camera_bad'}
    assert (tally.counts['frames_kept'], tally.counts['frames_steered'],
            tally.counts['frames_stopped']) == (1, 1, 1)


@pytest.mark.parametrize(('change', 'fault'), [
    ({'fx': 0.0, 'fy': 0.0}, 'fx'), ({'fy': -700.0}, 'fy'), ({'fx': float('nan')}, 'fx'),
    ({'cx': 2000.0}, 'cx'), ({'cy': -5.0}, 'cy')])
def test_a_camera_the_guard_cannot_trust_is_refused_never_ok(
        guard: PlanGuard, change: dict[str, float], fault: str) -> None:
    k = {'fx': CAMERA.fx, 'fy': CAMERA.fy, 'cx': CAMERA.cx, 'cy': CAMERA.cy, **change}
    broken = CAMERA.with_intrinsics([k['fx'], 0, k['cx'], 0, k['fy'], k['cy'], 0, 0, 1],
                                    CAMERA.width, CAMERA.height)
    clear = labels_with()
    guarded = run(plan_of([STRAIGHT] * 2), guard, 'stop', clear, broken)
    assert guarded.verdict is Verdict.UNSEEN and guarded.action == 'none'
    assert guarded.camera_error is not None and fault in guarded.camera_error
    assert guarded.fused is not None and 'camera refused' in guarded.fused.reason
    tally = GuardTally()
    tally.add(guarded)
    level, message, values = tally.status()
    assert level == WARN and fault in message and values['camera_bad'] == 1
