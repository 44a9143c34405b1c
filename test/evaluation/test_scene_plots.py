"""The camera model and the rendered scene agree with the odometry; plots are drawn."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from offemma_planner.evaluation.drives import Drive
from offemma_planner.evaluation.make_bag import _track
from offemma_planner.evaluation.plots import (
    draw_paths_on_image,
    plot_birdseye,
    plot_l2_over_time,
    save_camera_overlay,
)
from offemma_planner.evaluation.scene import GRASS, CameraModel, SceneRenderer, SceneSpec
from offemma_planner.evaluation.scoring import OdometryTrack, ego_ground_truth

TRAVERSABLE_IDS = {1, 3, 10, 23, 31, 33}    # dirt, grass, asphalt, concrete, puddle, mud


def test_projection_of_ground_points():
    cam = CameraModel.rellis()
    uv, ok = cam.project(np.array([[10.0, 0.0, 0.0], [10.0, 2.0, 0.0], [-5.0, 0.0, 0.0],
                                   [1000.0, 0.0, 0.7]]))
    assert ok.tolist() == [True, True, False, True]
    assert abs(uv[0, 0] - cam.cx) < 1e-9 and uv[0, 1] > cam.cy      # below the horizon
    assert uv[1, 0] < uv[0, 0]                                      # left is left
    assert abs(uv[3, 1] - cam.cy) < 1.0                             # camera height: horizon
    # scaled intrinsics keep the geometry
    small = CameraModel.rellis(480, 300)
    uv_small, _ = small.project(np.array([[10.0, 1.0, 0.0]]))
    np.testing.assert_allclose(uv_small[0] * 4, cam.project(np.array([[10.0, 1.0, 0.0]]))[0][0],
                               rtol=1e-9)


def test_the_drive_is_on_the_track_the_camera_sees():
    # the future path of the vehicle, projected into its own rendered view, lies on the
    # track (not grass): the images and the odometry tell the same story
    drive = Drive('s-curve', speed=3.0, curvature=0.1, period_s=8.0, duration_s=12.0)
    cam = CameraModel.rellis(480, 300)
    renderer = SceneRenderer(cam, SceneSpec(track_xy=_track(drive), seed=1))
    t = np.arange(0.0, 12.0, 0.02)
    s = drive.sample(t)
    track = OdometryTrack(t=t, x=s.x, y=s.y, yaw=s.yaw)
    for stamp in (1.0, 3.0, 5.0):
        x, y, yaw = (float(v[0]) for v in track.pose_at(np.array([stamp])))
        image = renderer.render(x, y, yaw)
        future = ego_ground_truth(track, stamp, np.arange(1.0, 3.01, 0.1))
        uv, ok = cam.project(np.hstack([future, np.zeros((len(future), 1))]))
        inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] < 480) & (uv[:, 1] >= 0) & (uv[:, 1] < 300)
        pixels = image[uv[inside, 1].astype(int), uv[inside, 0].astype(int)]
        on_grass = np.all(pixels == GRASS, axis=1).mean()
        assert inside.sum() > 10
        assert on_grass < 0.1, (stamp, on_grass)
        # and 3.5 m to either side is mostly grass
        wide = ego_ground_truth(track, stamp, np.arange(1.0, 6.01, 0.1))
        side = np.vstack([wide + np.array([0.0, 3.5]), wide - np.array([0.0, 3.5])])
        uv_side, ok_side = cam.project(np.hstack([side, np.zeros((len(side), 1))]))
        keep = ok_side & (uv_side[:, 0] >= 0) & (uv_side[:, 0] < 480) & \
            (uv_side[:, 1] >= 0) & (uv_side[:, 1] < 300)
        side_pixels = image[uv_side[keep, 1].astype(int), uv_side[keep, 0].astype(int)]
        assert keep.sum() > 5
        assert np.all(side_pixels == GRASS, axis=1).mean() > 0.5


def test_paths_drawn_into_the_real_rellis_frame(rellis_example: Path, tmp_path: Path):
    # the RELLIS camera (intrinsics of its camera_info, 0.7 m above base_link): ground points
    # 5-40 m ahead fall on the traversable ground of the real frame, where the path is drawn
    fx, fy, cx, cy = (float(v) for v in
                      (rellis_example / 'camera_info.txt').read_text().split())
    cam = CameraModel(fx=fx, fy=fy, cx=cx, cy=cy)
    bgr = cv2.imread(str(rellis_example / 'frame000104-1581624663_149.jpg'))
    labels = cv2.imread(str(rellis_example / 'frame000104-1581624663_149.png'),
                        cv2.IMREAD_UNCHANGED)
    ahead = np.array([[d, 0.0, 0.0] for d in (5.0, 8.0, 12.0, 20.0, 40.0)])
    uv, ok = cam.project(ahead)
    assert ok.all()
    hit = labels[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    assert set(hit.tolist()) <= TRAVERSABLE_IDS
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    pred = [[3.0 * k, 0.0] for k in range(1, 6)]
    drawn = draw_paths_on_image(rgb, cam, pred, gt=[[3.0 * k, 0.3 * k] for k in range(1, 6)])
    changed = np.any(drawn != rgb, axis=2)
    rows = np.nonzero(changed.any(axis=1))[0]
    assert rows.min() > cy and rows.max() == rgb.shape[0] - 1     # on the ground, to the bottom
    red = (drawn[..., 0] > 200) & (drawn[..., 1] < 80) & (drawn[..., 2] < 80) & changed
    assert red.sum() > 1000
    out = save_camera_overlay(rgb, cam, {'index': 104, 'status': 'ok', 'l2_avg': 0.5,
                                         'pred': pred}, tmp_path / 'fig4.png')
    assert cv2.imread(str(out)).shape == rgb.shape


def test_birdseye_and_l2_plots(tmp_path: Path):
    records = [{'index': i, 't_rel': 0.1 * i, 'status': 'ok' if i % 3 else 'failure',
                'l2_avg': 0.1 * i if i % 3 else None,
                'l2': {'l2_1s': 0.1, 'l2_2s': 0.2, 'l2_3s': 0.3} if i % 3 else None,
                'pred': [[k, 0.1 * k] for k in range(1, 6)] if i % 3 else None,
                'chains': [[[k, 0.2 * k] for k in range(1, 6)]],
                'gt_path': [[0.5 * k, 0.0] for k in range(1, 11)]} for i in range(8)]
    assert plot_birdseye(records, tmp_path / 'bev.png', count=4).stat().st_size > 1000
    assert plot_l2_over_time(records, tmp_path / 'l2.png', (1.0, 2.0, 3.0)).stat().st_size > 1000
    assert plot_birdseye([], tmp_path / 'none.png') is None
