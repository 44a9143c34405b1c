"""What one of planner_node's worker threads does with a frame, ROS-free.

Take a frame (SharedState.take), check its odometry is there, plan, apply guard.mode with
the labels of its stamp and the guard's memory (fed with them at the ego pose of the stamp),
settle it and publish through PlannerOutputs, in the frame path_frame names, then the
memory's grid when one is due; every frame it takes gets a record. The node gives it its
logger, how many labels publishers exist (with none, no frame waits for labels) and its
settings (path_frame, guard_map_period_s), read at each frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from offemma_msgs_py import image_to_rgb
from offemma_planner.core.history import EgoHistory
from offemma_planner.node.frame_guard import FramePlace
from offemma_planner.node.frame_slot import Frame
from offemma_planner.node.outputs import DEFAULT_ODOMETRY_FRAME, PlannerOutputs, path_frame_of
from offemma_planner.node.plan_outcome import Outcome, plan_problems
from offemma_planner.node.shared_state import SharedState, Work
from offemma_planner.planning.guarded_plan import GuardedPlan
from offemma_planner.planning.planner import Planner, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


class WorkerSettings(Protocol):
    """The node parameters a worker reads at each frame (PlannerNodeParameters)."""

    @property
    def path_frame(self) -> str: ...

    @property
    def guard_map_period_s(self) -> float: ...


class PlanWorker:
    """The workers' loop and each frame's handling; see the module docstring."""

    def __init__(self, state: SharedState, out: PlannerOutputs, logger: Any, *,
                 labels_publishers: Callable[[], int], settings: WorkerSettings) -> None:
        self.state, self.out, self.logger = state, out, logger
        self._labels_publishers = labels_publishers
        self._settings = settings

    def run(self, worker: int) -> None:
        """Plan frames until the state stops."""
        state = self.state
        while (work := state.take(worker)) is not None:
            for old in work.retired:
                close_planner(old, self.logger)
            try:
                self.handle(work)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                record = state.raised(work.frame, work.planner, exc)
                self.logger.error(f'planning frame {work.frame.stamp:.3f} failed: '
                                  f'{type(exc).__name__}: {exc}')
                self.out.record(record)
            finally:
                state.release(worker)

    def handle(self, work: Work) -> None:
        frame, history, planner = work.frame, work.history, work.planner
        if isinstance(history, tuple):   # its odometry is not there: (reason, detail)
            self.skip(frame, *history, planner=planner)
            return
        images = self._images(frame, planner)
        if images is None:
            return
        started = time.perf_counter()
        result = planner.plan(images=images, history=history, stamp=frame.stamp)
        latency_ms = (time.perf_counter() - started) * 1e3
        place = FramePlace(frame.epoch, work.pose, *motion_now(history))
        guarded = self._guard_plan(frame, result, planner.config, place)
        outcome, record = self.state.settle(frame, guarded, history, planner.config,
                                            latency_ms)
        if outcome is Outcome.PUBLISHED:
            warning, error = plan_problems(guarded)
            if warning:
                self.logger.warning(warning, throttle_duration_sec=2.0)
            if error:
                self.logger.error(error, throttle_duration_sec=2.0)
            where = path_frame_of(self._settings.path_frame, planner.config.base_frame,
                                  work.odometry_frame, work.pose)
            self.out.plan(guarded.plan, frame.msg.header.stamp, frame.stamp,
                          dt_s=planner.config.horizon_dt_s, where=where,
                          unsafe=guarded.unsafe_chains)
        if outcome is not Outcome.DISCARDED:   # discarded: its timeline restarted
            self.out.record(record)
        grid = self.state.guard.memory.take_due()
        if grid is not None:   # the memory is in the odometry frame, whatever path_frame says
            self.out.grid(grid, work.odometry_frame or DEFAULT_ODOMETRY_FRAME)

    def _images(self, frame: Frame, planner: Planner) -> list[Any] | None:
        """The images the model is shown (none for visual_prompt none); None: the frame's
        image is bad, and the frame failed."""
        if planner.config.visual_prompt == 'none':
            return []
        try:
            return [image_to_rgb(frame.msg)]
        except ValueError as exc:
            record = self.state.failed(frame, planner, f'bad_image: {exc}')
            self.logger.warning(f'frame {frame.stamp:.3f}: {record["failure"]}',
                                throttle_duration_sec=2.0)
            self.out.record(record)
            return None

    def _guard_plan(self, frame: Frame, result: PlanResult, cfg: PlannerConfig,
                    place: FramePlace) -> GuardedPlan:
        """guard.mode applied to the plan, with the labels of the frame's stamp (waiting up to
        guard.labels_wait_s for them while a labels publisher exists: with no segment node
        every frame would be held for nothing; without labels, or memory, every verdict is
        unseen) and the memory fed at the frame's place."""
        wait_s = cfg.guard_labels_wait_s if self._labels_publishers() else 0.0
        guarded = self.state.guard_plan(frame.stamp, result, cfg, wait_s, at=place,
                                        grid_period_s=self._settings.guard_map_period_s)
        if guarded.labels_error:
            self.logger.warning(f'frame {frame.stamp:.3f}: plan guard: '
                                f'{guarded.labels_error}', throttle_duration_sec=5.0)
        return guarded

    def skip(self, frame: Frame, reason: str, detail: str, *,
             planner: Planner | None = None) -> None:
        record = self.state.skipped(frame, reason, detail, planner)
        if record is not None:
            self.out.record(record)


def motion_now(history: EgoHistory) -> tuple[float | None, float | None]:
    """The vehicle's speed (m/s) and curvature (1/m) at the frame's stamp: the history's
    last sample when it is at the stamp, else None (the guard then takes the plan's first
    step)."""
    if history.times and abs(history.times[-1]) < 1e-6:
        return float(history.speeds[-1]), float(history.curvatures[-1])
    return None, None


def close_planner(planner: Planner, logger: Any) -> None:
    """Close a planner's backend; a failure is logged, never raised."""
    try:
        planner.close()
    except Exception as exc:  # noqa: BLE001 - closing must not stop anything
        logger.warning(f'closing backend {planner.backend.name}: {exc}')
