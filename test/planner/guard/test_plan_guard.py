"""The plan guard on hand-built label images: footprints swept along paths, projected through
the camera model, judged by configured classes; and what each guard.mode does to a plan."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from guard_plans import DIRT, GRASS, OBSTACLE, PUDDLE, SKY, plan_of

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_msgs_py.legend import Legend, load_legend
from offemma_msgs_py.reasoning import decode_reasoning, encode_reasoning
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.guard.plan_guard import (
    BELOW_VIEW,
    GuardConfig,
    GuardMode,
    LabelsError,
    PlanGuard,
    Verdict,
    load_guard_config,
)
from offemma_planner.planning.guarded_plan import TALLY_KEYS, GuardTally, guard_plan
from offemma_planner.planning.planner import PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


@pytest.fixture(scope='module')
def legend() -> Legend:
    return load_legend()


@pytest.fixture(scope='module')
def camera() -> CameraModel:
    """The RELLIS camera at half resolution (the same field of view, a quarter the pixels)."""
    return CameraModel.rellis(960, 600)


@pytest.fixture(scope='module')
def ground(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return ground_under_pixels(camera)


def labels_with(ground: tuple[np.ndarray, np.ndarray, np.ndarray],
                *blocks: tuple[int, float, float, float, float]) -> np.ndarray:
    """Grass ground under sky, with (label, x0, x1, y0, y1) rectangles painted on the ground."""
    x, y, on_ground = ground
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    for label, x0, x1, y0, y1 in blocks:
        labels[on_ground & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)] = label
    return labels


def straight(speed: float, steps: int = 5) -> np.ndarray:
    return integrate_actions([(speed, 0.0)] * steps, 1.0)


@pytest.fixture(scope='module')
def guard(legend: Legend) -> PlanGuard:
    return PlanGuard(load_guard_config(), legend)


@pytest.mark.parametrize(('speed', 'step'), [(2.0, 4), (3.0, 3)])
def test_straight_path_into_a_block_at_8_m_is_unsafe_at_the_step_that_reaches_it(
        guard: PlanGuard, camera: CameraModel, ground: tuple, speed: float, step: int) -> None:
    labels = labels_with(ground, (OBSTACLE, 8.0, 9.0, -1.0, 1.0))
    result = guard.check(labels, camera, straight(speed))
    assert result.verdict is Verdict.UNSAFE
    assert result.first_unsafe_step == step
    # the footprint's front (0.76 m + 0.2 m margin ahead of base_link) touches x = 8 m
    reach = 8.0 - (guard.config.front_m + guard.config.margin_m)
    assert result.first_unsafe_distance_m == pytest.approx(reach, abs=guard.config.step_m + 0.1)
    assert result.first_unsafe_t_s == pytest.approx(reach / speed, abs=0.2)
    assert [s.verdict for s in result.steps[:step - 1]] == [Verdict.OK] * (step - 1)
    assert 'obstacle' in result.steps[step - 1].classes
    assert 'obstacle' in result.reason and f'step {step}' in result.reason


def test_path_beside_the_block_is_ok_until_the_footprint_is_wide_enough_to_touch_it(
        legend: Legend, camera: CameraModel, ground: tuple) -> None:
    labels = labels_with(ground, (OBSTACLE, 8.0, 9.0, 1.2, 2.5))
    path = straight(2.5)
    ok = PlanGuard(GuardConfig(), legend).check(labels, camera, path)
    assert ok.verdict is Verdict.OK, ok.reason
    assert ok.traversable_fraction == 1.0
    assert ok.first_unsafe_step is None
    wide = PlanGuard(GuardConfig(half_width_m=1.0, margin_m=0.3), legend)
    assert wide.check(labels, camera, path).verdict is Verdict.UNSAFE


def test_path_that_turns_out_of_the_image_is_unseen(guard: PlanGuard, camera: CameraModel,
                                                     ground: tuple) -> None:
    labels = labels_with(ground)
    turn = integrate_actions([(3.0, 0.35)] * 5, 1.0)
    result = guard.check(labels, camera, turn)
    assert result.verdict is Verdict.UNSEEN
    assert 'outside_image' in result.reason
    assert result.steps[-1].verdict is Verdict.UNSEEN
    assert result.seen_fraction < 0.5


def test_ground_beyond_the_range_is_unseen(legend: Legend, camera: CameraModel,
                                           ground: tuple) -> None:
    labels = labels_with(ground)
    path = straight(5.0)          # 25 m
    assert PlanGuard(GuardConfig(max_range_m=30.0), legend).check(
        labels, camera, path).verdict is Verdict.OK
    short = PlanGuard(GuardConfig(max_range_m=15.0), legend).check(labels, camera, path)
    assert short.verdict is Verdict.UNSEEN
    assert 'beyond_range' in short.steps[-1].classes
    assert [s.verdict for s in short.steps[:2]] == [Verdict.OK, Verdict.OK]


def test_footprint_samples_land_on_the_pixels_the_pinhole_equations_give(
        legend: Legend) -> None:
    # A camera unlike RELLIS: pitched down, off-centre, other intrinsics.
    camera = CameraModel(width=640, height=480, fx=500.0, fy=420.0, cx=330.0, cy=250.0,
                         mount_x=0.5, mount_y=0.1, mount_z=1.2, pitch=0.12)
    config = GuardConfig(half_width_m=0.6, margin_m=0.3, front_m=0.5, step_m=0.5,
                         lateral_points=4, min_unsafe_samples=1)
    guard = PlanGuard(config, legend)
    samples = guard.footprint(np.array([[4.0, 0.0], [8.0, 0.0]]), 1.0)
    # straight along x: rows every 0.5 m up to 8 m + 0.8 m, lateral -0.9 .. 0.9
    front = 19                             # the front-line rows; the base_link lines follow
    rows = samples.valid[0]
    np.testing.assert_allclose(samples.s[0][:front][rows[:front]],
                               [*np.arange(0.0, 8.6, 0.5), 8.8])
    np.testing.assert_allclose(samples.s[0][front:][rows[front:]],   # base_link 0.8 m behind
                               [*np.arange(0.2, 7.8, 0.5), 8.0])
    np.testing.assert_allclose(samples.points[0, front + 12, :, 0], 5.2)   # s 6.0
    np.testing.assert_allclose(samples.points[0, 10, :, 0], 5.0)
    np.testing.assert_allclose(samples.points[0, 10, :, 1], [-0.9, -0.3, 0.3, 0.9])
    assert samples.step[0, 10] == 1        # base_link at 5.0 - 0.8 = 4.2 m: the second step
    assert samples.t_s[0, 10] == pytest.approx(1.05)
    row, col_index = 10, 3                 # ground point (5.0, 0.9)
    dx, dy, mz, p = 5.0 - 0.5, 0.9 - 0.1, 1.2, 0.12
    depth = dx * math.cos(p) + mz * math.sin(p)
    u = 330.0 - 500.0 * dy / depth
    v = 250.0 + 420.0 * (mz * math.cos(p) - dx * math.sin(p)) / depth
    labels = np.full((480, 640), GRASS, dtype=np.uint8)
    labels[int(v), int(u)] = OBSTACLE
    codes = guard.sample_codes(labels, camera, samples)[0][:front]
    assert codes[row, col_index] == OBSTACLE
    assert int((codes == OBSTACLE).sum()) == 1
    # the nearest rows are under the camera's view (below the image's bottom edge)
    assert np.all(codes[0] == BELOW_VIEW)
    assert guard.check(labels, camera, [[4.0, 0.0], [8.0, 0.0]]).first_unsafe_step == 2


def test_a_batch_of_paths_gets_the_verdicts_each_path_gets_alone(
        guard: PlanGuard, camera: CameraModel, ground: tuple) -> None:
    labels = labels_with(ground, (OBSTACLE, 8.0, 9.0, -1.0, 1.0))
    paths = [straight(1.0), straight(3.0), integrate_actions([(3.0, 0.35)] * 5, 1.0),
             straight(2.0, steps=3), None, straight(0.0)]
    batch = guard.check_many(labels, camera, paths)
    alone = [guard.check(labels, camera, p) for p in paths]
    assert [r.to_record() for r in batch] == [r.to_record() for r in alone]
    assert [r.verdict for r in batch] == [Verdict.OK, Verdict.UNSAFE, Verdict.UNSEEN,
                                          Verdict.OK, Verdict.UNSEEN, Verdict.OK]


def test_puddles_are_unsafe_only_when_the_config_says_so(legend: Legend, camera: CameraModel,
                                                         ground: tuple) -> None:
    labels = labels_with(ground, (DIRT, 0.0, 30.0, -1.5, 1.5), (PUDDLE, 9.0, 10.0, -0.5, 0.8))
    path = straight(2.5)
    default = PlanGuard(load_guard_config(), legend).check(labels, camera, path)
    assert default.verdict is Verdict.OK
    assert {'dirt_mud', 'puddle'} <= set(default.steps[3].classes)
    careful = PlanGuard(GuardConfig(unsafe_labels=('non_traversable', 'obstacle', 'puddle')),
                        legend).check(labels, camera, path)
    assert careful.verdict is Verdict.UNSAFE
    assert 'puddle' in careful.reason


def test_no_labels_or_no_trajectory_is_unseen_never_ok(guard: PlanGuard,
                                                       camera: CameraModel) -> None:
    assert guard.check(None, camera, straight(2.0)).verdict is Verdict.UNSEEN
    assert guard.check(np.full((600, 960), GRASS, np.uint8), camera, None).verdict \
        is Verdict.UNSEEN


@pytest.mark.parametrize('bad', [np.zeros((600, 960, 3), np.uint8),
                                 np.zeros((600, 960), np.float32),
                                 np.zeros((300, 480), np.uint8),
                                 np.zeros((0, 0), np.uint8)])
def test_a_broken_labels_image_is_one_clear_error(guard: PlanGuard, camera: CameraModel,
                                                  bad: np.ndarray) -> None:
    with pytest.raises(LabelsError, match='labels') as info:
        guard.check(bad, camera, straight(2.0))
    assert '\n' not in str(info.value)


def test_config_file_and_bad_config(legend: Legend) -> None:
    config = load_guard_config()
    assert config.unsafe_labels == ('non_traversable', 'obstacle')
    assert config.camera_mount['z'] == pytest.approx(0.7)
    with pytest.raises(ValueError, match='unknown key'):
        GuardConfig.from_mapping({'unsafe': ['obstacle']})
    with pytest.raises(ValueError, match='step_m must be > 0'):
        GuardConfig.from_mapping({'sampling': {'step_m': 0}})
    with pytest.raises(ValueError, match='lava not in the legend'):
        PlanGuard(GuardConfig(unsafe_labels=('obstacle', 'lava')), legend)
    with pytest.raises(ValueError, match='both unsafe and unseen'):
        GuardConfig.from_mapping({'unsafe_labels': ['sky'], 'unseen_labels': ['sky']})


# --- guard.mode on a whole plan ------------------------------------------------------------

STRAIGHT = [(2.5, 0.0)] * 5
RIGHT = [(2.5, -0.05)] * 5          # veers into the block on the right


@pytest.fixture(scope='module')
def block_right(ground: tuple) -> np.ndarray:
    return labels_with(ground, (OBSTACLE, 7.0, 9.0, -3.0, -1.2))


def run(plan: PlanResult, guard: PlanGuard, mode: str, labels: np.ndarray | None,
        camera: CameraModel):
    return guard_plan(plan, guard, mode, labels=labels, camera=camera,
                      config=PlannerConfig(method='cot-sc', samples=max(1, len(plan.chains))))


def test_chains_mode_drops_exactly_the_unsafe_chains_and_fuses_the_rest(
        guard: PlanGuard, camera: CameraModel, block_right: np.ndarray) -> None:
    plan = plan_of([STRAIGHT, RIGHT, STRAIGHT, RIGHT, STRAIGHT])
    report = run(plan, guard, 'report', block_right, camera)
    assert [c.verdict for c in report.chains] == [Verdict.OK, Verdict.UNSAFE] * 2 + [Verdict.OK]
    assert report.plan.trajectory is plan.trajectory
    assert report.unsafe_chains == {1, 3}
    guarded = run(plan, guard, 'chains', block_right, camera)
    assert guarded.dropped == (1, 3)
    assert guarded.action == 'chains_dropped'
    np.testing.assert_allclose(guarded.plan.trajectory, integrate_actions(STRAIGHT, 1.0))
    assert [c.kept for c in guarded.plan.chains] == [True, False, True, False, True]
    assert guarded.verdict is report.verdict      # the model's own fused path
    assert guarded.refused is not None and guarded.refused.verdict is Verdict.OK
    assert 'guard' in guarded.plan.timings_ms


def test_chains_mode_with_every_chain_unsafe_publishes_the_stop_plan(
        guard: PlanGuard, camera: CameraModel, block_right: np.ndarray) -> None:
    guarded = run(plan_of([RIGHT] * 5), guard, 'chains', block_right, camera)
    assert guarded.action == 'stop' and guarded.stopped
    assert guarded.dropped == (0, 1, 2, 3, 4)
    assert guarded.verdict is Verdict.UNSAFE and guarded.refused is None
    assert guarded.plan.failure is None
    np.testing.assert_array_equal(guarded.plan.trajectory, np.zeros((5, 2)))
    assert not any(c.kept for c in guarded.plan.chains)


def test_stop_mode_stops_only_an_unsafe_fused_path(guard: PlanGuard, camera: CameraModel,
                                                   block_right: np.ndarray) -> None:
    unsafe = run(plan_of([RIGHT] * 4 + [STRAIGHT]), guard, 'stop', block_right, camera)
    assert unsafe.fused is not None and unsafe.fused.verdict is Verdict.UNSAFE
    assert unsafe.action == 'stop'
    np.testing.assert_array_equal(unsafe.plan.trajectory, np.zeros((5, 2)))
    safe_plan = plan_of([STRAIGHT] * 5)
    safe = run(safe_plan, guard, 'stop', block_right, camera)
    assert safe.action == 'none' and safe.verdict is Verdict.OK
    np.testing.assert_array_equal(safe.plan.trajectory, safe_plan.trajectory)


@pytest.mark.parametrize('mode', ['report', 'chains', 'stop'])
def test_without_labels_every_verdict_is_unseen_and_nothing_is_changed(
        guard: PlanGuard, camera: CameraModel, mode: str) -> None:
    plan = plan_of([RIGHT] * 5)
    guarded = run(plan, guard, mode, None, camera)
    assert guarded.verdict is Verdict.UNSEEN
    assert all(c is not None and c.verdict is Verdict.UNSEEN for c in guarded.chains)
    assert guarded.action == 'none'
    np.testing.assert_array_equal(guarded.plan.trajectory, plan.trajectory)


def test_broken_labels_give_a_diagnostic_and_the_frame_keeps_its_record(
        guard: PlanGuard, camera: CameraModel) -> None:
    plan = plan_of([RIGHT] * 5)
    guarded = run(plan, guard, 'stop', np.zeros((600, 960, 3), np.uint8), camera)
    assert guarded.labels_error is not None and 'shape' in guarded.labels_error
    assert guarded.verdict is Verdict.UNSEEN and guarded.action == 'none'
    record = {**guarded.plan.to_record('base_link'), 'guard': guarded.to_record()}
    decoded = decode_reasoning(encode_reasoning(record))
    assert decoded['guard']['labels_error'] == guarded.labels_error
    assert decoded['guard']['fused']['verdict'] == 'unseen'


def test_off_mode_checks_nothing(guard: PlanGuard, camera: CameraModel,
                                 block_right: np.ndarray) -> None:
    plan = plan_of([RIGHT] * 5)
    guarded = run(plan, guard, GuardMode.OFF, block_right, camera)
    assert guarded.verdict is None and guarded.chains == () and guarded.plan is plan
    assert guarded.unsafe_chains == frozenset()


def test_a_failed_plan_stays_failed(guard: PlanGuard, camera: CameraModel,
                                    block_right: np.ndarray) -> None:
    failed = replace(plan_of([RIGHT]), trajectory=None, failure='no_valid_chain: no_list x1',
                     chains=[])
    guarded = run(failed, guard, 'chains', block_right, camera)
    assert guarded.plan.trajectory is None and guarded.action == 'none'
    assert guarded.verdict is Verdict.UNSEEN


def test_the_bench_runs_and_prints_a_row_per_mode(repo_root: Path) -> None:
    script = repo_root / 'bench' / 'bench_guard.py'
    out = subprocess.run([sys.executable, str(script), '--frames', '4', '--runs', '1',
                          '--width', '480', '--height', '300'], check=True,
                         capture_output=True, text=True, timeout=120).stdout
    rows = {line.split('|')[1].strip(): line.strip('|').split('|')[1:]
            for line in out.splitlines() if line.startswith('| ') and 'guard.mode' not in line}
    assert set(rows) == {'report', 'chains', 'stop', 'steer'}
    for cells in rows.values():
        median, p90 = float(cells[0]), float(cells[1])
        assert 0.0 < median <= p90
        assert sum(int(part.split()[1]) for part in cells[4].split(',')) == 4


def test_the_tally_counts_verdicts_and_says_error_after_a_stop(
        guard: PlanGuard, camera: CameraModel, block_right: np.ndarray) -> None:
    tally = GuardTally()
    assert tally.status()[0] == OK
    tally.add(run(plan_of([STRAIGHT] * 5), guard, 'stop', block_right, camera))
    assert tally.status()[0] == OK
    tally.add(run(plan_of([RIGHT] * 5), guard, 'stop', block_right, camera))
    level, message, values = tally.status()
    assert level == ERROR and message.startswith('stop plan published: obstacle')
    tally.add(run(plan_of([RIGHT] * 5), guard, 'stop', None, camera))
    level, message, values = tally.status()
    assert level == WARN and 'labels missing' in message
    assert {k: values[k] for k in TALLY_KEYS} == {
        'frames_guarded': 3, 'frames_ok': 1, 'frames_unsafe': 1, 'frames_unseen': 1,
        'frames_stopped': 1, 'chains_dropped': 0, 'labels_ok': 2, 'labels_missing': 1,
        'labels_bad': 0, 'frames_kept': 2, 'frames_steered': 0, 'camera_bad': 0}
    tally.add(run(plan_of([RIGHT] * 5), guard, 'off', block_right, camera))
    assert tally.counts['frames_guarded'] == 3


def test_the_footprint_is_the_vehicle_specs(tmp_path: Path) -> None:
    """One vehicle spec: the guard's rectangle comes from vehicle_file, and a footprint of
    its own in guard.yaml is refused rather than silently differing from the scorer's."""
    vehicle = tmp_path / 'vehicle.yaml'
    vehicle.write_text('footprint: {front_m: 1.1, rear_m: 0.5, half_width_m: 0.9, margin_m: 0.1}\n')
    guard = tmp_path / 'guard.yaml'
    guard.write_text(f'vehicle_file: {vehicle}\n')
    config = load_guard_config(guard)
    assert (config.half_width_m, config.front_m, config.margin_m) == (0.9, 1.1, 0.1)
    guard.write_text('footprint: {half_width_m: 0.7}\n')
    with pytest.raises(ValueError, match='vehicle spec'):
        load_guard_config(guard)


def test_a_turning_plan_is_swept_along_its_arcs_not_its_chords(legend: Legend) -> None:
    """A plan is points a second apart; the vehicle (and the scenario scorer) drives the arc
    between two of them, which at 3 m/s and 0.3 1/m runs 0.34 m outside the chord. The
    footprint's outer edge half way along the second arc is sampled."""
    config = GuardConfig()
    path = integrate_actions([(3.0, 0.3)] * 5, 1.0)        # a left turn
    halves = integrate_actions([(3.0, 0.3)] * 10, 0.5)     # the same drive every 0.5 s
    middle, heading = halves[2], 0.3 * 3.0 * 1.5           # half way through the second second
    half = config.half_width_m + config.margin_m
    edge = middle + half * np.array([math.sin(heading), -math.cos(heading)])  # right: outside
    samples = PlanGuard(config, legend).footprint(path, 1.0)
    points = samples.points[0][samples.valid[0]].reshape(-1, 2)
    nearest = float(np.hypot(*(points - edge).T).min())
    across = 2.0 * half / (config.lateral_points - 1)
    assert nearest <= math.hypot(across, config.step_m) / 2.0 + 0.02, nearest
