"""What planner_node's callbacks and workers share, behind its one lock, ROS-free.

The node's parts (the planners, the frame slot and odometry, the plan guard's inputs, the
timeline, the counters) are built here from the start-up configuration, and every method
takes the one lock (the frame slot's condition) for the steps that belong together, so
that the node's callbacks and workers each make one call per step and the node is left with
its wiring: parameters, topics, threads and logging. The records of frames that were not
planned, and of planned ones once settled, come from here too (planned_record).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from offemma_msgs_py import EgoState, stamp_to_sec
from offemma_msgs_py.legend import load_legend
from offemma_msgs_py.qos_events import IncompatibleQos
from offemma_planner.backends import Backend, make_backend
from offemma_planner.core.history import EgoHistory, OdometryBuffer
from offemma_planner.guard.plan_guard import PlanGuard, load_guard_config
from offemma_planner.node.diagnostics import InputTopics, planner_node_statuses
from offemma_planner.node.frame_guard import FramePlace, NodeGuard
from offemma_planner.node.frame_slot import Frame, FrameHistory, FrameSlot
from offemma_planner.node.input_watch import InputLoss
from offemma_planner.node.inputs import NodeInputs
from offemma_planner.node.path_frame import EgoPose, pose_at
from offemma_planner.node.plan_outcome import Outcome, settle
from offemma_planner.node.planned_record import mark_stale, not_planned_record, planned_record
from offemma_planner.node.planner_leases import PlannerLeases
from offemma_planner.node.planner_switch import StagedPlanner
from offemma_planner.node.stats import NodeStats
from offemma_planner.node.timeline import Source, TimelineGuard
from offemma_planner.planning.guarded_plan import GuardedPlan
from offemma_planner.planning.planner import Planner, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig

Record = dict[str, Any]


@dataclass(frozen=True)
class Work:
    """A frame a worker plans: its history (or why it has none), the planner to plan it
    with, and the retired planners no worker uses any more, for the worker to close."""

    frame: Frame
    history: FrameHistory
    planner: Planner
    retired: list[Planner]
    pose: EgoPose | None = None   # the ego pose at the frame's stamp (odometry frame)
    odometry_frame: str = ''      # that frame's name (the newest odometry's header)


class SharedState:
    """planner_node's parts and their one lock (`cond`); see the module docstring."""

    def __init__(self, config: PlannerConfig, *, in_flight: int, time_jump_tolerance_s: float,
                 on_time_jump: Callable[[str], None],
                 backend_factory: Callable[[PlannerConfig], Backend] = make_backend) -> None:
        self.in_flight = in_flight   # max_in_flight: workers, and frames that may wait
        self.planners = PlannerLeases(Planner(config, backend_factory(config)))
        self.slot = FrameSlot(OdometryBuffer(config.history_buffer_s), capacity=in_flight)
        self.cond = self.slot.cond
        self.guard = NodeGuard(PlanGuard(load_guard_config(config.guard_file),
                                         load_legend(config.legend_file)),
                               self.cond, capacity=max(8, 2 * in_flight))
        self.timeline = TimelineGuard(time_jump_tolerance_s)
        self.stats = NodeStats()
        self.qos_events = IncompatibleQos()   # of the input subscriptions
        self.inputs = NodeInputs(timeline=self.timeline, stats=self.stats,
                                 odometry=self.slot.odometry, slot=self.slot,
                                 labels=self.guard.labels, planners=self.planners,
                                 on_time_jump=on_time_jump)

    @property
    def planner(self) -> Planner:
        """The current planner (the one the next frame is planned with)."""
        return self.planners.current

    # -- inputs (the executor's callbacks) ----------------------------------------------

    def on_clock(self, stamp: float) -> None:
        with self.cond:
            self.inputs.admit(Source.CLOCK, stamp, time.monotonic())

    def on_odometry(self, state: EgoState, frame_id: str = '') -> bool:
        """True for the first sample the buffer holds (NodeInputs.on_odometry)."""
        with self.cond:
            if frame_id:
                self.inputs.odometry_frame = frame_id
            return self.inputs.on_odometry(state, time.monotonic())

    def on_image(self, msg: Any, stamp: float) -> Frame | None:
        """The frame waiting to be planned; returns the one it superseded."""
        with self.cond:
            return self.inputs.on_image(msg, stamp, time.monotonic())

    def on_labels(self, msg: Any) -> None:
        """A labels image of the segment node, kept by its stamp."""
        stamp = stamp_to_sec(msg.header.stamp)
        with self.cond:
            self.guard.on_labels(stamp, msg)

    def on_camera_info(self, msg: Any) -> None:
        with self.cond:
            self.guard.camera_info = msg

    def count(self, name: str) -> None:
        """One more of the counter `name` (NodeStats.count)."""
        with self.cond:
            self.stats.count(name)

    def change(self, staged: StagedPlanner | None, time_jump_tolerance_s: float,
               input_timeout_s: float | None = None) -> None:
        """The values of a parameter change are set: the new tolerance and input timeout,
        and the planner built for them (if any) is the next frame's."""
        with self.cond:
            self.timeline.tolerance_s = time_jump_tolerance_s
            if input_timeout_s is not None:
                self.inputs.watch.timeout_s = input_timeout_s
            if staged is not None:
                self.planners.replace(staged.planner, retire=staged.new_backend)

    # -- planning (the workers) ---------------------------------------------------------

    def take(self, worker: int) -> Work | None:
        """The next frame (the newest, or the oldest waiting with frames in flight), once
        odometry covers its stamp or history.wait_s passed; None: stopping."""
        with self.cond:
            frame = self.slot.take(lambda: self.planners.current.config)
            if frame is None:
                return None
            history = self.slot.history(frame.stamp, self.planners.current.config)
            planner, retired = self.planners.lease(worker, time.monotonic())
            pose = pose_at(self.slot.odometry.states(), frame.stamp)
            return Work(frame, history, planner, retired, pose, self.inputs.odometry_frame)

    def check_inputs(self) -> tuple[InputLoss, EgoPose | None, str]:
        """The lost-input rule now (InputWatch.check), with the newest ego pose and the
        odometry's frame, for the stop path."""
        with self.cond:
            loss = self.inputs.watch.check(time.monotonic())
            states = self.slot.odometry.states()
            newest = states[-1] if states else None
            pose = None if newest is None else EgoPose(newest.x, newest.y, newest.yaw)
            return loss, pose, self.inputs.odometry_frame

    def deactivated(self) -> None:
        """The node stops planning: activating again starts a new run (NodeInputs.new_run:
        a new epoch, the buffers and remembered intent emptied, the inputs awaited afresh),
        the guard's memory of the ground forgotten."""
        with self.cond:
            self.inputs.new_run()
            self.cond.notify_all()
        self.guard.memory.reset()

    def release(self, worker: int) -> None:
        """worker is done with its frame."""
        with self.cond:
            self.planners.release(worker)

    def guard_plan(self, stamp: float, result: PlanResult, cfg: PlannerConfig,
                   wait_s: float, *, at: FramePlace | None = None,
                   grid_period_s: float = 0.0) -> GuardedPlan:
        """guard.mode applied to a frame's plan (NodeGuard.apply, waiting up to wait_s for
        the labels of its stamp unless the node stops; with `at`, against the memory)."""
        return self.guard.apply(stamp, result, cfg, wait_s, lambda: self.slot.stopping,
                                at=at, grid_period_s=grid_period_s)

    def settle(self, frame: Frame, guarded: GuardedPlan, history: EgoHistory,
               cfg: PlannerConfig, latency_ms: float) -> tuple[Outcome, Record]:
        """What becomes of a planned frame (plan_outcome.settle), counted, and its record
        (planned_record; marked stale when the outcome is STALE)."""
        record = planned_record(guarded, history, cfg, latency_ms=latency_ms,
                                waited_ms=(time.monotonic() - frame.received) * 1e3)
        with self.cond:
            outcome = settle(frame, guarded, latency_ms, timeline=self.timeline,
                             stats=self.stats, tally=self.guard.tally,
                             in_order=self.in_flight == 1)
        if outcome is Outcome.STALE:
            mark_stale(record)
        return outcome, record

    def skipped(self, frame: Frame, reason: str, detail: str,
                planner: Planner | None = None) -> Record | None:
        """The record of a frame skipped for reason, counted; None (nothing counted, nothing
        to publish) when it belongs to a timeline since restarted."""
        with self.cond:
            if not self.inputs.skipped(frame, reason):
                return None
        return not_planned_record(planner or self.planners.current, frame.stamp,
                                  f'skipped_{reason}: {detail}')

    def failed(self, frame: Frame, planner: Planner, failure: str) -> Record:
        """The record of a frame that failed before its plan (a bad image), counted."""
        with self.cond:
            self.stats.failed(failure)
        return not_planned_record(planner, frame.stamp, failure)

    def raised(self, frame: Frame, planner: Planner, exc: Exception) -> Record:
        """The record of a frame whose planning raised exc, counted."""
        with self.cond:
            self.stats.count('plan_exceptions')
        return not_planned_record(planner, frame.stamp,
                                  f'exception: {type(exc).__name__}: {exc}')

    # -- diagnostics and shutdown -------------------------------------------------------

    def statuses(self, name: str, topics: InputTopics,
                 ages: tuple[float, float]) -> list[dict[str, Any]]:
        """The statuses of one /diagnostics message (ages: the inputs' WARN age and
        timeout, s), gathered under the lock."""
        with self.cond:
            lost = self.inputs.watch.check_only(time.monotonic())
            stats = self.stats.snapshot()
            planner = self.planners.current
            now = time.monotonic()
            busy_s, in_flight = self.planners.busy_s(now), self.planners.in_flight
            inputs = [self.inputs.status(source, f'{name}: {label} input', topic, ages, now)
                      for source, label, topic in ((Source.ODOMETRY, 'odometry', topics.odometry),
                                                   (Source.IMAGE, 'image', topics.image))]
            guard = self.guard.status(f'{name}: plan guard', planner.config.guard_mode,
                                      topics.labels)
        statuses = planner_node_statuses(name, stats, planner, busy_s=busy_s,
                                         max_in_flight=self.in_flight,
                                         frames_in_flight=in_flight, inputs=inputs, guard=guard,
                                         input_loss=lost)
        return [*statuses, self.qos_events.status(f'{name}: input QoS', name)]

    def stop(self) -> None:
        """Wake the workers to stop; their frames are left unplanned."""
        with self.cond:
            self.slot.stop()

    def to_close(self) -> list[Planner]:
        """Every planner not yet closed (PlannerLeases.to_close)."""
        return self.planners.to_close()
