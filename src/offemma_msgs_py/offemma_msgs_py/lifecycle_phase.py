"""What a lifecycle node's transitions decide, ROS-free, for both nodes.

configure builds what the node needs (configs, legend, backend, model); a failure leaves the
node unconfigured, with the reason kept for the log and /diagnostics. activate starts the
subscriptions and output, deactivate stops them (and the model calls), cleanup releases
what configure built. The node's rclpy callbacks call these and do the ROS parts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

from .diagnostics import ERROR, OK, WARN

BuiltT = TypeVar('BuiltT')

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 'unconfigured', 'inactive', 'active', 'finalized'


class LifecyclePhase(Generic[BuiltT]):
    """The phase, what configure built (None before), and the last configure failure."""

    def __init__(self) -> None:
        self.phase = UNCONFIGURED
        self.built: BuiltT | None = None
        self.failure = ''

    def configure(self, build: Callable[[], BuiltT]) -> bool:
        """Build; True when it worked (inactive), False with the reason kept (unconfigured).
        A signal (KeyboardInterrupt) during the build is not caught: the node is stopping."""
        try:
            self.built = build()
        except Exception as exc:  # noqa: BLE001 - any failure leaves the node unconfigured
            self.failure = f'{type(exc).__name__}: {exc}'
            self.phase = UNCONFIGURED
            return False
        self.failure, self.phase = '', INACTIVE
        return True

    def activate(self) -> None:
        self.phase = ACTIVE

    def deactivate(self) -> None:
        self.phase = INACTIVE

    def cleanup(self) -> BuiltT | None:
        """Back to unconfigured; returns what configure built, for the caller to release."""
        built, self.built = self.built, None
        self.phase = UNCONFIGURED
        return built

    def shutdown(self) -> BuiltT | None:
        built, self.built = self.built, None
        self.phase = FINALIZED
        return built

    @property
    def active(self) -> bool:
        return self.phase == ACTIVE

    def status(self, name: str, hardware_id: str) -> dict[str, object] | None:
        """The status a node publishes instead of its own while not active (None: active):
        ERROR naming the configure failure, else WARN saying which phase it waits in."""
        if self.phase == ACTIVE:
            return None
        if self.failure:
            level, message = ERROR, f'unconfigured: configure failed: {self.failure}'
        elif self.phase == INACTIVE:
            level, message = WARN, 'inactive: configured, waiting for activate'
        else:
            level, message = (OK if self.phase == FINALIZED else WARN), \
                f'{self.phase}: waiting for configure'
        return {'name': name, 'level': level, 'message': message[:200],
                'hardware_id': hardware_id, 'values': {'lifecycle_state': self.phase}}
