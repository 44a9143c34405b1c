"""Label ids and a PlanResult built from action lists, shared by the guard's tests and the
node guard's tests."""

from __future__ import annotations

from offemma_planner.core.cot_sc import fuse_cot_sc
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.planning.planner import ChainResult, PlanResult

SKY, GRASS, DIRT, PUDDLE, OBSTACLE = 1, 2, 3, 4, 7


def plan_of(actions: list[list[tuple[float, float]]]) -> PlanResult:
    chains = [ChainResult(index=i, text='', actions=tuple(a),
                          trajectory=integrate_actions(a, 1.0), failure=None, kept=True,
                          kept_fraction=1.0) for i, a in enumerate(actions)]
    fused = fuse_cot_sc([c.trajectory for c in chains])  # type: ignore[misc]
    return PlanResult(stamp=1.0, trajectory=fused, chains=chains, failure=None,
                      timings_ms={'total': 1.0}, backend='test', model='test',
                      method='cot-sc', samples=len(chains), prompt_hash='abc',
                      fusion_rule='sigma', dt_s=1.0)
