"""One graph for several replays (the cases of a suite, the rows of a matrix that start the
same graph), each a run of its own.

A graph is started once and kept while the next replay asks for the same offemma-graph
arguments; other arguments stop it and start the graph they name. Before each replay the
graph's lifecycle nodes are deactivated and activated again through their `change_state`
services (RunStarter, one participant for all the replays): that is the planner's explicit
new run (a new timeline epoch, no ego history, labels, waiting frame, remembered intent or
guard memory of the run before; an answer of the run before that comes late belongs to the
old epoch and gets no record) and the segment node's queue dropped. Nothing is guessed from
time: /clock jumping back between two cases is then no jump at all, only a new run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from offemma_msgs_py.service_calls import call_repeatable, change_state
from offemma_planner.replay.errors import ReplayError
from offemma_planner.replay.graph_process import GraphProcess

#: The graph's lifecycle nodes, in the order a new run restarts them (the planner last: it
#: subscribes to the segment node's output).
LIFECYCLE_NODES = ('segment_node', 'planner_node')
#: deactivate, then activate: the new run.
NEW_RUN = (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE)


class SharedGraph:
    """The graph the replays of one suite (or matrix) share; `close()` stops it."""

    def __init__(self, log_path: Path) -> None:
        self.log_path = log_path
        self.graph: GraphProcess | None = None
        self.args: list[str] = []   # the running graph's offemma-graph arguments
        self.runs = 0   # replays served by the graph now running
        self._starter: RunStarter | None = None

    def graph_for(self, args: Sequence[str]) -> tuple[GraphProcess, bool]:
        """The running graph when it was started with `args` and is still alive, else a new
        one started (the old stopped); True when it is new (wait for its ready line)."""
        if self.graph is not None and self.args == list(args) and self.graph.death() is None:
            self.runs += 1
            return self.graph, False
        self.close()
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.graph, self.args, self.runs = GraphProcess(args, self.log_path), list(args), 1
        self.graph.start()
        return self.graph, True

    def new_run(self, namespace: str, timeout_s: float) -> list[str]:
        """A new run on the running graph (RunStarter.new_run of its lifecycle nodes)."""
        if self._starter is None:
            self._starter = RunStarter()
        return self._starter.new_run(namespace, graph_nodes(self.args), timeout_s)

    def close(self) -> None:
        graph, self.graph, self.args = self.graph, None, []
        starter, self._starter = self._starter, None
        if starter is not None:
            starter.close()
        if graph is not None:
            graph.stop()


def graph_nodes(args: Sequence[str]) -> tuple[str, ...]:
    """The lifecycle nodes offemma-graph runs with these arguments."""
    return tuple(n for n in LIFECYCLE_NODES if not ('--no-segment' in args
                                                     and n == 'segment_node'))


@contextlib.contextmanager
def shared_graph(log_path: Path, external: bool) -> Iterator[SharedGraph | None]:
    """The graph several replays share for the block's length, stopped at its end; None
    with --external-graph (the replays start no graph)."""
    shared = None if external else SharedGraph(log_path)
    try:
        yield shared
    finally:
        if shared is not None:
            shared.close()


class RunStarter:
    """A participant of its own that starts new runs on a graph (one for the suite: a new
    participant a case would cost a discovery round each time); close() ends it."""

    def __init__(self) -> None:
        self._context = rclpy.Context()
        rclpy.init(args=['offemma-replay'], context=self._context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node('offemma_replay_run_starter', context=self._context,
                                       start_parameter_services=False, enable_rosout=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._clients: dict[str, tuple[Any, Any]] = {}

    def _clients_of(self, service: str) -> tuple[Any, Any]:
        if service not in self._clients:
            self._clients[service] = (
                self._node.create_client(GetState, f'{service}/get_state'),
                self._node.create_client(ChangeState, f'{service}/change_state'))
        return self._clients[service]

    def new_run(self, namespace: str, nodes: Sequence[str], timeout_s: float) -> list[str]:
        """Deactivate and activate each of `nodes` (in `namespace`) that is active: a new
        run on a graph that served a replay before. Returns the nodes restarted; ReplayError
        when a node does not answer within timeout_s or refuses a transition."""
        prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
        restarted = []
        for name in nodes:
            service = f'{prefix}/{name}'
            get_state, change = self._clients_of(service)
            for client in (get_state, change):
                if not client.wait_for_service(timeout_sec=timeout_s):
                    raise ReplayError(f'{service} does not answer on {client.srv_name} '
                                      f'within {timeout_s:.0f} s: cannot start a new run')
            state = call_repeatable(get_state, GetState.Request(), wait=self._wait,
                                    timeout_s=timeout_s)
            if state is None:
                raise ReplayError(f'{service}: no answer within {timeout_s:.0f} s')
            if state.current_state.id != State.PRIMARY_STATE_ACTIVE:
                continue   # left inactive by its manager: not ours to bring up
            for transition in NEW_RUN:
                made = change_state(get_state, change, GetState.Request(),
                                    ChangeState.Request(transition=Transition(id=transition)),
                                    wait=self._wait, timeout_s=timeout_s)
                if made is None:
                    raise ReplayError(f'{service}: no answer within {timeout_s:.0f} s')
                if not made:
                    raise ReplayError(f'{service} refused the transition {transition} of a '
                                      'new run (see graph.log)')
            restarted.append(name)
        return restarted

    def _wait(self, future: Any, seconds: float) -> bool:
        self._executor.spin_until_future_complete(future, timeout_sec=seconds)
        return bool(future.done())

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._node.destroy_node()
        with contextlib.suppress(Exception):
            rclpy.shutdown(context=self._context)

