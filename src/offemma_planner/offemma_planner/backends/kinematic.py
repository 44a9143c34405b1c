"""The physics baseline: keep the last speed and curvature of the ego history.

It answers in the model's own format, so its replies go through the same parser, integrator
and fusion as a VLM's, and its row in a results table measures the planner, not a shortcut.

The action limits (config limits.*) bound every plan the planner publishes, whichever backend
wrote it, so they apply here too; but a model-free baseline cannot misread anything, so an
ego state beyond them (a skid-steer vehicle turning tighter than 1 1/m, say) is not a parse
failure: the baseline holds the nearest state inside the limits (speed and curvature each
clamped) and says so in its reply text, ahead of the list. The limits come with the request
(extra['limits'], set by the planner), so a changed limit needs no new backend.
"""

from __future__ import annotations

import math

from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.core.parsing import DEFAULT_LIMITS, ActionLimits, format_actions


def clamp_to_limits(speed: float, curvature: float, limits: ActionLimits
                    ) -> tuple[float, float]:
    """The (speed, curvature) inside the limits nearest to the given one (each clamped)."""
    bound = limits.max_abs_curvature
    return (min(max(speed, limits.min_speed), limits.max_speed),
            min(max(curvature, -bound), bound))


class KinematicBackend:
    """Constant speed and curvature over the horizon (model-free; ignores images).

    The horizon is the request's extra['horizon_steps'] when the planner gives it (so a
    changed horizon.steps needs no new backend), else horizon_steps; the limits are
    extra['limits'] (an ActionLimits), else the parser's defaults.
    """

    name = 'kinematic'
    model = 'constant-velocity-curvature'

    def __init__(self, horizon_steps: int = 5) -> None:
        if horizon_steps < 1:
            raise ValueError(f'horizon_steps must be >= 1, got {horizon_steps}')
        self.horizon_steps = int(horizon_steps)

    def generate(self, request: GenerationRequest) -> list[str]:
        """request.samples identical replies "[(v, c), ...]"; BackendError without history."""
        history = request.history
        if not history.speeds or not history.curvatures:
            raise BackendError('kinematic backend needs an ego history; none is known')
        speed, curvature = history.speeds[-1], history.curvatures[-1]
        if not (math.isfinite(speed) and math.isfinite(curvature)):
            raise BackendError(f'kinematic backend: last ego state is not finite '
                               f'({speed}, {curvature})')
        steps = request.extra.get('horizon_steps', self.horizon_steps)
        if not isinstance(steps, int) or steps < 1:
            steps = self.horizon_steps
        limits = request.extra.get('limits')
        if not isinstance(limits, ActionLimits):
            limits = DEFAULT_LIMITS
        held = clamp_to_limits(speed, curvature, limits)
        reply = format_actions([held] * steps)
        if held != (speed, curvature):
            reply = (f'Last ego state: speed {speed:.6g} m/s, curvature {curvature:.6g} 1/m, '
                     f'beyond the action limits; held clamped to speed {held[0]:.6g} m/s, '
                     f'curvature {held[1]:.6g} 1/m.\n{reply}')
        return [reply] * max(int(request.samples), 0)

    def close(self) -> None:
        """Nothing to release."""
