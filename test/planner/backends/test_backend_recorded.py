"""Recording any backend's replies to JSONL and replaying them for deterministic regression."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offemma_msgs_py.config import load_node_params
from offemma_planner.backends import make_backend
from offemma_planner.backends.base import BackendError, GenerationRequest
from offemma_planner.backends.recorded import RecordedBackend, RecordingBackend
from offemma_planner.backends.transformers_backend import TransformersBackend
from offemma_planner.core.history import EgoHistory
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

HISTORY = EgoHistory(times=(-1.0, 0.0), speeds=(1.0, 1.1), curvatures=(0.0, 0.0), complete=True)


def make_request(stamp: float, samples: int = 3, prompt_hash: str = 'p1') -> GenerationRequest:
    return GenerationRequest(system_prompt='s', user_prompt='u', images=(), samples=samples,
                             history=HISTORY, stamp=stamp, prompt_hash=prompt_hash)


class ScriptedBackend:
    """Replies that name the frame and chain; raises for stamps it is told to fail."""

    name = 'scripted'
    model = 'scripted-model'

    def __init__(self, fail_stamps: tuple[float, ...] = ()) -> None:
        self.fail_stamps = fail_stamps
        self.closed = False

    def generate(self, request: GenerationRequest) -> list[str]:
        if request.stamp in self.fail_stamps:
            raise BackendError('scripted failure')
        return [f'{request.stamp} {request.prompt_hash} {i} "quoted" ünï\n'
                for i in range(request.samples)]

    def close(self) -> None:
        self.closed = True


def test_record_then_replay_gives_identical_texts(tmp_path: Path) -> None:
    path = tmp_path / 'rec' / 'replies.jsonl'
    inner = ScriptedBackend(fail_stamps=(3.0,))
    recording = RecordingBackend(inner, path)
    assert (recording.name, recording.model) == ('scripted', 'scripted-model')
    stamps = [1581791678.123456789, 1.5, 2.25]
    originals = [recording.generate(make_request(s)) for s in stamps]
    # Flushed per frame: readable before close.
    lines = path.read_text(encoding='utf-8').splitlines()
    assert len(lines) == 9
    first = json.loads(lines[0])
    assert first['chain'] == 0 and first['prompt_hash'] == 'p1' and first['stamp'] == stamps[0]
    assert first['backend'] == 'scripted' and first['model'] == 'scripted-model'
    with pytest.raises(BackendError, match='scripted failure'):
        recording.generate(make_request(3.0))
    assert len(path.read_text(encoding='utf-8').splitlines()) == 9  # a failure records nothing
    recording.close()
    assert inner.closed

    replay = RecordedBackend(path)
    assert replay.name == 'recorded' and len(replay) == 9
    assert [replay.generate(make_request(s)) for s in stamps] == originals
    assert replay.generate(make_request(stamps[1], samples=2)) == originals[1][:2]


def test_missing_key_names_the_stamp(tmp_path: Path) -> None:
    path = tmp_path / 'replies.jsonl'
    recording = RecordingBackend(ScriptedBackend(), path)
    recording.generate(make_request(7.5, samples=2))
    recording.close()
    replay = RecordedBackend(path)
    with pytest.raises(BackendError, match=r'stamp 8\.5'):
        replay.generate(make_request(8.5))
    with pytest.raises(BackendError, match=r'stamp 7\.5.*other.*chain 0'):
        replay.generate(make_request(7.5, prompt_hash='other'))
    with pytest.raises(BackendError, match='chain 2'):  # recorded with N=2, asked for 3
        replay.generate(make_request(7.5, samples=3))


def test_each_call_of_a_chain_is_recorded_and_replayed_on_its_own(tmp_path: Path) -> None:
    path = tmp_path / 'chain.jsonl'
    recording = RecordingBackend(ScriptedBackend(), path)
    first = make_request(2.0, samples=2)
    asked = {call: GenerationRequest(**{**first.__dict__, 'call': call, 'samples': 1,
                                        'first_chain': 1, 'user_prompt': call})
             for call in ('scene', 'motion')}
    originals = {call: recording.generate(request) for call, request in asked.items()}
    single = recording.generate(first)  # a single-call request alongside: no `call` field
    recording.close()
    lines = [json.loads(line) for line in path.read_text(encoding='utf-8').splitlines()]
    assert [(r.get('call'), r['chain']) for r in lines] == [
        ('scene', 1), ('motion', 1), (None, 0), (None, 1)]
    replay = RecordedBackend(path)
    for call, request in asked.items():
        assert replay.generate(request) == originals[call]
    assert replay.generate(first) == single
    with pytest.raises(BackendError, match='call intent, chain 1'):
        replay.generate(GenerationRequest(**{**asked['scene'].__dict__, 'call': 'intent'}))
    with pytest.raises(BackendError, match='call scene, chain 0'):
        replay.generate(GenerationRequest(**{**asked['scene'].__dict__, 'first_chain': 0}))


@pytest.mark.parametrize('bad_line', [
    'not json',
    '[1, 2]',
    '{"stamp": 1.0, "prompt_hash": "p", "chain": 0}',
    '{"stamp": "one", "prompt_hash": "p", "chain": 0, "text": "t"}',
    '{"stamp": 1.0, "prompt_hash": "p", "chain": -1, "text": "t"}',
    '{"stamp": 1.0, "prompt_hash": "p", "chain": 0, "text": 5}',
    '{"stamp": 1.0, "prompt_hash": "p", "call": 2, "chain": 0, "text": "t"}',
])
def test_malformed_line_is_reported_with_its_number(tmp_path: Path, bad_line: str) -> None:
    path = tmp_path / 'replies.jsonl'
    good = json.dumps({'stamp': 1.0, 'prompt_hash': 'p', 'chain': 0, 'text': 't'})
    path.write_text(f'{good}\n\n{bad_line}\n{good}\n', encoding='utf-8')
    with pytest.raises(BackendError, match=r'replies\.jsonl:3: malformed record'):
        RecordedBackend(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(BackendError, match='cannot read'):
        RecordedBackend(tmp_path / 'absent.jsonl')
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(BackendError, match='cannot open'):
        RecordingBackend(ScriptedBackend(), blocker / 'sub' / 'replies.jsonl')


def test_planner_run_with_a_real_model_replays_identically(tiny_qwen_dir: Path,
                                                           tmp_path: Path) -> None:
    record = tmp_path / 'qwen.jsonl'
    params: dict[str, Any] = load_node_params('planner_node')
    params.update({'backend': 'transformers', 'model': str(tiny_qwen_dir), 'samples': 3,
                   'generation.max_new_tokens': 16, 'record.path': str(record),
                   'transformers.device_map': 'cpu'})
    config = PlannerConfig.from_params(params)
    backend = make_backend(config)
    assert isinstance(backend, RecordingBackend)
    assert isinstance(backend.inner, TransformersBackend)
    planner = Planner(config, backend)
    rng = np.random.default_rng(5)
    frames = [(rng.integers(0, 256, size=(40, 56, 3), dtype=np.uint8), 10.0 + i)
              for i in range(2)]
    live = [planner.plan([image], HISTORY, stamp) for image, stamp in frames]
    planner.close()

    params.update({'backend': 'recorded', 'recorded.path': str(record), 'record.path': ''})
    replay_config = PlannerConfig.from_params(params)
    replay = Planner(replay_config, make_backend(replay_config))
    replayed = [replay.plan([image], HISTORY, stamp) for image, stamp in frames]
    for a, b in zip(live, replayed, strict=True):
        assert [c.text for c in a.chains] == [c.text for c in b.chains]
        assert [c.failure for c in a.chains] == [c.failure for c in b.chains]
        assert len(a.chains) == 3 and a.prompt_hash == b.prompt_hash
    assert replayed[0].backend == 'recorded'
