"""Run one node until SIGINT/SIGTERM, shutting down from the main thread (imports rclpy).

rclpy's own signal handlers shut the context down from another thread while the executor
may be taking a message, which now and then ends the process with a traceback and a
non-zero status. Here a signal only sets a flag (or, while the node is still being built or
a lifecycle node configures, abandons the build or the model load), the executor spins in
short slices, and the clean-up runs afterwards in this thread: exit status 0 however the
signal falls, a second signal while exiting included.

A `--params-file` that cannot be read, or ROS arguments rcl refuses, end the node with one
line and exit status 2 before rcl starts, instead of rcl's RCLError traceback.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import rclpy
import yaml
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .config import DEFAULT_PARAMS_FILE, config_dir
from .memory import keep_large_buffers

NodeT = TypeVar('NodeT', bound=Node)

EXIT_CANNOT_START = 1
EXIT_USAGE = 2


def _params_files(argv: Sequence[str]) -> list[str]:
    """The paths given to `--params-file` inside the `--ros-args` sections of argv."""
    paths = []
    in_ros_args = False
    tokens = list(argv)
    for i, token in enumerate(tokens):
        if token == '--ros-args':
            in_ros_args = True
        elif token == '--':
            in_ros_args = False
        elif in_ros_args and token == '--params-file' and i + 1 < len(tokens):
            paths.append(tokens[i + 1])
    return paths


def _shipped_params_file() -> str:
    """Where this install's own params file is, for the error message."""
    try:
        return str(config_dir() / DEFAULT_PARAMS_FILE)
    except FileNotFoundError:
        return ('$(ros2 pkg prefix offemma_msgs_py)/share/offemma_msgs_py/config/'
                + DEFAULT_PARAMS_FILE)


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """PyYAML's problem and line, on one line."""
    if isinstance(exc, yaml.MarkedYAMLError) and exc.problem_mark is not None:
        return f'{exc.problem} (line {exc.problem_mark.line + 1})'
    return ' '.join(str(exc).split())


def params_file_problem(argv: Sequence[str]) -> str | None:
    """Why a `--params-file` in argv cannot be used (None when every one can): rcl would
    refuse it with a traceback, and a relative path is easily run from the wrong directory."""
    for name in _params_files(argv):
        path = Path(name)
        try:
            text = path.read_text(encoding='utf-8')
        except OSError as exc:
            where = '' if path.is_absolute() else f' (relative to {os.getcwd()})'
            return (f'--params-file {name}: {exc.strerror or exc}{where}; '
                    f'the params file this install ships is {_shipped_params_file()}')
        except UnicodeDecodeError:
            return f'--params-file {name}: not a text file'
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            return f'--params-file {name}: not valid YAML: {_yaml_problem(exc)}'
        if not isinstance(data, dict):
            return f'--params-file {name}: a params file maps node names to ros__parameters'
    return None


def _rcl_message(exc: BaseException) -> str:
    """rcl's error text without the C source locations it appends (', at file.c:123')."""
    return ' '.join(str(exc).split(', at /')[0].split())


def configuring(node: Node | None) -> bool:
    """Whether `node` is a lifecycle node in its configure transition now, a model load that
    runs in the executor's thread (this one) until it returns. rclpy's state machine is the
    one place that says so; a plain node never is."""
    machine = getattr(node, '_state_machine', None)
    return machine is not None and machine.current_state[1] == 'configuring'


def spin_until_signalled(args: list[str] | None, node_name: str, make_node: Callable[[], NodeT],
                         close: Callable[[NodeT], None] | None = None,
                         startup_errors: tuple[type[BaseException], ...] = (Exception,)) -> int:
    """Build the node, spin it until a signal, clean up. Returns the exit status: 0 after a
    signal, 1 when building the node raised one of `startup_errors` (logged as fatal), 2 for
    a params file or ROS arguments that cannot be used (one line on stderr)."""
    problem = params_file_problem(sys.argv if args is None else args)
    if problem is not None:
        print(f'{node_name}: cannot start: {problem}', file=sys.stderr)
        return EXIT_USAGE
    keep_large_buffers()   # before the first frame-sized allocation
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:   # rclpy's RCLError: arguments rcl refuses
        print(f'{node_name}: cannot start: {_rcl_message(exc)}', file=sys.stderr)
        return EXIT_USAGE
    stop = threading.Event()
    starting = [True]
    spinning: list[Node | None] = [None]   # the node while the executor spins it

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()
        # a model load in progress is abandoned: the node's own build, or a configure that
        # a lifecycle manager asked for (the executor would see the flag only after it)
        if starting[0] or configuring(spinning[0]):
            raise KeyboardInterrupt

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
            code = EXIT_CANNOT_START
            return code
        starting[0] = False
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinning[0] = node
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        starting[0], spinning[0] = False, None   # an abandoned configure stays 'configuring'
        if node is not None and close is not None:
            close(node)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            with contextlib.suppress(Exception):
                node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            # Stopped by a signal, the process is on its way out: a second one (Ctrl-C
            # reaches the node from the terminal and again from ros2 launch) is ignored.
            # Restored to Python's handler, the interpreter would reset it to the default
            # while exiting, and that second SIGINT would kill the process (status -2).
            signal.signal(sig, signal.SIG_IGN if stop.is_set() else handler)
    return code
