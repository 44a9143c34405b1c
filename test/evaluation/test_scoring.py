"""Scoring against hand-computed examples: both L2 definitions, failure rules, missing truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offemma_planner.evaluation.scoring import (
    OdometryTrack,
    Prediction,
    ScoringConfig,
    aggregate,
    ego_ground_truth,
    is_parse_failure,
    score_frame,
)


def straight_track(speed: float = 2.0, duration: float = 10.0, yaw: float = 0.0,
                   x0: float = 0.0, y0: float = 0.0) -> OdometryTrack:
    t = np.arange(0.0, duration + 1e-9, 0.02)
    return OdometryTrack(t=t, x=x0 + speed * t * math.cos(yaw), y=y0 + speed * t * math.sin(yaw),
                         yaw=np.full_like(t, yaw))


def test_ground_truth_is_expressed_in_the_ego_frame():
    # heading 90 degrees (north) from (5, 7): 2 m/s north is 2 m/s straight ahead (+x ego)
    track = straight_track(yaw=math.pi / 2, x0=5.0, y0=7.0)
    gt = ego_ground_truth(track, 1.0, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(gt, [[2.0, 0.0], [4.0, 0.0], [6.0, 0.0]], atol=1e-9)


def test_ground_truth_interpolates_between_samples_and_rotates():
    # a turn: heading 0 then 90 degrees; poses given only at 0, 1, 2 s
    track = OdometryTrack(t=np.array([0.0, 1.0, 2.0]), x=np.array([0.0, 1.0, 1.0]),
                          y=np.array([0.0, 0.0, 1.0]),
                          yaw=np.array([0.0, math.pi / 2, math.pi / 2]))
    gt = ego_ground_truth(track, 1.0, [0.5, 1.0])
    # at t=1: pose (1, 0) heading +y; world (1, 0.5) is 0.5 m ahead; (1, 1) is 1 m ahead
    np.testing.assert_allclose(gt, [[0.5, 0.0], [1.0, 0.0]], atol=1e-12)


def test_point_and_mean_l2_by_hand():
    track = straight_track(speed=2.0)      # truth at 1, 2, 3 s: x = 2, 4, 6
    pred = Prediction.from_steps([[2.0, 1.0], [4.0, 0.0], [9.0, 4.0]], dt=1.0)
    score = score_frame(track, 0.0, pred)
    assert score['status'] == 'ok'
    assert score['l2'] == pytest.approx({'l2_1s': 1.0, 'l2_2s': 0.0, 'l2_3s': 5.0})
    assert score['l2_avg'] == pytest.approx(2.0)
    # mean up to t over the plan's own steps: 1, (1+0)/2, (1+0+5)/3
    assert score['l2_mean'] == pytest.approx({'l2_mean_1s': 1.0, 'l2_mean_2s': 0.5,
                                              'l2_mean_3s': 2.0})
    assert score['l2_mean_avg'] == pytest.approx((1.0 + 0.5 + 2.0) / 3)


def test_half_second_plan_is_interpolated_at_the_horizons():
    track = straight_track(speed=1.0)
    xy = [[0.5 * k, 0.0] for k in range(1, 7)]     # perfect plan at 0.5 s steps
    xy[1] = [1.0, 3.0]                              # 1 s point off by 3 m sideways
    score = score_frame(track, 0.0, Prediction.from_steps(xy, dt=0.5))
    assert score['l2']['l2_1s'] == pytest.approx(3.0)
    assert score['l2']['l2_2s'] == pytest.approx(0.0)
    # steps in (0, 1]: 0.5 s (0 m) and 1 s (3 m)
    assert score['l2_mean']['l2_mean_1s'] == pytest.approx(1.5)
    # steps in (0, 2]: four steps, one of them 3 m off
    assert score['l2_mean']['l2_mean_2s'] == pytest.approx(0.75)


def test_failures_no_plan_too_short_threshold_and_planner_reason():
    track = straight_track()
    assert score_frame(track, 0.0, None, 'timeout')['failure'] == 'timeout'
    assert score_frame(track, 0.0, None)['failure'] == 'no_plan'
    short = Prediction.from_steps([[2.0, 0.0], [4.0, 0.0]], dt=1.0)
    assert score_frame(track, 0.0, short)['failure'] == 'plan_too_short'
    nan = Prediction.from_steps([[2.0, 0.0], [math.nan, 0.0], [6.0, 0.0]], dt=1.0)
    assert score_frame(track, 0.0, nan)['failure'] == 'non_finite_plan'
    far = Prediction.from_steps([[2.0, 10.0], [4.0, 10.0], [6.0, 10.5]], dt=1.0)
    scored = score_frame(track, 0.0, far)
    assert scored['status'] == 'failure'
    assert scored['failure'] == 'l2_above_threshold'
    assert scored['l2_avg'] == pytest.approx(10.5 / 3 + 20.0 / 3)
    # the threshold is configurable; just below 10 m average is not a failure
    near = Prediction.from_steps([[2.0, 9.9], [4.0, 9.9], [6.0, 9.9]], dt=1.0)
    assert score_frame(track, 0.0, near)['status'] == 'ok'
    assert score_frame(track, 0.0, near, config=ScoringConfig(failure_l2_m=5.0))['failure'] \
        == 'l2_above_threshold'


def test_frames_without_three_seconds_of_truth_are_left_out_and_counted():
    track = straight_track(duration=4.0)
    pred = Prediction.from_steps([[2.0 * k, 0.0] for k in range(1, 6)], dt=1.0)
    assert score_frame(track, 0.5, pred)['status'] == 'ok'        # truth to 3.5 s
    assert score_frame(track, 1.5, pred)['status'] == 'no_gt'     # would need 4.5 s
    assert score_frame(track, 1.5, None, 'timeout')['status'] == 'no_gt'


def test_aggregate_counts_every_frame():
    track = straight_track(duration=6.0)
    good = Prediction.from_steps([[2.0, 1.0], [4.0, 1.0], [6.0, 1.0]], dt=1.0)
    bad = Prediction.from_steps([[2.0, 30.0], [4.0, 30.0], [6.0, 30.0]], dt=1.0)
    frames = [
        score_frame(track, 0.0, good),
        score_frame(track, 0.5, None, 'no_valid_chain: no_list x5'),
        score_frame(track, 1.0, None, 'timeout'),
        score_frame(track, 1.5, bad),
        score_frame(track, 2.0, good),
        score_frame(track, 4.0, good),            # no 3 s of truth
    ]
    summary = aggregate(frames)
    assert summary['frames_total'] == 6
    assert summary['frames_no_gt'] == 1
    assert summary['frames_scored'] == 5
    assert summary['failures'] == 3
    assert summary['failure_rate'] == pytest.approx(0.6)
    assert summary['parse_failures'] == 1
    assert summary['timeouts'] == 1
    assert summary['l2_1s'] == pytest.approx(1.0)
    assert summary['l2_avg'] == pytest.approx(1.0)
    assert summary['l2_all_plans_avg'] == pytest.approx((1.0 + 30.0 + 1.0) / 3)
    assert summary['failure_reasons'] == {'l2_above_threshold': 1,
                                          'no_valid_chain: no_list x5': 1, 'timeout': 1}


def test_aggregate_of_nothing_scored_has_no_numbers():
    summary = aggregate([])
    assert summary['frames_total'] == 0
    assert summary['failure_rate'] is None and summary['l2_avg'] is None


def test_parse_failures_are_told_from_other_failures():
    assert is_parse_failure('no_valid_chain: no_list x3, too_few_pairs x2')
    assert is_parse_failure('no_valid_chain: out_of_limits x1')
    assert not is_parse_failure('no_valid_chain: missing_reply x5')
    assert not is_parse_failure('backend_error: server down')
    assert not is_parse_failure('timeout')
    assert not is_parse_failure(None)
