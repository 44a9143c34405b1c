"""What --in-flight K and lockstep pacing set on the graph the replay starts."""

from __future__ import annotations

import pytest

from offemma_planner.replay import cli


def _sets(*argv: str) -> tuple[str, ...]:
    args = cli.build_parser().parse_args(['a.bag', '--out', 'out', *argv])
    return cli._in_flight_sets(args, cli._settings(args))


def test_k_frames_in_flight_plan_side_by_side_and_batch_in_the_transformers_backend():
    assert _sets('--in-flight', '8') == (
        'planner_node:max_in_flight=8',
        'segment_node:queue_size=8',
        f'planner_node:history.wait_s={cli.IN_FLIGHT_HISTORY_WAIT_S}',
        'planner_node:transformers.batch_frames=8')


def test_one_frame_in_flight_sets_nothing():
    assert _sets() == ()


def test_the_users_own_settings_win():
    sets = _sets('--in-flight', '4', '--set', 'planner_node:transformers.batch_frames=1',
                 '--set', 'planner_node:history.wait_s=0.5',
                 '--set', 'segment_node:queue_size=2')
    assert sets == ('planner_node:max_in_flight=4',)


def _segment_queue(*argv: str) -> int:
    args = cli.build_parser().parse_args(['a.bag', '--out', 'out', *argv])
    return cli._settings(args).runner.segment_queue


def test_the_replay_waits_on_the_segment_node_unless_it_keeps_every_frame_sent():
    # the replay sends K frames ahead without waiting only where it set the queue itself
    assert _segment_queue('--in-flight', '8') == 8
    assert _segment_queue() == 1
    assert _segment_queue('--in-flight', '8', '--external-graph') == 1
    assert _segment_queue('--in-flight', '8', '--set', 'segment_node:queue_size=8') == 1
    assert _segment_queue('--in-flight', '100') == cli.MAX_SEGMENT_QUEUE == 64


def test_batching_stops_at_the_parameters_range():
    sets = _sets('--in-flight', '100')
    assert sets[-1] == f'planner_node:transformers.batch_frames={cli.MAX_BATCH_FRAMES}'
    assert f'segment_node:queue_size={cli.MAX_SEGMENT_QUEUE}' in sets
    assert cli.MAX_BATCH_FRAMES == 64


def test_frames_in_flight_need_lockstep():
    with pytest.raises(cli.UsageError, match='lockstep'):
        _sets('--in-flight', '2', '--mode', 'rate')


def _lockstep_sets(*argv: str) -> tuple[str, ...]:
    args = cli.build_parser().parse_args(['a.bag', '--out', 'out', *argv])
    return cli._lockstep_sets(args, cli._settings(args))


def test_a_lockstep_replay_has_its_planner_wait_for_odometry_past_each_stamp():
    wait = ('planner_node:history.wait_past_stamp=true',)
    assert _lockstep_sets() == wait
    assert _lockstep_sets('--in-flight', '4') == wait
    assert _lockstep_sets('--mode', 'rate') == ()          # odometry on the bag's timeline
    assert _lockstep_sets('--external-graph') == ()        # its own parameters
    assert _lockstep_sets('--set', 'planner_node:history.wait_past_stamp=false') == ()
