"""FrameSlot: the newest frame supersedes, take() waits for odometry or the wait time."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from offemma_msgs_py.ego import EgoState
from offemma_planner.core.history import OdometryBuffer
from offemma_planner.node.frame_slot import Frame, FrameSlot
from offemma_planner.planning.planner_config import PlannerConfig


def frame(stamp: float) -> Frame:
    return Frame(msg=None, stamp=stamp, received=time.monotonic(), epoch=0)


def waiting(wait_s: float, past_stamp: bool = False) -> Callable[[], PlannerConfig]:
    """take()'s configuration: history.wait_s and history.wait_past_stamp."""
    cfg = PlannerConfig(history_wait_s=wait_s, history_wait_past_stamp=past_stamp)
    return lambda: cfg


def test_a_newer_frame_supersedes_and_drop_empties_the_slot() -> None:
    slot = FrameSlot(OdometryBuffer(10.0))
    with slot.cond:
        first = frame(1.0)
        assert slot.put(first) is None
        assert slot.put(frame(2.0)) is first
        assert slot.drop() and not slot.drop()


def test_take_waits_for_the_wait_time_when_odometry_never_covers_the_frame() -> None:
    slot = FrameSlot(OdometryBuffer(10.0))
    with slot.cond:
        slot.put(frame(5.0))
        started = time.monotonic()
        taken = slot.take(waiting(0.2))
    assert taken is not None and taken.stamp == 5.0
    assert time.monotonic() - started >= 0.15
    assert slot.pending is None


def test_take_returns_as_soon_as_odometry_covers_the_stamp_and_none_once_stopped() -> None:
    odometry = OdometryBuffer(10.0)
    slot = FrameSlot(odometry)
    with slot.cond:
        slot.put(frame(1.0))

    def odometry_arrives() -> None:
        time.sleep(0.1)
        with slot.cond:
            odometry.add(EgoState(stamp=1.05, x=0.0, y=0.0, yaw=0.0, speed=1.0, yaw_rate=0.0))
            slot.odometry_added()

    threading.Thread(target=odometry_arrives).start()
    with slot.cond:
        started = time.monotonic()
        taken = slot.take(waiting(5.0))
    assert taken is not None and time.monotonic() - started < 2.0
    with slot.cond:
        slot.stop()
        assert slot.take(waiting(5.0)) is None


class CountingCondition(threading.Condition):
    """A condition that counts its notify_all calls."""

    def __init__(self) -> None:
        super().__init__()
        self.notified = 0

    def notify_all(self) -> None:
        self.notified += 1
        super().notify_all()


def test_odometry_wakes_the_workers_only_while_a_frame_waits_for_it() -> None:
    slot = FrameSlot(OdometryBuffer(10.0))
    slot.cond = CountingCondition()
    with slot.cond:
        slot.odometry_added()
        assert slot.cond.notified == 0
        slot.put(frame(1.0))
        before = slot.cond.notified
        slot.odometry_added()
        assert slot.cond.notified == before + 1


def test_history_says_why_a_frame_has_none() -> None:
    odometry = OdometryBuffer(10.0)
    slot = FrameSlot(odometry)
    cfg = PlannerConfig()
    assert slot.history(3.0, cfg)[0] == 'no_odometry'
    for k in range(5):
        odometry.add(EgoState(stamp=float(k), x=float(k), y=0.0, yaw=0.0, speed=1.0,
                              yaw_rate=0.0))
    assert slot.history(9.0, cfg)[0] == 'odometry_behind'
    history = slot.history(4.0, cfg)
    assert not isinstance(history, tuple) and len(history.times) == cfg.history_steps
