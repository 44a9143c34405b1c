"""Obstacle regions tracked from frame to frame in the guard's memory, and where they will be.

Each frame, the memory hands over the cells it saw as an obstacle class (tracking.labels,
`obstacle` by default: terrain such as non_traversable does not move). They are grouped into
connected regions (8-neighbour), and each region is associated with the track whose
predicted position is nearest, within a gate: tracking.gate_m (the position's error: a cell
and the projection's) plus the speed the track may have (its uncertainty once tracked, else
max_speed_mps) times the time since its last position. A track's velocity is the
least-squares slope of its last `history` positions. The plan is then checked against each
region moved along its velocity, at every `step_s` of the horizon, the way the scenario
scorer checks a plan: the vehicle where it is at t against the obstacle where it is at t.

A region's position is its contact with the ground, not its centroid. Read as flat ground,
an upright body's pixels make a streak from where it stands out along the viewing ray to the
range; the streak's far end moves with the vehicle, so its centroid did too (a standing pole
got 1-3 m/s). The region's cells within a cell's diagonal of its nearest range from the
camera are where the body meets the ground (the whole near face of a barrier across the
view, the near end of one along it): the position is their mean. A region whose near face
has, a cell's diagonal nearer, ground below the image (the view's near edge) is cut there, so
its position says nothing: it keeps its track alive (cells, time) without a new position.

A region seen once, or for less than min_track_s, has no velocity to trust: it may move at
worst_case_speed_mps in any direction, so it grows by that speed times the time. A tracked
one grows by speed_uncertainty_mps times the time. A tracked region slower than
static_speed_mps stands: it is checked where it is, with no growth, on a finer time step (the
vehicle moves at most a cell a step), so a thin pole the footprint's samples step over is
still met where the scorer's rectangle meets it. Plain numpy, no ROS.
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
    first_seen: float                   # its first position's stamp
    last_seen: float                    # its last sighting's, cut by the view's edge or not
    cells: np.ndarray                   # (k, 2) cell centres when last seen
    position: tuple[float, float] = (0.0, 0.0)   # the last sighting's contact, cut or not
    centroids: deque[tuple[float, float, float]] = field(default_factory=deque)
    hits: int = 0                       # sightings with a position (not cut)
    velocity: tuple[float, float] = (0.0, 0.0)

    @property
    def centroid(self) -> tuple[float, float]:
        """Its last position (the contact of its last sighting that was not cut)."""
        if not self.centroids:
            return self.position
        _, x, y = self.centroids[-1]
        return x, y

    @property
    def fixed_at(self) -> float:
        """The stamp of its last position (its last sighting when it has none)."""
        return self.centroids[-1][0] if self.centroids else self.last_seen

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity)

    def tracked(self, config: TrackingConfig) -> bool:
        """Seen often and long enough for its velocity to be trusted."""
        return self.hits >= config.min_hits and \
            self.fixed_at - self.first_seen >= config.min_track_s - 1e-9

    def predicted_centroid(self, stamp: float) -> tuple[float, float]:
        x, y = self.centroid
        elapsed = stamp - self.fixed_at
        return x + self.velocity[0] * elapsed, y + self.velocity[1] * elapsed

    def describe(self, config: TrackingConfig) -> str:
        """How the motion check takes it: standing, its speed, or not yet tracked."""
        if self.tracked(config):
            return 'standing' if self.speed_mps < config.static_speed_mps \
                else f'{self.speed_mps:.1f} m/s'
        seen = 'seen once' if self.hits <= 1 else \
            f'seen {self.hits} times in {self.fixed_at - self.first_seen:.1f} s'
        return f'{seen}, up to {config.worst_case_speed_mps:g} m/s'

    def to_record(self, config: TrackingConfig) -> dict[str, object]:
        x, y = self.centroid
        return {'id': self.id, 'x': round(x, 3), 'y': round(y, 3),
                'vx': round(self.velocity[0], 3), 'vy': round(self.velocity[1], 3),
                'cells': len(self.cells), 'hits': self.hits,
                'tracked': self.tracked(config), 'last_seen': self.last_seen}


def contact_of(cells: np.ndarray, viewpoint: tuple[float, float] | None, cell_m: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Where a region ((k, 2) odometry cell centres) meets the ground seen from `viewpoint`
    (the camera, odometry): its cells within a cell's diagonal of its nearest range. Returns
    their mean and the (k,) mask of them; without a viewpoint, the centroid and every cell."""
    cells = np.asarray(cells, dtype=float).reshape(-1, 2)
    if viewpoint is None or len(cells) == 0:
        return cells.mean(axis=0), np.ones(len(cells), dtype=bool)
    reach = np.hypot(cells[:, 0] - viewpoint[0], cells[:, 1] - viewpoint[1])
    front = reach <= float(reach.min()) + cell_m * math.sqrt(2.0) + 1e-9
    return cells[front].mean(axis=0), front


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

    def __init__(self, config: TrackingConfig, cell_m: float = 0.2) -> None:
        self.config = config
        self.cell_m = cell_m
        self.tracks: list[Track] = []
        self._next_id = 1

    def reset(self) -> None:
        self.tracks = []

    def update(self, regions: list[np.ndarray], stamp: float, *,
               viewpoint: tuple[float, float] | None = None,
               edges: list[np.ndarray] | None = None) -> None:
        """Associate this frame's regions ((k, 2) odometry-frame cell centres each) with the
        tracks, start tracks for the rest, drop those unseen for keep_s. viewpoint: the
        camera in odometry (positions are contacts seen from it; None: centroids). edges:
        per region, a (k,) mask of its cells at the edge of the view (None: none are)."""
        cfg = self.config
        self.tracks = [t for t in self.tracks if stamp - t.last_seen <= cfg.keep_s
                       and stamp > t.last_seen - 1e-9]
        contacts, cut = [], []
        for r, cells in enumerate(regions):
            point, front = contact_of(cells, viewpoint, self.cell_m)
            contacts.append(point)
            cut.append(edges is not None and bool((front & edges[r]).any()))
        pairs = []
        for r, centre in enumerate(contacts):
            for t, track in enumerate(self.tracks):
                if track.last_seen >= stamp:
                    continue
                px, py = track.predicted_centroid(stamp)
                gap = math.hypot(centre[0] - px, centre[1] - py)
                speed = cfg.speed_uncertainty_mps if track.tracked(cfg) else cfg.max_speed_mps
                if gap <= cfg.gate_m + speed * (stamp - track.fixed_at):
                    pairs.append((gap, r, t))
        used_regions: set[int] = set()
        used_tracks: set[int] = set()
        for _, r, t in sorted(pairs):
            if r in used_regions or t in used_tracks:
                continue
            used_regions.add(r)
            used_tracks.add(t)
            self._extend(self.tracks[t], regions[r], contacts[r], stamp, cut=cut[r])
        for r, cells in enumerate(regions):
            if r not in used_regions:
                track = Track(id=self._next_id, first_seen=stamp, last_seen=stamp, cells=cells)
                self._next_id += 1
                self._extend(track, cells, contacts[r], stamp, cut=cut[r])
                self.tracks.append(track)

    def _extend(self, track: Track, cells: np.ndarray, point: np.ndarray, stamp: float, *,
                cut: bool) -> None:
        cfg = self.config
        track.cells, track.last_seen = cells, stamp
        track.position = (float(point[0]), float(point[1]))
        if cut:
            return
        if track.hits == 0:
            track.first_seen = stamp
        track.centroids.append((stamp, float(point[0]), float(point[1])))
        while len(track.centroids) > cfg.history:
            track.centroids.popleft()
        track.hits += 1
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
        """The tracks checked as moving: untracked ones (any may move), and tracked ones at
        static_speed_mps or faster."""
        cfg = self.config
        return [t for t in self.tracks
                if not t.tracked(cfg) or t.speed_mps >= cfg.static_speed_mps]

    def standing(self) -> list[Track]:
        """The tracked ones slower than static_speed_mps: checked where they are."""
        cfg = self.config
        return [t for t in self.tracks
                if t.tracked(cfg) and t.speed_mps < cfg.static_speed_mps]

    def conflicts(self, trajectories: np.ndarray, dt_s: float, *, pose: tuple[float, float,
                  float], stamp: float, footprint: Footprint, cell_m: float
                  ) -> list[MovingConflict | None]:
        """For each (n, 2) base-frame path of a (T, n, 2) stack (the base frame at `pose`
        in odometry at `stamp`), the first time a tracked region comes within its radius of
        the vehicle's rectangle, or None. Movers are checked every step_s; standing ones on
        a step that moves the vehicle at most a cell, so no cell is stepped over."""
        cfg = self.config
        paths = np.asarray(trajectories, dtype=float)
        count, n = paths.shape[:2]
        movers, standing = self.movers(), self.standing()
        if not (movers or standing) or n == 0:
            return [None] * count
        horizon = n * dt_s
        found: list[list[tuple[float, float, Track]]] = [[] for _ in range(count)]
        if movers:
            times = np.arange(math.floor(horizon / cfg.step_s + 1e-9) + 1) * cfg.step_s
            for t, hit in enumerate(self._first_hits(paths, dt_s, movers, times, pose=pose,
                                                     stamp=stamp, footprint=footprint,
                                                     cell_m=cell_m, moving=True)):
                if hit is not None:
                    found[t].append(hit)
        if standing:
            full = np.concatenate([np.zeros((count, 1, 2)), paths], axis=1)
            longest = float(np.hypot(*np.diff(full, axis=1).transpose(2, 0, 1)).max())
            per_step = max(1, math.ceil(longest / dt_s * cfg.step_s / cell_m - 1e-9))
            step = cfg.step_s / per_step
            times = np.arange(math.floor(horizon / step + 1e-9) + 1) * step
            for t, hit in enumerate(self._first_hits(paths, dt_s, standing, times, pose=pose,
                                                     stamp=stamp, footprint=footprint,
                                                     cell_m=cell_m, moving=False)):
                if hit is not None:
                    found[t].append(hit)
        out: list[MovingConflict | None] = []
        for hits in found:
            if not hits:
                out.append(None)
                continue
            t_s, driven, track = min(hits, key=lambda hit: hit[0])
            out.append(MovingConflict(t_s=t_s, distance_m=driven,
                                      what=f'obstacle track {track.id} '
                                           f'({track.describe(cfg)})'))
        return out

    def _first_hits(self, paths: np.ndarray, dt_s: float, tracks: list[Track],
                    times: np.ndarray, *, pose: tuple[float, float, float], stamp: float,
                    footprint: Footprint, cell_m: float, moving: bool
                    ) -> list[tuple[float, float, Track] | None]:
        """Per path, the first (time, distance driven, track) at which one of `tracks`
        meets the rectangle at `times`, or None. The rectangle is lengthened at each time by
        half the way to the next and from the last, so the rectangles at the times cover
        what the vehicle sweeps between them on a straight (on a curve within a few
        millimetres at the standing ones' step)."""
        cfg = self.config
        x0, y0, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        points, speeds, bounds, ages = [], [], [], []
        for track in tracks:
            tracked = track.tracked(cfg)
            velocity = np.array(track.velocity) if tracked and moving else np.zeros(2)
            growth = (cfg.speed_uncertainty_mps if tracked else cfg.worst_case_speed_mps) \
                if moving else 0.0
            rel = track.cells - np.array([x0, y0])
            points.append(np.column_stack([c * rel[:, 0] + s * rel[:, 1],
                                           -s * rel[:, 0] + c * rel[:, 1]]))
            v_base = np.array([c * velocity[0] + s * velocity[1],
                               -s * velocity[0] + c * velocity[1]])
            speeds.append(np.repeat(v_base[None], len(rel), axis=0))
            bounds.append(np.full(len(rel), growth))
            ages.append(np.full(len(rel), max(0.0, stamp - track.fixed_at) if moving else 0.0))
        owners = np.concatenate([np.full(len(p), i) for i, p in enumerate(points)])
        base_pts, vel = np.concatenate(points), np.concatenate(speeds)
        grow, age = np.concatenate(bounds), np.concatenate(ages)
        where, heading, driven = _poses_at(paths, dt_s, times)        # (T, S, 2), (T, S)
        travel = np.diff(driven, axis=1)
        zero = np.zeros((len(paths), 1))
        slack = 0.5 * np.maximum(np.concatenate([zero, travel], axis=1),
                                 np.concatenate([travel, zero], axis=1))[..., None]
        margin = (cfg.margin_m if moving else 0.0) + cell_m * math.sqrt(0.5)
        if not moving:                  # only the cells a rectangle on some path can reach
            full = np.concatenate([np.zeros((len(paths), 1, 2)), paths], axis=1)
            seg = float(np.hypot(*np.diff(full, axis=1).transpose(2, 0, 1)).max())
            reach = seg + float(slack.max()) + margin + math.hypot(
                max(footprint.front_m, footprint.rear_m), footprint.half_width_m)
            gap = np.hypot(*(full.reshape(-1, 1, 2) - base_pts[None]).transpose(2, 0, 1))
            near = gap.min(axis=0) <= reach
            if not near.any():
                return [None] * len(paths)
            base_pts, vel, grow, age = base_pts[near], vel[near], grow[near], age[near]
            owners = owners[near]
        elapsed = age[None, :] + times[:, None]                       # (S, P)
        obstacles = base_pts[None] + vel[None] * elapsed[..., None]   # (S, P, 2)
        radius = margin + grow[None] * elapsed
        rel = obstacles[None] - where[:, :, None, :]                  # (T, S, P, 2)
        ch, sh = np.cos(heading)[..., None], np.sin(heading)[..., None]
        along = ch * rel[..., 0] + sh * rel[..., 1]
        across = -sh * rel[..., 0] + ch * rel[..., 1]
        dx = np.maximum(np.maximum(along - footprint.front_m - slack,
                                   -footprint.rear_m - slack - along), 0.0)
        dy = np.maximum(np.abs(across) - footprint.half_width_m, 0.0)
        hit = (np.hypot(dx, dy) <= radius[None]).any(axis=2)          # (T, S)
        out: list[tuple[float, float, Track] | None] = []
        for t in range(len(paths)):
            first = np.flatnonzero(hit[t])
            if not len(first):
                out.append(None)
                continue
            j = int(first[0])
            gaps = np.hypot(dx[t, j], dy[t, j]) - radius[j]
            out.append((float(times[j]), float(driven[t, j]),
                        tracks[int(owners[int(np.argmin(gaps))])]))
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
