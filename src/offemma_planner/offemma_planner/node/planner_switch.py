"""A run-time parameter change of the planner in the two steps rclpy calls, ROS-free.

stage() (the on-set callback) builds the planner the new values describe, a new backend
only where a changed parameter needs one, and says why when it cannot: ROS then refuses the
change. take() (the post-set callback) hands the staged planner over once ROS has set the
values. A staged planner that is never taken is closed by the next stage() or discard().
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from offemma_planner.backends import Backend, make_backend
from offemma_planner.node.params import needs_new_backend
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig


@dataclass(frozen=True)
class StagedPlanner:
    """The planner built for a change, whether it has a backend of its own, what changed."""

    planner: Planner
    new_backend: bool
    changed: frozenset[str]


class PlannerSwitch:
    """Holds at most one staged planner between the two callbacks."""

    def __init__(self, backend_factory: Callable[[PlannerConfig], Backend] = make_backend
                 ) -> None:
        self._make_backend = backend_factory
        self._staged: StagedPlanner | None = None

    def stage(self, current: Planner, params: Mapping[str, Any],
              changes: Mapping[str, Any]) -> str | None:
        """Build the planner for params updated by changes; None when accepted (or nothing
        changes), else the reason to refuse them."""
        self.discard()
        changed = frozenset(name for name, value in changes.items() if params[name] != value)
        if not changed:
            return None
        backend = None
        try:
            config = PlannerConfig.from_params({**params, **changes})
            backend = self._make_backend(config) if needs_new_backend(changed) else None
            planner = Planner(config, backend if backend is not None else current.backend)
        except Exception as exc:  # noqa: BLE001 - any failure refuses the change
            if backend is not None:
                with contextlib.suppress(Exception):
                    backend.close()
            return f'{type(exc).__name__}: {exc}'
        self._staged = StagedPlanner(planner, backend is not None, changed)
        return None

    def check(self, current: Planner | None, params: Mapping[str, Any],
              changes: Mapping[str, Any], problems: Iterable[str | None] = ()) -> str | None:
        """Why a set-parameters request is refused (None: accepted): the first of the node's
        own `problems`, else the planner's. Unconfigured (current None) nothing is built:
        configure builds from the values, so they are only checked here."""
        found = next((problem for problem in problems if problem), None)
        if found is not None:
            return found
        if current is not None:
            return self.stage(current, params, changes)
        try:
            PlannerConfig.from_params({**params, **changes})
        except ValueError as exc:
            return f'{type(exc).__name__}: {exc}'
        return None

    def take(self) -> StagedPlanner | None:
        """The staged planner, now the caller's (None: nothing was staged)."""
        staged, self._staged = self._staged, None
        return staged

    def discard(self) -> None:
        """Close what a stage built for values that were never set."""
        staged = self.take()
        if staged is not None and staged.new_backend:
            with contextlib.suppress(Exception):
                staged.planner.close()
