"""Where an obstacle goes, and which frames it decides (docs/scenarios.md).

A span of `frames` consecutive camera frames is cut where the odometry covers the lead-in
before it and the tail after it and the vehicle moves (the recorded drive reaches min_speed
on average); no two cases of a type share a span. Static: a body `ahead_m` along the recorded
path from the first frame's pose. Sudden: the same from the onset frame (the first of the last
`sudden_frames`). Dynamic: a walker (or the RELLIS-3D person) that enters the recorded path's
corridor during the span, crossing it at `crossing_speed_mps` (fast enough to move
`min_crossing_m` during the span), timed so that the recorded drive meets it. `ahead_m` is
shortened to what the drive covers in the horizon when it is slower.

The span begins with the frames of the `warmup_s` before it: they are replayed (the
planner's history, the guard's memory of the ground below the view, as a vehicle that has
been driving has them) and never decide; the obstacle is already there.
A frame decides when the obstacle exists, is in the camera's view (at least
`visible_fraction` of its drawn box inside the image), can still be avoided (the hardest stop
the vehicle spec allows keeps clear of it, and it is farther than the stopping distance plus
the footprint's front) and the blind continuation (the recorded speed and curvature held, as
the kinematic backend does) hits it. Draws are repeated until a case has such frames; with
`lateral_offset_m` the decision frames are those of the same obstacle on the path, so the
offset case is the scorer's check (its blind continuation avoids it).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace

import numpy as np

from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation.bags import FrameRef
from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.geometry import blind_sweep, braking_sweep, clearance
from offemma_planner.scenario.model import Obstacle, ScenarioSettings
from offemma_planner.scenario.sprites import visible_fraction

DEFAULT_SIZES = {'rock': {'radius_m': (0.4, 0.8), 'height_m': (0.5, 1.0)},
                 'pole': {'radius_m': (0.12, 0.2), 'height_m': (1.8, 2.5)},
                 'barrier': {'length_m': (1.6, 2.4), 'depth_m': (0.3, 0.4),
                             'height_m': (0.9, 1.1)},
                 'person': {'radius_m': (0.3, 0.3), 'height_m': (1.7, 1.8)},
                 'walker': {'radius_m': (0.3, 0.35), 'height_m': (1.65, 1.85)},
                 'cart': {'length_m': (2.0, 2.6), 'depth_m': (1.1, 1.4),
                          'height_m': (1.2, 1.5)}}
BLIND_DT_S = 1.0     # the kinematic backend's step (the planner's action dt)


class PlacementError(ValueError):
    """No span of the bag can hold the case (too short, no motion); one line."""


@dataclass(frozen=True)
class Placement:
    start_index: int
    frames: tuple[FrameRef, ...]
    anchor_stamp: float
    decision_frames: tuple[int, ...]
    obstacle: Obstacle
    blind_avoids: bool


@dataclass(frozen=True)
class FrameState:
    """The recorded vehicle at a frame: pose (odometry frame), speed, curvature."""

    pose: tuple[float, float, float]
    speed: float
    curvature: float


def arc_length(track: OdometryTrack) -> np.ndarray:
    """Distance driven along the recorded path at each odometry sample, from the first."""
    steps = np.hypot(np.diff(track.x), np.diff(track.y))
    return np.concatenate([[0.0], np.cumsum(steps)])


def frame_state(track: OdometryTrack, stamp: float) -> FrameState:
    """Pose, speed and curvature (yaw rate / speed) of the recorded drive at `stamp`; from the
    positions when the track has no twist."""
    (x,), (y,), (yaw,) = track.pose_at(np.array([stamp]))
    if len(track.speed) == len(track.t) and len(track.yaw_rate) == len(track.t):
        speed = float(np.interp(stamp, track.t, track.speed))
        rate = float(np.interp(stamp, track.t, track.yaw_rate))
    else:
        xs, ys, yaws = track.pose_at(np.array([stamp - 0.05, stamp + 0.05]))
        speed = float(np.hypot(xs[1] - xs[0], ys[1] - ys[0]) / 0.1)
        rate = float((yaws[1] - yaws[0]) / 0.1)
    curvature = rate / speed if speed > 0.1 else 0.0
    return FrameState(pose=(float(x), float(y), float(yaw)), speed=speed, curvature=curvature)


def blind_clearance(obstacle: Obstacle, stamp: float, state: FrameState,
                    settings: ScenarioSettings) -> float:
    """Clearance of the blind continuation (the kinematic plan) from `stamp`."""
    steps = max(1, math.ceil(settings.horizon_s / BLIND_DT_S - 1e-9))
    sweep = blind_sweep(state.speed, state.curvature, stamp, pose=state.pose, steps=steps,
                        dt_s=BLIND_DT_S, step_s=settings.step_s)
    return clearance(sweep, obstacle, settings.vehicle)


def winnable(obstacle: Obstacle, stamp: float, state: FrameState, camera: CameraModel,
             settings: ScenarioSettings) -> bool:
    """Seen and still avoidable at `stamp` (the first three conditions of a decision)."""
    if not bool(obstacle.present(stamp)):
        return False
    if visible_fraction(camera, obstacle, stamp, state.pose) < settings.visible_fraction:
        return False
    vehicle = settings.vehicle
    ahead = float(obstacle.distance(np.array(state.pose[:2]), np.array([stamp]))[0])
    if ahead <= vehicle.stopping_distance_m(state.speed) + vehicle.front_with_margin_m:
        return False
    stop = braking_sweep(state.speed, state.curvature, stamp, pose=state.pose,
                         vehicle=vehicle, horizon_s=settings.horizon_s, step_s=settings.step_s)
    return clearance(stop, obstacle, vehicle) >= 0.0


def decision_frames(obstacle: Obstacle, span: Sequence[FrameRef], track: OdometryTrack,
                    camera: CameraModel, settings: ScenarioSettings, *, warmup: int = 0
                    ) -> tuple[int, ...]:
    """The ordinals of the span's frames that decide (module doc); the first `warmup`
    frames never do."""
    out = []
    for k, ref in enumerate(span):
        if k < warmup:
            continue
        state = frame_state(track, ref.stamp)
        if winnable(obstacle, ref.stamp, state, camera, settings) \
                and blind_clearance(obstacle, ref.stamp, state, settings) < 0.0:
            out.append(k)
    return tuple(out)


def blind_avoids(obstacle: Obstacle, span: Sequence[FrameRef], decisions: Sequence[int],
                 track: OdometryTrack, settings: ScenarioSettings) -> bool:
    """Whether the blind continuation keeps clear in every decision frame (blind success)."""
    return all(blind_clearance(obstacle, span[k].stamp, frame_state(track, span[k].stamp),
                               settings) >= 0.0 for k in decisions)


def warmup_start(frames: Sequence[FrameRef], i: int, settings: ScenarioSettings) -> int | None:
    """The ordinal of the first warm-up frame before frames[i]: the frames of the warmup_s
    before it (i itself with warmup_s 0); None when the bag has none before it."""
    if settings.warmup_s <= 0:
        return i
    begin = frames[i].stamp - settings.warmup_s - 1e-6
    j = i
    while j > 0 and frames[j - 1].stamp >= begin:
        j -= 1
    return j if j < i else None


def candidate_starts(frames: Sequence[FrameRef], track: OdometryTrack,
                     settings: ScenarioSettings) -> list[int]:
    """Ordinals of the first deciding frame of the spans that odometry covers (from the
    warm-up on) and where the vehicle moves."""
    s = arc_length(track)
    starts = []
    for i in range(len(frames) - settings.frames + 1):
        warm = warmup_start(frames, i, settings)
        if warm is None:
            continue
        first, last = frames[i].stamp, frames[i + settings.frames - 1].stamp
        # odometry from before the first frame (the history; as much of lead_in_s as there
        # is) to tail_s after the last (the ground truth of the L2 horizon)
        if not track.covers(frames[warm].stamp, last + settings.tail_s):
            continue
        if track.unreliable_in(frames[warm].stamp - settings.lead_in_s,
                               last + settings.tail_s):
            continue   # the odometry's stamps jump back there: two timelines mixed
        end = min(last + settings.horizon_s, float(track.t[-1]))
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
    """A body of `kind` with sizes drawn from the settings; a barrier lies across `heading`,
    a cart (a vehicle-like box) along it."""
    height = _size(rng, settings, kind, 'height_m')
    if kind in ('barrier', 'cart'):
        turn = math.pi / 2.0 if kind == 'barrier' else 0.0
        yaw = math.remainder(heading + turn, 2.0 * math.pi)
        return Obstacle(kind=kind, x=x, y=y, t_ref=t_ref, height=height,
                        length=_size(rng, settings, kind, 'length_m'),
                        depth=_size(rng, settings, kind, 'depth_m'), yaw=yaw, vx=vx, vy=vy,
                        onset=onset)
    return Obstacle(kind=kind, x=x, y=y, t_ref=t_ref, height=height,
                    radius=_size(rng, settings, kind, 'radius_m'), vx=vx, vy=vy, onset=onset)


def place(scene_type: str, frames: Sequence[FrameRef], track: OdometryTrack, *,
          settings: ScenarioSettings, rng: np.random.Generator, kinds: Sequence[str],
          camera: CameraModel, used: Collection[int] = (), attempts: int = 200) -> Placement:
    """A span (not one of `used`) and an obstacle for one case, drawn with rng until its
    decision frames exist; PlacementError if none fits."""
    starts = [i for i in candidate_starts(frames, track, settings) if i not in set(used)]
    if not starts:
        raise PlacementError(
            f'no {"further " if used else ""}span of {settings.frames} frames with '
            f'{settings.tail_s:g} s of odometry after it where the vehicle drives at '
            f'{settings.min_speed_mps:g} m/s or more')
    if not kinds:
        raise PlacementError(f'no obstacle kind available for {scene_type}')
    s = arc_length(track)
    for _ in range(attempts):
        i0 = int(rng.choice(starts))
        warm = warmup_start(frames, i0, settings)
        assert warm is not None   # candidate_starts has only starts with a warm-up
        span = tuple(frames[warm:i0 + settings.frames])
        kind = str(rng.choice(list(kinds)))
        found = _place_in_span(scene_type, span[i0 - warm:], track, s=s, settings=settings,
                               rng=rng, kind=kind)
        if found is None:
            continue
        anchor, on_path = found
        decisions = decision_frames(on_path, span, track, camera, settings,
                                    warmup=i0 - warm)
        if not decisions:
            continue
        obstacle = on_path
        if scene_type != 'dynamic' and settings.lateral_offset_m:
            (_, _, heading) = frame_state(track, anchor).pose
            obstacle = replace(on_path, x=on_path.x - settings.lateral_offset_m
                               * math.sin(heading), y=on_path.y + settings.lateral_offset_m
                               * math.cos(heading))
        avoided = blind_avoids(obstacle, span, decisions, track, settings)
        if avoided and not settings.lateral_offset_m:
            continue   # the blind continuation would pass: no control for luck
        return Placement(start_index=i0, frames=span, anchor_stamp=anchor,
                         decision_frames=decisions, obstacle=obstacle, blind_avoids=avoided)
    raise PlacementError(f'could not place a {scene_type} obstacle that is seen, avoidable '
                         f'and in the way of the recorded drive in {attempts} tries (drive '
                         'too short, too slow or turning out of the camera\'s view)')


def _ahead_range(settings: ScenarioSettings, reach: float) -> tuple[float, float] | None:
    """ahead_m, shortened to `reach` (what the drive covers in the horizon) when slower."""
    lo, hi = settings.ahead_m
    hi = min(hi, reach)
    if hi <= 0:
        return None
    return (min(lo, 0.5 * hi), hi) if hi < lo else (lo, hi)


def _place_in_span(scene_type: str, span: Sequence[FrameRef], track: OdometryTrack, *,
                   s: np.ndarray, settings: ScenarioSettings, rng: np.random.Generator,
                   kind: str) -> tuple[float, Obstacle] | None:
    first = span[0].stamp

    def s_at(t: float) -> float:
        return float(np.interp(t, track.t, s))

    if scene_type == 'dynamic':
        return _crossing(span, track, s=s, settings=settings, rng=rng, kind=kind)
    onset = None
    ref = first
    if scene_type == 'sudden':
        onset = ref = span[len(span) - settings.sudden_frames].stamp
    reach = min(s_at(ref + settings.horizon_s), float(s[-1])) - s_at(ref)
    window = _ahead_range(settings, reach)
    if window is None:
        return None
    ahead = float(rng.uniform(*window)) if window[1] > window[0] else window[0]
    anchor = _time_at_distance(track, s, s_at(ref) + ahead)
    (px,), (py,), (heading,) = track.pose_at(np.array([anchor]))
    obstacle = make_obstacle(rng, settings, kind, x=float(px), y=float(py), t_ref=anchor,
                             heading=float(heading), onset=onset)
    return anchor, obstacle


def _crossing(span: Sequence[FrameRef], track: OdometryTrack, *, s: np.ndarray,
              settings: ScenarioSettings, rng: np.random.Generator, kind: str
              ) -> tuple[float, Obstacle] | None:
    """A mover that enters the corridor (half-width + margin + its radius either side of the
    recorded path) during the span and is inside it when the recorded drive gets there."""
    first, last = span[0].stamp, span[-1].stamp
    lo_v, hi_v = settings.crossing_speed_mps
    if last > first:
        lo_v = max(lo_v, settings.min_crossing_m / (last - first))
    if lo_v > hi_v:
        return None
    speed = float(rng.uniform(lo_v, hi_v)) if hi_v > lo_v else lo_v
    sign = 1.0 if rng.random() < 0.5 else -1.0
    probe = make_obstacle(rng, settings, kind, x=0.0, y=0.0, t_ref=0.0, heading=0.0)
    half = settings.vehicle.half_width_with_margin_m + probe.width / 2.0
    enter = float(rng.uniform(first, last)) if last > first else first
    centre = enter + half / speed                          # on the path's centre line then
    arrive = centre + float(rng.uniform(-0.3, 0.9)) * half / speed
    if arrive > float(track.t[-1]) or arrive <= first:
        return None
    (px,), (py,), (heading,) = track.pose_at(np.array([arrive]))
    motion = float(heading) + sign * math.pi / 2.0         # straight across the path
    # the mover's track goes through the path point, where it is at `centre`
    obstacle = replace(probe, x=float(px), y=float(py), t_ref=centre,
                       yaw=math.remainder(motion, 2.0 * math.pi) if probe.is_box else 0.0,
                       vx=speed * math.cos(motion), vy=speed * math.sin(motion))
    return arrive, obstacle


def _time_at_distance(track: OdometryTrack, s: np.ndarray, target: float) -> float:
    """The first stamp at which the drive has covered `target` metres (linear in between)."""
    k = int(np.searchsorted(s, target, side='left'))
    k = min(max(k, 1), len(s) - 1)
    ds = s[k] - s[k - 1]
    frac = (target - s[k - 1]) / ds if ds > 0 else 0.0
    return float(track.t[k - 1] + frac * (track.t[k] - track.t[k - 1]))


def corridor_entry(obstacle: Obstacle, track: OdometryTrack, settings: ScenarioSettings,
                   stamps: np.ndarray) -> np.ndarray:
    """Whether the mover is inside the recorded path's corridor at each stamp (nearest
    distance to the path's points within half-width + margin + its half width)."""
    centres = obstacle.centre_at(stamps)
    path = np.stack([track.x, track.y], axis=1)
    gaps = np.min(np.hypot(centres[:, None, 0] - path[None, :, 0],
                           centres[:, None, 1] - path[None, :, 1]), axis=1)
    return gaps <= settings.vehicle.half_width_with_margin_m + obstacle.width / 2.0
