"""Integration of (v, c) actions against closed-form arcs (paper eqs. 1-5, exact per step)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offemma_planner import integrate_actions
from offemma_planner.core.kinematics import integrate_poses


def test_straight_line() -> None:
    xy = integrate_actions([(2.0, 0.0)] * 5, 1.0)
    assert xy.shape == (5, 2)
    assert np.allclose(xy, [[2, 0], [4, 0], [6, 0], [8, 0], [10, 0]], atol=0)


@pytest.mark.parametrize(('speed', 'curvature', 'dt'), [
    (1.0, 0.1, 1.0), (3.0, -0.25, 0.5), (0.5, 1.0, 1.0), (2.0, 1e-3, 1.0), (-1.5, 0.2, 1.0),
])
def test_constant_curvature_is_the_closed_form_arc(speed: float, curvature: float,
                                                    dt: float) -> None:
    n = 8
    xy = integrate_actions([(speed, curvature)] * n, dt)
    t = dt * np.arange(1, n + 1)
    angle = curvature * speed * t
    expected = np.column_stack([np.sin(angle) / curvature, (1 - np.cos(angle)) / curvature])
    assert np.allclose(xy, expected, rtol=1e-12, atol=1e-12)


def test_a_full_circle_comes_back() -> None:
    radius = 5.0
    n = 16
    speed = 2 * math.pi * radius / n  # one circle in n steps of 1 s
    xy = integrate_actions([(speed, 1 / radius)] * n, 1.0)
    assert np.allclose(xy[-1], [0.0, 0.0], atol=1e-12)
    assert np.allclose(np.linalg.norm(xy - [0.0, radius], axis=1), radius, atol=1e-12)


def test_changing_curvature_chains_exact_arcs() -> None:
    actions = [(2.0, 0.0), (2.0, 0.5), (1.0, -0.25), (3.0, 0.0)]
    poses = integrate_poses(actions, 1.0)
    # step 1: straight 2 m
    assert np.allclose(poses[0], [2.0, 0.0, 0.0])
    # step 2: a 2 m arc of radius 2 turning left by 1 rad, starting at (2, 0) heading 0
    p2 = np.array([2.0 + 2.0 * math.sin(1.0), 2.0 * (1 - math.cos(1.0)), 1.0])
    assert np.allclose(poses[1], p2, atol=1e-12)
    # step 3: a 1 m arc of radius 4 turning right by 0.25 rad from heading 1 rad;
    # centre to the right of the heading
    h0, r = 1.0, 4.0
    centre = p2[:2] + r * np.array([math.sin(h0), -math.cos(h0)])
    h1 = h0 - 0.25
    p3 = centre + r * np.array([-math.sin(h1), math.cos(h1)])
    assert np.allclose(poses[2], [*p3, h1], atol=1e-12)
    # step 4: straight 3 m along heading 0.75
    p4 = p3 + 3.0 * np.array([math.cos(h1), math.sin(h1)])
    assert np.allclose(poses[3], [*p4, h1], atol=1e-12)


def test_tiny_curvature_has_no_cancellation_error() -> None:
    for c in (1e-7, 1e-10, 1e-14, 1e-300):
        xy = integrate_actions([(10.0, c)] * 5, 1.0)
        d = 50.0
        # series: x = d - c^2 d^3/6, y = c d^2/2 - c^3 d^4 / 24; relative error tiny
        assert xy[-1, 0] == pytest.approx(d - c * c * d**3 / 6, rel=1e-14)
        assert xy[-1, 1] == pytest.approx(c * d * d / 2, rel=1e-9)
        assert xy[-1, 1] > 0


def test_zero_and_empty() -> None:
    assert integrate_actions([], 1.0).shape == (0, 2)
    assert np.all(integrate_actions([(0.0, 0.7)] * 3, 1.0) == 0.0)


@pytest.mark.parametrize('bad', [[(1.0, math.nan)], [(math.inf, 0.0)], [(1.0,)], [[1, 2, 3]]])
def test_bad_actions_raise(bad: list) -> None:
    with pytest.raises(ValueError, match='actions'):
        integrate_actions(bad, 1.0)


@pytest.mark.parametrize('dt', [0.0, -1.0, math.nan])
def test_bad_dt_raises(dt: float) -> None:
    with pytest.raises(ValueError, match='dt'):
        integrate_actions([(1.0, 0.0)], dt)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 15), st.floats(-1, 1)), min_size=1, max_size=10),
       st.floats(0.1, 2.0))
def test_matches_fine_euler_integration(actions: list, dt: float) -> None:
    """A fine forward-Euler integration converges to the exact arcs."""
    xy = integrate_actions(actions, dt)
    sub = 2000
    h = dt / sub
    x = y = heading = 0.0
    reference = []
    for v, c in actions:
        # midpoint heading of each sub-step makes the reference second order
        mids = heading + v * c * h * (np.arange(sub) + 0.5)
        x += float(np.sum(v * np.cos(mids) * h))
        y += float(np.sum(v * np.sin(mids) * h))
        heading += v * c * dt
        reference.append((x, y))
    assert np.allclose(xy, reference, rtol=0, atol=1e-4)
