"""offemma-scenario build: case bags that replay, hold their ground truth and rebuild exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from offemma_msgs_py import image_to_numpy, stamp_to_ns
from offemma_msgs_py.legend import load_legend
from offemma_planner.evaluation.bags import index_bags
from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.scoring import ego_ground_truth
from offemma_planner.scenario.builder import camera_for
from offemma_planner.scenario.cli import main as scenario_main
from offemma_planner.scenario.model import load_manifest
from offemma_planner.scenario.sprites import place_in_image
from offemma_planner.scenario.success import score_case, table2
from offemma_planner.scenario.suite import (
    CaseRun,
    score_runs,
    suite_markdown,
    suite_report,
    write_case_plots,
)

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'
OBSTACLES, LABELS = '/offemma/scenario/obstacles', '/offemma/scenario/labels'


def read_case(path: Path) -> dict[str, dict[int, object]]:
    """Messages of a case bag by topic, keyed by header stamp (ns)."""
    out: dict[str, dict[int, object]] = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            header = msg.markers[0].header if conn.topic == OBSTACLES else msg.header
            out.setdefault(conn.topic, {})[stamp_to_ns(header.stamp)] = msg
    return out


def test_suite_has_one_case_per_type_that_replays(suite: Path):
    manifest = load_manifest(suite / 'manifest.yaml')
    assert [c.scene_type for c in manifest.cases] == ['static', 'dynamic', 'sudden']
    lines = (suite / 'manifest.yaml').read_text().split('cases:\n')[1].splitlines()
    assert len(lines) == 3 and all(line.startswith('- {case_id: ') for line in lines)
    for case in manifest.cases:
        index = index_bags([manifest.bag_path(case)])   # the replay's own topics and checks
        assert len(index.frames) == case.frames
        assert index.odometry.t[0] <= index.frames[0].stamp - 1.9
        assert index.odometry.t[-1] >= index.frames[-1].stamp + 3.0
        assert case.decision_frames


@pytest.mark.parametrize('which', ['suite', 'straight_suite'], ids=['ros1', 'mcap'])
def test_rebuild_from_the_manifest_is_bit_for_bit(which: str, request, tmp_path: Path):
    built = request.getfixturevalue(which)
    again = tmp_path / 'again'
    assert scenario_main(['build', str(again), '--manifest', str(built / 'manifest.yaml')]) == 0
    files = sorted(p.relative_to(built) for p in built.rglob('*') if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob('*') if p.is_file())
    assert len(files) > 2
    for name in files:
        assert (built / name).read_bytes() == (again / name).read_bytes(), name


@pytest.mark.parametrize('which', ['suite', 'straight_suite'])
def test_obstacle_is_drawn_where_the_camera_model_projects_it(which: str, request):
    manifest = load_manifest(request.getfixturevalue(which))
    legend = load_legend()
    whole = 0
    kinds_seen = set()
    for case in manifest.cases:
        assert min(case.decision_frames) >= 1   # the warm-up frames come first, never deciding
        # RELLIS-3D's classes: a rock, barrier or pole is terrain, a person or cart may move
        group = 'obstacle' if case.obstacle.kind in ('person', 'walker', 'cart') \
            else 'non_traversable'
        obstacle_id = legend.by_name(group).id
        kinds_seen.add(group)
        path = manifest.bag_path(case)
        index = index_bags([path])
        camera = camera_for(index, manifest.camera_mount, 1.0)
        msgs = read_case(path)
        drawn = 0
        for ns, label_msg in sorted(msgs[LABELS].items()):
            labels = image_to_numpy(label_msg)
            assert set(np.unique(labels)) <= {0, obstacle_id}
            stamp = ns * 1e-9
            pose = tuple(float(v[0]) for v in index.odometry.pose_at(np.array([stamp])))
            placed = place_in_image(camera, case.obstacle, stamp, pose)
            rows, cols = np.nonzero(labels == obstacle_id)
            if placed is None:
                assert len(rows) == 0
                continue
            u0, v0, u1, v1 = placed.box
            clip = (max(u0, 0), max(v0, 0), min(u1, camera.width), min(v1, camera.height))
            if clip[2] <= clip[0] or clip[3] <= clip[1]:
                assert len(rows) == 0
                continue
            assert len(rows), f'{case.case_id}: nothing drawn at {stamp}'
            drawn += 1
            # the sprite's pixels fill its projected box (edge pixels may be transparent)
            assert cols.min() >= clip[0] and cols.max() < clip[2]
            assert rows.min() >= clip[1] and rows.max() < clip[3]
            if clip == placed.box:   # wholly in view: it stands on its ground contact row
                whole += 1
                assert rows.max() >= v1 - 2 and rows.min() <= v0 + 2
                assert cols.min() <= u0 + 3 and cols.max() >= u1 - 4
            marker = msgs[OBSTACLES][ns].markers[0]
            centre = case.obstacle.centre_at(stamp)[0]
            assert (marker.pose.position.x, marker.pose.position.y) == pytest.approx(
                tuple(centre))
            assert marker.header.frame_id == 'odom'
        assert drawn >= 1, case.case_id
    assert len(kinds_seen) == 2 or which == 'straight_suite', kinds_seen
    if which == 'straight_suite':
        assert whole >= 1


def test_sudden_obstacle_appears_only_from_its_onset(suite: Path):
    manifest = load_manifest(suite)
    case = next(c for c in manifest.cases if c.scene_type == 'sudden')
    msgs = read_case(manifest.bag_path(case))
    onset_ns = round(case.obstacle.onset * 1e9)
    stamps = sorted(msgs[LABELS])
    assert len(stamps) == case.frames
    before = [ns for ns in stamps if ns < onset_ns - 1000]
    assert len(before) == case.frames - manifest.settings.sudden_frames
    for ns in stamps:
        visible = bool(np.any(image_to_numpy(msgs[LABELS][ns])))
        marker = msgs[OBSTACLES][ns].markers[0]
        assert visible == (ns not in before)
        assert marker.action == (3 if ns in before else 0)   # DELETEALL before the onset
    assert list(case.decision_frames) == list(range(len(before), case.frames))


def following_the_recorded_path(suite: Path) -> list:
    """What the kinematic backend plans on the arc drive (its constant curvature is the
    recorded path), scored offline with the case scorer."""
    manifest = load_manifest(suite)
    scores = []
    for case in manifest.cases:
        index = index_bags([manifest.bag_path(case)])
        records = []
        for ref in index.frames:
            offsets = np.arange(1, 11) * 0.5
            gt = ego_ground_truth(index.odometry, ref.stamp, offsets[offsets <= 3.0])
            records.append({'index': ref.index, 'stamp': ref.stamp, 'status': 'ok',
                            'failure': None, 'pred': gt.tolist(),
                            'pred_offsets': offsets[offsets <= 3.0].tolist(), 'l2_avg': 0.0})
        scores.append(score_case(case, records, index.odometry, manifest.settings))
    return scores


def test_following_the_recorded_path_hits_every_obstacle(suite: Path):
    rows = {r['scene_type']: r for r in table2(following_the_recorded_path(suite))}
    assert rows['all']['cases'] == 3
    assert rows['all']['success_rate'] == 0.0


def test_obstacles_five_metres_to_the_side_are_all_avoided(tmp_path: Path, source_bag: Path):
    out = tmp_path / 'side'
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          '--cases-per-type', '2', '--lateral-offset', '5',
                          '--image-scale', '0.5']) == 0
    scores = following_the_recorded_path(out)
    assert [s.decision_frames > 0 for s in scores] == [True, True]
    assert table2(scores)[-1]['success_rate'] == 1.0


def test_bags_without_odometry_and_bad_options_are_one_line_errors(tmp_path: Path, capsys):
    no_odom = make_bag(tmp_path / 'no_odom.bag', BagSpec(fmt='ros1', frames=3, width=64,
                                                        height=40, compression='lz4',
                                                        odometry_topic='/elsewhere')).path
    assert scenario_main(['build', str(tmp_path / 'x'), '--from', str(no_odom)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and '/odometry/filtered not found' in err
    assert not (tmp_path / 'x').exists()
    assert scenario_main(['build', str(tmp_path / 'y'), '--from', str(no_odom),
                          '--types', 'static,flying']) == 2
    assert 'flying' in capsys.readouterr().err


def test_an_existing_suite_is_not_overwritten(suite: Path, source_bag: Path, capsys):
    before = (suite / 'manifest.yaml').read_bytes()
    assert scenario_main(['build', str(suite), '--from', str(source_bag)]) == 2
    assert 'already holds a suite' in capsys.readouterr().err
    assert (suite / 'manifest.yaml').read_bytes() == before


def test_person_cases_need_the_frame_they_were_cut_from(tmp_path: Path, source_bag: Path,
                                                       rellis_example: Path, capsys):
    config = yaml.safe_load((REPO_CONFIG / 'scenario.yaml').read_text())
    config['placement']['kinds']['dynamic'] = ['person']
    (tmp_path / 'person.yaml').write_text(yaml.safe_dump(config))
    out = tmp_path / 'people'
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'dynamic',
                          '--cases-per-type', '1', '--config', str(tmp_path / 'person.yaml'),
                          '--person-from', str(rellis_example), '--image-scale', '0.5']) == 0
    case = load_manifest(out).cases[0]
    assert case.obstacle.kind == 'person' and case.person_sha256
    capsys.readouterr()
    assert scenario_main(['build', str(tmp_path / 'again'), '--manifest', str(out)]) == 2
    assert '--person-from' in capsys.readouterr().err
    assert scenario_main(['build', str(tmp_path / 'again'), '--manifest', str(out),
                          '--person-from', str(rellis_example)]) == 0
    assert (out / case.bag).read_bytes() == (tmp_path / 'again' / case.bag).read_bytes()


def test_suite_report_and_plots_from_case_records(suite: Path, tmp_path: Path):
    manifest = load_manifest(suite)
    runs = []
    for case, score in zip(manifest.cases, following_the_recorded_path(suite), strict=True):
        index = index_bags([manifest.bag_path(case)])
        records = [{'index': f.index, 'stamp': f.stamp, 'status': 'ok', 'failure': None,
                    'pred': None, 'pred_offsets': None, 'l2_avg': 0.0} for f in index.frames]
        records[0] = {**records[0], 'pred': [[1.0, 0.0], [2.0, 0.0]],
                      'pred_offsets': [1.5, 3.0]}
        runs.append(CaseRun(case=case, records=records, index=index))
        assert not score.succeeded
    report = suite_report(manifest, suite / 'manifest.yaml', score_runs(manifest, runs))
    assert [r['scene_type'] for r in report['table2']] == ['static', 'dynamic', 'sudden', 'all']
    assert report['table2'][-1]['success_rate'] == 0.0     # no plan is never a success
    assert set(report['table2'][0]) == {
        'scene_type', 'cases', 'cases_succeeded', 'cases_steered', 'cases_stopped',
        'success_rate', 'success_ci95', 'steered_rate', 'stopped_rate', 'frames', 'l2_frames',
        'l2_avg', 'decision_l2_avg', 'failure_rate', 'blind_success_rate'}
    assert report['table2'][-1]['blind_success_rate'] == 0.0
    assert report['scenario']['vehicle']['front_m'] == 0.76
    text = suite_markdown('kinematic', report)
    assert '| kinematic | Static Obstacle | 0.00 | 0.0-79.3 |' in text
    written = write_case_plots(manifest, runs[0], tmp_path)
    assert [p.name for p in written] == ['obstacle_birdseye.png', 'obstacle_camera.png']
