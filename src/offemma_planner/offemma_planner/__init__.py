"""OFF-EMMA planner: a vision-language model plans the next seconds from the visual prompt
and the ego history, fused by COT-SC; plus the graph launcher and the RELLIS-3D replay."""

from offemma_planner.core.cot_sc import fuse_cot_sc
from offemma_planner.core.history import EgoHistory, OdometryBuffer, build_history
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.parsing import ActionLimits, ParseFailure, ParseResult, parse_actions
from offemma_planner.planning.planner import ChainResult, Planner, PlanResult
from offemma_planner.planning.planner_config import PLANNER_PARAMETERS, PlannerConfig

__all__ = [
    'PLANNER_PARAMETERS',
    'ActionLimits',
    'ChainResult',
    'EgoHistory',
    'OdometryBuffer',
    'ParseFailure',
    'ParseResult',
    'PlanResult',
    'Planner',
    'PlannerConfig',
    'build_history',
    'fuse_cot_sc',
    'integrate_actions',
    'parse_actions',
]
