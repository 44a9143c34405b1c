"""Where an obstacle goes: on the bag's own recorded path, so driving that path would hit it.

A span of `frames` consecutive camera frames is cut where the odometry covers the lead-in
before it and the tail after it and the vehicle moves (the recorded drive reaches min_speed
on average). Static: a body `ahead_m` along the recorded path from the first frame's pose
(at most as far as the drive gets by the last frame plus the horizon). Sudden: the same from
the onset frame (the first of the last `sudden_frames`), beyond where the last frame is.
Dynamic: a body crossing the path at `crossing_speed_mps`, timed to be on the path point when
the recorded drive is there. `lateral_offset_m` moves static and sudden bodies off the path
(to the left if > 0) without changing their decision frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offemma_planner.evaluation.bags import FrameRef
from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.geometry import decides
from offemma_planner.scenario.model import Obstacle, ScenarioSettings

DEFAULT_SIZES = {'rock': {'radius_m': (0.4, 0.8), 'height_m': (0.5, 1.0)},
                 'pole': {'radius_m': (0.12, 0.2), 'height_m': (1.8, 2.5)},
                 'barrier': {'length_m': (1.6, 2.4), 'depth_m': (0.3, 0.4),
                             'height_m': (0.9, 1.1)},
                 'person': {'radius_m': (0.3, 0.3), 'height_m': (1.7, 1.8)}}


class PlacementError(ValueError):
    """No span of the bag can hold the case (too short, no motion); one line."""


@dataclass(frozen=True)
class Placement:
    start_index: int
    frames: tuple[FrameRef, ...]
    anchor_stamp: float
    decision_frames: tuple[int, ...]
    obstacle: Obstacle


def arc_length(track: OdometryTrack) -> np.ndarray:
    """Distance driven along the recorded path at each odometry sample, from the first."""
    steps = np.hypot(np.diff(track.x), np.diff(track.y))
    return np.concatenate([[0.0], np.cumsum(steps)])


def _time_at_distance(track: OdometryTrack, s: np.ndarray, target: float) -> float:
    """The first stamp at which the drive has covered `target` metres (linear in between)."""
    k = int(np.searchsorted(s, target, side='left'))
    k = min(max(k, 1), len(s) - 1)
    ds = s[k] - s[k - 1]
    frac = (target - s[k - 1]) / ds if ds > 0 else 0.0
    return float(track.t[k - 1] + frac * (track.t[k] - track.t[k - 1]))


def candidate_starts(frames: Sequence[FrameRef], track: OdometryTrack,
                     settings: ScenarioSettings) -> list[int]:
    """First-frame ordinals of the spans that odometry covers and where the vehicle moves."""
    s = arc_length(track)
    starts = []
    for i in range(len(frames) - settings.frames + 1):
        first, last = frames[i].stamp, frames[i + settings.frames - 1].stamp
        # odometry from before the first frame (the history; as much of lead_in_s as there
        # is) to tail_s after the last (the ground truth of the horizon)
        if not track.covers(first, last + settings.tail_s):
            continue
        if track.unreliable_in(first - settings.lead_in_s, last + settings.tail_s):
            continue   # the odometry's stamps jump back there: two timelines mixed
        end = last + settings.horizon_s
        driven = float(np.interp(end, track.t, s) - np.interp(first, track.t, s))
        if driven >= settings.min_speed_mps * (end - first):
            starts.append(i)
    return starts


def _size(rng: np.random.Generator, settings: ScenarioSettings, kind: str, key: str) -> float:
    lo, hi = settings.size_range(kind, key, DEFAULT_SIZES[kind].get(key, (0.0, 0.0)))
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def make_obstacle(rng: np.random.Generator, settings: ScenarioSettings, kind: str, *,
                  x: float, y: float, t_ref: float, heading: float, vx: float = 0.0,
                  vy: float = 0.0, onset: float | None = None) -> Obstacle:
    """A body of `kind` with sizes drawn from the settings; a barrier lies across `heading`."""
    height = _size(rng, settings, kind, 'height_m')
    if kind == 'barrier':
        yaw = math.remainder(heading + math.pi / 2.0, 2.0 * math.pi)
        return Obstacle(kind=kind, x=x, y=y, t_ref=t_ref, height=height,
                        length=_size(rng, settings, kind, 'length_m'),
                        depth=_size(rng, settings, kind, 'depth_m'), yaw=yaw, vx=vx, vy=vy,
                        onset=onset)
    return Obstacle(kind=kind, x=x, y=y, t_ref=t_ref, height=height,
                    radius=_size(rng, settings, kind, 'radius_m'), vx=vx, vy=vy, onset=onset)


def place(scene_type: str, frames: Sequence[FrameRef], track: OdometryTrack, *,
          settings: ScenarioSettings, rng: np.random.Generator, kinds: Sequence[str],
          attempts: int = 50) -> Placement:
    """A span and an obstacle for one case, drawn with rng; PlacementError if none fits."""
    starts = candidate_starts(frames, track, settings)
    if not starts:
        raise PlacementError(
            f'no span of {settings.frames} frames with {settings.tail_s:g} s of odometry after '
            f'it where the vehicle drives at {settings.min_speed_mps:g} m/s or more')
    if not kinds:
        raise PlacementError(f'no obstacle kind available for {scene_type}')
    s = arc_length(track)
    for _ in range(attempts):
        i0 = int(rng.choice(starts))
        span = tuple(frames[i0:i0 + settings.frames])
        kind = str(rng.choice(list(kinds)))
        found = _place_in_span(scene_type, span, track, s=s, settings=settings, rng=rng,
                               kind=kind)
        if found is not None:
            anchor, obstacle = found
            decision = tuple(k for k, f in enumerate(span) if decides(
                scene_type, anchor, obstacle.onset, f.stamp, settings.horizon_s))
            if decision:
                return Placement(start_index=i0, frames=span, anchor_stamp=anchor,
                                 decision_frames=decision, obstacle=obstacle)
    raise PlacementError(f'could not place a {scene_type} obstacle {settings.ahead_m[0]:g}-'
                         f'{settings.ahead_m[1]:g} m ahead on the recorded path in '
                         f'{attempts} tries (drive too short or too slow)')


def _place_in_span(scene_type: str, span: Sequence[FrameRef], track: OdometryTrack, *,
                   s: np.ndarray, settings: ScenarioSettings, rng: np.random.Generator,
                   kind: str) -> tuple[float, Obstacle] | None:
    first, last = span[0].stamp, span[-1].stamp

    def s_at(t: float) -> float:
        return float(np.interp(t, track.t, s))

    lo, hi = settings.ahead_m
    onset = None
    if scene_type == 'sudden':
        # seen first at the onset frame, still ahead of the last frame
        onset = ref = span[len(span) - settings.sudden_frames].stamp
        lo = max(lo, s_at(last) - s_at(onset) + 0.5)
        reach = s_at(onset + settings.horizon_s)
    else:
        ref = first
        reach = s_at(last + settings.horizon_s)
    hi = min(hi, reach - s_at(ref), float(s[-1]) - s_at(ref))
    if hi < lo:
        return None
    ahead = float(rng.uniform(lo, hi)) if hi > lo else lo
    anchor = _time_at_distance(track, s, s_at(ref) + ahead)
    (px,), (py,), (heading,) = track.pose_at(np.array([anchor]))
    left = np.array([-math.sin(heading), math.cos(heading)])
    if scene_type == 'dynamic':
        lo_v, hi_v = settings.crossing_speed_mps
        speed = float(rng.uniform(lo_v, hi_v)) if hi_v > lo_v else lo_v
        direction = left * (1.0 if rng.random() < 0.5 else -1.0)
        obstacle = make_obstacle(rng, settings, kind, x=float(px), y=float(py), t_ref=anchor,
                                 heading=float(heading), vx=float(speed * direction[0]),
                                 vy=float(speed * direction[1]))
        return anchor, obstacle
    offset = settings.lateral_offset_m
    obstacle = make_obstacle(rng, settings, kind, x=float(px + offset * left[0]),
                             y=float(py + offset * left[1]), t_ref=anchor,
                             heading=float(heading), onset=onset)
    return anchor, obstacle
