"""PlannerConfig and PLANNER_PARAMETERS agree with config/offemma.params.yaml and validate."""

from __future__ import annotations

import pytest

from offemma_msgs_py.config import load_node_params
from offemma_planner import PLANNER_PARAMETERS, PlannerConfig


@pytest.fixture(scope='module')
def file_params() -> dict:
    return load_node_params('planner_node')


def test_every_parameter_is_in_the_file_with_its_default(file_params: dict) -> None:
    # The file may also hold parameters only the node reads (node_params.py); the planner
    # core's own must all be there, with the same value and type.
    for spec in PLANNER_PARAMETERS:
        assert spec.name in file_params, spec.name
        assert file_params[spec.name] == spec.default, spec.name
        assert type(file_params[spec.name]) is type(spec.default), spec.name


def test_declared_parameters_unpack_and_describe() -> None:
    for name, default, description, value_range in PLANNER_PARAMETERS:
        assert description and isinstance(name, str)
        if value_range is not None:
            low, high = value_range
            assert low <= default <= high, name
    assert len({spec.name for spec in PLANNER_PARAMETERS}) == len(PLANNER_PARAMETERS)


def test_from_the_file_equals_the_defaults(file_params: dict) -> None:
    config = PlannerConfig.from_params(file_params)
    assert config == PlannerConfig()
    assert config.to_params() == {s.name: s.default for s in PLANNER_PARAMETERS}
    assert PlannerConfig.from_params(config.to_params()) == config


def test_values_are_read_and_coerced() -> None:
    config = PlannerConfig.from_params({'method': 'cot', 'samples': 9, 'fusion.eps': 0,
                                        'horizon.dt_s': 2, 'openai.use_n': False,
                                        'use_sim_time': True})
    assert config.method == 'cot' and config.samples == 9
    assert config.effective_samples == 1
    assert isinstance(config.fusion_eps, float) and config.horizon_dt_s == 2.0
    assert config.openai_use_n is False
    assert PlannerConfig(method='cot-sc', samples=7).effective_samples == 7
    assert PlannerConfig(visual_prompt='raw').uses_legend is False
    assert config.get('horizon.dt_s') == 2.0


@pytest.mark.parametrize(('params', 'message'), [
    ({'method': 'beam'}, 'parameter method'),
    ({'samples': 0}, 'parameter samples'),
    ({'samples': 2.5}, 'parameter samples must be an integer'),
    ({'samples': True}, 'parameter samples must be an integer'),
    ({'fusion.rule': 'median'}, 'parameter fusion.rule'),
    ({'fusion.eps': -0.1}, 'parameter fusion.eps'),
    ({'horizon.steps': 0}, 'parameter horizon.steps'),
    ({'horizon.dt_s': 0.0}, 'parameter horizon.dt_s'),
    ({'history.step_s': float('nan')}, 'parameter history.step_s'),
    ({'backend': 'llamafile'}, 'parameter backend'),
    ({'visual_prompt': 'thermal'}, 'parameter visual_prompt'),
    ({'generation.top_p': 0.0}, 'parameter generation.top_p'),
    ({'generation.temperature': 'hot'}, 'parameter generation.temperature must be a number'),
    ({'openai.use_n': 'yes'}, 'parameter openai.use_n must be true or false'),
    ({'model': 7}, 'parameter model must be a string'),
    ({'limits.min_speed_mps': 5.0, 'limits.max_speed_mps': 2.0}, 'limits.min_speed_mps'),
    ({'backend': 'recorded'}, 'recorded.path'),
    ({'transformers.dtype': 'int4'}, 'parameter transformers.dtype'),
])
def test_bad_values_name_the_parameter(params: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlannerConfig.from_params(params)


def test_unknown_names() -> None:
    params = {'samples': 3, 'fusion.rul': 'robust', 'use_sim_time': False,
              'qos_overrides./odom.subscription.depth': 5}
    assert PlannerConfig.unknown_params(params) == ['fusion.rul']
    assert PlannerConfig.from_params(params).samples == 3
    with pytest.raises(ValueError, match=r'fusion\.rul'):
        PlannerConfig.from_params(params, strict=True)
    with pytest.raises(KeyError):
        PlannerConfig().get('nope')


def test_openai_extra_body_is_json_object_or_refused() -> None:
    from offemma_planner.backends import make_backend
    from offemma_planner.planning.planner_config import PlannerConfig as Config

    config = Config.from_params({'backend': 'openai', 'openai.extra_body': '{"top_k": 0}'})
    assert make_backend(config).extra_body == {'top_k': 0}
    for bad in ('{"top_k": ', '[1, 2]', "__import__('os')"):
        with pytest.raises(ValueError, match=r'openai\.extra_body'):
            Config.from_params({'openai.extra_body': bad})


def test_node_only_parameters_are_in_the_file_with_their_defaults(file_params: dict) -> None:
    from offemma_planner.node.params import NODE_ONLY_PARAMETERS

    for spec in NODE_ONLY_PARAMETERS:
        assert file_params.get(spec.name) == spec.default, spec.name
    declared = {s.name for s in PLANNER_PARAMETERS} | {s.name for s in NODE_ONLY_PARAMETERS}
    assert set(file_params) <= declared, set(file_params) - declared
