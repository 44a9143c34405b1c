"""Run one node until SIGINT/SIGTERM, shutting down from the main thread (imports rclpy).

rclpy's own signal handlers shut the context down from another thread while the executor
may be taking a message, which now and then ends the process with a traceback and a
non-zero status. Here a signal only sets a flag (or, while the node is still being built,
abandons the build), the executor spins in short slices, and the clean-up runs afterwards
in this thread: exit status 0 however the signal falls.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

NodeT = TypeVar('NodeT', bound=Node)


def spin_until_signalled(args: list[str] | None, node_name: str, make_node: Callable[[], NodeT],
                         close: Callable[[NodeT], None] | None = None,
                         startup_errors: tuple[type[BaseException], ...] = (Exception,)) -> int:
    """Build the node, spin it until a signal, clean up. Returns the exit status: 0 after a
    signal, 1 when building the node raised one of `startup_errors` (logged as fatal)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    starting = [True]

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()
        if starting[0]:
            raise KeyboardInterrupt   # abandon a model load in progress

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node: NodeT | None = None
    executor: SingleThreadedExecutor | None = None
    code = 0
    try:
        try:
            node = make_node()
        except startup_errors as exc:
            rclpy.logging.get_logger(node_name).fatal(
                f'cannot start: {type(exc).__name__}: {exc}')
            code = 1
            return code
        starting[0] = False
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        starting[0] = False
        if node is not None and close is not None:
            close(node)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            with contextlib.suppress(Exception):
                node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
