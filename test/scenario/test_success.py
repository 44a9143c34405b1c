"""Case scoring from frame records: swerve, stop, collide, no plan, missing; Table 2 rows."""

from __future__ import annotations

import numpy as np
import pytest

from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.model import Case, Obstacle, ScenarioSettings
from offemma_planner.scenario.success import score_case, table2

SETTINGS = ScenarioSettings()          # half-width 0.75 + margin 0.25, horizon 3 s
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


STRAIGHT = [[3.0 * k, 0.0] for k in range(1, 6)]
SWERVE = [[3.0, 0.5], [5.5, 2.0], [8.0, 2.6], [11.0, 2.6], [14.0, 2.6]]
STOP = [[2.0, 0.0], [2.5, 0.0], [2.5, 0.0], [2.5, 0.0], [2.5, 0.0]]


def test_driving_straight_into_it_fails_every_decision_frame():
    score = score_case(case(), [record(i, STRAIGHT) for i in range(3)], straight_track(),
                       SETTINGS)
    assert not score.succeeded
    assert score.decision_frames == 3 and score.decision_succeeded == 0
    assert {f.outcome for f in score.frames} == {'collision'}


@pytest.mark.parametrize('plan', [SWERVE, STOP], ids=['swerve', 'stop'])
def test_swerving_around_or_stopping_before_it_succeeds(plan):
    score = score_case(case(), [record(i, plan) for i in range(3)], straight_track(),
                       SETTINGS)
    assert score.succeeded, [(f.outcome, f.clearance_m) for f in score.frames]
    assert all(f.clearance_m is not None and f.clearance_m > 0 for f in score.frames)


def test_a_frame_without_a_valid_plan_is_never_a_success():
    frames = [record(0, SWERVE), record(1, None, failure='timeout', status='failure'),
              record(2, SWERVE)]
    score = score_case(case(), frames, straight_track(), SETTINGS)
    assert not score.succeeded
    assert [f.outcome for f in score.frames] == ['clear', 'no_plan', 'clear']
    # a plan the planner rejected (here: unparseable) does not count even if its points are clear
    rejected = [record(i, SWERVE, failure='no_valid_chain: no_list x5', status='failure')
                for i in range(3)]
    assert not score_case(case(), rejected, straight_track(), SETTINGS).succeeded


def test_a_decision_frame_with_no_record_is_a_failure():
    score = score_case(case(), [record(0, SWERVE), record(1, SWERVE)], straight_track(),
                       SETTINGS)
    assert not score.succeeded
    assert score.frames[-1].outcome == 'missing'
    assert not score_case(case(), [], straight_track(), SETTINGS).succeeded


def test_only_decision_frames_decide():
    # frame 0 collides but is not a decision frame of this case
    frames = [record(0, STRAIGHT), record(1, SWERVE), record(2, SWERVE)]
    assert score_case(case(decision=(1, 2)), frames, straight_track(), SETTINGS).succeeded
    assert not score_case(case(decision=(0, 1, 2)), frames, straight_track(), SETTINGS).succeeded


def test_sudden_obstacle_counts_from_its_onset():
    ob = Obstacle(kind='rock', x=12.0, y=0.0, t_ref=T0 + 2.0, height=1.0, radius=0.5,
                  onset=T0 + 0.15)
    sudden = case('sudden', ob, decision=(2,))
    frames = [record(0, STRAIGHT), record(1, STRAIGHT), record(2, SWERVE)]
    score = score_case(sudden, frames, straight_track(), SETTINGS)
    assert score.succeeded
    assert [f.decision for f in score.frames] == [False, False, True]


def test_table2_rows_per_type_and_all():
    track = straight_track()
    scores = [score_case(case(), [record(i, SWERVE, l2=1.0) for i in range(3)], track,
                         SETTINGS),
              score_case(case(), [record(0, STRAIGHT, l2=3.0),
                                  record(1, None, failure='timeout', status='failure'),
                                  record(2, STRAIGHT, l2=3.0)], track, SETTINGS),
              score_case(case('dynamic', Obstacle(kind='person', x=12.0, y=0.0, t_ref=T0 + 2,
                                                  height=1.7, radius=0.3, vy=1.5)),
                         [record(i, STOP, l2=2.0) for i in range(3)], track, SETTINGS)]
    rows = {row['scene_type']: row for row in table2(scores)}
    assert list(rows) == ['static', 'dynamic', 'all']
    assert rows['static'] == {'scene_type': 'static', 'cases': 2, 'cases_succeeded': 1,
                              'success_rate': 0.5, 'frames': 6,
                              'l2_avg': pytest.approx((3 * 1.0 + 2 * 3.0) / 5),
                              'failure_rate': pytest.approx(1 / 6)}
    assert rows['dynamic']['success_rate'] == 1.0
    assert rows['all']['cases'] == 3 and rows['all']['cases_succeeded'] == 2
    assert rows['all']['success_rate'] == pytest.approx(2 / 3)
    assert rows['all']['frames'] == 9
    assert rows['all']['l2_avg'] == pytest.approx((3 * 1.0 + 2 * 3.0 + 3 * 2.0) / 8)
