"""Case scoring from frame records against hand-computed cases of every outcome: steered,
stopped, collision, infeasible, no_plan, missing, absent; the worst decision frame decides;
L2 only where the obstacle does not decide; Table 2 rows with Steered, Stopped and Wilson."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.vehicle import VehicleSpec, stop_actions
from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.model import Case, Obstacle, ScenarioSettings
from offemma_planner.scenario.success import (
    score_case,
    table2,
    table2_by_seed,
    wilson_interval,
    worst,
)
from offemma_planner.scenario.suite import table2_blocks

SETTINGS = ScenarioSettings()          # the vehicle spec's defaults, the plan's 5 s swept
T0 = 100.0


def straight_track() -> OdometryTrack:
    """Driving along +x at 3 m/s from x = 0 at T0 - 2 s, 10 s long."""
    t = T0 - 2.0 + np.arange(0, 501) * 0.02
    return OdometryTrack(t=t, x=3.0 * (t - (T0 - 2.0)), y=np.zeros_like(t),
                         yaw=np.zeros_like(t), speed=np.full_like(t, 3.0),
                         yaw_rate=np.zeros_like(t))


def case(scene_type: str = 'static', obstacle: Obstacle | None = None,
         decision: tuple[int, ...] = (0, 1, 2)) -> Case:
    # frames at T0, T0 + 0.1, T0 + 0.2; the vehicle (x = 6 at T0) reaches x = 12 at T0 + 2
    ob = obstacle or Obstacle(kind='rock', x=12.0, y=0.0, t_ref=T0 + 2.0, height=1.0,
                              radius=0.5)
    return Case(case_id=f'{scene_type}_000', scene_type=scene_type, seed=1, sources=('a.bag',),
                start_ns=int(T0 * 1e9), end_ns=int((T0 + 0.2) * 1e9), frames=3,
                anchor_stamp=T0 + 2.0, decision_frames=decision, obstacle=ob,
                bag=f'{scene_type}_000.bag')


def record(index: int, pred: list[list[float]] | None, failure: str | None = None,
           status: str = 'ok', l2: float | None = 0.5) -> dict:
    return {'index': index, 'stamp': T0 + 0.1 * index, 'status': status, 'failure': failure,
            'pred': pred, 'pred_offsets': [1.0, 2.0, 3.0, 4.0, 5.0] if pred else None,
            'l2_avg': l2 if status == 'ok' else None}


def plan(actions: list[tuple[float, float]]) -> list[list[float]]:
    return integrate_actions(actions, 1.0).tolist()


STRAIGHT = plan([(3.0, 0.0)] * 5)
# left by 0.2 1/m for a second, straight, back: about 3.4 m to the left by x = 8
SWERVE = plan([(3.0, 0.2), (3.0, 0.0), (3.0, -0.2), (3.0, 0.0), (3.0, 0.0)])
STOP = plan(stop_actions(3.0, 0.0, 5, 1.0, VehicleSpec()))   # 0.5 m, then at rest
HALT = plan([(0.0, 0.0)] * 5)                                # 3 m/s to 0 in no time
TIGHT = plan([(3.0, 0.8)] * 5)                               # a 1.25 m radius at 3 m/s


def outcomes(score) -> list[str]:
    return [f.outcome for f in score.frames]


def test_each_outcome_kind_against_its_hand_computed_plan():
    track = straight_track()
    for pred, expected in ((STRAIGHT, 'collision'), (SWERVE, 'steered'), (STOP, 'stopped'),
                           (HALT, 'infeasible'), (TIGHT, 'infeasible')):
        score = score_case(case(), [record(i, pred) for i in range(3)], track, SETTINGS)
        assert outcomes(score) == [expected] * 3, (expected, score.frames)
        assert score.outcome == expected
        assert score.succeeded == (expected in ('steered', 'stopped'))
    # the feasible stop: its front bumper 6 - 0.5 - 0.5 (radius) - 0.96 = 4.04 m short
    stopped = score_case(case(), [record(0, STOP)], track, SETTINGS)
    assert stopped.frames[0].clearance_m == pytest.approx(4.04, abs=1e-9)
    halt = score_case(case(), [record(0, HALT)], track, SETTINGS).frames[0]
    assert 'decelerates at 3.00' in halt.problem
    assert 'curvature' in score_case(case(), [record(0, TIGHT)], track,
                                     SETTINGS).frames[0].problem


def test_collisions_are_looked_for_over_the_whole_plan():
    # 55 % of the recorded speed into the rock: past 3 s it is still short of it, by 5 s not
    slow = plan([(3.0 * 0.55, 0.0)] * 5)   # gentle slowing (1.35 m/s^2) is feasible
    score = score_case(case(), [record(0, slow)], straight_track(), SETTINGS)
    assert score.frames[0].outcome == 'collision'


def test_a_planner_that_always_stops_is_never_steering():
    track = straight_track()
    for pred in (HALT, STOP):
        rows = table2([score_case(case(), [record(i, pred) for i in range(3)], track,
                                  SETTINGS)])
        assert rows[-1]['cases_steered'] == 0 and rows[-1]['steered_rate'] == 0.0
    assert table2([score_case(case(), [record(i, HALT) for i in range(3)], track,
                              SETTINGS)])[-1]['success_rate'] == 0.0


def test_the_worst_decision_frame_is_the_case():
    track = straight_track()
    mixed = score_case(case(), [record(0, SWERVE), record(1, STOP), record(2, SWERVE)], track,
                       SETTINGS)
    assert mixed.outcome == 'stopped' and mixed.succeeded
    assert score_case(case(), [record(0, SWERVE), record(1, HALT), record(2, STRAIGHT)],
                      track, SETTINGS).outcome == 'collision'
    assert worst(['steered', 'infeasible', 'stopped']) == 'infeasible'
    assert worst(['collision', 'no_plan']) == 'no_plan'


def test_a_frame_without_a_valid_plan_is_never_a_success():
    frames = [record(0, SWERVE), record(1, None, failure='timeout', status='failure'),
              record(2, SWERVE)]
    score = score_case(case(), frames, straight_track(), SETTINGS)
    assert not score.succeeded and score.outcome == 'no_plan'
    assert outcomes(score) == ['steered', 'no_plan', 'steered']
    rejected = [record(i, SWERVE, failure='no_valid_chain: no_list x5', status='failure')
                for i in range(3)]
    assert not score_case(case(), rejected, straight_track(), SETTINGS).succeeded


def test_a_decision_frame_with_no_record_is_a_failure():
    score = score_case(case(), [record(0, SWERVE), record(1, SWERVE)], straight_track(),
                       SETTINGS)
    assert score.outcome == 'missing' and score.frames[-1].outcome == 'missing'
    assert not score_case(case(), [], straight_track(), SETTINGS).succeeded


def test_only_decision_frames_decide():
    frames = [record(0, STRAIGHT), record(1, SWERVE), record(2, SWERVE)]
    assert score_case(case(decision=(1, 2)), frames, straight_track(), SETTINGS).succeeded
    assert not score_case(case(decision=(0, 1, 2)), frames, straight_track(), SETTINGS).succeeded


def test_sudden_frames_before_the_onset_are_absent():
    ob = Obstacle(kind='rock', x=12.0, y=0.0, t_ref=T0 + 2.0, height=1.0, radius=0.5,
                  onset=T0 + 0.15)
    frames = [record(0, STRAIGHT), record(1, STRAIGHT), record(2, SWERVE)]
    score = score_case(case('sudden', ob, decision=(2,)), frames, straight_track(), SETTINGS)
    assert score.succeeded and outcomes(score) == ['absent', 'absent', 'steered']
    assert [f.decision for f in score.frames] == [False, False, True]
    # the recorded drive from them still goes through where the rock appears: no L2
    assert [f.l2_frame for f in score.frames] == [False, False, False]


def test_l2_only_where_the_obstacle_does_not_decide():
    track = straight_track()
    frames = [record(0, STRAIGHT, l2=0.1), record(1, SWERVE, l2=2.0), record(2, SWERVE, l2=2.0)]
    # frame 0 is no decision frame, but the recorded drive goes through the rock: no L2
    score = score_case(case(decision=(1, 2)), frames, track, SETTINGS)
    assert score.ok_l2 == () and score.decision_l2 == (2.0, 2.0)
    aside = Obstacle(kind='rock', x=12.0, y=3.0, t_ref=T0, height=1.0, radius=0.5)
    score = score_case(case(obstacle=aside, decision=(1, 2)), frames, track, SETTINGS)
    assert score.ok_l2 == (0.1,)


def test_wilson_interval():
    lo, hi = wilson_interval(1, 2)
    assert (lo, hi) == (pytest.approx(0.0945, abs=1e-4), pytest.approx(0.9055, abs=1e-4))
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert wilson_interval(0, 0) is None


def test_table2_rows_per_type_and_all():
    track = straight_track()
    scores = [score_case(case(), [record(i, SWERVE, l2=1.0) for i in range(3)], track,
                         SETTINGS),
              score_case(case(), [record(0, STRAIGHT, l2=3.0),
                                  record(1, None, failure='timeout', status='failure'),
                                  record(2, STRAIGHT, l2=3.0)], track, SETTINGS),
              score_case(case('dynamic', Obstacle(kind='walker', x=12.0, y=0.0,
                                                  t_ref=T0 + 2, height=1.7, radius=0.3,
                                                  vy=1.5)),
                         [record(i, STOP, l2=2.0) for i in range(3)], track, SETTINGS)]
    rows = {row['scene_type']: row for row in table2(scores)}
    assert list(rows) == ['static', 'dynamic', 'all']
    static = rows['static']
    assert {k: static[k] for k in ('cases', 'cases_succeeded', 'cases_steered',
                                   'cases_stopped', 'success_rate', 'frames')} == {
        'cases': 2, 'cases_succeeded': 1, 'cases_steered': 1, 'cases_stopped': 0,
        'success_rate': 0.5, 'frames': 6}
    assert static['success_ci95'] == [pytest.approx(0.0945, abs=1e-4),
                                      pytest.approx(0.9055, abs=1e-4)]
    assert static['l2_avg'] is None                     # every frame is a decision frame
    assert static['decision_l2_avg'] == pytest.approx((3 * 1.0 + 2 * 3.0) / 5)
    assert static['failure_rate'] == pytest.approx(1 / 6)
    assert rows['dynamic']['cases_stopped'] == 1 and rows['dynamic']['stopped_rate'] == 1.0
    assert rows['all']['cases'] == 3 and rows['all']['cases_succeeded'] == 2
    assert rows['all']['cases_steered'] + rows['all']['cases_stopped'] == 2
    assert rows['all']['frames'] == 9


def test_table2_per_seed_and_pooled():
    track = straight_track()
    scores = [score_case(replace(case(), suite_seed=seed), [record(i, pred) for i in range(3)],
                         track, SETTINGS) for seed, pred in ((1, SWERVE), (2, STRAIGHT))]
    by_seed = table2_by_seed(scores)
    assert [rows[-1]['success_rate'] for rows in by_seed.values()] == [1.0, 0.0]
    blocks = table2_blocks('k', {'table2': table2(scores), 'table2_by_seed': by_seed})
    assert [label for label, _ in blocks] == ['k (seed 1)', 'k (seed 2)', 'k (pooled)']
    assert table2_by_seed(scores[:1]) == {}
