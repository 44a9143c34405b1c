"""LabelsBuffer: a frame gets the labels of its own stamp, waiting a bounded time, or none."""

from __future__ import annotations

import threading
import time

import pytest

from offemma_planner.node.labels_buffer import LabelsBuffer


def test_a_stamp_gets_its_own_labels_never_a_neighbours() -> None:
    buffer = LabelsBuffer(threading.Condition(), capacity=3)
    with buffer.cond:
        for stamp in (1.0, 1.1, 1.2):
            buffer.put(stamp, f'labels {stamp}')
        assert buffer.get(1.1) == 'labels 1.1'
        assert buffer.get(1.1 + 5e-7) == 'labels 1.1'
        assert buffer.get(1.15) is None
        buffer.put(1.3, 'labels 1.3')          # full: the oldest goes
        assert buffer.get(1.0) is None and len(buffer) == 3
        buffer.reset()
        assert buffer.get(1.3) is None


def test_the_wait_ends_when_the_labels_come_or_at_the_limit() -> None:
    cond = threading.Condition()
    buffer = LabelsBuffer(cond)

    def publish_later() -> None:
        time.sleep(0.05)
        with cond:
            buffer.put(2.0, 'late labels')

    thread = threading.Thread(target=publish_later)
    thread.start()
    with cond:
        started = time.monotonic()
        assert buffer.wait_for(2.0, 5.0) == 'late labels'
        assert time.monotonic() - started < 4.0
        started = time.monotonic()
        assert buffer.wait_for(3.0, 0.1) is None
        assert 0.09 <= time.monotonic() - started < 2.0
        assert buffer.wait_for(3.0, 5.0, stopping=lambda: True) is None
    thread.join()


def test_capacity_must_hold_something() -> None:
    with pytest.raises(ValueError, match='at least one'):
        LabelsBuffer(threading.Condition(), capacity=0)
