"""What planner_node's input callbacks do under its lock, ROS-free.

Every input stamp goes through the timeline first: a straggler of the run before a /clock
jump is dropped, a jump back starts a new epoch and drops what the old one left (odometry,
labels, the frames waiting, what a method carries across frames). Then odometry goes into
its buffer and an image becomes a waiting frame. The wall time of each input's last message
is kept for /diagnostics. Every method expects the node's lock (the frame slot's condition)
held.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from rosbags.serde import SerdeError

from offemma_msgs_py import EgoState, odometry_to_ego_state
from offemma_msgs_py.typestore import ROS2_STORE
from offemma_planner.core.history import OdometryBuffer
from offemma_planner.node.frame_slot import Frame, FrameSlot
from offemma_planner.node.input_watch import InputWatch
from offemma_planner.node.labels_buffer import LabelsBuffer
from offemma_planner.node.planner_leases import PlannerLeases
from offemma_planner.node.stats import NodeStats, input_status
from offemma_planner.node.timeline import Source, TimelineGuard

ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'

# An Odometry at rest at the origin (stamp 0, empty frame ids) as little-endian CDR: the
# encapsulation, the stamp, two empty strings (length 1, the NUL) padded to 8, the pose
# (position, identity orientation), its covariance, the twist and its covariance.
RESTING_ODOMETRY_CDR = (b'\x00\x01\x00\x00' + struct.pack('<IIIB3xIB3x', 0, 0, 1, 0, 1, 0)
                        + struct.pack('<7d', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
                        + bytes(36 * 8) + struct.pack('<6d', *[0.0] * 6) + bytes(36 * 8))


def odometry_sample(raw: bytes) -> tuple[EgoState, str]:
    """The ego state of an Odometry's CDR (what a raw subscription takes) and its frame
    (header.frame_id, REP 105's odom): rosbags reads it in about a fifth of the time rclpy
    takes to build its message (150 us, and odometry comes at 50 Hz). ValueError for bytes
    that are no Odometry and for a state that is none (odometry_to_ego_state)."""
    try:
        msg = ROS2_STORE.deserialize_cdr(memoryview(raw), ODOMETRY_TYPE)
    except SerdeError as exc:
        raise ValueError(f'{len(raw)} bytes are not a serialised nav_msgs/Odometry: '
                         f'{exc}') from exc
    return odometry_to_ego_state(msg), str(msg.header.frame_id)


def odometry_state(raw: bytes) -> EgoState:
    """The ego state of an Odometry's CDR (odometry_sample without the frame)."""
    return odometry_sample(raw)[0]


def warm_up_odometry() -> EgoState:
    """Decode RESTING_ODOMETRY_CDR once: rosbags builds its Odometry reader on the first
    call (about 40 ms here), which the node does at start instead of on the first sample a
    replay waits for."""
    return odometry_state(RESTING_ODOMETRY_CDR)


class NodeInputs:
    """The timeline the inputs' stamps make and the buffers they fill; see the module doc."""

    def __init__(self, *, timeline: TimelineGuard, stats: NodeStats, odometry: OdometryBuffer,
                 slot: FrameSlot, labels: LabelsBuffer, planners: PlannerLeases,
                 on_time_jump: Callable[[str], None]) -> None:
        self.timeline = timeline
        self.stats = stats
        self.odometry = odometry
        self.slot = slot
        self.labels = labels
        self.planners = planners
        self._on_time_jump = on_time_jump   # told why, after the reset (the node logs it)
        self._received: dict[Source, float] = {}
        self.watch = InputWatch(timeout_s=0.0)   # the node sets input_timeout_s
        self.odometry_frame = ''   # header.frame_id of the newest odometry

    def forget_receipts(self) -> None:
        """Deactivated: the inputs are awaited afresh (never received, not lost)."""
        self._received.clear()
        self.watch.reset()

    def new_run(self) -> None:
        """Deactivated: the next activation starts a run of its own (TimelineGuard.new_run),
        with no odometry, labels, waiting frame or remembered intent of this one; its frames
        still being planned belong to the old epoch and get no record."""
        self.timeline.new_run()
        self.odometry.reset()
        self.labels.reset()
        self.planners.current.reset()
        self.slot.drop()
        self.forget_receipts()

    def admit(self, source: Source, stamp: float, now: float) -> bool:
        """Whether a stamp belongs to the timeline (resetting it when time went back); a
        straggler of the run before a /clock jump is dropped and counted."""
        if source is not Source.CLOCK and self.timeline.is_straggler(stamp, now):
            self.stats.count('stragglers_dropped')
            return False
        why = self.timeline.observe(source, stamp, now)
        if why is not None:
            self._reset(why)
        return True

    def _reset(self, why: str) -> None:
        """Time went back: forget odometry, labels and the waiting frames."""
        self.odometry.reset()
        self.labels.reset()
        self.planners.current.reset()  # what a method carries across frames (openemma's intent)
        if self.slot.drop():
            self.stats.skipped('time_jump')
        self.stats.count('time_jumps')
        self._on_time_jump(why)

    def on_odometry(self, state: EgoState, now: float) -> bool:
        """An odometry sample: into the buffer, and the workers waiting for it woken. True
        when it is the first the buffer holds (since the start or a time jump): the node
        reports that at once rather than at its next diagnostics period."""
        self._received[Source.ODOMETRY] = now
        self.watch.received('odometry', now)
        if not self.admit(Source.ODOMETRY, state.stamp, now):
            return False
        was_empty = len(self.odometry) == 0
        added = self.odometry.add(state)
        if not added:
            self.stats.count('odometry_rejected')
        self.slot.odometry_added()
        return added and was_empty

    def on_image(self, msg: Any, stamp: float, now: float) -> Frame | None:
        """An image: a frame waiting to be planned; returns the frame it superseded."""
        self._received[Source.IMAGE] = now
        self.watch.received('image', now)
        self.stats.count('frames_received')
        if not self.admit(Source.IMAGE, stamp, now):
            return None
        return self.slot.put(Frame(msg, stamp, now, self.timeline.epoch))

    def skipped(self, frame: Frame, reason: str) -> bool:
        """Count a frame skipped for reason; False (nothing counted) when it belongs to a
        timeline since restarted, whose frames are not accounted for."""
        if not self.timeline.is_current(frame.epoch):
            return False
        self.stats.skipped(reason)
        return True

    def status(self, source: Source, name: str, topic: str, ages: tuple[float, float],
               now: float) -> dict[str, Any]:
        """An input's /diagnostics status (ages: the WARN age and the input timeout, s)."""
        received = self._received.get(source)
        age = None if received is None else now - received
        return input_status(name, topic, age, self.timeline.newest(source), ages)
