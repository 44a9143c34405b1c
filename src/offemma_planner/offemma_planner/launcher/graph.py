"""offemma-graph: start the OFF-EMMA nodes as separate processes where `ros2 launch` is absent.

    offemma-graph [--params FILE] [--namespace NS] [--backend NAME]
                  [--set NODE:NAME=VALUE ...] [--remap FROM:=TO ...] [--use-sim-time]
                  [--no-segment] [--parent-pid PID] [--log-level LEVEL]

Each node runs as `<python> -m <module> --ros-args --params-file F -r __ns:=/NS -r FROM:=TO
-p NAME:=VALUE`, the same arguments `ros2 run` and the launch file give it. The launcher
forwards every line a node prints with a `[node]` prefix, prints
"offemma-graph: all nodes started" once every node is in the ROS graph and subscribes to
its image input (after loading its model), and stops
the nodes on SIGINT/SIGTERM (SIGINT, wait, SIGTERM, then SIGKILL) or as soon as one of
them dies. Exit status: 0 after a requested stop that every node survived cleanly, 2 for a
usage error, EXIT_CODES[node] (+1 when it was killed by a signal) when a node died on its
own, 1 when a node did not stop cleanly after a requested stop.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, TextIO

import yaml

from offemma_msgs_py.config import DEFAULT_PARAMS_FILE, config_path
from offemma_planner.core.errors import UsageError
from offemma_planner.launcher.child_processes import READY_LINE, stop_ladder
from offemma_planner.launcher.node_arguments import (
    NODES,
    build_node_params,
    check_namespace,
    node_command,
    parse_remap,
    parse_set,
)
from offemma_planner.launcher.readiness import wait_until_ready
from offemma_planner.launcher.transport import (
    check_dds_profile,
    child_environment,
    transport_environment,
)

# The names the replay, the launch file and the tests import from here.
__all__ = ['NODES', 'READY_LINE', 'UsageError', 'build_node_params', 'check_namespace',
           'child_environment', 'main', 'node_command', 'parse_remap', 'parse_set',
           'transport_environment']

# Exit status when a node dies on its own: EXIT_CODES[name] when it exited (its own status is
# printed), EXIT_CODES[name] + 1 when a signal killed it.
EXIT_CODES = {'segment_node': 10, 'planner_node': 20}
EXIT_USAGE = 2
EXIT_UNCLEAN_STOP = 1

# How long a node gets to exit after SIGINT, and after SIGTERM, before the next step.
STOP_GRACE_S = float(os.environ.get('OFFEMMA_GRAPH_STOP_GRACE_S', '10'))
#: How long a log line waits for another thread's write before it is dropped (s).
SAY_WAIT_S = 2.0


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the launcher dies, even by SIGKILL (Linux)."""
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def die_with(parent_pid: int) -> bool:
    """Get SIGTERM (an orderly stop) when the parent dies, even by SIGKILL (Linux); False
    when the parent is gone already (it died before this could be set).

    Set here, in the graph's own process, not in a preexec_fn of the parent, which is
    unsafe once the parent runs threads. The signal follows the parent thread that started
    this process."""
    _die_with_parent()
    return os.getppid() == parent_pid


class StopRequest:
    """Set by the signal handler, read and waited on by the main thread.

    Not a threading.Event: Event.set takes the lock that Event.wait holds around its wait,
    and a handler runs in the main thread, so a SIGTERM arriving at that moment deadlocked
    the graph, which then never stopped its nodes (about one replay killed in three)."""

    def __init__(self) -> None:
        self._requested = False

    def set(self) -> None:
        self._requested = True

    def is_set(self) -> bool:
        return self._requested

    def wait(self, timeout_s: float) -> None:
        """Sleep up to timeout_s unless a stop is already requested (a signal ends it early
        only by setting the flag: the caller polls)."""
        if not self._requested:
            time.sleep(timeout_s)


class Graph:
    """The running child processes, their log forwarding and their orderly stop."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.lock = threading.Lock()
        self.children: dict[str, subprocess.Popen[bytes]] = {}
        self.readers: list[threading.Thread] = []
        self.stop_requested = StopRequest()

    def say(self, line: str) -> None:
        # a log line is dropped rather than wait long for another thread's write (whoever
        # reads our output may be stuck or gone): stopping the nodes matters more
        if not self.lock.acquire(timeout=SAY_WAIT_S):
            return
        try:
            self.out.write(line + '\n')
            self.out.flush()
        except (BrokenPipeError, ValueError):
            pass
        finally:
            self.lock.release()

    def start(self, name: str, argv: list[str], env: dict[str, str]) -> None:
        self.say(f'offemma-graph: starting {name}: {" ".join(argv)}')
        # Own session: a terminal's Ctrl-C reaches the launcher only, which forwards it once.
        # All children are started before any reader thread exists (preexec_fn and threads).
        process = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env=env, start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith('linux') else None)  # noqa: PLW1509
        self.children[name] = process
        self.say(f'offemma-graph: started {name} (pid {process.pid})')

    def forward_logs(self) -> None:
        """One thread per child copying its output lines, prefixed with its name."""
        for name, process in self.children.items():
            reader = threading.Thread(target=self._forward, args=(name, process), daemon=True,
                                      name=f'log-{name}')
            reader.start()
            self.readers.append(reader)

    def _forward(self, name: str, process: subprocess.Popen[bytes]) -> None:
        assert process.stdout is not None
        for raw in iter(process.stdout.readline, b''):
            self.say(f'[{name}] {raw.decode("utf-8", "replace").rstrip()}')

    def running(self) -> bool:
        """No stop requested and every child alive."""
        return not self.stop_requested.is_set() and self.first_dead() is None

    def first_dead(self) -> tuple[str, int] | None:
        for name, process in self.children.items():
            code = process.poll()
            if code is not None:
                return name, code
        return None

    def stop(self) -> dict[str, int]:
        """SIGINT every live child, then SIGTERM, then SIGKILL; their exit statuses."""
        last = stop_ladder(list(self.children.values()), (STOP_GRACE_S, STOP_GRACE_S))
        if last is not None and last[0] != signal.SIGINT and all(
                p.poll() is not None for p in last[1]):
            names = [n for n, p in self.children.items() if p in last[1]]
            self.say(f'offemma-graph: had to send {last[0].name} to {", ".join(names)}')
        for reader in self.readers:
            reader.join(timeout=2.0)
        return {name: p.returncode for name, p in self.children.items()}


def _describe(code: int) -> str:
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exited with status {code}'


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='offemma-graph',
        description='Start the OFF-EMMA nodes (segment_node, planner_node) as processes.')
    parser.add_argument('--params', type=Path, default=None,
                        help=f'ROS 2 params file (default: config/{DEFAULT_PARAMS_FILE})')
    parser.add_argument('--namespace', default='', help='namespace of both nodes')
    parser.add_argument('--backend', default=None,
                        help='shorthand for --set planner_node:backend=NAME')
    parser.add_argument('--set', dest='sets', action='append', default=[],
                        metavar='NODE:NAME=VALUE', help='override one parameter (repeatable)')
    parser.add_argument('--remap', dest='remaps', action='append', default=[],
                        metavar='FROM:=TO', help='topic remapping for every node (repeatable)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='nodes follow /clock (use_sim_time:=true)')
    parser.add_argument('--no-segment', action='store_true',
                        help='start only planner_node (visual_prompt raw or none)')
    parser.add_argument('--parent-pid', type=int, default=None, metavar='PID',
                        help='stop the nodes and exit when process PID, the one that started '
                             'this graph, dies, even by SIGKILL (Linux; offemma-replay '
                             'passes its own)')
    parser.add_argument('--no-autostart', action='store_true',
                        help='leave both nodes unconfigured for a lifecycle manager '
                             '(--set NODE:autostart=false for segment_node, where it runs, '
                             'and planner_node); the graph counts as started once they are '
                             'in the ROS graph')
    parser.add_argument('--dds-profile', default='auto', metavar='auto|shm|udp|none|FILE',
                        help='Fast DDS profile of the nodes unless FASTRTPS_DEFAULT_PROFILES_'
                             'FILE is set: auto (default) shared memory for LOCALHOST '
                             'discovery, UDP for SUBNET or unset (Jazzy\'s default, which '
                             'this leaves as it is)')
    parser.add_argument('--log-level', default=None,
                        choices=('debug', 'info', 'warn', 'error', 'fatal',
                                 'DEBUG', 'INFO', 'WARN', 'ERROR', 'FATAL'))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    out = sys.stdout
    try:
        try:
            params_file = config_path(args.params or DEFAULT_PARAMS_FILE)
        except FileNotFoundError as exc:
            raise UsageError(f'params file: {exc}') from None
        check_namespace(args.namespace)
        check_dds_profile(args.dds_profile)
        sets = [parse_set(text) for text in args.sets]
        if args.no_autostart:   # both lifecycle nodes, segment_node where it runs
            sets.extend((name, 'autostart', 'false') for name in ('segment_node', 'planner_node')
                        if not (args.no_segment and name == 'segment_node'))
        remaps = [parse_remap(text) for text in args.remaps]
        specs = [s for s in NODES if not (args.no_segment and s.name == 'segment_node')]
        if args.no_segment and any(node == 'segment_node' for node, _, _ in sets):
            print('offemma-graph: --no-segment: ignoring --set segment_node:...', file=out)
        node_params = {
            spec.name: build_node_params(spec.name, params_file, args.namespace, sets=sets,
                                         use_sim_time=args.use_sim_time, backend=args.backend)
            for spec in specs}
    except (UsageError, ValueError, FileNotFoundError) as exc:
        print(f'offemma-graph: error: {exc}', file=sys.stderr)
        return EXIT_USAGE

    if args.parent_pid is not None and not die_with(args.parent_pid):
        print(f'offemma-graph: process {args.parent_pid} that started this graph is gone; '
              'not starting', file=sys.stderr)
        return 0
    graph = Graph(out)

    received: list[int] = []

    def request_stop(signum: int, _frame: Any) -> None:
        # Only set the flag here: the main thread may hold graph.lock (say) right now.
        received.append(signum)
        graph.stop_requested.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    env = child_environment(args.dds_profile)
    unconfigured = [name for name, params in node_params.items()
                    if params.get('autostart') is False]
    with tempfile.TemporaryDirectory(prefix='offemma-graph-') as tmp:
        try:
            for spec in specs:
                if graph.stop_requested.is_set():
                    break
                path = Path(tmp) / f'{spec.name}.params.yaml'
                # One section per file, '/**', as launch_ros writes dict parameters.
                path.write_text(yaml.safe_dump(
                    {'/**': {'ros__parameters': node_params[spec.name]}}, sort_keys=True))
                graph.start(spec.name, node_command(spec, path, args.namespace, remaps,
                                                    args.log_level), env)
            graph.forward_logs()
            if wait_until_ready([s.name for s in specs], args.namespace, running=graph.running,
                                pause=graph.stop_requested.wait, say=graph.say,
                                environment=env, unconfigured=unconfigured):
                graph.say(READY_LINE)
                for name in unconfigured:
                    graph.say(f'offemma-graph: {name} is unconfigured (autostart false): '
                              f'ros2 lifecycle set {name} configure, then activate')
            while graph.running():
                graph.stop_requested.wait(0.2)
                if args.parent_pid is not None and os.getppid() != args.parent_pid:
                    # the starter is gone and no SIGTERM came (PR_SET_PDEATHSIG follows the
                    # starter's thread, not its process): stop all the same
                    received.append(signal.SIGTERM)
                    graph.stop_requested.set()
        except Exception as exc:  # noqa: BLE001 - never leave children behind
            graph.say(f'offemma-graph: error: {type(exc).__name__}: {exc}')
            graph.stop_requested.set()
        finally:
            dead = None if graph.stop_requested.is_set() else graph.first_dead()
            if received:
                graph.say(f'offemma-graph: {signal.Signals(received[0]).name}: '
                          'stopping the nodes')
            codes = graph.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if dead is not None:
        name, code = dead
        graph.say(f'offemma-graph: {name} {_describe(code)}; stopped the other nodes')
        return EXIT_CODES[name] + (1 if code < 0 else 0)
    clean = {0, -signal.SIGINT, 128 + signal.SIGINT}
    unclean = {n: c for n, c in codes.items() if c not in clean}
    for name, code in unclean.items():
        graph.say(f'offemma-graph: {name} did not stop cleanly: {_describe(code)}')
    graph.say('offemma-graph: stopped')
    return EXIT_UNCLEAN_STOP if unclean else 0


if __name__ == '__main__':
    sys.exit(main())
