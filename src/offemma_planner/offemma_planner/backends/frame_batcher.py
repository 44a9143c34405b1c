"""Concurrent calls gathered into one batched call (the transformers backend's frames in flight).

With max_in_flight K > 1 the planner's K workers each ask the backend for their own frame at
the same time. An in-process model runs one generate call at a time, and one call for F
frames' chains costs much less than F calls (bench/bench_gpu_latency.py --frames). A
FrameBatcher sits in front of such a model: the first caller to find the model free becomes
the leader, waits up to `window_s` for more callers (less when `max_items` are already
waiting), and runs every waiting item of the same compatibility key, itself first, in one
`run_many` call; callers that arrive while a call runs wait for the next one. Every caller
gets exactly its own result back, or its own error:

- a batch of one is `run_one(item)`, the unbatched call itself;
- when `run_many` fails, each item of the batch is run alone with `run_one`, so that a bad
  item fails its own caller only and the others still get their answers;
- `max_items` 1 turns batching off: submit is `run_one` in the caller's thread, nothing else.

No ROS, no torch: the model calls are the two callables.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

Item = TypeVar('Item')
Result = TypeVar('Result')


@dataclass(eq=False)
class _Slot(Generic[Item, Result]):
    """One caller's item and, once served, its result or error."""

    item: Item
    key: Hashable
    done: bool = False
    result: Result | None = None
    error: BaseException | None = None


class FrameBatcher(Generic[Item, Result]):
    """Runs concurrent submit() calls as few batched calls (see the module docstring).

    run_one(item) answers one item; run_many(items) answers several in one call, one result
    per item in order. key(item) says which items may share a call (e.g. the same sampling
    settings); items of different keys never do. Thread-safe; one call runs at a time.
    """

    def __init__(
        self,
        run_one: Callable[[Item], Result],
        run_many: Callable[[list[Item]], Sequence[Result]],
        *,
        max_items: int,
        window_s: float = 0.0,
        key: Callable[[Item], Hashable] = lambda item: None,
    ) -> None:
        if max_items < 1:
            raise ValueError(f'max_items must be >= 1, got {max_items}')
        if window_s < 0:
            raise ValueError(f'window_s must be >= 0, got {window_s}')
        self.max_items = int(max_items)
        self.window_s = float(window_s)
        self._run_one = run_one
        self._run_many = run_many
        self._key = key
        self._cond = threading.Condition()
        self._pending: list[_Slot[Item, Result]] = []
        self._leading = False
        self.calls = 0  # run_many and run_one calls made (batched calls count once)
        self.batched_items = 0  # items answered by a run_many call that succeeded
        self.fallbacks = 0  # run_many calls that failed, their items then run one by one

    def submit(self, item: Item) -> Result:
        """item's own result, from a call it may share with concurrent callers' items."""
        if self.max_items == 1:
            return self._run_one(item)
        slot: _Slot[Item, Result] = _Slot(item, self._key(item))
        batch: list[_Slot[Item, Result]] = []
        with self._cond:
            self._pending.append(slot)
            self._cond.notify_all()  # a leader gathering its batch counts this one
            while self._leading and not slot.done:
                self._cond.wait()
            if not slot.done:  # the model is free: this caller leads the next call
                self._leading = True
                batch = self._gather(slot)
        if batch:
            try:
                self._serve(batch)
            finally:
                with self._cond:
                    for other in batch:  # all served, unless an interrupt cut the call short
                        if not other.done:
                            other.error = RuntimeError('the batched call was interrupted')
                            other.done = True
                    self._leading = False
                    self._cond.notify_all()
        if slot.error is not None:
            raise slot.error
        return slot.result  # type: ignore[return-value]

    def _gather(self, leader: _Slot[Item, Result]) -> list[_Slot[Item, Result]]:
        """The leader's batch (called holding the condition): it, then the waiting items of its
        key in arrival order, after waiting up to window_s for up to max_items of them."""
        deadline = time.monotonic() + self.window_s
        while True:
            others = [s for s in self._pending if s is not leader and s.key == leader.key]
            batch = [leader, *others[: self.max_items - 1]]
            left = deadline - time.monotonic()
            if len(batch) >= self.max_items or left <= 0:
                break
            self._cond.wait(left)
        chosen = set(map(id, batch))
        self._pending = [s for s in self._pending if id(s) not in chosen]
        return batch

    def _serve(self, batch: list[_Slot[Item, Result]]) -> None:
        """Fill each slot's result or error (called without the condition held)."""
        if len(batch) > 1:
            self.calls += 1
            try:
                results = list(self._run_many([slot.item for slot in batch]))
                if len(results) != len(batch):
                    raise RuntimeError(f'run_many returned {len(results)} results for '
                                       f'{len(batch)} items')
            except Exception:  # noqa: BLE001 - each item alone: a failure lands on its caller
                self.fallbacks += 1
            else:
                self.batched_items += len(batch)
                for slot, result in zip(batch, results, strict=True):
                    self._finish(slot, result, None)
                return
        for slot in batch:
            self.calls += 1
            try:
                result = self._run_one(slot.item)
            except Exception as exc:  # noqa: BLE001 - raised in its own caller's thread
                self._finish(slot, None, exc)
            else:
                self._finish(slot, result, None)

    def _finish(self, slot: _Slot[Item, Result], result: Result | None,
                error: BaseException | None) -> None:
        """Hand a slot its answer and wake its caller."""
        with self._cond:
            slot.result, slot.error, slot.done = result, error, True
            self._cond.notify_all()


__all__ = ['FrameBatcher']
