"""Reading the bag's frames ahead of the replay loop, on a thread of their own, ROS-free.

Reading a frame can be the replay loop's largest cost after waiting for the graph: a 1920x1200
frame's chunk takes about 5 ms of CPU to decompress with lz4 (the sample bag) but about 135 ms
with bz2, and RELLIS frames are 6.9 MB each to read (bench/bench_bag_read.py). The
decompressors release the GIL, so a reader thread does this while the loop waits for the
graph's answers (and while the replay confirms the graph has its first odometry sample),
and the loop takes frames that are already
in memory. At most `depth` frames
are held, so memory stays bounded on a bag of any length.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

T = TypeVar('T')

_DONE = object()


class Prefetcher(Iterator[T]):
    """Iterates over what `produce()` yields, produced up to `depth` items ahead on a daemon
    thread; an exception in the producer is raised here, at the item it stopped at."""

    def __init__(self, produce: Callable[[], Iterator[T]], depth: int = 8,
                 name: str = 'replay-prefetch') -> None:
        if depth < 1:
            raise ValueError(f'prefetch depth must be >= 1, got {depth}')
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._finished = False
        self._thread = threading.Thread(target=self._run, args=(produce,), name=name,
                                        daemon=True)
        self._thread.start()

    def _put(self, item: Any) -> bool:
        """Queue an item unless stopping; False once close() was called."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, produce: Callable[[], Iterator[T]]) -> None:
        items = None
        try:
            items = produce()
            for item in items:
                if not self._put((item, None)):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, raised there
            self._put((None, exc))
            return
        finally:
            close = getattr(items, 'close', None)
            if close is not None:
                close()  # a generator's finally blocks (the open bag) run here
        self._put(_DONE)

    def __iter__(self) -> Prefetcher[T]:
        return self

    def __next__(self) -> T:
        if self._finished:
            raise StopIteration
        entry = self._queue.get()
        if entry is _DONE:
            self._finished = True
            raise StopIteration
        item, error = entry
        if error is not None:
            self._finished = True
            raise error
        return item  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the producer (it ends at its next item) and drop what it read ahead."""
        self._stop.set()
        self._finished = True
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        self._thread.join(timeout=5.0)
