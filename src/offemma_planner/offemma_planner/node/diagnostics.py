"""planner_node's /diagnostics statuses from its parts, ROS-free.

SharedState.statuses gathers each part's status under the node's lock (the counters, the
inputs, the plan guard, InputTopics naming the topics); this puts them in the published
order and adds what spans parts: the frames in flight, and the model servers' counters for
an openai backend (also as a status of their own, WARN while one is failing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from offemma_msgs_py.diagnostics import ERROR
from offemma_planner.backends.server_pool import pool_of
from offemma_planner.node.stats import StatsSnapshot
from offemma_planner.planning.planner import Planner


def planner_node_statuses(name: str, stats: StatsSnapshot, planner: Planner, *, busy_s: float,
                          max_in_flight: int, frames_in_flight: int,
                          inputs: list[dict[str, Any]], guard: dict[str, Any],
                          input_loss: str = '') -> list[dict[str, Any]]:
    """The statuses of one /diagnostics message: planner, inputs, guard (and servers); the
    planner ERROR while an input is lost (input_loss: which, and for how long)."""
    planner_status = stats.planner_status(f'{name}: planner', planner, busy_s)
    if input_loss:
        planner_status.update(level=ERROR, message=f'stop path published: {input_loss}'[:200])
    planner_status['values'].update({'max_in_flight': max_in_flight,
                                     'frames_in_flight': frames_in_flight})
    statuses = [planner_status, *inputs, guard]
    pool = pool_of(planner.backend)
    if pool is not None:
        servers = pool.diagnostic_status(f'{name}: model servers')
        planner_status['values'].update(servers['values'])
        statuses.append(servers)
    return statuses


@dataclass(frozen=True)
class InputTopics:
    """The resolved names of the topics the statuses name (fixed once the node runs)."""

    odometry: str
    image: str
    labels: str
    camera_info: str = ''
