"""service_calls against clients that lose replies as Fast DDS does before a new client's
reply half is matched: a repeatable call is repeated, a transition is judged by the state."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from offemma_msgs_py import service_calls
from offemma_msgs_py.service_calls import call_repeatable, change_state


class Future:
    def __init__(self) -> None:
        self.value: Any = None

    def done(self) -> bool:
        return self.value is not None

    def result(self) -> Any:
        return self.value


class LossyClient:
    """Serves each request with `serve`; the first `lose` replies never arrive."""

    def __init__(self, serve: Any, lose: int) -> None:
        self.serve, self.lose = serve, lose
        self.requests: list[Any] = []
        self.pending: list[Future] = []

    def call_async(self, request: Any) -> Future:
        self.requests.append(request)
        future = Future()
        reply = self.serve(request)
        if len(self.requests) > self.lose:
            future.value = reply
        self.pending.append(future)
        return future

    def remove_pending_request(self, future: Future) -> None:
        self.pending.remove(future)


def no_wait(future: Future, seconds: float) -> bool:
    return future.done()


def fast(monkeypatch: Any) -> None:
    monkeypatch.setattr(service_calls, 'FIRST_TRY_S', 0.01)
    monkeypatch.setattr(service_calls, 'LONGEST_TRY_S', 0.02)


class LifecycleNode:
    """A node's state machine as far as these calls see it."""

    def __init__(self, state: int, lose: int, refuse: bool = False) -> None:
        self.state, self.refuse, self.made = state, refuse, 0
        self.get = LossyClient(lambda _: SimpleNamespace(
            current_state=SimpleNamespace(id=self.state)), lose=0)
        self.change = LossyClient(self._change, lose=lose)

    def _change(self, request: Any) -> Any:
        if self.refuse:
            return SimpleNamespace(success=False)
        self.made += 1
        self.state = service_calls.TRANSITION_GOAL[request.transition.id]
        return SimpleNamespace(success=True)


def ask(node: LifecycleNode, transition_id: int, wait: Any, timeout_s: float) -> bool | None:
    request = SimpleNamespace(transition=SimpleNamespace(id=transition_id))
    return change_state(node.get, node.change, 'get', request, wait=wait, timeout_s=timeout_s)


def test_a_repeatable_call_is_sent_again_after_a_lost_reply(monkeypatch: Any) -> None:
    fast(monkeypatch)
    client = LossyClient(lambda request: ('answer', request), lose=2)
    assert call_repeatable(client, 'req', wait=no_wait, timeout_s=5.0) == ('answer', 'req')
    assert len(client.requests) == 3
    assert client.pending == [client.pending[-1]]   # the lost ones were dropped


def test_a_repeatable_call_gives_up_at_its_timeout(monkeypatch: Any) -> None:
    fast(monkeypatch)
    client = LossyClient(lambda request: 'never', lose=10**6)
    assert call_repeatable(client, 'req', wait=no_wait, timeout_s=0.1) is None
    assert client.pending == []


def test_a_transition_whose_reply_is_lost_is_judged_by_the_state_not_made_twice(
        monkeypatch: Any) -> None:
    fast(monkeypatch)
    node = LifecycleNode(service_calls.PRIMARY_UNCONFIGURED, lose=1)
    assert ask(node, 1, no_wait, 5.0) is True
    assert node.made == 1 and len(node.change.requests) == 1
    assert node.state == service_calls.PRIMARY_INACTIVE


def test_a_lost_request_is_sent_again(monkeypatch: Any) -> None:
    fast(monkeypatch)
    node = LifecycleNode(service_calls.PRIMARY_INACTIVE, lose=0)
    lost = {'first': True}
    serve = node.change.serve

    def lose_the_first_request(request: Any) -> Any:
        if lost.pop('first', False):
            return None   # never reached the node: no state change, no reply
        return serve(request)

    node.change.serve = lose_the_first_request
    assert ask(node, 3, no_wait, 5.0) is True
    assert node.made == 1 and len(node.change.requests) == 2
    assert node.state == service_calls.PRIMARY_ACTIVE


def test_a_refusal_is_false_and_silence_is_none(monkeypatch: Any) -> None:
    fast(monkeypatch)
    refusing = LifecycleNode(service_calls.PRIMARY_UNCONFIGURED, lose=0, refuse=True)
    assert ask(refusing, 1, no_wait, 5.0) is False
    silent = LifecycleNode(service_calls.PRIMARY_UNCONFIGURED, lose=10**6, refuse=True)
    assert ask(silent, 1, no_wait, 0.1) is None
    assert silent.change.pending == []


def test_a_transition_under_way_is_waited_for_not_sent_again(monkeypatch: Any) -> None:
    fast(monkeypatch)
    node = LifecycleNode(service_calls.PRIMARY_UNCONFIGURED, lose=0)
    slow = Future()
    sent: list[Any] = []

    def configure_slowly(request: Any) -> Future:
        sent.append(request)
        node.state = 10   # configuring
        return slow

    node.change.call_async = configure_slowly  # type: ignore[method-assign]
    polls = {'n': 0}

    def wait(future: Future, seconds: float) -> bool:
        polls['n'] += 1
        if future is slow and polls['n'] > 4:
            node.state = service_calls.PRIMARY_INACTIVE
            slow.value = SimpleNamespace(success=True)
        return future.done()

    assert ask(node, 1, wait, 5.0) is True
    assert len(sent) == 1
