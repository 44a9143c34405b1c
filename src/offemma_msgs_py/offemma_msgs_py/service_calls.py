"""Service calls that survive a lost reply, for the lifecycle and parameter services.

Fast DDS matches a new client's two halves with the server separately. wait_for_service()
says the request half is matched; a request that arrives before the server has matched the
reply half is served, but its reply is dropped ("failed to send response (timeout)" in the
server's log), most often on a loaded machine. A call that is safe to repeat is repeated
after a growing wait; a lifecycle transition is not sent again blindly: the node's state
says whether it took place.

The caller spins: `wait(future, seconds)` returns whether the future is done by then (a
spin_until_future_complete, or a poll while another thread spins).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

Wait = Callable[[Any, float], bool]

#: The first try's wait for a reply, doubled after each try up to LONGEST_TRY_S.
FIRST_TRY_S = 1.0
LONGEST_TRY_S = 8.0

# lifecycle_msgs' ids, so that this module needs no message package to be imported.
PRIMARY_UNCONFIGURED, PRIMARY_INACTIVE, PRIMARY_ACTIVE, PRIMARY_FINALIZED = 1, 2, 3, 4
#: Each transition's id and the primary state it ends in when it succeeds.
TRANSITION_GOAL = {1: PRIMARY_INACTIVE,      # configure
                   2: PRIMARY_UNCONFIGURED,  # cleanup
                   3: PRIMARY_ACTIVE,        # activate
                   4: PRIMARY_INACTIVE,      # deactivate
                   5: PRIMARY_FINALIZED, 6: PRIMARY_FINALIZED, 7: PRIMARY_FINALIZED}
#: States from this id up are transition states (configuring, activating, ...).
FIRST_TRANSITION_STATE = 10


class Deadline:
    """The time left of one call's budget."""

    def __init__(self, seconds: float) -> None:
        self._end = time.monotonic() + seconds

    def left(self) -> float:
        return max(0.0, self._end - time.monotonic())


def _answer(client: Any, future: Any, wait: Wait, seconds: float) -> Any | None:
    """The reply within `seconds`, or None; a future given up on is dropped from the
    client's pending requests, so that a late reply to it is not kept."""
    if wait(future, seconds) and future.result() is not None:
        return future.result()
    client.remove_pending_request(future)
    return None


def call_repeatable(client: Any, request: Any, *, wait: Wait, timeout_s: float) -> Any | None:
    """The reply to a request that is safe to repeat (get_state, set_parameters with the
    same values): sent again after each try that got no reply, until timeout_s is spent.
    None when no reply came."""
    deadline = Deadline(timeout_s)
    try_s = FIRST_TRY_S
    while deadline.left() > 0:
        answer = _answer(client, client.call_async(request), wait, min(try_s, deadline.left()))
        if answer is not None:
            return answer
        try_s = min(2.0 * try_s, LONGEST_TRY_S)
    return None


def change_state(get_state: Any, change_state_client: Any, get_request: Any,
                 change_request: Any, *, wait: Wait, timeout_s: float) -> bool | None:
    """Ask a lifecycle node for the transition in `change_request`; True when it was made,
    False when the node refused it, None when the node gave no answer within timeout_s.

    A try without a reply asks the node's state: the transition's goal state means it was
    made; a transition state means it is under way (its reply is waited for again); any
    other state means the request was lost or the transition failed with its reply lost,
    and the request is sent again (a failed transition then fails again, with its reply).
    """
    goal = TRANSITION_GOAL.get(int(change_request.transition.id))
    deadline = Deadline(timeout_s)
    try_s = FIRST_TRY_S
    future = change_state_client.call_async(change_request)
    while deadline.left() > 0:
        if wait(future, min(try_s, deadline.left())) and future.result() is not None:
            return bool(future.result().success)
        try_s = min(2.0 * try_s, LONGEST_TRY_S)
        state = call_repeatable(get_state, get_request, wait=wait,
                                timeout_s=min(try_s, deadline.left()))
        if state is None:
            continue   # the node is busy or gone: keep waiting for the first reply
        state_id = int(state.current_state.id)
        if goal is not None and state_id == goal:
            change_state_client.remove_pending_request(future)
            return True
        if state_id < FIRST_TRANSITION_STATE:
            change_state_client.remove_pending_request(future)
            future = change_state_client.call_async(change_request)
    change_state_client.remove_pending_request(future)
    return None
