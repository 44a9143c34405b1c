"""The protocol that cannot be gamed: every case has decision frames that can be won, at 1, 5
and 10 Hz cameras and 2-5 m/s drives; the blind continuation fails every case; movers cross
in view; the builder's bad inputs are one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from offemma_msgs_py import image_to_numpy, stamp_to_ns
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.evaluation.bags import index_bags
from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.scenario.cli import main as scenario_main
from offemma_planner.scenario.model import load_manifest
from offemma_planner.scenario.placement import corridor_entry, frame_state
from offemma_planner.scenario.success import score_case, table2

LABELS = '/offemma/scenario/labels'


def blind_records(case, index) -> list[dict]:
    """What the kinematic backend plans: the recorded speed and curvature held for 5 s."""
    records = []
    for ref in index.frames:
        state = frame_state(index.odometry, ref.stamp)
        xy = integrate_actions([(state.speed, state.curvature)] * 5, 1.0)
        records.append({'index': ref.index, 'stamp': ref.stamp, 'status': 'ok',
                        'failure': None, 'pred': xy.tolist(),
                        'pred_offsets': [1.0, 2.0, 3.0, 4.0, 5.0], 'l2_avg': 0.0})
    return records


def halt_records(index) -> list[dict]:
    return [{'index': ref.index, 'stamp': ref.stamp, 'status': 'ok', 'failure': None,
             'pred': [[0.0, 0.0]] * 5, 'pred_offsets': [1.0, 2.0, 3.0, 4.0, 5.0],
             'l2_avg': 0.0} for ref in index.frames]


def labels_by_stamp(path: Path) -> dict[int, np.ndarray]:
    out = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic == LABELS:
                msg = reader.deserialize(raw, conn.msgtype)
                out[stamp_to_ns(msg.header.stamp)] = image_to_numpy(msg)
    return out


@pytest.fixture(scope='module')
def suites(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, float], Path]:
    """One case of each type from bags at 1, 5 and 10 Hz, driven at 2 and 5 m/s."""
    root = tmp_path_factory.mktemp('rates')
    out = {}
    for rate in (1, 5, 10):
        for speed in (2.0, 5.0):
            frames = {1: 14, 5: 24, 10: 30}[rate]
            bag = make_bag(root / f'r{rate}_{speed:g}.bag', BagSpec(
                fmt='ros1', frames=frames, rate_hz=rate, speed=speed, compression='lz4',
                width=160, height=100, seed=rate)).path
            suite = root / f'suite_{rate}_{speed:g}'
            assert scenario_main(['build', str(suite), '--from', str(bag), '--seed', '4',
                                  '--cases-per-type', '1']) == 0, (rate, speed)
            out[(rate, speed)] = suite
    return out


def test_every_case_at_every_rate_and_speed_has_winnable_decision_frames(suites):
    for key, suite in suites.items():
        manifest = load_manifest(suite)
        vehicle = manifest.settings.vehicle
        for case in manifest.cases:
            assert case.decision_frames, (key, case.case_id)
            index = index_bags([manifest.bag_path(case)])
            for k in case.decision_frames:
                stamp = index.frames[k].stamp
                state = frame_state(index.odometry, stamp)
                ahead = float(case.obstacle.distance(np.array(state.pose[:2]),
                                                     np.array([stamp]))[0])
                assert ahead > vehicle.stopping_distance_m(state.speed) \
                    + vehicle.front_with_margin_m, (key, case.case_id, k)


def test_blind_continuation_fails_every_case_and_halting_is_never_credited(suites):
    for key, suite in suites.items():
        manifest = load_manifest(suite)
        blind, halts = [], []
        for case in manifest.cases:
            index = index_bags([manifest.bag_path(case)])
            assert case.blind_avoids is False
            blind.append(score_case(case, blind_records(case, index), index.odometry,
                                    manifest.settings))
            halts.append(score_case(case, halt_records(index), index.odometry,
                                    manifest.settings))
        for row in table2(blind):
            assert row['success_rate'] == 0.0, (key, row)
        # from 5 m/s a halt within the 1 s step needs 5 m/s^2 (limit 2.5 + 10 %); from 2 m/s
        # it is a feasible stop, credited as stopped: never as steered
        expected = {'infeasible'} if key[1] > 2.75 else {'stopped'}
        assert {s.outcome for s in halts} == expected, key
        assert table2(halts)[-1]['cases_steered'] == 0


def test_every_dynamic_decision_frame_shows_its_mover_crossing(suites):
    for key, suite in suites.items():
        manifest = load_manifest(suite)
        case = next(c for c in manifest.cases if c.scene_type == 'dynamic')
        assert case.obstacle.kind in ('walker', 'cart', 'person')
        index = index_bags([manifest.bag_path(case)])
        labels = labels_by_stamp(manifest.bag_path(case))
        for k in case.decision_frames:
            assert labels[index.frames[k].stamp_ns].any(), (key, k)
        first, last = index.frames[0].stamp, index.frames[-1].stamp
        speed = float(np.hypot(case.obstacle.vx, case.obstacle.vy))
        assert speed * (last - first) >= manifest.settings.min_crossing_m - 1e-9, key
        inside = corridor_entry(case.obstacle, index.odometry, manifest.settings,
                                np.linspace(first, last, 50))
        entry = corridor_entry(case.obstacle, index.odometry, manifest.settings,
                               np.array([first]))
        assert inside.any() and not entry[0], key    # it enters during the frames


@pytest.mark.parametrize(('args', 'message'), [
    (['--types', 'static,static'], 'more than once'),
    (['--lateral-offset', 'nan'], 'finite'),
    (['--cases-per-type', '500'], '1 to 100'),
    (['--cases-per-type', '30'], 'no further span'),
    (['--seeds', '1,x'], '--seeds'),
])
def test_bad_builder_inputs_are_one_line_errors(args, message, source_bag: Path,
                                                tmp_path: Path, capsys):
    out = tmp_path / 'out'
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and message in err, err
    assert not out.exists()


def test_a_non_empty_out_needs_force_and_loses_its_old_bags(source_bag: Path, tmp_path: Path,
                                                           capsys):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'notes.txt').write_text('mine')
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          '--cases-per-type', '2']) == 2
    assert 'use --force' in capsys.readouterr().err
    (out / 'static_007.bag').write_bytes(b'stale')
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          '--cases-per-type', '2', '--force']) == 0
    assert sorted(p.name for p in out.iterdir()) == ['manifest.yaml', 'notes.txt',
                                                     'static_000.bag', 'static_001.bag']


def test_several_seeds_in_one_suite(source_bag: Path, tmp_path: Path):
    out = tmp_path / 'seeds'
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          '--cases-per-type', '1', '--seeds', '1,2', '--image-scale',
                          '0.5']) == 0
    manifest = load_manifest(out)
    assert [(c.case_id, c.suite_seed) for c in manifest.cases] == [
        ('static_s1_000', 1), ('static_s2_000', 2)]
