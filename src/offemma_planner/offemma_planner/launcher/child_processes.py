"""What offemma-graph and the replay agree on about child processes, ROS-free.

READY_LINE is the line offemma-graph prints once every node runs; the replay waits for it
in the graph's output. stop_ladder is how both stop children: SIGINT, then SIGTERM, then
SIGKILL, each given its grace time, so a node can close its backend before it is killed.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from typing import Any

READY_LINE = 'offemma-graph: all nodes started'

Child = subprocess.Popen[Any]

#: How long the last step (SIGKILL) waits for the processes to be gone (s).
KILL_WAIT_S = 5.0


def stop_ladder(processes: Sequence[Child], grace_s: tuple[float, float],
                send: Callable[[Child, signal.Signals], None] | None = None,
                ) -> tuple[signal.Signals, list[Child]] | None:
    """Stop the live processes: SIGINT, wait grace_s[0]; SIGTERM, wait grace_s[1]; SIGKILL.

    send(process, signal) delivers a signal (default: to the process itself; a caller may
    signal its process group). Returns the last signal sent and the processes it went to,
    None when none was live.
    """
    deliver = send or (lambda process, sig: process.send_signal(sig))
    last = None
    waits = (grace_s[0], grace_s[1], KILL_WAIT_S)
    for sig, wait in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), waits, strict=True):
        live = [p for p in processes if p.poll() is None]
        if not live:
            break
        for process in live:
            with contextlib.suppress(ProcessLookupError):
                deliver(process, sig)
        deadline = time.monotonic() + wait
        for process in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
        last = (sig, live)
    return last
