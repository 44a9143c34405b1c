"""PlannerSwitch: a change is staged (or refused with the reason), then taken or closed."""

from __future__ import annotations

from offemma_planner.backends import make_backend
from offemma_planner.node.planner_switch import PlannerSwitch
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig


class CountingFactory:
    """make_backend, counting the backends it built and the ones closed."""

    def __init__(self) -> None:
        self.built: list = []

    def __call__(self, config: PlannerConfig):
        backend = make_backend(config)
        self.built.append(backend)
        return backend


def current() -> tuple[Planner, dict]:
    config = PlannerConfig()
    return Planner(config, make_backend(config)), config.to_params()


def test_a_change_that_needs_no_backend_keeps_the_one_running() -> None:
    factory = CountingFactory()
    switch = PlannerSwitch(factory)
    planner, params = current()
    assert switch.stage(planner, params, {'samples': 3}) is None
    staged = switch.take()
    assert staged is not None and not staged.new_backend
    assert staged.changed == {'samples'} and staged.planner.samples == 3
    assert staged.planner.backend is planner.backend and not factory.built
    assert switch.take() is None


def test_a_backend_parameter_builds_a_new_backend_and_an_unset_one_is_closed() -> None:
    factory = CountingFactory()
    switch = PlannerSwitch(factory)
    planner, params = current()
    assert switch.stage(planner, params, {'horizon.steps': 7}) is None
    assert len(factory.built) == 1 and factory.built[0].horizon_steps == 7
    closed = []
    factory.built[0].close = lambda: closed.append(True)
    switch.discard()
    assert closed == [True] and switch.take() is None


def test_a_bad_value_is_refused_with_the_reason_and_an_unchanged_one_stages_nothing() -> None:
    switch = PlannerSwitch()
    planner, params = current()
    reason = switch.stage(planner, params, {'samples': 0})
    assert reason is not None and 'parameter samples' in reason
    assert switch.take() is None
    assert switch.stage(planner, params, {'samples': params['samples']}) is None
    assert switch.take() is None
