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
import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import rclpy
import yaml
from rclpy.signals import SignalHandlerOptions

from offemma_msgs_py.config import DEFAULT_PARAMS_FILE, config_dir, config_path, load_node_params
from offemma_planner.core.errors import UsageError
from offemma_planner.launcher.child_processes import READY_LINE, stop_ladder
from offemma_planner.node.params import planner_node_parameters
from offemma_planner.planning.planner_config import (
    ROS_OWN_PARAMETERS,
    PlannerConfig,
    declared_value,
)
from offemma_segment import segment_params

__all__ = ['READY_LINE', 'UsageError', 'build_node_params', 'main', 'parse_set']

# Exit status when a node dies on its own: EXIT_CODES[name] when it exited (its own status is
# printed), EXIT_CODES[name] + 1 when a signal killed it.
EXIT_CODES = {'segment_node': 10, 'planner_node': 20}
EXIT_USAGE = 2
EXIT_UNCLEAN_STOP = 1

# How long a node gets to exit after SIGINT, and after SIGTERM, before the next step.
STOP_GRACE_S = float(os.environ.get('OFFEMMA_GRAPH_STOP_GRACE_S', '10'))
#: How long a log line waits for another thread's write before it is dropped (s).
SAY_WAIT_S = 2.0

# Fast DDS profile the children get unless FASTRTPS_DEFAULT_PROFILES_FILE is already set:
# shared memory with segments that hold whole raw camera frames (see the README, Transport).
FASTDDS_PROFILE = 'fastdds_shm.xml'           # every peer on this host
FASTDDS_NETWORK_PROFILE = 'fastdds_udp.xml'   # peers on other hosts too


@dataclass(frozen=True)
class NodeSpec:
    name: str          # ROS node name, also the key of its section in the params file
    module: str        # python -m module
    script: str        # console script name


NODES = (
    NodeSpec('segment_node', 'offemma_segment.segment_node', 'segment_node'),
    NodeSpec('planner_node', 'offemma_planner.node.planner_node', 'planner_node'),
)
NODE_NAMES = tuple(spec.name for spec in NODES)
#: The declared type of each planner_node parameter.
PLANNER_PARAMETER_TYPES = {spec.name: type(spec.default) for spec in planner_node_parameters()}


def parse_set(text: str) -> tuple[str, str, str]:
    """NODE:NAME=VALUE -> (node, name, value); raises UsageError saying what is wrong."""
    node, sep, rest = text.partition(':')
    if not sep or not node:
        raise UsageError(f'--set {text!r}: expected NODE:NAME=VALUE (NODE one of '
                         f'{", ".join(NODE_NAMES)})')
    if node not in NODE_NAMES:
        raise UsageError(f'--set {text!r}: unknown node {node!r} (one of {", ".join(NODE_NAMES)})')
    name, eq, value = rest.partition('=')
    name = name.strip()
    if not eq or not name:
        raise UsageError(f'--set {text!r}: expected NODE:NAME=VALUE')
    if any(c.isspace() for c in name) or name.startswith('.') or name.endswith('.'):
        raise UsageError(f'--set {text!r}: {name!r} is not a parameter name')
    try:
        yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise UsageError(f'--set {text!r}: value is not a YAML scalar: {exc}') from exc
    return node, name, value


_NAME_TOKEN = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def check_namespace(namespace: str) -> str:
    """A ROS namespace ('car1', '/fleet/car1'); raises UsageError for one rcl would refuse."""
    tokens = namespace.strip('/').split('/') if namespace.strip('/') else []
    bad = [t for t in tokens if not _NAME_TOKEN.match(t)]
    if bad:
        raise UsageError(f'--namespace {namespace!r}: {bad[0]!r} is not a valid name (letters, '
                         'digits and _, not starting with a digit)')
    return namespace


def parse_remap(text: str) -> str:
    """FROM:=TO, checked; the remapping rule is passed to every node unchanged."""
    source, sep, target = text.partition(':=')
    if not sep or not source.strip() or not target.strip():
        raise UsageError(f'--remap {text!r}: expected FROM:=TO')
    return text


def _is_planner_parameter(name: str) -> bool:
    """Whether planner_node takes a parameter of this name (its own, rclpy's or a QoS one)."""
    return (name in PLANNER_PARAMETER_TYPES or name in ROS_OWN_PARAMETERS
            or name.startswith('qos_overrides.'))


def _coerce(node: str, name: str, value: Any) -> Any:
    """Give a value the type its parameter is declared with (1 -> 1.0 for a float).

    ROS 2 refuses an integer for a double parameter at start-up; this turns the common slip
    into the intended value and any real mismatch into a clear UsageError.
    """
    if node == 'planner_node':
        wanted = PLANNER_PARAMETER_TYPES.get(name)
    else:
        declared = segment_params.PARAMETERS.get(name)
        wanted = type(declared.default) if declared is not None else None
    if wanted is None:
        return value
    value = declared_value(wanted(), value)
    if wanted is float and isinstance(value, str):
        # YAML 1.1 reads 1e-3 (no dot) as a string
        with contextlib.suppress(ValueError):
            return float(value)
    if wanted is str and not isinstance(value, str):
        return str(value) if value is not None else ''
    if not isinstance(value, wanted) or (wanted is int and isinstance(value, bool)):
        kind = segment_params.KIND_NAMES.get(wanted, f'a {wanted.__name__}')
        raise UsageError(f'{node}: parameter {name!r} takes {kind}, got {value!r}')
    return value


def build_node_params(node: str, params_file: Path, namespace: str, *,
                      sets: Sequence[tuple[str, str, str]] = (), use_sim_time: bool = False,
                      backend: str | None = None) -> dict[str, Any]:
    """The parameters one node starts with: its params-file section, then --set/--backend.

    Resolved here, with the namespace, because a params-file section named `planner_node`
    does not apply to `/ns/planner_node` in ROS 2; the launch file does the same.
    """
    params = dict(load_node_params(node, params_file, namespace))
    unknown = sorted(name for name in params if not _is_parameter_of(node, name))
    if unknown:
        raise UsageError(f'{params_file}: {node} has no parameter(s) {", ".join(unknown)}')
    overrides: list[tuple[str, str, str]] = []
    if backend:
        overrides.append(('planner_node', 'backend', backend))
    overrides.extend(sets)
    for target, name, text in overrides:
        if target != node:
            continue
        if not _is_parameter_of(node, name):
            raise UsageError(f'--set {target}:{name}=...: {node} has no parameter {name!r}')
        params[name] = yaml.safe_load(text) if text.strip() else ''
    if use_sim_time:
        params['use_sim_time'] = True
    resolved = {name: _coerce(node, name, value) for name, value in params.items()}
    _check_values(node, resolved)
    return resolved


def _is_parameter_of(node: str, name: str) -> bool:
    if node == 'planner_node':
        return _is_planner_parameter(name)
    return not segment_params.unknown_parameters({name: None})


def _check_values(node: str, params: Mapping[str, Any]) -> None:
    """Each value against its declared range and choices (and the planner's across-field
    rules), so that a value the node would refuse fails here, before anything starts."""
    if node == 'planner_node':
        try:
            PlannerConfig.from_params(params)
        except ValueError as exc:
            raise UsageError(f'planner_node: {exc}') from None
        return
    for name, value in params.items():
        problem = segment_params.value_problem(name, value) \
            if name in segment_params.PARAMETERS else None
        if problem:
            raise UsageError(f'segment_node: parameter {problem}')


def node_command(spec: NodeSpec, params_path: Path, namespace: str, remaps: Sequence[str],
                 log_level: str | None) -> list[str]:
    """The argv of one node: its console script next to the interpreter, else -m."""
    script = Path(sys.executable).with_name(spec.script)
    head = [str(script)] if script.is_file() and os.access(script, os.X_OK) else [
        sys.executable, '-m', spec.module]
    argv = [*head, '--ros-args', '--params-file', str(params_path)]
    if namespace.strip('/'):
        argv += ['-r', f'__ns:=/{namespace.strip("/")}']
    for rule in remaps:
        argv += ['-r', rule]
    if log_level:
        argv += ['--log-level', log_level]
    return argv


def transport_environment(env: Mapping[str, str]) -> dict[str, str]:
    """The variables to add to `env` for the graph's Fast DDS transport.

    Nothing when the user chose a profile. Otherwise, where discovery stays on this host
    (ROS_AUTOMATIC_DISCOVERY_RANGE unset or LOCALHOST), shared memory with segments that hold
    whole raw frames and LOCALHOST discovery: with that profile and Jazzy's default SUBNET
    discovery, raw frames arrived corrupt here ("sequence size exceeds remaining buffer").
    Where the user asked for discovery beyond the host (SUBNET, SYSTEM_DEFAULT), the UDP plus
    shared-memory profile, which peers on other hosts can reach.
    """
    if env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return {}
    discovery = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    local = discovery in ('', 'LOCALHOST')
    try:
        profile = config_dir() / (FASTDDS_PROFILE if local else FASTDDS_NETWORK_PROFILE)
    except FileNotFoundError:
        return {}
    if not profile.is_file():   # an install without it keeps Fast DDS's defaults
        return {}
    extra = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
    if local:
        extra['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return extra


def child_environment() -> dict[str, str]:
    """The launcher's environment plus unbuffered output and the Fast DDS transport."""
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    env.update(transport_environment(env))
    return env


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


#: A node counts as started once it subscribes to an image: both nodes load their models
#: first and subscribe last, so frames sent from then on are processed.
READY_TOPIC_TYPES = frozenset({'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'})


def wait_until_ready(graph: Graph, names: Sequence[str], namespace: str) -> bool:
    """Block until every node is in the ROS graph and subscribes to an image; False when a
    child died or a stop was requested first."""
    ns = '/' + namespace.strip('/')
    context = rclpy.Context()
    # args: not the launcher's argv, whose --remap FROM:=TO rcl would take as its own.
    rclpy.init(args=['offemma-graph'], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    probe = None
    try:
        probe = rclpy.create_node('offemma_graph_probe', context=context,
                                  start_parameter_services=False, enable_rosout=False)

        def ready(name: str) -> bool:
            try:
                subscriptions = probe.get_subscriber_names_and_types_by_node(name, ns)
            except Exception:  # noqa: BLE001 - not discovered yet (NodeNameNonExistentError)
                return False
            return any(READY_TOPIC_TYPES.intersection(types) for _, types in subscriptions)

        next_note = time.monotonic() + 30.0
        while not graph.stop_requested.is_set() and graph.first_dead() is None:
            missing = [name for name in names if not ready(name)]
            if not missing:
                return True
            if time.monotonic() > next_note:
                graph.say(f'offemma-graph: still waiting for {", ".join(missing)} '
                          '(loading a model?)')
                next_note = time.monotonic() + 30.0
            graph.stop_requested.wait(0.1)
        return False
    finally:
        if probe is not None:
            with contextlib.suppress(Exception):
                probe.destroy_node()
        rclpy.shutdown(context=context)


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
        sets = [parse_set(text) for text in args.sets]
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
    env = child_environment()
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
            if wait_until_ready(graph, [s.name for s in specs], args.namespace):
                graph.say(READY_LINE)
            while not graph.stop_requested.is_set() and graph.first_dead() is None:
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
