"""The physics baseline: keep the last speed and curvature of the ego history.

It answers in the model's own format, so its replies go through the same parser, integrator
and fusion as a VLM's, and its row in a results table measures the planner, not a shortcut.
"""

from __future__ import annotations

import math

from ..parsing import format_actions
from .base import BackendError, GenerationRequest


class KinematicBackend:
    """Constant speed and curvature over the horizon (model-free; ignores images).

    The horizon is the request's extra['horizon_steps'] when the planner gives it (so a
    changed horizon.steps needs no new backend), else horizon_steps.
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
        reply = format_actions([(speed, curvature)] * steps)
        return [reply] * max(int(request.samples), 0)

    def close(self) -> None:
        """Nothing to release."""
