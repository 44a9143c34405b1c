"""Chained methods (openemma, lightemma): each call sees the earlier answers, the image goes
only where configured, the previous intent stays within one run, failures name their call."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fake_openai import FakeServer, Reply, completion

from offemma_msgs_py import decode_reasoning, encode_reasoning
from offemma_msgs_py.config import load_yaml
from offemma_planner import EgoHistory, Planner, PlannerConfig, integrate_actions
from offemma_planner.backends import BackendError, GenerationRequest
from offemma_planner.backends.openai_backend import OpenAIBackend
from offemma_planner.backends.recorded import RecordedBackend, RecordingBackend, stamp_ns
from offemma_planner.evaluation import report
from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.report import read_frames
from offemma_planner.planning.prompts import DEFAULT_TEMPLATES, load_templates, templates_from_dict
from offemma_planner.replay.matrix import load_matrix
from offemma_planner.replay.settings import RunSpec

HISTORY = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(1.8, 1.9, 2.0),
                     curvatures=(0.0, 0.02, 0.05), complete=True)
IMAGE = np.zeros((48, 64, 3), dtype=np.uint8)
LEFT = '[(2.0, 0.1), (2.0, 0.1), (2.0, 0.1), (2.0, 0.1), (2.0, 0.1)]'
CALLS = {'openemma': ('scene', 'objects', 'intent', 'motion'),
         'lightemma': ('scene', 'intent', 'motion')}


class Spy:
    """Any backend, keeping every request it was asked (thread-safe: chains run at once)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name, self.model = inner.name, inner.model
        self.requests: list[GenerationRequest] = []
        self._lock = threading.Lock()

    def generate(self, request: GenerationRequest) -> list[str]:
        with self._lock:
            self.requests.append(request)
        return self.inner.generate(request)

    def close(self) -> None:
        self.inner.close()


class Scripted:
    """Answers each call with a text naming the call, chain and frame; the actions call with
    an action list; fails or garbles the calls it is told to."""

    name = 'scripted'
    model = 'chain-script'

    def __init__(self, actions: str = LEFT, fail_call: str = '', garble_call: str = '') -> None:
        self.actions, self.fail_call, self.garble_call = actions, fail_call, garble_call

    def generate(self, request: GenerationRequest) -> list[str]:
        if request.call == self.fail_call:
            raise BackendError('HTTP 500 Internal Server Error: overloaded')
        texts = []
        for chain in range(request.first_chain, request.first_chain + request.samples):
            if request.call == self.garble_call:
                texts.append('\x00}{ [[(( ¿?')
            elif request.call == 'motion':
                texts.append(f'reasoning of chain {chain}\n{self.actions}')
            else:
                texts.append(f'<{request.call} answer, chain {chain}, t={request.stamp:g}>')
        return texts

    def close(self) -> None:
        """Nothing to release."""


def planner_for(backend: Any, method: str = 'openemma', templates: Any = None,
                **overrides: Any) -> Planner:
    return Planner(PlannerConfig(method=method, **overrides), backend, templates=templates)


def write_recording(path: Path, planner: Planner, frames: list[float]) -> list[str]:
    """A record file with a distinct text for every call of every frame (the actions call
    answers LEFT); returns the texts in call order of the last frame."""
    lines: list[str] = []
    texts: list[str] = []
    for stamp in frames:
        texts = []
        for call in planner.method.calls:
            text = (LEFT if call.name == planner.method.actions
                    else f'{call.name} says {stamp_ns(stamp) % 997} #{len(lines)}')
            texts.append(text)
            lines.append(json.dumps({'stamp': stamp, 'prompt_hash': planner.prompts.hash,
                                     'call': call.name, 'chain': 0, 'text': text}))
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return texts


@pytest.mark.parametrize('method', ['openemma', 'lightemma'])
def test_each_call_gets_the_earlier_answers_from_a_recording(tmp_path: Path,
                                                             method: str) -> None:
    probe = planner_for(Scripted(), method)
    path = tmp_path / 'replies.jsonl'
    texts = write_recording(path, probe, [4.0])
    spy = Spy(RecordedBackend(path))
    result = planner_for(spy, method).plan([IMAGE], HISTORY, 4.0)
    assert result.ok, result.failure
    assert [r.call for r in spy.requests] == list(CALLS[method])
    for k in range(1, len(spy.requests)):
        assert texts[k - 1] in spy.requests[k].user_prompt  # the answer just before
        for later in texts[k:]:
            if later != LEFT:
                assert later not in spy.requests[k].user_prompt  # nothing from the future
    motion = spy.requests[-1].user_prompt
    assert all(text in motion for text in texts[:-1])  # the motion call gets every answer
    assert 't = -2 s: speed 1.80 m/s, curvature 0.000 1/m' in motion  # and the history
    assert 't = 0 s: speed 2.00 m/s' in motion
    assert np.allclose(result.trajectory, integrate_actions([(2.0, 0.1)] * 5, 1.0))
    # every call's text is in the reasoning record, in order
    record = decode_reasoning(encode_reasoning(result.to_record('base_link')))
    (chain,) = record['chains']
    assert [c['name'] for c in chain['calls']] == list(CALLS[method])
    assert [c['text'] for c in chain['calls']] == texts
    assert chain['text'] == LEFT
    # per-call timings, whose sum is the generate time
    per_call = [result.timings_ms[f'generate.{name}'] for name in CALLS[method]]
    assert all(t >= 0 for t in per_call)
    assert sum(per_call) <= result.timings_ms['generate'] + 1e-6


def test_the_image_goes_only_to_the_calls_configured_for_it() -> None:
    data = load_yaml(DEFAULT_TEMPLATES)
    lightemma = data['methods']['lightemma']
    text_only_intent = {**lightemma, 'calls': [
        lightemma['calls'][0],
        {**lightemma['calls'][1], 'image': False,
         'text': 'Scene: $scene_answer\n$history_text\nWhat should the vehicle do?'},
        lightemma['calls'][2]]}
    templates = templates_from_dict({**data, 'methods': {**data['methods'],
                                                         'lightemma': text_only_intent}})
    spy = Spy(Scripted())
    assert planner_for(spy, 'lightemma', templates).plan([IMAGE], HISTORY, 1.0).ok
    assert [len(r.images) for r in spy.requests] == [1, 0, 1]
    assert spy.requests[0].images[0] is IMAGE
    # the shipped methods send it with every call, as OpenEMMA and LightEMMA do; none: never
    for method, names in CALLS.items():
        shipped = Spy(Scripted())
        planner_for(shipped, method).plan([IMAGE], HISTORY, 1.0)
        assert [len(r.images) for r in shipped.requests] == [1] * len(names)
        blind = Spy(Scripted())
        planner_for(blind, method, visual_prompt='none').plan([IMAGE], HISTORY, 1.0)
        assert all(r.images == () for r in blind.requests)


def test_a_call_without_the_image_may_not_describe_it() -> None:
    data = load_yaml(DEFAULT_TEMPLATES)
    lightemma = data['methods']['lightemma']
    calls = [lightemma['calls'][0], {**lightemma['calls'][1], 'image': False},
             lightemma['calls'][2]]
    templates = templates_from_dict({**data, 'methods': {'lightemma': {'calls': calls}}})
    with pytest.raises(ValueError, match=r'methods\.lightemma\.intent uses unknown '
                                         r'placeholder \$image'):
        planner_for(Scripted(), 'lightemma', templates)


def intents(spy: Spy) -> list[str]:
    return [r.user_prompt for r in spy.requests if r.call == 'intent']


def test_the_previous_intent_comes_from_the_previous_frame_of_the_same_run() -> None:
    spy = Spy(Scripted())
    run = planner_for(spy)
    for stamp in (10.0, 11.0, 12.5):
        assert run.plan([IMAGE], HISTORY, stamp).ok
    first, second, third = intents(spy)
    assert 'no earlier intent' in first and 'intent was' not in first
    assert '1 s ago your intent was: <intent answer, chain 0, t=10>' in second
    assert '1.5 s ago your intent was: <intent answer, chain 0, t=11>' in third
    assert 't=10>' not in third
    # another run (its own Planner) starts without one, whatever ran before
    other = Spy(Scripted())
    planner_for(other).plan([IMAGE], HISTORY, 13.0)
    assert 'no earlier intent' in intents(other)[0]
    # a time jump back drops it, and so does reset()
    run.plan([IMAGE], HISTORY, 3.0)
    assert 'no earlier intent' in intents(spy)[3]
    run.plan([IMAGE], HISTORY, 4.0)
    assert 'intent was: <intent answer, chain 0, t=3>' in intents(spy)[4]
    run.reset()
    run.plan([IMAGE], HISTORY, 5.0)
    assert 'no earlier intent' in intents(spy)[5]
    # too old to be the previous frame's (max_age_s 5 in the shipped method)
    run.plan([IMAGE], HISTORY, 11.0)
    assert 'no earlier intent' in intents(spy)[6]
    # lightemma carries nothing across frames
    light = Spy(Scripted())
    planner = planner_for(light, 'lightemma')
    planner.plan([IMAGE], HISTORY, 1.0)
    planner.plan([IMAGE], HISTORY, 2.0)
    assert 't=1>' not in intents(light)[1]


def test_frames_planned_side_by_side_keep_the_newest_intent() -> None:
    """A slow older frame finishing last neither overwrites a newer frame's intent nor
    brings one back after a reset."""
    release = threading.Event()

    class Slow(Scripted):
        def generate(self, request: GenerationRequest) -> list[str]:
            if request.stamp in (1.0, 5.0) and request.call == 'motion':
                assert release.wait(10)
            return super().generate(request)

    spy = Spy(Slow())
    run = planner_for(spy)
    slow = threading.Thread(target=run.plan, args=([IMAGE], HISTORY, 1.0))
    slow.start()
    while not any(r.stamp == 1.0 and r.call == 'motion' for r in list(spy.requests)):
        threading.Event().wait(0.01)
    assert run.plan([IMAGE], HISTORY, 2.0).ok  # begun after 1.0, finished before it
    release.set()
    slow.join(10)
    run.plan([IMAGE], HISTORY, 3.0)
    assert 'intent was: <intent answer, chain 0, t=2>' in intents(spy)[-1]
    release.clear()
    slow = threading.Thread(target=run.plan, args=([IMAGE], HISTORY, 5.0))
    slow.start()
    while not any(r.stamp == 5.0 and r.call == 'motion' for r in list(spy.requests)):
        threading.Event().wait(0.01)
    run.reset()  # time jumped while 5.0 was being planned
    release.set()
    slow.join(10)
    run.plan([IMAGE], HISTORY, 6.0)
    assert 'no earlier intent' in intents(spy)[-1]


def test_a_failed_frame_carries_no_intent_into_the_next() -> None:
    backend = Scripted(fail_call='motion')
    spy = Spy(backend)
    run = planner_for(spy)
    assert not run.plan([IMAGE], HISTORY, 1.0).ok
    backend.fail_call = ''
    run.plan([IMAGE], HISTORY, 2.0)
    assert 'no earlier intent' in intents(spy)[1]


def test_a_garbled_middle_answer_still_lets_the_chain_finish() -> None:
    spy = Spy(Scripted(garble_call='objects'))
    result = planner_for(spy).plan([IMAGE], HISTORY, 1.0)
    assert result.ok and [r.call for r in spy.requests] == list(CALLS['openemma'])
    assert '\x00}{ [[(( ¿?' in spy.requests[2].user_prompt
    assert result.chains[0].calls[1] == ('objects', '\x00}{ [[(( ¿?')


def test_a_garbled_motion_answer_is_a_parse_failure() -> None:
    result = planner_for(Scripted(garble_call='motion')).plan([IMAGE], HISTORY, 1.0)
    assert not result.ok and result.failure.startswith('no_valid_chain: no_list x1')
    assert len(result.chains[0].calls) == 4


def test_a_backend_error_in_a_call_fails_the_frame_and_names_the_call() -> None:
    spy = Spy(Scripted(fail_call='objects'))
    result = planner_for(spy).plan([IMAGE], HISTORY, 1.0)
    assert result.trajectory is None and result.chains == []
    assert result.failure == ('backend_error: call 2 (objects) of openemma: '
                              'HTTP 500 Internal Server Error: overloaded')
    assert [r.call for r in spy.requests] == ['scene', 'objects']  # nothing after it
    decode_reasoning(encode_reasoning(result.to_record('base_link')))


def cot_sc_as(method: str) -> Any:
    """Templates whose cot-sc is another method's chain: COT-SC over N whole chains."""
    data = load_yaml(DEFAULT_TEMPLATES)
    return templates_from_dict({**data, 'methods': {**data['methods'],
                                                    'cot-sc': data['methods'][method]}})


def test_cot_sc_samples_n_whole_chains_of_a_chained_method() -> None:
    straight = '[(2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0)]'

    class PerChain(Scripted):
        def generate(self, request: GenerationRequest) -> list[str]:
            texts = super().generate(request)
            if request.call == 'motion':  # chain 1 turns, the others go straight
                texts = [straight if request.first_chain != 1 else LEFT]
            return texts

    spy = Spy(PerChain())
    planner = planner_for(spy, 'cot-sc', cot_sc_as('lightemma'), samples=3)
    result = planner.plan([IMAGE], HISTORY, 1.0)
    assert result.ok and result.samples == 3 and len(result.chains) == 3
    # the first call is one request for 3 samples; each later call one request per chain
    calls = [(r.call, r.samples, r.first_chain) for r in spy.requests]
    assert calls[0] == ('scene', 3, 0)
    assert sorted(calls[1:4]) == [('intent', 1, 0), ('intent', 1, 1), ('intent', 1, 2)]
    assert sorted(calls[4:]) == [('motion', 1, 0), ('motion', 1, 1), ('motion', 1, 2)]
    for request in spy.requests[1:]:  # each chain sees its own answers only
        assert f'chain {request.first_chain}, t=1>' in request.user_prompt
        others = {0, 1, 2} - {request.first_chain}
        assert not any(f'chain {i}, t=1>' in request.user_prompt for i in others)
    assert len({r.seed for r in spy.requests[1:4]}) == 3
    assert result.fusion_rule == 'sigma'
    expected = np.mean([integrate_actions([(2.0, 0.0)] * 5, 1.0)] * 2
                       + [integrate_actions([(2.0, 0.1)] * 5, 1.0)], axis=0)
    assert np.allclose(result.trajectory, expected)  # N = 3: sigma is the plain mean
    assert [c.calls[0][1] for c in result.chains] == [
        f'<scene answer, chain {i}, t=1>' for i in range(3)]


def test_a_chain_the_backend_left_short_fails_alone() -> None:
    class Short(Scripted):
        def generate(self, request: GenerationRequest) -> list[str]:
            texts = super().generate(request)
            return texts[:2] if request.call == 'scene' else texts

    spy = Spy(Short())
    result = planner_for(spy, 'cot-sc', cot_sc_as('lightemma'), samples=3).plan(
        [IMAGE], HISTORY, 1.0)
    assert result.ok
    assert [c.failure is None for c in result.chains] == [True, True, False]
    assert result.chains[2].failure.startswith(
        'missing_reply: call 1 (scene) of cot-sc: the backend returned 2 of 3')
    assert {r.first_chain for r in spy.requests if r.call == 'motion'} == {0, 1}


def test_a_call_answered_with_no_reply_ends_the_chain_there() -> None:
    class Silent(Scripted):
        def generate(self, request: GenerationRequest) -> list[str]:
            return [] if request.call == 'intent' else super().generate(request)

    spy = Spy(Silent())
    result = planner_for(spy, 'lightemma').plan([IMAGE], HISTORY, 1.0)
    assert [r.call for r in spy.requests] == ['scene', 'intent']  # no motion call after it
    assert result.failure == 'no_valid_chain: missing_reply x1'
    assert result.chains[0].failure.startswith('missing_reply: call 2 (intent) of lightemma')
    assert [name for name, _ in result.chains[0].calls] == ['scene']


def test_record_and_replay_a_chained_run(tmp_path: Path) -> None:
    path = tmp_path / 'chained.jsonl'
    live = planner_for(RecordingBackend(Scripted(), path), 'cot-sc', cot_sc_as('openemma'),
                       samples=2)
    originals = [live.plan([IMAGE], HISTORY, stamp) for stamp in (1.0, 2.0)]
    live.close()
    lines = [json.loads(line) for line in path.read_text(encoding='utf-8').splitlines()]
    assert len(lines) == 2 * 2 * 4  # frames x chains x calls, one line each
    assert {(r['call'], r['chain']) for r in lines if r['stamp'] == 2.0} == {
        (call, chain) for call in CALLS['openemma'] for chain in (0, 1)}
    spy = Spy(RecordedBackend(path))
    replay = planner_for(spy, 'cot-sc', cot_sc_as('openemma'), samples=2)
    replayed = [replay.plan([IMAGE], HISTORY, stamp) for stamp in (1.0, 2.0)]
    for a, b in zip(originals, replayed, strict=True):
        assert b.ok and [c.calls for c in a.chains] == [c.calls for c in b.chains]
        assert np.allclose(a.trajectory, b.trajectory)
    # the replayed second frame's intent calls got the first frame's (recorded) intent
    assert all('intent was: <intent answer, chain 0, t=1>' in text
               for text in intents(spy)[2:])
    missing = planner_for(RecordedBackend(path), 'openemma').plan([IMAGE], HISTORY, 3.0)
    assert missing.failure.startswith('backend_error: call 1 (scene) of openemma: ')
    assert 'call scene, chain 0' in missing.failure


def test_templates_that_cannot_chain_are_refused() -> None:
    data = load_yaml(DEFAULT_TEMPLATES)
    openemma = data['methods']['openemma']
    calls = openemma['calls']

    def refused(definition: Any, match: str) -> None:
        with pytest.raises(ValueError, match=match):
            templates_from_dict({**data, 'methods': {'openemma': definition}})

    refused({**openemma, 'calls': [{**calls[0], 'uses': ['motion']}, *calls[1:]]},
            r'call 1 \(scene\) uses \[.motion.\], which are not earlier calls')
    refused({**openemma, 'actions': 'plan'}, '`actions` names no call')
    refused({**openemma, 'calls': [calls[0], {**calls[1], 'name': 'scene'}]}, 'is taken')
    refused({**openemma, 'calls': [{**calls[0], 'name': 'history_text'}]}, 'is taken')
    refused({**openemma, 'calls': [{**calls[0], 'name': 'my call'}]}, 'identifier')
    refused({**openemma, 'calls': []}, 'non-empty list `calls`')
    refused({**openemma, 'calls': [{**calls[0], 'image': 'yes'}]}, '`image` must be true')
    refused({**openemma, 'remember': {**openemma['remember'], 'call': 'mood'}}, '`call` must')
    refused({**openemma, 'remember': {**openemma['remember'], 'max_age_s': 0}}, 'max_age_s')
    refused({**openemma, 'calls': [{**calls[0], 'text': 'costs $ 5'}, *calls[1:]]},
            'placeholder')
    # an answer the call does not `use` is an unknown placeholder, found at start-up
    sneaky = {**openemma, 'calls': [*calls[:3], {**calls[3], 'uses': ['scene', 'objects']}]}
    templates = templates_from_dict({**data, 'methods': {'openemma': sneaky}})
    with pytest.raises(ValueError, match=r'unknown placeholder \$intent_answer'):
        planner_for(Scripted(), 'openemma', templates)


def test_answers_are_substituted_never_evaluated() -> None:
    class Hostile(Scripted):
        def generate(self, request: GenerationRequest) -> list[str]:
            if request.call == 'scene':
                return ["$history_text ${scene_answer} {__import__('os')} $$"]
            return super().generate(request)

    spy = Spy(Hostile())
    assert planner_for(spy, 'lightemma').plan([IMAGE], HISTORY, 1.0).ok
    assert "$history_text ${scene_answer} {__import__('os')} $$" in spy.requests[1].user_prompt


def test_the_prompt_hash_covers_every_call() -> None:
    templates = load_templates()
    hashes = {m: planner_for(Scripted(), m).prompts.hash for m in CALLS}
    assert len(set(hashes.values())) == 2
    data = load_yaml(DEFAULT_TEMPLATES)
    lightemma = data['methods']['lightemma']
    reworded = {**lightemma, 'calls': [*lightemma['calls'][:2], {
        **lightemma['calls'][2], 'text': lightemma['calls'][2]['text'] + ' Be brief.'}]}
    changed = templates_from_dict({**data, 'methods': {'lightemma': reworded}})
    assert planner_for(Scripted(), 'lightemma', changed).prompts.hash != hashes['lightemma']
    assert templates.method('openemma').remember is not None


def openai_chain_server(start: Any, fail_call: int = 0) -> FakeServer:
    """A loopback server answering each request by its position in the frame's chain."""
    def answer(body: dict[str, Any], number: int) -> Reply:
        text = body['messages'][-1]['content'][-1]['text']
        if fail_call and number == fail_call:
            return 500, {'error': 'overloaded'}
        if '(v1, c1)' in text:  # the actions call asks for the answer format
            return 200, completion([LEFT])
        return 200, completion([f'answer {number}'])
    return start(answer)


@pytest.mark.parametrize('method', ['openemma', 'lightemma'])
def test_an_openai_server_gets_one_request_per_call_in_order(fake_server: Any,
                                                             method: str) -> None:
    server = openai_chain_server(fake_server)
    backend = OpenAIBackend(server.url, 'qwen-vl', timeout_s=5, retries=0)
    planner = planner_for(backend, method)
    for frame, stamp in enumerate((1.0, 2.0)):
        result = planner.plan([IMAGE], HISTORY, stamp)
        assert result.ok, result.failure
        calls = len(CALLS[method])
        assert len(server.bodies) == calls * (frame + 1)
        bodies = server.bodies[calls * frame:]
        texts = [b['messages'][-1]['content'][-1]['text'] for b in bodies]
        for k in range(1, calls):  # in order: each request holds the answer just before
            assert f'answer {calls * frame + k}' in texts[k]
        assert all('n' not in b for b in bodies)
        assert [c[0] for c in result.chains[0].calls] == list(CALLS[method])


def test_a_server_error_in_call_two_fails_the_frame_naming_it(fake_server: Any
                                                              ) -> None:
    server = openai_chain_server(fake_server, fail_call=2)
    backend = OpenAIBackend(server.url, 'qwen-vl', timeout_s=5, retries=0)
    result = planner_for(backend, 'lightemma').plan([IMAGE], HISTORY, 1.0)
    assert result.failure.startswith('backend_error: call 2 (intent) of lightemma: ')
    assert 'HTTP 500' in result.failure or 'no answer' in result.failure
    assert len(server.bodies) == 2


def test_the_table1_matrix_has_the_papers_four_rows(repo_root: Path) -> None:
    base = RunSpec(model='meta-llama/Llama-3.2-11B-Vision-Instruct')
    rows = load_matrix(repo_root / 'config' / 'matrix.table1.yaml', base)
    assert [(r.method, r.samples, r.visual_prompt) for r in rows] == [
        ('zero-shot', 1, 'raw'), ('openemma', 1, 'raw'), ('lightemma', 1, 'raw'),
        ('cot-sc', 5, 'overlay')]
    assert {r.backend for r in rows} == {'openai'}
    assert {r.model for r in rows} == {base.model}  # the command line's --model
    for row in rows:  # each row is a planner configuration offemma-graph accepts
        params = row.planner_params()
        assert params['method'] == row.method
        assert Planner(PlannerConfig.from_params(params), Scripted()).samples == row.samples
    table = report.table1([report.TableRow(r.name, str(r.method), str(r.visual_prompt),
                                           'openai', str(r.model), {}) for r in rows],
                          (1.0, 2.0, 3.0))
    names = [line.split('|')[1].strip() for line in table.splitlines()[2:]]
    assert names == ['Zero-shot', 'OpenEMMA', 'LightEMMA', 'COT-SC']


#: A fragment of each call's text in config/prompts/offroad.yaml, to tell the calls apart.
CALL_MARKS = {'openemma': {'scene': 'Imagine you are driving', 'objects': 'Which elements',
                           'intent': 'intent', 'motion': '(v1, c1)'},
              'lightemma': {'scene': 'Describe what you observe',
                            'intent': 'What was the vehicle doing', 'motion': '(v1, c1)'}}


def which_call(method: str, text: str) -> str:
    """The first call (checked from the last) whose mark the request text holds."""
    for name in reversed(CALLS[method]):
        if CALL_MARKS[method][name] in text:
            return name
    return '?'


@pytest.mark.ros
@pytest.mark.slow
def test_a_replay_asks_an_openai_server_once_per_call_per_frame(
        tmp_path: Path, fake_server: Any) -> None:
    """One matrix replay, an openemma row then a lightemma row, against one server."""
    server = openai_chain_server(fake_server)
    frames = 2
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=frames, rate_hz=2.0,
                                                 drive='arc', width=240, height=150)).path
    matrix = tmp_path / 'matrix.yaml'
    matrix.write_text('common: {backend: openai, model: qwen-vl, vp: off, samples: 1}\n'
                      'rows:\n  - {name: openemma, method: openemma}\n'
                      '  - {name: lightemma, method: lightemma}\n', encoding='utf-8')
    out = tmp_path / 'out'
    result = subprocess.run(
        [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
         '--matrix', str(matrix), '--set', f'planner_node:openai.base_url={server.url}',
         '--set', 'planner_node:openai.retries=0', '--no-progress', '--timeout', '30',
         '--startup-timeout', '120', '--record-images', 'none'],
        capture_output=True, text=True, timeout=280, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'OpenEMMA' in result.stdout and 'LightEMMA' in result.stdout  # Table 1's names
    texts = [b['messages'][-1]['content'][-1]['text'] for b in server.bodies]
    first = len(CALLS['openemma']) * frames  # the openemma row's requests come first
    asked = ([('openemma', which_call('openemma', t)) for t in texts[:first]]
             + [('lightemma', which_call('lightemma', t)) for t in texts[first:]])
    # exactly one request per call and frame, in order: 4 for openemma, 3 for lightemma
    assert asked == ([('openemma', c) for c in CALLS['openemma']] * frames
                     + [('lightemma', c) for c in CALLS['lightemma']] * frames)
    for method in CALLS:
        report = json.loads((out / method / 'report.json').read_text())
        assert report['frames_total'] == frames and report['failures'] == 0
        assert {f['method'] for f in read_frames(out / method / 'frames.jsonl')} == {method}
