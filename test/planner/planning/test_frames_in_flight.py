"""Frames in flight and server lists without ROS: a FrameSlot of capacity K queues K frames
oldest first for K workers, each frame's history is the same whatever later odometry the
buffer holds, and openai.base_url takes a list."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from offemma_msgs_py.ego import EgoState
from offemma_planner.backends import make_backend
from offemma_planner.backends.server_pool import pool_of
from offemma_planner.core.history import OdometryBuffer
from offemma_planner.node.frame_slot import Frame, FrameSlot
from offemma_planner.planning.planner_config import PlannerConfig, declared_value


def frame(stamp: float) -> Frame:
    return Frame(msg=None, stamp=stamp, received=time.monotonic(), epoch=0)


def waiting(wait_s: float, past_stamp: bool = False) -> Callable[[], PlannerConfig]:
    """take()'s configuration: history.wait_s and history.wait_past_stamp."""
    cfg = PlannerConfig(history_wait_s=wait_s, history_wait_past_stamp=past_stamp)
    return lambda: cfg


def state(stamp: float) -> EgoState:
    # speed and yaw rate change with time, so a history read from other samples differs
    return EgoState(stamp=stamp, x=stamp, y=0.0, yaw=0.01 * stamp * stamp, speed=1.0 + stamp,
                    yaw_rate=0.02 * stamp)


def test_capacity_one_is_the_newest_frame_only() -> None:
    slot = FrameSlot(OdometryBuffer(10.0))
    with slot.cond:
        first = frame(1.0)
        assert slot.put(first) is None
        assert slot.put(frame(2.0)) is first
        assert slot.pending is not None and slot.pending.stamp == 2.0


def test_k_frames_wait_oldest_first_and_only_the_k_plus_first_supersedes() -> None:
    slot = FrameSlot(OdometryBuffer(10.0), capacity=3)
    with slot.cond:
        frames = [frame(float(i)) for i in range(4)]
        assert [slot.put(f) for f in frames[:3]] == [None, None, None]
        assert slot.put(frames[3]) is frames[0]
        assert [slot.take(waiting(0.0)) for _ in range(3)] == frames[1:]
        assert slot.pending is None


def test_k_workers_take_k_frames_at_once_once_odometry_covers_them() -> None:
    odometry = OdometryBuffer(30.0)
    slot = FrameSlot(odometry, capacity=4)
    taken: list[float] = []

    def worker() -> None:
        with slot.cond:
            got = slot.take(waiting(10.0))
        if got is not None:
            with slot.cond:
                taken.append(got.stamp)

    workers = [threading.Thread(target=worker) for _ in range(4)]
    for thread in workers:
        thread.start()
    with slot.cond:
        for i in range(4):
            slot.put(frame(1.0 + i))
    time.sleep(0.2)
    assert not taken  # no odometry yet: every worker waits
    with slot.cond:
        odometry.extend(state(0.1 * i) for i in range(60))
        slot.cond.notify_all()
    for thread in workers:
        thread.join(5.0)
    assert sorted(taken) == [1.0, 2.0, 3.0, 4.0]
    with slot.cond:
        slot.stop()


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError, match='capacity'):
        FrameSlot(OdometryBuffer(10.0), capacity=0)


@pytest.mark.parametrize('stamp', [2.0, 2.03, 2.5])
def test_history_at_a_stamp_ignores_later_odometry(stamp: float) -> None:
    """What the replay does with frames in flight: odometry seconds past a frame's stamp is
    already in the buffer when the frame is planned; its history must not change."""
    early, late = OdometryBuffer(30.0), OdometryBuffer(30.0)
    early.extend(state(0.05 * i) for i in range(int(stamp / 0.05) + 2))  # just past the stamp
    late.extend(state(0.05 * i) for i in range(300))                      # 15 s of it
    assert late.history(stamp, 0.5, 5) == early.history(stamp, 0.5, 5)


def test_base_url_takes_a_list() -> None:
    """A params file's `openai.base_url: [url, url]` (or a --set of a YAML list) is one
    parameter string that the openai backend reads as a server pool."""
    urls = ['http://127.0.0.1:8000/v1', 'http://127.0.0.1:8001/v1']
    config = PlannerConfig.from_params({'openai.base_url': urls})
    assert config.openai_base_url == 'http://127.0.0.1:8000/v1, http://127.0.0.1:8001/v1'
    assert declared_value('', urls) == config.openai_base_url
    assert declared_value('', ['a', 3]) == ['a', 3]  # not strings: left for the type check
    with pytest.raises(ValueError, match='must be a string'):
        PlannerConfig.from_params({'openai.base_url': ['a', 3]})
    backend = make_backend(PlannerConfig.from_params({'backend': 'openai', 'model': 'm',
                                                      'openai.base_url': urls}))
    pool = pool_of(backend)
    assert pool is not None and pool.urls == tuple(f'{url}/chat/completions' for url in urls)


def test_with_frames_in_flight_or_asked_a_frame_waits_for_odometry_past_its_stamp() -> None:
    """Odometry up to 0.05 s before the stamp covers it (tolerance) for the vehicle's slot;
    with frames in flight or history.wait_past_stamp (a lockstep replay, whose odometry runs
    ahead of its frames) the slot waits (up to wait_s) for the sample after the stamp."""
    for capacity, past_stamp, waits in ((1, False, False), (1, True, True), (4, False, True)):
        odometry = OdometryBuffer(30.0)
        odometry.extend(state(0.1 * i) for i in range(20))  # up to 1.9 s
        slot = FrameSlot(odometry, capacity=capacity)
        with slot.cond:
            slot.put(frame(1.95))
            started = time.monotonic()
            assert slot.take(waiting(0.3, past_stamp)) is not None
        assert (time.monotonic() - started >= 0.25) is waits, (capacity, past_stamp)


def test_wait_past_stamp_takes_a_boolean_only() -> None:
    assert PlannerConfig.from_params({'history.wait_past_stamp': True}).history_wait_past_stamp
    with pytest.raises(ValueError, match=r'history\.wait_past_stamp must be true or false'):
        PlannerConfig.from_params({'history.wait_past_stamp': 'maybe'}, strict=True)
