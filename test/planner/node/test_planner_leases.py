"""PlannerLeases: a replaced planner with its own backend is closed only once no worker plans
with it; busy time and frames in flight follow the workers."""

from __future__ import annotations

from offemma_planner.backends import make_backend
from offemma_planner.node.planner_leases import PlannerLeases
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig


def planner(samples: int = 5) -> Planner:
    config = PlannerConfig(samples=samples)
    return Planner(config, make_backend(config))


def test_a_retired_planner_is_handed_out_once_its_last_worker_is_done() -> None:
    old, new = planner(), planner(3)
    leases = PlannerLeases(old)
    assert leases.lease(0, now=1.0) == (old, [])
    leases.replace(new, retire=True)
    assert leases.current is new
    # worker 1 gets the new planner; worker 0 still plans with the old one, kept open
    assert leases.lease(1, now=2.0) == (new, [])
    assert leases.to_close() == [old, new]
    leases.release(1)
    assert leases.lease(1, now=3.0) == (new, [])  # worker 0 is not done yet
    leases.release(0)
    assert leases.lease(0, now=4.0) == (new, [old])
    assert leases.lease(0, now=5.0) == (new, [])  # handed out once only
    assert leases.to_close() == [new]


def test_a_planner_sharing_the_backend_is_never_closed_on_its_own() -> None:
    old = planner()
    leases = PlannerLeases(old)
    shared = Planner(PlannerConfig(samples=2), old.backend)
    leases.replace(shared, retire=False)
    assert leases.lease(0, now=0.0) == (shared, [])
    assert leases.to_close() == [shared]


def test_busy_time_is_the_longest_running_frame() -> None:
    leases = PlannerLeases(planner())
    assert (leases.in_flight, leases.busy_s(now=10.0)) == (0, 0.0)
    leases.lease(0, now=4.0)
    leases.lease(1, now=7.0)
    assert (leases.in_flight, leases.busy_s(now=10.0)) == (2, 6.0)
    leases.release(0)
    leases.release(0)  # releasing twice (a worker that failed) is harmless
    assert (leases.in_flight, leases.busy_s(now=10.0)) == (1, 3.0)
