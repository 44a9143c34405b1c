"""FrameBatcher with plain callables: who shares a call, who gets what back, what a failure does."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import pytest

from offemma_planner.backends.frame_batcher import FrameBatcher


class Model:
    """Answers item -> item * 10, records every call; items < 0 fail; can hold a call open."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, list[int]]] = []
        self.threads: list[str] = []
        self.hold = threading.Event()
        self.hold.set()
        self.entered = threading.Event()
        self.many_fails = False

    def one(self, item: int) -> int:
        self.calls.append(('one', [item]))
        self.threads.append(threading.current_thread().name)
        self.entered.set()
        self.hold.wait(10)
        if item < 0:
            raise ValueError(f'bad item {item}')
        return item * 10

    def many(self, items: list[int]) -> list[int]:
        self.calls.append(('many', list(items)))
        self.entered.set()
        self.hold.wait(10)
        if self.many_fails or any(item < 0 for item in items):
            raise RuntimeError('the batched call failed')
        return [item * 10 for item in items]


def run_at_once(batcher: FrameBatcher[int, int], items: list[int],
                before: Callable[[], None] = lambda: None) -> dict[int, Any]:
    """Submit each item from its own thread, all released together; item -> result or error."""
    outcomes: dict[int, Any] = {}
    barrier = threading.Barrier(len(items))

    def call(item: int) -> None:
        barrier.wait()
        try:
            outcomes[item] = batcher.submit(item)
        except Exception as exc:  # noqa: BLE001 - the caller's own error is the outcome
            outcomes[item] = exc

    threads = [threading.Thread(target=call, args=(item,)) for item in items]
    for thread in threads:
        thread.start()
    before()
    for thread in threads:
        thread.join(20)
    assert not any(thread.is_alive() for thread in threads)
    return outcomes


def test_concurrent_callers_share_one_call_and_each_gets_its_own_result() -> None:
    model = Model()
    batcher = FrameBatcher(model.one, model.many, max_items=3, window_s=10.0)
    outcomes = run_at_once(batcher, [1, 2, 3])
    # the leader stopped waiting when max_items were in, long before the 10 s window
    assert outcomes == {1: 10, 2: 20, 3: 30}
    assert len(model.calls) == 1 and model.calls[0][0] == 'many'
    assert sorted(model.calls[0][1]) == [1, 2, 3]
    assert batcher.calls == 1 and batcher.batched_items == 3 and batcher.fallbacks == 0


def test_callers_arriving_during_a_call_are_batched_into_the_next() -> None:
    model = Model()
    batcher = FrameBatcher(model.one, model.many, max_items=4, window_s=0.0)
    model.hold.clear()
    first = threading.Thread(target=lambda: batcher.submit(7))
    first.start()
    assert model.entered.wait(10)  # 7 runs alone, the model is now busy

    def release_when_queued() -> None:
        for _ in range(2000):
            with batcher._cond:
                if len(batcher._pending) == 3:
                    break
            threading.Event().wait(0.005)
        model.hold.set()

    outcomes = run_at_once(batcher, [4, 5, 6], before=release_when_queued)
    first.join(10)
    assert outcomes == {4: 40, 5: 50, 6: 60}
    assert model.calls[0] == ('one', [7])
    assert len(model.calls) == 2 and model.calls[1][0] == 'many'
    assert sorted(model.calls[1][1]) == [4, 5, 6]


def test_a_failing_item_fails_only_its_own_caller() -> None:
    model = Model()
    batcher = FrameBatcher(model.one, model.many, max_items=3, window_s=10.0)
    outcomes = run_at_once(batcher, [1, -2, 3])
    assert outcomes[1] == 10 and outcomes[3] == 30
    assert isinstance(outcomes[-2], ValueError) and 'bad item -2' in str(outcomes[-2])
    # one batched call failed, then each item ran alone
    assert model.calls[0][0] == 'many'
    assert sorted(items[0] for kind, items in model.calls[1:]) == [-2, 1, 3]
    assert all(kind == 'one' for kind, _ in model.calls[1:])
    assert batcher.fallbacks == 1 and batcher.batched_items == 0


def test_a_wrong_number_of_results_falls_back_to_one_call_each() -> None:
    model = Model()
    batcher = FrameBatcher(model.one, lambda items: model.many(items)[:1], max_items=2,
                           window_s=10.0)
    assert run_at_once(batcher, [1, 2]) == {1: 10, 2: 20}
    assert [kind for kind, _ in model.calls] == ['many', 'one', 'one']


def test_items_of_different_keys_never_share_a_call() -> None:
    model = Model()
    batcher = FrameBatcher(model.one, model.many, max_items=4, window_s=0.3,
                           key=lambda item: item % 2)
    outcomes = run_at_once(batcher, [1, 2, 3, 4])
    assert outcomes == {1: 10, 2: 20, 3: 30, 4: 40}
    assert len(model.calls) == 2
    assert sorted(sorted(items) for _, items in model.calls) == [[1, 3], [2, 4]]


def test_off_and_alone_are_the_unbatched_call() -> None:
    model = Model()
    off = FrameBatcher(model.one, model.many, max_items=1, window_s=10.0)
    assert off.submit(5) == 50
    assert model.threads == [threading.current_thread().name]  # in the caller's own thread
    alone = FrameBatcher(model.one, model.many, max_items=4, window_s=0.0)
    assert alone.submit(6) == 60
    with pytest.raises(ValueError, match='bad item -1'):
        alone.submit(-1)
    assert model.calls == [('one', [5]), ('one', [6]), ('one', [-1])]


def test_bad_settings() -> None:
    with pytest.raises(ValueError, match='max_items'):
        FrameBatcher(int, list, max_items=0)
    with pytest.raises(ValueError, match='window_s'):
        FrameBatcher(int, list, max_items=2, window_s=-1.0)
