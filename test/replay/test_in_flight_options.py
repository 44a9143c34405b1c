"""What --in-flight K sets on the graph the replay starts."""

from __future__ import annotations

import pytest

from offemma_planner.replay import cli


def _sets(*argv: str) -> tuple[str, ...]:
    args = cli.build_parser().parse_args(['a.bag', '--out', 'out', *argv])
    return cli._in_flight_sets(args, cli._settings(args))


def test_k_frames_in_flight_plan_side_by_side_and_batch_in_the_transformers_backend():
    assert _sets('--in-flight', '8') == (
        'planner_node:max_in_flight=8',
        f'planner_node:history.wait_s={cli.IN_FLIGHT_HISTORY_WAIT_S}',
        'planner_node:transformers.batch_frames=8')


def test_one_frame_in_flight_sets_nothing():
    assert _sets() == ()


def test_the_users_own_settings_win():
    sets = _sets('--in-flight', '4', '--set', 'planner_node:transformers.batch_frames=1',
                 '--set', 'planner_node:history.wait_s=0.5')
    assert sets == ('planner_node:max_in_flight=4',)


def test_batching_stops_at_the_parameters_range():
    assert _sets('--in-flight', '100')[-1] == \
        f'planner_node:transformers.batch_frames={cli.MAX_BATCH_FRAMES}'
    assert cli.MAX_BATCH_FRAMES == 64


def test_frames_in_flight_need_lockstep():
    with pytest.raises(cli.UsageError, match='lockstep'):
        _sets('--in-flight', '2', '--mode', 'rate')
