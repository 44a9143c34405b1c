"""declared_parameters: what `ros2 param describe` shows of each parameter, which start-up
values are converted before they are declared, and which names reach the planner."""

from __future__ import annotations

from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from offemma_msgs_py import topics
from offemma_planner.node.declared_parameters import (
    READ_ONLY_CONSTRAINT,
    PlannerNodeParameters,
    converted_overrides,
    declare_parameters,
    descriptor,
    planner_changes,
    planner_params,
    unknown_overrides,
)
from offemma_planner.node.params import NODE_ONLY_PARAMETERS, planner_node_parameters
from offemma_planner.planning.planner_config import PLANNER_PARAMETERS, PlannerConfig

SPECS = {spec.name: spec for spec in planner_node_parameters()}


def test_a_read_only_parameter_says_why_and_a_settable_one_has_its_range() -> None:
    fixed = descriptor(SPECS['visual_prompt'])
    assert fixed.read_only and fixed.additional_constraints == (
        f'one of: overlay, mask, raw, none; {READ_ONLY_CONSTRAINT}')
    mode = descriptor(SPECS['guard.mode'])   # a settable one lists its choices
    assert not mode.read_only
    assert mode.additional_constraints == 'one of: off, report, chains, stop, steer'
    assert fixed.type == ParameterType.PARAMETER_STRING
    assert fixed.description == SPECS['visual_prompt'].description
    samples = descriptor(SPECS['samples'])
    assert not samples.read_only and samples.additional_constraints == ''
    assert samples.type == ParameterType.PARAMETER_INTEGER
    assert (samples.integer_range[0].from_value, samples.integer_range[0].to_value) == (1, 64)
    wait = descriptor(SPECS['history.wait_s'])
    assert wait.type == ParameterType.PARAMETER_DOUBLE
    assert (wait.floating_point_range[0].from_value,
            wait.floating_point_range[0].to_value) == (0.0, 10.0)
    assert descriptor(SPECS['max_in_flight']).read_only  # a node-only one is described too


def test_only_values_ros_would_refuse_as_the_wrong_type_are_converted() -> None:
    converted = converted_overrides({
        'history.wait_s': 1,                          # an int for a float
        'openai.base_url': ['http://a/v1', 'http://b/v1'],  # a list for a string
        'guard.mode': False,                          # YAML 1.1 read `off` as false
        'samples': 3,                                 # already the right type
        'diagnostics.period_s': 2,                    # a node-only float
        'no.such.parameter': 1,                       # not declared: left alone
    })
    assert converted == {'history.wait_s': 1.0, 'openai.base_url': 'http://a/v1, http://b/v1',
                         'guard.mode': 'off', 'diagnostics.period_s': 2.0}
    assert isinstance(converted['history.wait_s'], float)
    assert converted_overrides({'history.wait_s': 0.5, 'method': 'cot'}) == {}


def test_unknown_names_are_those_neither_declared_nor_rclpys_own() -> None:
    assert unknown_overrides(['samples', 'use_sim_time', 'max_in_flight', 'zz', 'bogus']) \
        == ['bogus', 'zz']
    assert unknown_overrides([]) == []


def test_the_planner_reads_its_own_parameters_and_never_the_nodes() -> None:
    asked: list[str] = []

    def value_of(name: str) -> object:
        asked.append(name)
        return SPECS[name].default

    params = planner_params(value_of)
    assert asked == [spec.name for spec in PLANNER_PARAMETERS]
    assert PlannerConfig.from_params(params) == PlannerConfig()
    node_only = {spec.name for spec in NODE_ONLY_PARAMETERS}
    assert not node_only & set(params)
    assert planner_changes([('samples', 3), ('max_in_flight', 4), ('time_jump.tolerance_s', 2.0),
                            ('guard.mode', 'stop')]) == {'samples': 3, 'guard.mode': 'stop'}


def test_declaring_converts_start_up_values_first_and_names_the_unknown_ones() -> None:
    overrides = {'history.wait_s': Parameter('history.wait_s', value=1),
                 'samples': Parameter('samples', value=3),
                 'bogus': Parameter('bogus', value=1)}
    declared: list[tuple[str, object, bool]] = []

    def declare(name: str, default: object, described: object) -> None:
        assert isinstance(overrides['history.wait_s'].value, float)   # converted first
        declared.append((name, default, described.read_only))  # type: ignore[attr-defined]

    assert declare_parameters(declare, overrides) == ['bogus']
    assert [name for name, _, _ in declared] == list(SPECS)
    assert overrides['history.wait_s'].value == 1.0 and overrides['samples'].value == 3
    assert ('max_in_flight', 1, True) in declared
    assert ('samples', SPECS['samples'].default, False) in declared


def test_node_parameters_are_read_when_asked_by_what_they_are_for() -> None:
    values = {name: spec.default for name, spec in SPECS.items()} | {'use_sim_time': True}
    params = PlannerNodeParameters(values.__getitem__)
    assert params.planner_config() == PlannerConfig()
    assert params.image_topic('raw') == params.image_topic('none') == values['image_topic']
    assert params.image_topic('mask') == topics.SEGMENTATION_MASK
    assert params.image_topic('overlay') == topics.SEGMENTATION_OVERLAY
    values.update({'max_in_flight': 4, 'time_jump.tolerance_s': 2, 'diagnostics.period_s': 5,
                   'diagnostics.warn_age_s': 0.5, 'input_timeout_s': 9})
    assert params.max_in_flight == 4 and params.use_sim_time is True
    assert params.time_jump_tolerance_s == 2.0 and params.diagnostics_period_s == 5.0
    assert params.input_ages_s == (0.5, 9.0)
    assert isinstance(params.time_jump_tolerance_s, float)
