"""Table 2 layout in report.md, and the obstacle plots."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from test_success import SETTINGS, STRAIGHT, SWERVE, case, record, straight_track

from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.plots import plot_obstacle_birdseye, save_obstacle_overlay
from offemma_planner.scenario.success import birdseye_panel, footprint_outline, score_case
from offemma_planner.scenario.success import table2 as table2_rows


def scores():
    track = straight_track()
    return [score_case(case(), [record(i, SWERVE, l2=1.25) for i in range(3)], track,
                       SETTINGS),
            score_case(case(), [record(i, STRAIGHT, l2=0.5) for i in range(3)], track,
                       SETTINGS)]


def test_table2_layout():
    text = rep.table2([('COT-SC kinematic / constant-velocity-curvature',
                        table2_rows(scores()))])
    lines = text.splitlines()
    assert lines[0] == ('| Backend / model | Scene Type | Success Rate(%) | 95% CI | Steered(%) '
                        '| Stopped(%) | L2(m) Avg | Decision L2(m) | Failure Rate(%) | Cases '
                        '| Frames |')
    assert lines[2] == ('| COT-SC kinematic / constant-velocity-curvature | Static Obstacle | '
                        '50.00 | 9.5-90.5 | 50.00 | 0.00 | - | 0.88 | 0.00 | 1/2 | 6 |')
    assert lines[3].startswith('|  | All | 50.00 | 9.5-90.5 |')
    cases = rep.table2_cases([s.to_dict() for s in scores()]).splitlines()
    assert cases[2] == '| static_000 | static | rock | steered | 3/3 | 3 | - | steered x3 |'
    assert cases[3] == ('| static_000 | static | rock | collision | 0/3 | 3 | - '
                        '| collision x3 |')


def test_obstacle_plots(tmp_path: Path):
    track = straight_track()
    panels = [birdseye_panel(case(), record(0, plan), track, SETTINGS)
              for plan in (STRAIGHT, SWERVE)]
    assert [p['success'] for p in panels] == [False, True]
    # the footprint is drawn in the ego frame: the rock 6 m ahead (x = 12 in odom, 6 at T0)
    centre = np.mean(np.asarray(panels[0]['footprints'][0]), axis=0)
    assert np.allclose(centre, [6.0, 0.0], atol=0.05)
    out = plot_obstacle_birdseye(panels, tmp_path / 'birdseye.png')
    assert out is not None and cv2.imread(str(out)) is not None
    camera = CameraModel.rellis(320, 200)
    rgb = np.zeros((200, 320, 3), dtype=np.uint8)
    outline = footprint_outline(case(), 100.0) - np.array([6.0, 0.0])   # ego frame at T0
    image = cv2.imread(str(save_obstacle_overlay(rgb, camera, record(0, STRAIGHT), outline,
                                                 tmp_path / 'camera.png')))
    assert image is not None and (image[:, :, 1] > 150).sum() > 20   # the yellow outline


def test_the_birdseye_sweep_is_the_scorers_rectangle() -> None:
    """The plot shades the vehicle spec's rectangle turned with the plan, not a disc: a
    sample heading left (pi/2) puts the front corners ahead of it on +y."""
    from offemma_planner.evaluation.plots import _swept_boxes

    panel = birdseye_panel(case(), record(0, SWERVE), straight_track(), SETTINGS)
    box = panel['vehicle_box']
    vehicle = SETTINGS.vehicle
    assert box == [vehicle.front_with_margin_m, vehicle.rear_with_margin_m,
                   vehicle.half_width_with_margin_m]
    assert len(panel['sweep_heading']) == len(panel['sweep'])
    outline, = _swept_boxes(np.array([[1.0, 2.0]]),
                            {'vehicle_box': [1.0, 0.5, 0.4], 'sweep_heading': [math.pi / 2]})
    assert np.allclose(outline[0], [1.0 - 0.4, 2.0 + 1.0])   # front-left corner
    assert np.allclose(outline[2], [1.0 + 0.4, 2.0 - 0.5])   # rear-right corner
