"""segment_node's parameters that can change while it runs, ROS-free: checked, then applied.

These change how a frame is segmented or reported, never what was loaded or subscribed:
stage 2, the overlay, the working width, and the node's timeouts and throttle. The others
(model, legend, topics, transport, QoS, queue, threads, periods) are read-only: the model,
subscriptions, timers and queue are made from them at configure and activate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from .pipeline import PipelineConfig
from .segment_params import value_problem

#: Pipeline parameters a frame reads as it is segmented (no model reload).
PIPELINE_RUNTIME = frozenset({'work_width', 'stage2.enabled', 'stage2.clusters',
                              'stage2.sample_pixels', 'stage2.seed', 'overlay.alpha',
                              'overlay.names', 'overlay.min_region'})
#: The node's own parameters read per frame or per status.
NODE_RUNTIME = frozenset({'input_timeout_s', 'oracle_wait_s', 'warn_throttle_s'})
RUNTIME_PARAMETERS = PIPELINE_RUNTIME | NODE_RUNTIME


class RuntimeChange:
    """One parameter change: `check` validates it against the current pipeline config and
    stages the config it gives; `take` hands the staged config over (None: none staged)."""

    def __init__(self) -> None:
        self._staged: PipelineConfig | None = None

    def check(self, changes: Mapping[str, Any], current: PipelineConfig | None) -> str | None:
        """Why the changes cannot be taken (None when they can). Names outside
        RUNTIME_PARAMETERS are left to ROS (read-only ones it refuses itself)."""
        self._staged = None
        ours = {name: value for name, value in changes.items() if name in RUNTIME_PARAMETERS}
        for name, value in ours.items():
            problem = value_problem(name, value)
            if problem is not None:
                return problem
        pipeline = {PipelineConfig.PARAMS[name]: value for name, value in ours.items()
                    if name in PIPELINE_RUNTIME}
        if current is None or not pipeline:
            return None
        kinds = {field.name: type(getattr(current, field.name))
                 for field in dataclasses.fields(current)}
        try:
            self._staged = dataclasses.replace(
                current, **{attr: kinds[attr](value) for attr, value in pipeline.items()}
            ).checked()
        except ValueError as exc:
            return str(exc)
        return None

    def take(self) -> PipelineConfig | None:
        staged, self._staged = self._staged, None
        return staged


__all__ = ['NODE_RUNTIME', 'PIPELINE_RUNTIME', 'RUNTIME_PARAMETERS', 'RuntimeChange']
