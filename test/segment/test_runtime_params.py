"""segment_node's run-time parameters: which they are, how a change is checked and staged."""

from __future__ import annotations

from offemma_segment.pipeline import PipelineConfig
from offemma_segment.runtime_params import RUNTIME_PARAMETERS, RuntimeChange
from offemma_segment.segment_params import PARAMETERS


def test_the_runtime_ones_are_parameters_and_the_model_and_topics_are_not_among_them() -> None:
    assert RUNTIME_PARAMETERS.issubset(PARAMETERS)
    for name in ('image_topic', 'image_transport', 'input_qos', 'legend_file', 'queue_size',
                 'oracle_labels_topic', 'diagnostics.period_s', 'autostart', 'opencv_threads'):
        assert name not in RUNTIME_PARAMETERS
    assert not any(name.startswith('stage1.') for name in RUNTIME_PARAMETERS)


def test_a_pipeline_change_is_staged_as_a_checked_config() -> None:
    change = RuntimeChange()
    current = PipelineConfig()
    assert change.check({'overlay.alpha': 0.8, 'stage2.enabled': False}, current) is None
    staged = change.take()
    assert staged is not None and staged.overlay_alpha == 0.8 and not staged.stage2_enabled
    assert staged.stage1_backend == current.stage1_backend and current.overlay_alpha == 0.5
    assert change.take() is None


def test_values_out_of_range_or_of_the_wrong_type_are_refused() -> None:
    change = RuntimeChange()
    assert 'out of range' in (change.check({'overlay.alpha': 1.5}, PipelineConfig()) or '')
    assert 'takes an integer' in (change.check({'stage2.clusters': 'many'}, None) or '')
    assert change.take() is None
    assert change.check({'stage2.clusters': 3}, PipelineConfig()) is None


def test_node_values_and_other_names_stage_no_config() -> None:
    change = RuntimeChange()
    assert change.check({'oracle_wait_s': 0.5, 'use_sim_time': True}, PipelineConfig()) is None
    assert change.take() is None
    assert change.check({'overlay.names': False}, None) is None   # unconfigured: kept only
    assert change.take() is None
