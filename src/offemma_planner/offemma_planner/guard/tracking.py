"""Obstacle regions tracked from frame to frame in the guard's memory, and where they will be.

Each frame, the memory hands over the cells it saw as an obstacle class (tracking.labels,
`obstacle` by default: terrain such as non_traversable does not move). They are grouped into
connected regions (8-neighbour), and each region is associated with the track whose
predicted centroid is nearest, within a gate. A track's velocity is the least-squares slope
of its last `history` centroids. The plan is then checked against each region moved along
its velocity, at every `step_s` of the horizon, the way the scenario scorer checks a plan:
the vehicle where it is at t against the obstacle where it is at t.

A region seen once, or for less than min_track_s, has no velocity to trust: it may move at
worst_case_speed_mps in any direction, so it grows by that speed times the time. A tracked
one grows by speed_uncertainty_mps times the time. A tracked region slower than
static_speed_mps is left to the memory, which already holds it as unsafe ground. Plain
numpy, no ROS.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from offemma_planner.guard.config import TrackingConfig
from offemma_planner.guard.plan_guard import MovingConflict


@dataclass(frozen=True)
class Footprint:
    """The vehicle's rectangle on base_link, margins included (metres)."""

    front_m: float
    rear_m: float
    half_width_m: float


@dataclass
class Track:
    """One obstacle region over time, in the odometry frame."""

    id: int
    first_seen: float
    last_seen: float
    cells: np.ndarray                   # (k, 2) cell centres when last seen
    centroids: deque[tuple[float, float, float]] = field(default_factory=deque)
    hits: int = 1
    velocity: tuple[float, float] = (0.0, 0.0)

    @property
    def centroid(self) -> tuple[float, float]:
        _, x, y = self.centroids[-1]
        return x, y

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity)

    def tracked(self, config: TrackingConfig) -> bool:
        """Seen often and long enough for its velocity to be trusted."""
        return self.hits >= config.min_hits and \
            self.last_seen - self.first_seen >= config.min_track_s - 1e-9

    def predicted_centroid(self, stamp: float) -> tuple[float, float]:
        x, y = self.centroid
        elapsed = stamp - self.last_seen
        return x + self.velocity[0] * elapsed, y + self.velocity[1] * elapsed

    def to_record(self, config: TrackingConfig) -> dict[str, object]:
        x, y = self.centroid
        return {'id': self.id, 'x': round(x, 3), 'y': round(y, 3),
                'vx': round(self.velocity[0], 3), 'vy': round(self.velocity[1], 3),
                'cells': len(self.cells), 'hits': self.hits,
                'tracked': self.tracked(config), 'last_seen': self.last_seen}


def connected_regions(mask: np.ndarray) -> list[np.ndarray]:
    """The 8-connected regions of a boolean (H, W) grid, each as (k, 2) (row, col) indices.
    Works on the set cells only, so a grid with few obstacle cells costs little."""
    rows, cols = np.nonzero(mask)
    return regions_of(rows, cols, mask.shape)


def regions_of(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, ...]
               ) -> list[np.ndarray]:
    """connected_regions of the cells (rows, cols), given in row-major order."""
    count = len(rows)
    if count == 0:
        return []
    height, width = shape[:2]
    keys = rows * width + cols                       # sorted: row-major order
    firsts, seconds = [], []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        r, c = rows + dr, cols + dc
        inside = (r < height) & (c >= 0) & (c < width)
        wanted = r * width + c
        pos = np.minimum(np.searchsorted(keys, wanted), count - 1)
        found = inside & (keys[pos] == wanted)
        firsts.append(np.flatnonzero(found))
        seconds.append(pos[found])
    a, b = np.concatenate(firsts), np.concatenate(seconds)
    labels = np.arange(count)
    while True:                                       # min-label propagation
        low = np.minimum(labels[a], labels[b])
        before = labels.copy()
        np.minimum.at(labels, a, low)
        np.minimum.at(labels, b, low)
        labels = labels[labels]
        if np.array_equal(labels, before):
            break
    order = np.argsort(labels, kind='stable')
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [np.column_stack([rows[g], cols[g]]) for g in np.split(order, splits)]


class ObstacleTracker:
    """Tracks of the obstacle regions the memory sees; see the module docstring."""

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self.tracks: list[Track] = []
        self._next_id = 1

    def reset(self) -> None:
        self.tracks = []

    def update(self, regions: list[np.ndarray], stamp: float) -> None:
        """Associate this frame's regions ((k, 2) odometry-frame cell centres each) with the
        tracks, start tracks for the rest, drop those unseen for keep_s."""
        cfg = self.config
        self.tracks = [t for t in self.tracks if stamp - t.last_seen <= cfg.keep_s
                       and stamp > t.last_seen - 1e-9]
        centroids = [cells.mean(axis=0) for cells in regions]
        pairs = []
        for r, centre in enumerate(centroids):
            for t, track in enumerate(self.tracks):
                if track.last_seen >= stamp:
                    continue
                px, py = track.predicted_centroid(stamp)
                gap = math.hypot(centre[0] - px, centre[1] - py)
                speed = cfg.speed_uncertainty_mps if track.tracked(cfg) else cfg.max_speed_mps
                if gap <= cfg.gate_m + speed * (stamp - track.last_seen):
                    pairs.append((gap, r, t))
        used_regions: set[int] = set()
        used_tracks: set[int] = set()
        for _, r, t in sorted(pairs):
            if r in used_regions or t in used_tracks:
                continue
            used_regions.add(r)
            used_tracks.add(t)
            self._extend(self.tracks[t], regions[r], centroids[r], stamp)
        for r, cells in enumerate(regions):
            if r not in used_regions:
                track = Track(id=self._next_id, first_seen=stamp, last_seen=stamp, cells=cells)
                track.centroids.append((stamp, float(centroids[r][0]), float(centroids[r][1])))
                self._next_id += 1
                self.tracks.append(track)

    def _extend(self, track: Track, cells: np.ndarray, centre: np.ndarray,
                stamp: float) -> None:
        cfg = self.config
        track.centroids.append((stamp, float(centre[0]), float(centre[1])))
        while len(track.centroids) > cfg.history:
            track.centroids.popleft()
        track.cells, track.last_seen, track.hits = cells, stamp, track.hits + 1
        history = np.array(track.centroids)
        t = history[:, 0] - history[:, 0].mean()
        spread = float(t @ t)
        if spread > 1e-9:
            vx = float(t @ (history[:, 1] - history[:, 1].mean())) / spread
            vy = float(t @ (history[:, 2] - history[:, 2].mean())) / spread
            speed = math.hypot(vx, vy)
            if speed > cfg.max_speed_mps:
                vx, vy = vx * cfg.max_speed_mps / speed, vy * cfg.max_speed_mps / speed
            track.velocity = (vx, vy)

    def movers(self) -> list[Track]:
        """The tracks the plan must be checked against: untracked ones (any may move), and
        tracked ones at static_speed_mps or faster."""
        cfg = self.config
        return [t for t in self.tracks
                if not t.tracked(cfg) or t.speed_mps >= cfg.static_speed_mps]

    def conflicts(self, trajectories: np.ndarray, dt_s: float, *, pose: tuple[float, float,
                  float], stamp: float, footprint: Footprint, cell_m: float
                  ) -> list[MovingConflict | None]:
        """For each (n, 2) base-frame path of a (T, n, 2) stack (the base frame at `pose`
        in odometry at `stamp`), the first time a moving region comes within its growth
        radius of the vehicle's rectangle, or None."""
        cfg = self.config
        paths = np.asarray(trajectories, dtype=float)
        count, n = paths.shape[:2]
        movers = self.movers()
        if not movers or n == 0:
            return [None] * count
        times = np.arange(math.floor(n * dt_s / cfg.step_s + 1e-9) + 1) * cfg.step_s
        # Obstacle points at each time, in the base frame at `pose`: (S, P, 2), radius (S, P).
        x0, y0, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        points, speeds, bounds, ages = [], [], [], []
        for track in movers:
            tracked = track.tracked(cfg)
            velocity = np.array(track.velocity) if tracked else np.zeros(2)
            growth = cfg.speed_uncertainty_mps if tracked else cfg.worst_case_speed_mps
            rel = track.cells - np.array([x0, y0])
            points.append(np.column_stack([c * rel[:, 0] + s * rel[:, 1],
                                           -s * rel[:, 0] + c * rel[:, 1]]))
            v_base = np.array([c * velocity[0] + s * velocity[1],
                               -s * velocity[0] + c * velocity[1]])
            speeds.append(np.repeat(v_base[None], len(rel), axis=0))
            bounds.append(np.full(len(rel), growth))
            ages.append(np.full(len(rel), max(0.0, stamp - track.last_seen)))
        base_pts, vel = np.concatenate(points), np.concatenate(speeds)
        grow, age = np.concatenate(bounds), np.concatenate(ages)
        elapsed = age[None, :] + times[:, None]                       # (S, P)
        obstacles = base_pts[None] + vel[None] * elapsed[..., None]   # (S, P, 2)
        radius = cfg.margin_m + grow[None] * elapsed + cell_m * math.sqrt(0.5)
        # The vehicle on each path at each time: position, heading, distance driven.
        where, heading, driven = _poses_at(paths, dt_s, times)        # (T, S, 2), (T, S)
        rel = obstacles[None] - where[:, :, None, :]                  # (T, S, P, 2)
        ch, sh = np.cos(heading)[..., None], np.sin(heading)[..., None]
        along = ch * rel[..., 0] + sh * rel[..., 1]
        across = -sh * rel[..., 0] + ch * rel[..., 1]
        dx = np.maximum(np.maximum(along - footprint.front_m, -footprint.rear_m - along), 0.0)
        dy = np.maximum(np.abs(across) - footprint.half_width_m, 0.0)
        hit = (np.hypot(dx, dy) <= radius[None]).any(axis=2)          # (T, S)
        owners = np.concatenate([np.full(len(p), i) for i, p in enumerate(points)])
        out: list[MovingConflict | None] = []
        for t in range(count):
            first = np.flatnonzero(hit[t])
            if not len(first):
                out.append(None)
                continue
            j = int(first[0])
            gaps = np.hypot(dx[t, j], dy[t, j]) - radius[j]
            track = movers[int(owners[int(np.argmin(gaps))])]
            speed = (f'{track.speed_mps:.1f} m/s' if track.tracked(cfg)
                     else f'seen once, up to {cfg.worst_case_speed_mps:g} m/s')
            out.append(MovingConflict(t_s=float(times[j]), distance_m=float(driven[t, j]),
                                      what=f'obstacle track {track.id} ({speed})'))
        return out


def _poses_at(paths: np.ndarray, dt_s: float, times: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position (T, S, 2), heading (T, S) and distance driven (T, S) of each path at each
    time: linear between the points (the origin at t 0), standing at the last one after."""
    count, n = paths.shape[:2]
    full = np.concatenate([np.zeros((count, 1, 2)), paths], axis=1)   # (T, n + 1, 2)
    seg = full[:, 1:] - full[:, :-1]
    length = np.hypot(seg[..., 0], seg[..., 1])
    last = np.maximum.accumulate(np.where(length > 1e-9, np.arange(n), -1), axis=1)
    raw = np.arctan2(seg[..., 1], seg[..., 0])
    heading = np.where(last >= 0, np.take_along_axis(raw, np.maximum(last, 0), axis=1), 0.0)
    cum = np.concatenate([np.zeros((count, 1)), np.cumsum(length, axis=1)], axis=1)
    step = np.clip(times / dt_s, 0.0, n)
    index = np.minimum(np.floor(step).astype(int), n - 1)
    frac = (step - index)[None, :, None]
    where = full[:, index] + seg[:, index] * frac
    driven = cum[:, index] + length[:, index] * frac[..., 0]
    return where, heading[:, index], driven
