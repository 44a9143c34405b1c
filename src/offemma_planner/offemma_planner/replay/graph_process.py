"""The graph a replay answers to: offemma-graph as a child process, the OFF-EMMA graphs
already running in the domain (they would answer too), and this process's DDS transport
matched to the graph's.

GraphProcess starts `offemma-graph --use-sim-time` as a child process and stops it (SIGINT,
then SIGTERM, then SIGKILL: child_processes.stop_ladder, as offemma-graph stops its nodes).
"""

from __future__ import annotations

import collections
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from offemma_msgs_py.memory import keep_large_buffers
from offemma_planner.launcher.child_processes import READY_LINE, stop_ladder
from offemma_planner.launcher.graph import transport_environment
from offemma_planner.replay.errors import ReplayError


class GraphProcess:
    """offemma-graph as a child process, its output copied to a log file.

    The graph is told this process's pid (--parent-pid): it stops its nodes and exits when
    this process dies, even by SIGKILL or the OOM killer, instead of answering the next
    replay in the domain. Start it from a thread that outlives it (the main thread).
    """

    def __init__(self, args: Sequence[str], log_path: Path, env: dict[str, str] | None = None
                 ) -> None:
        self.args = [sys.executable, '-m', 'offemma_planner.launcher.graph', *args,
                     '--parent-pid', str(os.getpid())]
        self.log_path = Path(log_path)
        self.env = env
        self.ready = threading.Event()
        self.proc: subprocess.Popen[str] | None = None
        self._log: TextIO | None = None
        self._reader: threading.Thread | None = None
        self.tail: collections.deque[str] = collections.deque(maxlen=30)

    def death(self) -> str | None:
        """Why the graph is gone, or None while it runs."""
        if self.proc is None or self.proc.poll() is None:
            return None
        return (f'offemma-graph exited with status {self.proc.returncode} during the replay; '
                f'last lines:\n  ' + '\n  '.join(list(self.tail)[-10:]))

    def start(self) -> None:
        self._log = open(self.log_path, 'a', encoding='utf-8')  # noqa: SIM115 - closed in stop
        self._log.write('$ ' + ' '.join(self.args) + '\n')
        self._log.flush()
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env=self.env, start_new_session=True)
        self._reader = threading.Thread(target=self._pump, name='graph-log', daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._write_log(line)
            self.tail.append(line.rstrip())
            if READY_LINE in line:
                self.ready.set()

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.2):
            if self.proc is not None and self.proc.poll() is not None:
                raise ReplayError(f'offemma-graph exited with status {self.proc.returncode} '
                                  f'before it was ready; last lines:\n  '
                                  + '\n  '.join(list(self.tail)[-10:]))
            if time.monotonic() > deadline:
                raise ReplayError(f'offemma-graph not ready after {timeout_s:.0f} s (see '
                                  f'{self.log_path})')

    def request_stop(self) -> None:
        """SIGINT to offemma-graph, which stops its nodes; stop() waits for it (and goes on
        up the ladder). Sent first, the nodes shut down while the replay writes its report."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)

    def stop(self, grace_s: float = 20.0) -> int | None:
        proc = self.proc
        if proc is None:
            return None
        # the whole session: offemma-graph and the nodes it started
        stop_ladder([proc], (grace_s, 5.0), send=lambda p, sig: os.killpg(p.pid, sig))
        if self._reader is not None:
            self._reader.join(2.0)
        self._write_log(f'# offemma-graph exited with status {proc.returncode}\n')
        self._close_log()
        return proc.returncode

    def _write_log(self, text: str) -> None:
        """Append to graph.log; a log that cannot be written (a full disk) is closed and the
        graph's output only kept in `tail`: it must not stop the replay or its shutdown."""
        if self._log is None:
            return
        try:
            self._log.write(text)
            self._log.flush()
        except OSError:
            self._close_log()

    def _close_log(self) -> None:
        log, self._log = self._log, None
        if log is not None:
            with contextlib.suppress(OSError):
                log.close()


_GRAPH_MODULES = {'offemma_planner.launcher.graph': 'offemma-graph',
                  'offemma_planner.node.planner_node': 'planner_node',
                  'offemma_segment.segment_node': 'segment_node',
                  'offemma_planner.replay.cli': 'offemma-replay'}
_GRAPH_SCRIPTS = {'offemma-graph': 'offemma-graph', 'planner_node': 'planner_node',
                  'segment_node': 'segment_node', 'offemma-replay': 'offemma-replay'}


def _graph_program(argv: Sequence[str]) -> str | None:
    """Which OFF-EMMA program a command line runs (python -m MODULE or a console script)."""
    for i, arg in enumerate(argv[:3]):
        if arg == '-m' and i + 1 < len(argv) and argv[i + 1] in _GRAPH_MODULES:
            return _GRAPH_MODULES[argv[i + 1]]
        if Path(arg).name in _GRAPH_SCRIPTS:
            return _GRAPH_SCRIPTS[Path(arg).name]
    return None


def _namespace_of(argv: Sequence[str]) -> str:
    """The namespace a graph (--namespace NS) or node (-r __ns:=/NS) command line runs in."""
    for i, arg in enumerate(argv):
        if arg == '--namespace' and i + 1 < len(argv):
            return '/' + argv[i + 1].strip('/')
        if arg.startswith('__ns:='):
            return '/' + arg[len('__ns:='):].strip('/')
    return '/'


def _ancestors(pid: int) -> set[int]:
    """pid and the processes it runs under (a `timeout`, a shell, `uv run`): their command
    lines name offemma-replay too, but they are this replay, not another."""
    found = {pid}
    while pid > 1:
        try:
            pid = int(Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            break
        found.add(pid)
    return found


def _graph_of(pid: int, starter: int) -> bool:
    """Whether pid is (or runs under) an offemma-graph that `starter` started: its command
    line ends with `--parent-pid STARTER` (GraphProcess); a suite keeps one for its cases."""
    for ancestor in _ancestors(pid) - {1, starter}:
        try:
            argv = (Path(f'/proc/{ancestor}/cmdline').read_bytes().split(b'\0'))
        except OSError:
            continue
        if b'--parent-pid' in argv and str(starter).encode() in argv:
            return True
    return False


def graphs_running(namespace: str | None, environ: dict[str, str] | None = None,
                   programs: frozenset[str] = frozenset({'offemma-graph', 'planner_node',
                                                         'segment_node'})) -> list[str]:
    """The OFF-EMMA processes of `programs` already running on this host in this ROS domain
    (and namespace; None: any), as 'pid N (program)' or 'pid N (program in /ns)': they would
    answer a replay's frames too. A graph this process started (the one a suite keeps for
    its cases) is not counted. Read from /proc (Linux; other users' are not seen)."""
    env = os.environ if environ is None else environ
    domain = env.get('ROS_DOMAIN_ID', '').strip() or '0'
    wanted = None if namespace is None else '/' + namespace.strip('/')
    mine = _ancestors(os.getpid())
    found: list[str] = []
    for proc in sorted(Path('/proc').glob('[0-9]*'), key=lambda p: int(p.name)):
        if int(proc.name) in mine:
            continue
        try:
            argv = [a.decode('utf-8', 'replace')
                    for a in (proc / 'cmdline').read_bytes().split(b'\0') if a]
            program = _graph_program(argv)
            if program not in programs:
                continue
            theirs = _namespace_of(argv)
            if wanted is not None and theirs != wanted:
                continue
            their = dict(item.decode('utf-8', 'replace').partition('=')[::2]
                         for item in (proc / 'environ').read_bytes().split(b'\0') if item)
        except OSError:   # gone meanwhile, or not ours to read
            continue
        if (their.get('ROS_DOMAIN_ID', '').strip() or '0') == domain \
                and not _graph_of(int(proc.name), os.getpid()):
            where = f' in {theirs}' if wanted is None and theirs != '/' else ''
            found.append(f'pid {proc.name} ({program}{where})')
    return found


def replays_running(environ: dict[str, str] | None = None) -> list[str]:
    """Other offemma-replay processes in this ROS domain, in any namespace: each publishes
    /clock, which is one topic for the whole domain."""
    return graphs_running(None, environ, frozenset({'offemma-replay'}))


def use_graph_transport() -> str | None:
    """Give this process the Fast DDS transport offemma-graph gives its nodes (see
    graph.transport_environment), unless the user chose a profile; returns the profile.

    With the builtin transports our 512 KB shared-memory segment fills with image fragments
    and small odometry samples wait for a repair (seconds); the planner then skips frames.
    Must run before rclpy creates its first participant. Freed frame buffers stay in the
    process for the next frame, as in the nodes (offemma_msgs_py.memory).
    """
    keep_large_buffers()
    extra = transport_environment(os.environ)
    os.environ.update(extra)
    return extra.get('FASTRTPS_DEFAULT_PROFILES_FILE')
