"""Hostile inputs to the plain modules (issue 8): each must be refused or counted, never
accepted as if it were fine, and never a traceback. No ROS here; the graph-level faults are
in test_fault_injection.py."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from offemma_planner import parse_actions
from offemma_planner.backends.base import GenerationRequest
from offemma_planner.backends.kinematic import KinematicBackend
from offemma_planner.history import EgoHistory
from offemma_planner.parsing import ActionLimits, ParseFailure


def _request(speed: float, curvature: float, limits: ActionLimits | None = None
             ) -> GenerationRequest:
    history = EgoHistory(times=(-1.0, 0.0), speeds=(speed, speed),
                         curvatures=(curvature, curvature), complete=True)
    extra: dict[str, object] = {'horizon_steps': 5}
    if limits is not None:
        extra['limits'] = limits
    return GenerationRequest(system_prompt='', user_prompt='', images=(), samples=2,
                             history=history, stamp=1.0, prompt_hash='', extra=extra)


# -- item 12: the public parser is safe by default ------------------------------------------

def test_parse_actions_applies_the_safe_limits_by_default() -> None:
    huge = '[' + ', '.join(['(1e308, 0)'] * 5) + ']'
    result = parse_actions(huge, 5)
    assert result.failure is ParseFailure.OUT_OF_LIMITS
    assert 'speed' in result.detail
    assert parse_actions('[(2, 1.5)] ' * 1, 1).failure is ParseFailure.OUT_OF_LIMITS
    assert parse_actions(huge, 5, None).actions == ((1e308, 0.0),) * 5   # only when asked


# -- item 7: the kinematic baseline on a vehicle that turns tighter than the limit ----------

def test_kinematic_backend_clamps_to_the_limits_and_says_so() -> None:
    backend = KinematicBackend()
    limits = ActionLimits(max_abs_curvature=1.0)
    replies = backend.generate(_request(0.8, 2.4, limits))
    assert len(replies) == 2
    parsed = parse_actions(replies[0], 5, limits)
    assert parsed.ok, parsed.detail
    assert parsed.actions == ((0.8, 1.0),) * 5
    assert 'clamped' in replies[0] and '2.4' in replies[0]
    # the planner's own limits, not the defaults, are the ones applied
    wide = ActionLimits(max_abs_curvature=3.0)
    assert parse_actions(backend.generate(_request(0.8, -2.4, wide))[0], 5,
                         wide).actions == ((0.8, -2.4),) * 5
    # inside the limits the reply is the bare list, as before
    assert backend.generate(_request(1.0, 0.5))[0].startswith('[(1, 0.5)')


def test_kinematic_row_on_a_tight_skid_steer_turn_has_no_failures() -> None:
    """Through the whole planner: a curvature of 2 1/m is a plan, not a parse failure."""
    from offemma_planner.planner import Planner
    from offemma_planner.planner_config import PlannerConfig

    planner = Planner(PlannerConfig(backend='kinematic', method='zero-shot',
                                    visual_prompt='none'), KinematicBackend())
    history = EgoHistory(times=(-1.0, 0.0), speeds=(0.6, 0.6), curvatures=(2.0, 2.0),
                         complete=True)
    result = planner.plan(images=[], history=history, stamp=3.0)
    assert result.failure is None
    assert result.trajectory is not None and math.isfinite(float(result.trajectory.sum()))
