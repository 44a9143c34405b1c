"""The frame prefetcher: order, the bound on what it reads ahead, errors, stopping early."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from offemma_planner.replay.prefetch import Prefetcher


def test_items_come_in_order_and_it_ends() -> None:
    assert list(Prefetcher(lambda: iter(range(50)), depth=3)) == list(range(50))


def test_it_reads_at_most_depth_ahead() -> None:
    produced: list[int] = []

    def produce() -> Iterator[int]:
        for i in range(100):
            produced.append(i)
            yield i

    items = Prefetcher(produce, depth=4)
    assert next(items) == 0
    time.sleep(0.3)  # time enough to run ahead, were it unbounded
    # four queued plus the one the producer holds while it waits for room
    assert len(produced) <= 1 + 4 + 1
    assert list(items) == list(range(1, 100))


def test_a_producer_error_is_raised_where_it_happened() -> None:
    def produce() -> Iterator[int]:
        yield 1
        yield 2
        raise OSError('truncated bag')

    items = Prefetcher(produce, depth=8)
    assert [next(items), next(items)] == [1, 2]
    with pytest.raises(OSError, match='truncated bag'):
        next(items)
    with pytest.raises(StopIteration):
        next(items)


def test_close_stops_the_producer_and_runs_its_cleanup() -> None:
    closed = threading.Event()

    def produce() -> Iterator[int]:
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()

    items = Prefetcher(produce, depth=2)
    assert next(items) == 0
    items.close()
    assert closed.wait(5.0)
    with pytest.raises(StopIteration):
        next(items)


def test_depth_must_be_positive() -> None:
    with pytest.raises(ValueError, match='depth'):
        Prefetcher(lambda: iter(()), depth=0)
