"""Plots of a replay (matplotlib, Agg): bird's-eye views, L2 over time, paths in the image.

The camera overlay is the paper's Fig. 4: the fused path (and the chains, and the ground
truth) drawn into the camera image through the camera intrinsics and the camera-to-base_link
mount of camera.CameraModel.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from offemma_planner.backends.png import encode_png
from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation.guard_grids import UNSAFE_AT
from offemma_planner.evaluation.scoring import horizon_key


def _figure(**kwargs: Any) -> Any:
    """A matplotlib Figure drawn by Agg, without pyplot's global state (so that a suite can
    draw one case's plots on a thread while it replays the next), imported at the first
    plot: 0.8 s that a replay would otherwise spend before its graph starts."""
    from matplotlib.figure import Figure  # noqa: PLC0415 - see the docstring
    return Figure(**kwargs)


def _xy(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float).reshape(-1, 2)
    return arr if len(arr) else None


def _with_origin(xy: np.ndarray) -> np.ndarray:
    return np.vstack([np.zeros((1, 2)), xy])


def sample_records(records: Sequence[dict[str, Any]], count: int) -> list[dict[str, Any]]:
    """Up to `count` records spread evenly over the run."""
    if len(records) <= count:
        return list(records)
    picks = np.linspace(0, len(records) - 1, count).round().astype(int)
    return [records[i] for i in sorted(set(picks.tolist()))]


def _panel_grid(count: int) -> tuple[Any, list[Any]]:
    """A figure of `count` bird's-eye panels, three a row; the unused cells blank."""
    cols = min(3, count)
    rows = (count + cols - 1) // cols
    fig = _figure(figsize=(4.2 * cols, 4.6 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    cells = list(axes.ravel())
    for ax in cells[count:]:
        ax.axis('off')
    return fig, cells[:count]


def _save_panels(fig: Any, axes: list[Any], path: Path) -> Path:
    """Bird's-eye panels finished alike (equal axes, grid, labels, one legend) and saved."""
    for ax in axes:
        ax.set_aspect('equal', adjustable='datalim')
        ax.grid(True, alpha=0.3)
        ax.set_xlabel('-y (m, right)')
        ax.set_ylabel('x (m, forward)')
    axes[0].legend(fontsize=8, loc='upper left')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def plot_birdseye(records: Sequence[dict[str, Any]], path: Path, count: int = 6) -> Path | None:
    """Ground truth, fused path and chains of sampled frames, x forward up, y left to the left."""
    chosen = sample_records([r for r in records if r.get('gt_path')], count)
    if not chosen:
        return None
    fig, axes = _panel_grid(len(chosen))
    for ax, rec in zip(axes, chosen, strict=False):
        gt = _xy(rec.get('gt_path'))
        if gt is not None:
            g = _with_origin(gt)
            ax.plot(-g[:, 1], g[:, 0], color='tab:green', lw=2.5, label='ground truth')
        for chain in rec.get('chains') or []:
            c = _xy(chain)
            if c is not None:
                c = _with_origin(c)
                ax.plot(-c[:, 1], c[:, 0], color='tab:gray', lw=0.8, alpha=0.7)
        pred = _xy(rec.get('pred'))
        if pred is not None:
            p = _with_origin(pred)
            ax.plot(-p[:, 1], p[:, 0], 'o-', color='tab:red', lw=2, ms=3, label='fused plan')
        ax.plot([0], [0], marker='^', color='k', ms=8)
        status = rec.get('status')
        l2 = rec.get('l2_avg')
        title = f'#{rec.get("index")} t={rec.get("t_rel", 0.0):.1f}s {status}'
        if l2 is not None:
            title += f' L2avg={l2:.2f}m'
        ax.set_title(title, fontsize=9)
    return _save_panels(fig, axes, path)


def plot_l2_over_time(records: Sequence[dict[str, Any]], path: Path,
                      horizons: Sequence[float]) -> Path | None:
    """Point L2 per horizon against time in the bag; failures marked at the bottom."""
    scored = [r for r in records if r.get('status') != 'no_gt']
    if not scored:
        return None
    fig = _figure(figsize=(9, 4))
    ax = fig.subplots()
    t = np.array([r.get('t_rel', 0.0) for r in scored])
    for h in horizons:
        key = horizon_key('l2', h)
        values = np.array([(r.get('l2') or {}).get(key, np.nan) for r in scored], dtype=float)
        ax.plot(t, values, '.-', label=f'L2 @ {h:g} s')
    failed = [r.get('t_rel', 0.0) for r in scored if r.get('status') == 'failure']
    if failed:
        ax.plot(failed, np.zeros(len(failed)), 'x', color='tab:red', ms=8, label='failure')
    ax.set_xlabel('time in bag (s)')
    ax.set_ylabel('L2 (m)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def _densify(xy: np.ndarray, step_m: float = 0.1) -> np.ndarray:
    points = _with_origin(xy)
    out = [points[0]]
    for a, b in itertools.pairwise(points):
        n = max(1, int(np.linalg.norm(b - a) / step_m))
        out.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.array(out)


def draw_paths_on_image(rgb: np.ndarray, camera: CameraModel, pred: Any, gt: Any = None,
                        chains: Sequence[Any] = ()) -> np.ndarray:
    """A copy of the image with the paths drawn on the ground plane (z = 0 in base_link)."""
    image = np.ascontiguousarray(rgb.copy())
    scale = max(1, round(image.shape[1] / 640))

    def draw(xy_value: Any, colour: tuple[int, int, int], width: int) -> None:
        xy = _xy(xy_value)
        if xy is None:
            return
        dense = _densify(xy)
        uv, ok = camera.project(np.hstack([dense, np.zeros((len(dense), 1))]))
        pts = uv[ok]
        if len(pts) >= 2:
            cv2.polylines(image, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], False,
                          colour, width * scale, lineType=cv2.LINE_AA)

    for chain in chains:
        draw(chain, (200, 200, 200), 1)
    draw(gt, (40, 220, 60), 2)
    draw(pred, (235, 40, 40), 3)
    return image


def save_camera_overlay(rgb: np.ndarray, camera: CameraModel, record: dict[str, Any],
                        path: Path) -> Path:
    """The paper's Fig. 4 for one frame: fused plan (red), chains (grey), truth (green)."""
    image = draw_paths_on_image(rgb, camera, record.get('pred'), record.get('gt_path'),
                                record.get('chains') or [])
    label = f'#{record.get("index")} {record.get("status")}'
    if record.get('l2_avg') is not None:
        label += f'  L2avg {record["l2_avg"]:.2f} m'
    size = image.shape[1] / 1600
    cv2.putText(image, label, (int(20 * size + 5), int(50 * size + 15)),
                cv2.FONT_HERSHEY_SIMPLEX, max(0.4, size), (255, 255, 255), max(1, int(2 * size)),
                cv2.LINE_AA)
    return _write_png(image, path)


def _write_png(rgb: np.ndarray, path: Path) -> Path:
    """A camera-size PNG with the model image's encoder: about 70 ms at 1920x1200 against
    OpenCV's 180, and the overlays are drawn while frames are in flight."""
    Path(path).write_bytes(encode_png(rgb))
    return path


def _swept_boxes(sweep: np.ndarray, panel: dict[str, Any]) -> list[np.ndarray]:
    """The vehicle's footprint rectangle (front, rear, half-width with margin: the scorer's)
    at each swept sample, turned with the plan's heading; a disc of clearance_m where a
    panel has no rectangle."""
    box, heading = panel.get('vehicle_box'), panel.get('sweep_heading')
    if box is None or heading is None or len(heading) != len(sweep):
        radius = float(panel.get('clearance_m', 0.0))
        angles = np.linspace(0.0, 2.0 * np.pi, 17)
        circle = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
        return [circle + point for point in sweep]
    front, rear, half = (float(v) for v in box)
    corners = np.array([[front, half], [-rear, half], [-rear, -half], [front, -half]])
    outlines = []
    for point, yaw in zip(sweep, heading, strict=True):
        c, s = np.cos(yaw), np.sin(yaw)
        outlines.append(point + corners @ np.array([[c, s], [-s, c]]))
    return outlines


GRID_FREE, GRID_UNSAFE = '#dcefd2', '#f08080'   # light green, light red
GRID_MARGIN_M = 4.0


def _panel_window(panel: dict[str, Any]) -> tuple[float, float, float, float]:
    """(x_lo, x_hi, y_lo, y_hi) in the ego frame around what the panel draws, with a margin."""
    shapes = [panel.get('recorded'), panel.get('sweep'), *(panel.get('footprints') or [])]
    points = [xy for xy in (_xy(v) for v in shapes) if xy is not None]
    every = np.vstack([np.zeros((1, 2)), *points])
    lo, hi = every.min(axis=0) - GRID_MARGIN_M, every.max(axis=0) + GRID_MARGIN_M
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _draw_guard_grid(ax: Any, grid: dict[str, Any], window: tuple[float, float, float, float]
                     ) -> bool:
    """The guard's grid under the rest: unsafe cells red, free light green, unknown blank;
    only the cells inside the window, so the grid does not set the panel's extent. `grid`:
    'corners' (h + 1, w + 1, 2) in the ego frame and 'cells' (h, w), as
    scenario.suite.grid_panel makes them. False when no known cell is in the window."""
    corners, cells = np.asarray(grid['corners'], dtype=float), np.asarray(grid['cells'])
    centres = (corners[:-1, :-1] + corners[1:, 1:] + corners[:-1, 1:] + corners[1:, :-1]) / 4
    x_lo, x_hi, y_lo, y_hi = window
    inside = ((centres[..., 0] >= x_lo) & (centres[..., 0] <= x_hi)
              & (centres[..., 1] >= y_lo) & (centres[..., 1] <= y_hi) & (cells >= 0))
    if not inside.any():
        return False
    rows, cols = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    values = np.ma.masked_array((cells[r0:r1, c0:c1] >= UNSAFE_AT).astype(float),
                                mask=~inside[r0:r1, c0:c1])
    mesh = corners[r0:r1 + 1, c0:c1 + 1]
    from matplotlib.colors import ListedColormap  # noqa: PLC0415 - at the first plot, as _figure
    colours = ListedColormap([GRID_FREE, GRID_UNSAFE])
    ax.pcolormesh(-mesh[..., 1], mesh[..., 0], values, cmap=colours, vmin=0.0, vmax=1.0,
                  shading='flat', zorder=0, rasterized=True)
    for colour, what in ((GRID_UNSAFE, 'guard grid: unsafe'), (GRID_FREE, 'guard grid: free')):
        ax.fill([], [], color=colour, label=what)
    return True


def plot_obstacle_birdseye(panels: Sequence[dict[str, Any]], path: Path) -> Path | None:
    """Scenario frames from above, in the ego frame at each stamp: the recorded path (green),
    the swept plan (red, its footprint shaded), the obstacle's footprint where it is over the
    horizon (darker when later), and under them the guard's newest grid where the panel has
    one (`grid`: unsafe cells red, free light green, unknown blank). Panels come from
    scenario.success.birdseye_panel (and scenario.suite.grid_panel)."""
    if not panels:
        return None
    fig, axes = _panel_grid(len(panels))
    for ax, panel in zip(axes, panels, strict=False):
        if panel.get('grid') is not None:
            _draw_guard_grid(ax, panel['grid'], _panel_window(panel))
        recorded = _xy(panel.get('recorded'))
        if recorded is not None:
            ax.plot(-recorded[:, 1], recorded[:, 0], color='tab:green', lw=2,
                    label='recorded path')
        sweep = _xy(panel.get('sweep'))
        if sweep is not None:
            for outline in _swept_boxes(sweep, panel)[::4]:
                ax.fill(-outline[:, 1], outline[:, 0], color='tab:red', alpha=0.06, lw=0)
            ax.plot(-sweep[:, 1], sweep[:, 0], color='tab:red', lw=2, label='plan (swept)')
        footprints = panel.get('footprints') or []
        for k, outline in enumerate(footprints):
            xy = _xy(outline)
            if xy is not None:
                shade = 0.3 + 0.7 * (k + 1) / len(footprints)
                ax.fill(-xy[:, 1], xy[:, 0], color='black', alpha=0.25 * shade, lw=0)
                ax.plot(-xy[:, 1], xy[:, 0], color='black', lw=1, alpha=shade)
        ax.plot([0], [0], marker='^', color='k', ms=8)
        ax.set_title(str(panel.get('title', '')), fontsize=9,
                     color='tab:green' if panel.get('success') else 'tab:red')
    return _save_panels(fig, axes, path)


def save_obstacle_overlay(rgb: np.ndarray, camera: CameraModel, record: dict[str, Any],
                          footprint: Any, path: Path) -> Path:
    """A scenario frame (the obstacle is in the image) with the plan and the obstacle's
    footprint (base_link, yellow) drawn on the ground."""
    image = draw_paths_on_image(rgb, camera, record.get('pred'), record.get('gt_path'),
                                record.get('chains') or [])
    outline = _xy(footprint)
    if outline is not None:
        uv, ok = camera.project(np.hstack([outline, np.zeros((len(outline), 1))]))
        if ok.all():
            cv2.polylines(image, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], True,
                          (255, 220, 0), max(1, round(image.shape[1] / 640)), cv2.LINE_AA)
    return _write_png(image, path)
