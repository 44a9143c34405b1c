"""The planner end to end: kinematic backend, garbage replies, backend errors, the record."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offemma_msgs_py import EgoState, decode_reasoning, encode_reasoning
from offemma_msgs_py.reasoning import CHAIN_FIELDS, REQUIRED_FIELDS
from offemma_planner import (
    EgoHistory,
    Planner,
    PlannerConfig,
    build_history,
    integrate_actions,
    parse_actions,
)
from offemma_planner.backends import (
    BackendError,
    GenerationRequest,
    KinematicBackend,
    make_backend,
)
from offemma_planner.planning.planner import RECORD_TEXT_CHARS, TIMING_KEYS

HISTORY = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(1.8, 1.9, 2.0),
                     curvatures=(0.0, 0.02, 0.05), complete=True)
IMAGE = np.zeros((48, 64, 3), dtype=np.uint8)
STRAIGHT = '[(2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0)]'
LEFT = '[(2.0, 0.1), (2.0, 0.1), (2.0, 0.1), (2.0, 0.1), (2.0, 0.1)]'


class ScriptedBackend:
    """Returns pre-set texts (or raises) and keeps the requests it saw."""

    name = 'scripted'
    model = 'script-1'

    def __init__(self, replies: list | None = None, error: Exception | None = None) -> None:
        self.replies = replies or []
        self.error = error
        self.requests: list[GenerationRequest] = []
        self.closed = False

    def generate(self, request: GenerationRequest) -> list[str]:
        self.requests.append(request)
        if self.error is not None:
            raise self.error
        return list(self.replies)

    def close(self) -> None:
        self.closed = True


def make_planner(source, **overrides) -> Planner:
    return Planner(PlannerConfig(**overrides), source)


def test_kinematic_backend_through_the_whole_planner() -> None:
    planner = make_planner(KinematicBackend(horizon_steps=5), backend='kinematic')
    result = planner.plan([IMAGE], HISTORY, stamp=12.5)
    assert result.failure is None and result.ok
    expected = integrate_actions([(2.0, 0.05)] * 5, 1.0)
    assert np.allclose(result.trajectory, expected)
    assert len(result.chains) == 5
    assert all(c.kept and c.failure is None for c in result.chains)
    assert (result.backend, result.model) == ('kinematic', 'constant-velocity-curvature')
    assert result.method == 'cot-sc' and result.samples == 5
    assert set(TIMING_KEYS) <= set(result.timings_ms)
    assert all(v >= 0 for v in result.timings_ms.values())
    assert result.timings_ms['total'] >= result.timings_ms['generate']


def test_kinematic_backend_alone() -> None:
    backend = KinematicBackend(horizon_steps=3)
    request = GenerationRequest('s', 'u', (), 4, HISTORY, 1.0, 'h')
    replies = backend.generate(request)
    assert len(replies) == 4
    assert parse_actions(replies[0], 3).actions == ((2.0, 0.05),) * 3
    with pytest.raises(BackendError, match='history'):
        backend.generate(dataclasses.replace(request, history=EgoHistory((), (), (), False)))
    with pytest.raises(ValueError, match='horizon_steps'):
        KinematicBackend(horizon_steps=0)
    longer = dataclasses.replace(request, extra={'horizon_steps': 8})
    assert parse_actions(backend.generate(longer)[0], 8).pairs_found == 8


def test_kinematic_backend_follows_the_planners_horizon() -> None:
    planner = make_planner(KinematicBackend(horizon_steps=5), horizon_steps=7, horizon_dt_s=0.5)
    result = planner.plan([], HISTORY, 1.0)
    assert result.failure is None
    assert np.allclose(result.trajectory, integrate_actions([(2.0, 0.05)] * 7, 0.5))


def test_empty_history_with_the_kinematic_backend_is_a_frame_failure() -> None:
    planner = make_planner(KinematicBackend())
    result = planner.plan([IMAGE], EgoHistory((), (), (), False), stamp=3.0)
    assert result.trajectory is None
    assert result.failure.startswith('backend_error: ')
    assert 'history' in result.failure


def test_request_carries_the_prompt_images_and_generation_settings() -> None:
    backend = ScriptedBackend([STRAIGHT] * 3)
    planner = make_planner(backend, samples=3, generation_temperature=0.3,
                           generation_max_new_tokens=99, generation_seed=7)
    result = planner.plan([IMAGE], HISTORY, stamp=5.0)
    (request,) = backend.requests
    assert request.samples == 3 and request.images[0] is IMAGE
    assert (request.temperature, request.max_new_tokens, request.seed) == (0.3, 99, 7)
    assert request.prompt_hash == result.prompt_hash
    assert 'Step 4. Driving action prediction' in request.user_prompt
    assert 'RGB' in request.user_prompt  # overlay: the legend is explained
    assert request.stamp == 5.0 and request.history is HISTORY
    text_only = make_planner(ScriptedBackend([STRAIGHT] * 5), visual_prompt='none')
    text_only.plan([IMAGE], HISTORY, 1.0)
    assert text_only.backend.requests[0].images == ()


def test_garbage_chains_are_counted_and_excluded() -> None:
    replies = [STRAIGHT, 'I think we should go left.', LEFT,
               '[(nan, 0), (1, 0), (1, 0), (1, 0), (1, 0)]', '[(1, 0)]']
    planner = make_planner(ScriptedBackend(replies), samples=5)
    result = planner.plan([IMAGE], HISTORY, stamp=1.0)
    assert result.failure is None
    assert [c.failure is None for c in result.chains] == [True, False, True, False, False]
    assert result.chains[1].failure.startswith('no_list')
    assert result.chains[4].failure.startswith('too_few_pairs')
    assert result.chain_failures == {'no_list': 1, 'non_finite': 1, 'too_few_pairs': 1}
    both = np.mean([integrate_actions(parse_actions(t, 5).actions, 1.0)
                    for t in (STRAIGHT, LEFT)], axis=0)
    assert np.allclose(result.trajectory, both)
    assert [c.kept for c in result.chains] == [True, False, True, False, False]
    assert [c.kept_fraction for c in result.chains] == [1.0, 0.0, 1.0, 0.0, 0.0]


def test_all_chains_failing_is_a_frame_without_a_plan() -> None:
    replies = ['', 'nothing', '[(99, 0), (1, 0), (1, 0), (1, 0), (1, 0)]', None, 42]
    planner = make_planner(ScriptedBackend(replies), samples=5)
    result = planner.plan([IMAGE], HISTORY, stamp=1.0)
    assert result.trajectory is None and not result.ok
    assert result.failure.startswith('no_valid_chain')
    for reason in ('empty x1', 'no_list x1', 'out_of_limits x1', 'not_text x2'):
        assert reason in result.failure
    assert all(c.trajectory is None and not c.kept for c in result.chains)


def test_short_and_long_reply_lists() -> None:
    short = make_planner(ScriptedBackend([STRAIGHT, LEFT]), samples=4).plan([], HISTORY, 1.0)
    assert short.ok
    assert [c.failure is None for c in short.chains] == [True, True, False, False]
    assert short.chains[3].failure.startswith('missing_reply')
    long = make_planner(ScriptedBackend([STRAIGHT] * 9), samples=2).plan([], HISTORY, 1.0)
    assert len(long.chains) == 2


@pytest.mark.parametrize('error', [BackendError('server down'), RuntimeError('CUDA OOM')])
def test_backend_errors_become_the_frame_failure(error: Exception) -> None:
    planner = make_planner(ScriptedBackend(error=error))
    result = planner.plan([IMAGE], HISTORY, stamp=1.0)
    assert result.trajectory is None and result.chains == []
    assert result.failure.startswith('backend_error: ')
    assert str(error) in result.failure
    decode_reasoning(encode_reasoning(result.to_record('base_link')))


def test_cot_and_zero_shot_sample_one_chain_without_fusion() -> None:
    for method in ('cot', 'zero-shot'):
        backend = ScriptedBackend([LEFT])
        result = make_planner(backend, method=method, samples=5).plan([IMAGE], HISTORY, 1.0)
        assert backend.requests[0].samples == 1
        assert result.samples == 1 and len(result.chains) == 1
        assert result.fusion_rule is None
        assert np.allclose(result.trajectory, integrate_actions([(2.0, 0.1)] * 5, 1.0))
    zero = ScriptedBackend([LEFT])
    make_planner(zero, method='zero-shot').plan([IMAGE], HISTORY, 1.0)
    assert 'Scene description' not in zero.requests[0].user_prompt


def test_robust_fusion_drops_the_outlier_chain() -> None:
    wild = '[(9.0, -0.5), (9.0, -0.5), (9.0, -0.5), (9.0, -0.5), (9.0, -0.5)]'
    replies = [STRAIGHT, STRAIGHT, LEFT, STRAIGHT, wild]
    sigma = make_planner(ScriptedBackend(replies)).plan([], HISTORY, 1.0)
    robust = make_planner(ScriptedBackend(replies), fusion_rule='robust').plan([], HISTORY, 1.0)
    assert [c.kept for c in sigma.chains] == [True] * 5  # N = 5: the paper's rule keeps all
    # three chains agree exactly, so the MAD is 0: only the majority's answer is kept
    assert [c.kept for c in robust.chains] == [True, True, False, True, False]
    truth = integrate_actions([(2.0, 0.0)] * 5, 1.0)
    assert np.allclose(robust.trajectory, truth)
    assert np.abs(sigma.trajectory - truth).max() > 2.0
    slightly_apart = [STRAIGHT, STRAIGHT.replace('2.0, 0.0', '2.1, 0.0'),
                      STRAIGHT.replace('2.0, 0.0', '1.9, 0.01'), LEFT, wild]
    robust = make_planner(ScriptedBackend(slightly_apart), fusion_rule='robust').plan(
        [], HISTORY, 1.0)
    assert [c.kept for c in robust.chains] == [True, True, True, True, False]


def test_sigma_rule_keeps_part_of_a_chain_with_many_samples() -> None:
    wild_last = '[(2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (9.0, 0.0)]'
    replies = [STRAIGHT] * 11 + [wild_last]
    result = make_planner(ScriptedBackend(replies), samples=12).plan([], HISTORY, 1.0)
    assert result.chains[-1].kept is False
    assert result.chains[-1].kept_fraction == pytest.approx(0.9)  # its last x dropped
    assert np.allclose(result.trajectory, integrate_actions([(2.0, 0.0)] * 5, 1.0))
    assert result.to_record('base_link')['chains'][-1]['kept_fraction'] == pytest.approx(0.9)


def test_record_passes_the_reasoning_schema() -> None:
    replies = [STRAIGHT, 'garbage', LEFT, STRAIGHT, '[(inf, 0)]']
    result = make_planner(ScriptedBackend(replies)).plan([IMAGE], HISTORY, stamp=1581791678.4)
    record = result.to_record('base_link')
    assert set(REQUIRED_FIELDS) - {'schema'} <= set(record)
    for chain in record['chains']:
        assert set(CHAIN_FIELDS) <= set(chain)
    decoded = decode_reasoning(encode_reasoning(record))
    assert decoded['frame_id'] == 'base_link' and decoded['stamp'] == 1581791678.4
    assert np.allclose(decoded['trajectory'], result.trajectory)
    assert decoded['chains'][1]['failure'].startswith('no_list')
    assert decoded['chains'][1]['actions'] is None
    assert decoded['chains'][0]['actions'] == [[2.0, 0.0]] * 5
    assert decoded['prompt_hash'] == result.prompt_hash
    assert json.loads(encode_reasoning(record))['timings_ms']['total'] > 0


def test_a_frame_not_planned_has_the_record_layout_of_a_planned_one() -> None:
    planner = make_planner(ScriptedBackend([STRAIGHT] * 5))
    planned = planner.plan([IMAGE], HISTORY, stamp=10.0).to_record('base_link')
    skipped = planner.not_planned(11.0, 'skipped_no_odometry: none yet').to_record('base_link')
    assert set(skipped) == set(planned)
    decoded = decode_reasoning(encode_reasoning(skipped))
    assert decoded['trajectory'] is None and decoded['chains'] == []
    assert decoded['failure'] == 'skipped_no_odometry: none yet'
    assert (decoded['backend'], decoded['samples']) == (planned['backend'], planned['samples'])


def test_overflowing_trajectories_fail_the_chain_not_the_frame() -> None:
    huge = '[(1e308, 0), (1e308, 0), (1e308, 0), (1e308, 0), (1e308, 0)]'
    planner = make_planner(ScriptedBackend([huge, STRAIGHT]), samples=2,
                           limits_max_speed_mps=100.0)
    planner.limits = dataclasses.replace(planner.limits, max_speed=1e308)  # no limit at all
    result = planner.plan([], HISTORY, 1.0)
    assert result.chains[0].failure.startswith('non_finite')
    assert np.allclose(result.trajectory, integrate_actions([(2.0, 0.0)] * 5, 1.0))


def test_huge_replies_are_cut_in_the_record() -> None:
    reply = 'x' * (RECORD_TEXT_CHARS + 500) + STRAIGHT
    result = make_planner(ScriptedBackend([reply]), method='cot').plan([], HISTORY, 1.0)
    assert result.ok and result.chains[0].text == reply
    text = result.to_record('base_link')['chains'][0]['text']
    assert text.startswith(f'[{500 + len(STRAIGHT)} characters cut] ')
    assert text.endswith(STRAIGHT)


def test_non_finite_stamp_is_a_failure_not_an_exception() -> None:
    result = make_planner(ScriptedBackend([STRAIGHT] * 5)).plan([], HISTORY, float('nan'))
    assert result.failure.startswith('bad_input')
    encode_reasoning(result.to_record('base_link'))


def test_planner_from_odometry_to_plan() -> None:
    states = [EgoState(stamp=100 + i * 0.02, x=0.0, y=0.0, yaw=0.0, speed=3.0, yaw_rate=0.15)
              for i in range(301)]
    history = build_history(states, 106.0)
    result = make_planner(KinematicBackend()).plan([IMAGE], history, 106.0)
    assert np.allclose(result.trajectory, integrate_actions([(3.0, 0.05)] * 5, 1.0))


def test_factory_builds_the_kinematic_backend_and_closes() -> None:
    backend = make_backend(PlannerConfig(backend='kinematic', horizon_steps=7))
    assert isinstance(backend, KinematicBackend) and backend.horizon_steps == 7
    planner = Planner(PlannerConfig(), ScriptedBackend())
    planner.close()
    assert planner.backend.closed


def test_factory_rejects_an_unknown_backend() -> None:
    config = types.SimpleNamespace(backend='llamafile', record_path='')
    with pytest.raises(ValueError, match='kinematic, transformers, openai, recorded'):
        make_backend(config)  # type: ignore[arg-type]


class _Recorder:
    def __init__(self, **kwargs) -> None:
        self.kwargs = kwargs


def test_factory_passes_the_config_to_the_other_backends(monkeypatch) -> None:
    for module, cls in (('transformers_backend', 'TransformersBackend'),
                        ('openai_backend', 'OpenAIBackend'), ('recorded', 'RecordedBackend')):
        fake = types.ModuleType(f'offemma_planner.backends.{module}')
        setattr(fake, cls, _Recorder)
        monkeypatch.setitem(sys.modules, f'offemma_planner.backends.{module}', fake)
    tf = make_backend(PlannerConfig(backend='transformers', model='/models/tiny',
                                    transformers_dtype='float32', transformers_device_map='cpu',
                                    transformers_batch_frames=4))
    assert tf.kwargs == {'model': '/models/tiny', 'dtype': 'float32', 'device_map': 'cpu',
                         'attn_implementation': 'sdpa', 'max_image_pixels': 1003520,
                         'batch_frames': 4, 'batch_window_ms': 50.0}
    oa = make_backend(PlannerConfig(backend='openai', openai_retries=0, openai_use_n=False))
    assert oa.kwargs == {'base_url': 'http://127.0.0.1:8000/v1',
                         'model': 'Qwen/Qwen2.5-VL-7B-Instruct', 'api_key_env': 'OPENAI_API_KEY',
                         'timeout_s': 60.0, 'retries': 0, 'use_n': False,
                         'max_image_pixels': 1003520, 'extra_body': None}
    rec = make_backend(PlannerConfig(backend='recorded', recorded_path='/tmp/r.jsonl'))
    assert rec.kwargs == {'path': '/tmp/r.jsonl'}


def test_record_then_replay_gives_the_same_plans(tmp_path: Path) -> None:
    """record.path wraps any backend; a recorded backend replays it frame for frame."""
    path = tmp_path / 'replies.jsonl'
    recording = make_backend(PlannerConfig(backend='kinematic', record_path=str(path)))
    assert recording.name == 'kinematic'
    planner = Planner(PlannerConfig(), recording)
    stamps = [10.0, 11.0, 12.5]
    first = [planner.plan([IMAGE], HISTORY, s) for s in stamps]
    planner.close()
    assert len(path.read_text().splitlines()) == 5 * len(stamps)
    replay = Planner(PlannerConfig(),
                     make_backend(PlannerConfig(backend='recorded', recorded_path=str(path))))
    for stamp, before in zip(stamps, first, strict=True):
        again = replay.plan([IMAGE], HISTORY, stamp)
        assert again.failure is None
        assert np.array_equal(again.trajectory, before.trajectory)
    missing = replay.plan([IMAGE], HISTORY, 99.0)
    assert missing.failure.startswith('backend_error')


def test_importing_the_core_and_the_kinematic_path_needs_no_torch() -> None:
    code = ('import sys\n'
            'import offemma_planner, offemma_planner.backends\n'
            'from offemma_planner import PlannerConfig\n'
            'offemma_planner.backends.make_backend(PlannerConfig())\n'
            'heavy = [m for m in ("torch", "transformers", "rclpy") if m in sys.modules]\n'
            'assert not heavy, heavy\n')
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)


_REPLY = st.one_of(
    st.text(max_size=200),
    st.lists(st.tuples(st.floats(-5, 20), st.floats(-2, 2)), min_size=0, max_size=7).map(
        lambda pairs: 'Step 4. ' + '[' + ', '.join(f'({v:.3g}, {c:.3g})' for v, c in pairs)
        + ']'),
    st.just(STRAIGHT), st.just(LEFT), st.none())


@settings(max_examples=150, deadline=None)
@given(st.lists(_REPLY, min_size=0, max_size=7), st.sampled_from(['sigma', 'robust']),
       st.sampled_from(['cot-sc', 'cot', 'zero-shot']))
def test_any_replies_give_a_consistent_result(replies: list, rule: str, method: str) -> None:
    planner = make_planner(ScriptedBackend(replies), fusion_rule=rule, method=method)
    result = planner.plan([IMAGE], HISTORY, 1.0)
    assert (result.trajectory is None) == (result.failure is not None)
    assert len(result.chains) == planner.samples
    valid = [c for c in result.chains if c.failure is None]
    assert all(c.trajectory is not None and c.actions is not None for c in valid)
    assert (result.trajectory is not None) == bool(valid)
    if result.trajectory is not None:
        assert result.trajectory.shape == (5, 2)
        assert any(c.kept for c in valid)
        stacked = np.stack([c.trajectory for c in valid])
        assert np.all(result.trajectory >= stacked.min(axis=0) - 1e-9)
        assert np.all(result.trajectory <= stacked.max(axis=0) + 1e-9)
    decode_reasoning(encode_reasoning(result.to_record('base_link')))
