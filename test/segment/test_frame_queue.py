"""segment_node's frame queue: the newest frames, oldest first, the rest counted as dropped."""

from __future__ import annotations

import threading

import pytest

from offemma_segment.frame_queue import FrameQueue


def test_capacity_one_keeps_the_newest_frame() -> None:
    queue = FrameQueue(1)
    for frame in range(4):
        queue.put(frame)
    assert (len(queue), queue.dropped) == (1, 3)
    assert queue.get() == 3


def test_a_larger_queue_gives_its_frames_oldest_first() -> None:
    queue = FrameQueue(3)
    for frame in range(5):
        queue.put(frame)
    assert queue.dropped == 2
    assert [queue.get() for _ in range(3)] == [2, 3, 4]
    assert len(queue) == 0


def test_get_waits_for_a_frame_and_close_wakes_it() -> None:
    queue = FrameQueue(2)
    got: list[object] = []
    taken = threading.Event()

    def read() -> None:
        got.append(queue.get())
        taken.set()
        got.append(queue.get())   # waits: nothing is queued until close

    reader = threading.Thread(target=read)
    reader.start()
    queue.put('a')
    assert taken.wait(5.0)
    queue.close()
    reader.join(5.0)
    assert not reader.is_alive()
    assert got == ['a', None]


def test_a_queue_holds_at_least_one_frame() -> None:
    with pytest.raises(ValueError, match='at least 1'):
        FrameQueue(0)
