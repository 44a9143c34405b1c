"""The plan guard: each chain and the fused path checked against the VP-Block's own labels.

The paper shows the segmentation to the model only as a picture, so a hallucinated plan
into a tree or a puddle would go out as it is. The guard uses the same labels a second
time, as a map of the ground: it sweeps the vehicle's footprint along a trajectory in the
base frame, samples it every `sampling.step_m` metres along the path and at
`sampling.lateral_points` points across its width, projects the samples onto the image
through the camera model under a flat-ground assumption, and reads the label under each.

Every sample lands in one of these classes: a legend label (grass, dirt_mud, puddle, ...,
non_traversable, obstacle), `outside_image` (off the image's sides or top, or behind the
camera), `beyond_range` (farther than `max_range_m`), or `below_view` (ground nearer than
the image's bottom edge, or under the vehicle now: this frame cannot see it; it is left out
of the verdict, because the vehicle saw it in earlier frames as it drove up). Which labels
are unsafe (and so whether puddles or mud count) and which count as unseen is
configuration (config/guard.yaml), not code.

A step is unsafe when at least `min_unsafe_samples` of its samples are on unsafe labels;
else unseen when more than `max_unseen_fraction` of its judged samples are unseen. The
trajectory is unsafe if any step is, else unseen if any step is, else ok. Without labels the
verdict is unseen, never ok. Plain numpy, no ROS: the node and the replay share it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from offemma_msgs_py.legend import Legend
from offemma_planner.core.camera import CameraModel
from offemma_planner.guard.config import DEFAULT_GUARD_FILE, GuardConfig, load_guard_config
from offemma_planner.guard.footprint import FootprintSamples, sweep_footprints

# Sample classes that are not legend labels; codes after the 256 label ids.
# PADDING fills the rows a short path has in a batch with longer ones. NOT_REMEMBERED: below
# the view now and never seen (or forgotten) by the memory; MOVING: where a tracked obstacle
# will be when the vehicle is there.
OUTSIDE_IMAGE, BEYOND_RANGE, BELOW_VIEW, PADDING = 256, 257, 258, 259
NOT_REMEMBERED, MOVING = 260, 261
_CODES = 262
_PLACE_NAMES = {OUTSIDE_IMAGE: 'outside_image', BEYOND_RANGE: 'beyond_range',
                BELOW_VIEW: 'below_view', NOT_REMEMBERED: 'not_remembered',
                MOVING: 'moving_obstacle'}


class Verdict(str, enum.Enum):
    """What the guard says about one trajectory."""

    OK = 'ok'
    UNSAFE = 'unsafe'
    UNSEEN = 'unseen'


class GuardMode(str, enum.Enum):
    """What the planner does with the verdicts (parameter guard.mode)."""

    OFF = 'off'          # no check
    REPORT = 'report'    # verdicts in the record and diagnostics only
    CHAINS = 'chains'    # unsafe chains are left out before fusion
    STOP = 'stop'        # an unsafe fused path is replaced by the feasible stop
    STEER = 'steer'      # an unsafe fused path is replaced by the nearest safe plan


GUARD_MODES = tuple(mode.value for mode in GuardMode)


class LabelsError(ValueError):
    """The labels image cannot be read as this camera's label ids."""


@dataclass(frozen=True)
class StepCheck:
    """One horizon step: how many footprint samples fell in each class, and its verdict."""

    step: int                      # 1-based, as the plan's points
    t_s: float                     # time at the end of the step
    verdict: Verdict
    classes: dict[str, int]

    def to_record(self) -> dict[str, Any]:
        return {'step': self.step, 't_s': self.t_s, 'verdict': self.verdict.value,
                'classes': dict(self.classes)}


@dataclass(frozen=True)
class GuardResult:
    """The guard's answer for one trajectory. first_unsafe_t_s and _distance_m say when and
    after how many metres of driving (base_link) the footprint's front reaches unsafe ground."""

    verdict: Verdict
    reason: str
    steps: tuple[StepCheck, ...] = ()
    first_unsafe_step: int | None = None
    first_unsafe_t_s: float | None = None
    first_unsafe_distance_m: float | None = None
    traversable_fraction: float = 0.0
    seen_fraction: float = 0.0

    @classmethod
    def unseen(cls, reason: str) -> GuardResult:
        """The answer where nothing could be checked (no labels, a broken labels image)."""
        return cls(Verdict.UNSEEN, reason)

    def to_record(self) -> dict[str, Any]:
        return {'verdict': self.verdict.value, 'reason': self.reason,
                'first_unsafe_step': self.first_unsafe_step,
                'first_unsafe_t_s': self.first_unsafe_t_s,
                'first_unsafe_distance_m': self.first_unsafe_distance_m,
                'traversable_fraction': self.traversable_fraction,
                'seen_fraction': self.seen_fraction,
                'steps': [s.to_record() for s in self.steps]}


@dataclass(frozen=True)
class MovingConflict:
    """Where a tracked obstacle, moved as predicted, first meets the swept footprint."""

    t_s: float                     # time from the plan's stamp
    distance_m: float              # how far base_link has driven by then
    what: str                      # e.g. 'obstacle track 3 (1.2 m/s)'


class GroundMemory(Protocol):
    """What the guard asks of a memory of the ground, in the plan's base frame."""

    def codes_at(self, points_base: np.ndarray) -> np.ndarray:
        """(n,) remembered label id at each (n, 2) ground point, or NOT_REMEMBERED."""
        ...

    def moving_conflicts(self, trajectories: np.ndarray, dt_s: float
                         ) -> list[MovingConflict | None]:
        """For each (n, 2) path of a (T, n, 2) stack, its first conflict with a moving
        obstacle, or None."""
        ...

    def terrain_near(self, points_base: np.ndarray, gap_m: float) -> np.ndarray:
        """(n,) an unsafe terrain label remembered within gap_m of each point, else 0."""
        ...


class PlanGuard:
    """Checks trajectories against a labels image, with one config and one legend."""

    def __init__(self, config: GuardConfig, legend: Legend) -> None:
        self.config = config
        self.legend = legend
        names = [f'id_{i}' for i in range(256)] + ['', '', '', 'padding', '', '']
        for label in legend.labels:
            names[label.id] = label.name
        for code, name in _PLACE_NAMES.items():
            names[code] = name
        self._names = names
        known = {label.name for label in legend.labels}
        for key, wanted in (('unsafe_labels', config.unsafe_labels),
                            ('unseen_labels', config.unseen_labels),
                            ('tracking.labels', config.tracking.labels)):
            missing = sorted(set(wanted) - known)
            if missing:
                raise ValueError(f'guard config {key}: {", ".join(missing)} not in the legend '
                                 f'(have: {", ".join(sorted(known))})')
        # Lookup tables over the codes: which are unsafe, unseen, judged, seen, traversable.
        unsafe = np.zeros(_CODES, dtype=bool)
        unseen = np.zeros(_CODES, dtype=bool)
        traversable = np.zeros(_CODES, dtype=bool)
        unseen[:256] = True            # ids the legend does not have
        for label in legend.labels:
            unseen[label.id] = label.name in config.unseen_labels
            unsafe[label.id] = label.name in config.unsafe_labels
            traversable[label.id] = label.group == 'traversable'
        unseen[[OUTSIDE_IMAGE, BEYOND_RANGE, NOT_REMEMBERED]] = True
        unsafe[MOVING] = True
        judged = np.ones(_CODES, dtype=bool)
        judged[[BELOW_VIEW, PADDING]] = False
        seen = judged & ~unseen
        self._unsafe = unsafe
        self._unseen = unseen
        # (codes, 5) columns: unsafe, judged, unseen, seen, seen and traversable
        self._tables = np.stack([unsafe, judged, unseen, seen, seen & traversable],
                                axis=1).astype(float)
        self._unsafe_codes = frozenset(np.flatnonzero(unsafe).tolist())
        self._unseen_codes = frozenset(np.flatnonzero(unseen).tolist())
        self._traversable_codes = frozenset(np.flatnonzero(seen & traversable).tolist())
        half = config.half_width_m + config.margin_m
        self._lateral = np.linspace(-half, half, config.lateral_points)
        # the farthest a point of the footprint rectangle is from its nearest sample
        across = 2.0 * half / max(1, config.lateral_points - 1)
        self._sample_gap_m = 0.5 * math.hypot(across, config.step_m)

    def camera_for(self, labels: np.ndarray) -> CameraModel:
        """The RELLIS camera scaled to the labels' size, on the configured mount (for when
        no camera_info is at hand)."""
        height, width = np.asarray(labels).shape[:2]
        return CameraModel.from_mount(self.config.camera_mount,
                                      CameraModel.rellis(int(width), int(height)))

    def footprint(self, trajectory: np.ndarray, dt_s: float) -> FootprintSamples:
        """The swept footprint of one (n, 2) path (T = 1)."""
        return self.footprints(np.asarray(trajectory, dtype=float).reshape(1, -1, 2), dt_s)

    def footprints(self, trajectories: np.ndarray, dt_s: float) -> FootprintSamples:
        """Sweep the footprint along each (n, 2) path of a (T, n, 2) stack (guard/footprint.py)."""
        cfg = self.config
        return sweep_footprints(trajectories, dt_s, front_m=cfg.front_m + cfg.margin_m,
                                step_m=cfg.step_m, lateral=self._lateral)

    def sample_codes(self, labels: np.ndarray | None, camera: CameraModel | None,
                     samples: FootprintSamples, memory: GroundMemory | None = None
                     ) -> np.ndarray:
        """(T, M, k) class code of every sample: its label id, or OUTSIDE_IMAGE,
        BEYOND_RANGE, BELOW_VIEW, NOT_REMEMBERED, PADDING. With a memory, a sample this
        frame does not see (unseen, or below the view beyond the vehicle's own footprint)
        takes the label the memory remembers there; one below the view that the memory
        never saw is NOT_REMEMBERED (unseen). labels None: the memory alone."""
        shape = samples.points.shape[:-1]
        k = shape[-1]
        flat = samples.points.reshape(-1, 2)
        near = np.repeat((samples.s < self.config.front_m + self.config.margin_m).ravel(), k)
        codes = np.full(len(flat), OUTSIDE_IMAGE, dtype=np.int64)
        if labels is not None and camera is not None:
            uv, in_front = camera.project(np.column_stack([flat, np.zeros(len(flat))]))
            col = np.floor(uv[:, 0])
            row = np.floor(uv[:, 1])
            height, width = labels.shape
            inside = in_front & (col >= 0) & (col < width) & (row >= 0) & (row < height)
            below = (in_front & (row >= height)) | (~in_front & near)
            in_range = np.hypot(flat[:, 0], flat[:, 1]) <= self.config.max_range_m
            seen = inside & in_range
            codes[seen] = labels[row[seen].astype(np.intp), col[seen].astype(np.intp)]
            codes[inside & ~in_range] = BEYOND_RANGE
            codes[below] = BELOW_VIEW
        else:
            codes[near] = BELOW_VIEW
        valid = np.repeat(samples.valid.ravel(), k)
        if memory is not None:
            hidden = codes == BELOW_VIEW
            ask = valid & ((hidden & ~near) | self._unseen[codes])
            index = np.flatnonzero(ask)
            remembered = memory.codes_at(flat[index])
            known = remembered != NOT_REMEMBERED
            codes[index[known]] = remembered[known]
            codes[index[~known & hidden[index]]] = NOT_REMEMBERED
            # unsafe terrain between the samples (a thin pole): the memory's cells near each
            # sample, within the largest gap between a sample and a point of the rectangle
            open_ = np.flatnonzero(valid & ~self._unsafe[codes])
            near_unsafe = memory.terrain_near(flat[open_], self._sample_gap_m)
            codes[open_[near_unsafe > 0]] = near_unsafe[near_unsafe > 0]
        codes[~valid] = PADDING
        return codes.reshape(shape)

    def check(self, labels: np.ndarray | None, camera: CameraModel | None,
              trajectory: np.ndarray | None, dt_s: float = 1.0,
              memory: GroundMemory | None = None) -> GuardResult:
        """The guard's verdict on one (n, 2) trajectory (see check_many)."""
        return self.check_many(labels, camera, [trajectory], dt_s, memory)[0]

    def check_many(self, labels: np.ndarray | None, camera: CameraModel | None,
                   trajectories: Sequence[np.ndarray | None], dt_s: float = 1.0,
                   memory: GroundMemory | None = None) -> list[GuardResult]:
        """Verdicts on the (n, 2) trajectories of one frame, swept, projected and looked up
        together. No trajectory, or no labels and no memory, gives unseen; so does a camera
        that camera_problem refuses. Raises LabelsError for a labels image that is not an
        HxW integer array of the camera's size. camera None: camera_for(labels). memory:
        the ground remembered from earlier frames and the obstacles' predicted motion
        (guard/memory.py's MemoryView), judged with this frame's labels."""
        results: list[GuardResult | None] = [None] * len(trajectories)
        groups: dict[int, list[tuple[int, np.ndarray]]] = {}
        problem = camera_problem(camera) if camera is not None else None
        for i, trajectory in enumerate(trajectories):
            xy = None if trajectory is None else np.asarray(trajectory, dtype=float)
            if xy is None:
                results[i] = GuardResult.unseen('no trajectory')
            elif xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0:
                results[i] = GuardResult.unseen(f'not an (n, 2) trajectory: shape {xy.shape}')
            elif not np.all(np.isfinite(xy)):
                results[i] = GuardResult.unseen('trajectory not finite')
            elif problem is not None:
                results[i] = GuardResult.unseen(f'camera refused: {problem}')
            elif labels is None and memory is None:
                results[i] = GuardResult.unseen('no labels for this frame')
            else:
                groups.setdefault(len(xy), []).append((i, xy))
        if groups:
            if labels is not None:
                labels = check_labels(labels, camera)
                camera = camera if camera is not None else self.camera_for(labels)
            for n, members in groups.items():
                stack = np.stack([xy for _, xy in members])
                samples = self.footprints(stack, dt_s)
                codes = self.sample_codes(labels, camera, samples, memory)
                judged = self._judge(codes, samples, n, dt_s)
                if memory is not None:
                    judged = [_with_motion(result, conflict, dt_s) for result, conflict
                              in zip(judged, memory.moving_conflicts(stack, dt_s), strict=True)]
                for (i, _), result in zip(members, judged, strict=True):
                    results[i] = result
        return [r if r is not None else GuardResult.unseen('not checked') for r in results]

    def _judge(self, codes: np.ndarray, samples: FootprintSamples, n: int,
               dt_s: float) -> list[GuardResult]:
        """The verdicts of T trajectories from their (T, M, k) sample codes. The arrays are
        reduced first and turned into Python lists once: per-element numpy access would
        cost more than the whole projection."""
        cfg = self.config
        count = codes.shape[0]
        keys = (np.arange(count)[:, None] * n + samples.step)[..., None] * _CODES + codes
        counts = np.bincount(keys.ravel(), minlength=count * n * _CODES).reshape(
            count, n, _CODES)
        counts[..., PADDING] = 0
        per_step = counts.astype(float) @ self._tables      # (T, n, 5)
        unsafe, judged, unseen = per_step[..., 0], per_step[..., 1], per_step[..., 2]
        step_unsafe = unsafe >= cfg.min_unsafe_samples
        step_unseen = ~step_unsafe & (unseen > cfg.max_unseen_fraction * np.maximum(judged, 1))
        sums = per_step.sum(axis=1).tolist()                 # (T, 5)
        hits = self._unsafe[codes].any(axis=2)               # (T, M) rows touching unsafe
        names = self._names
        classes: list[list[dict[str, int]]] = [[{} for _ in range(n)] for _ in range(count)]
        totals: list[dict[int, int]] = [{} for _ in range(count)]
        nz_t, nz_i, nz_c = np.nonzero(counts)
        for t, i, code, value in zip(nz_t.tolist(), nz_i.tolist(), nz_c.tolist(),
                                     counts[nz_t, nz_i, nz_c].tolist(), strict=True):
            classes[t][i][names[code]] = value
            totals[t][code] = totals[t].get(code, 0) + value
        unsafe_steps, unseen_steps = step_unsafe.tolist(), step_unseen.tolist()
        times = [round((i + 1) * dt_s, 6) for i in range(n)]
        results = []
        for t in range(count):
            steps = tuple(StepCheck(step=i + 1, t_s=times[i],
                                    verdict=(Verdict.UNSAFE if unsafe_steps[t][i] else
                                             Verdict.UNSEEN if unseen_steps[t][i] else
                                             Verdict.OK),
                                    classes=classes[t][i]) for i in range(n))
            judged_all, seen, traversable = sums[t][1], sums[t][3], sums[t][4]
            traversable_fraction = round(traversable / seen, 4) if seen else 0.0
            seen_fraction = round(seen / judged_all, 4) if judged_all else 0.0
            fractions = (traversable_fraction, seen_fraction)
            if True in unsafe_steps[t]:
                first = unsafe_steps[t].index(True)
                in_step = samples.step[t] == first
                hit = hits[t] & in_step
                row = int(np.argmax(hit if hit.any() else in_step))
                t_s = round(float(samples.t_s[t, row]), 3)
                distance = round(float(samples.base_distance[t, row]), 3)
                in_first = counts[t, first]
                what = self._top({c: int(in_first[c]) for c in self._unsafe_codes},
                                 self._unsafe_codes)
                reason = (f'{what} under the footprint in step {first + 1} '
                          f'(front reaches it at t {t_s:.1f} s, after {distance:.1f} m)')
                results.append(GuardResult(Verdict.UNSAFE, reason, steps, first + 1, t_s,
                                           distance, *fractions))
            elif True in unseen_steps[t]:
                which = [i + 1 for i, flag in enumerate(unseen_steps[t]) if flag]
                what = self._top(totals[t], self._unseen_codes)
                reason = (f'step{"s" if len(which) > 1 else ""} {_spans(which)} not seen '
                          f'({what}); {seen_fraction:.0%} of the footprint seen')
                results.append(GuardResult(Verdict.UNSEEN, reason, steps, None, None, None,
                                           *fractions))
            else:
                if not seen:
                    reason = 'clear: the whole footprint is below the view (nothing to check)'
                else:
                    what = self._top(totals[t], self._traversable_codes)
                    reason = (f'clear: {traversable_fraction:.0%} traversable '
                              f'({what or "no traversable ground"})')
                results.append(GuardResult(Verdict.OK, reason, steps, None, None, None,
                                           *fractions))
        return results

    def _top(self, counts: Mapping[int, int], codes: frozenset[int], most: int = 3) -> str:
        """'obstacle 12, non_traversable 3': the classes among codes in counts, most first."""
        present = sorted((c for c in counts if c in codes and counts[c] > 0),
                         key=lambda c: -counts[c])
        return ', '.join(f'{self._names[c]} {counts[c]}' for c in present[:most])

def camera_problem(camera: CameraModel) -> str | None:
    """Why the guard cannot trust this camera (a camera_info with fx = 0 maps every ground
    point to the principal point and makes every plan 'clear'); None when it can."""
    for name in ('fx', 'fy'):
        value = getattr(camera, name)
        if not (math.isfinite(value) and value > 0):
            return f'focal length {name} = {value!r} (must be finite and > 0)'
    if camera.width < 1 or camera.height < 1:
        return f'image size {camera.width}x{camera.height}'
    for name, size in (('cx', camera.width), ('cy', camera.height)):
        value = getattr(camera, name)
        if not (math.isfinite(value) and 0 <= value <= size):
            return (f'principal point {name} = {value!r} outside the '
                    f'{camera.width}x{camera.height} image')
    mount = (camera.mount_x, camera.mount_y, camera.mount_z, camera.pitch)
    if not all(math.isfinite(v) for v in mount) or camera.mount_z <= 0:
        return f'camera mount {mount} (z must be > 0, all finite)'
    return None


def _with_motion(result: GuardResult, conflict: MovingConflict | None,
                 dt_s: float) -> GuardResult:
    """result, made unsafe where a moving obstacle meets the footprint before any static
    unsafe ground does."""
    if conflict is None or not result.steps:
        return result
    if result.first_unsafe_t_s is not None and result.first_unsafe_t_s <= conflict.t_s:
        return result
    index = min(len(result.steps), max(1, math.ceil(conflict.t_s / dt_s - 1e-9))) - 1
    steps = list(result.steps)
    hit = steps[index]
    steps[index] = replace(hit, verdict=Verdict.UNSAFE,
                           classes={**hit.classes, 'moving_obstacle': 1})
    t_s, distance = round(conflict.t_s, 3), round(conflict.distance_m, 3)
    reason = (f'{conflict.what} meets the footprint in step {index + 1} '
              f'(at t {t_s:.1f} s, after {distance:.1f} m)')
    return replace(result, verdict=Verdict.UNSAFE, reason=reason, steps=tuple(steps),
                   first_unsafe_step=index + 1, first_unsafe_t_s=t_s,
                   first_unsafe_distance_m=distance)


def check_labels(labels: Any, camera: CameraModel | None = None) -> np.ndarray:
    """labels as an HxW array of label ids; LabelsError (one line) when it is not one."""
    array = np.asarray(labels)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.ndim != 2 or array.size == 0:
        raise LabelsError(f'labels must be an HxW image of label ids, got shape {array.shape}')
    if not np.issubdtype(array.dtype, np.integer):
        raise LabelsError(f'labels must hold integer label ids, got {array.dtype}')
    if camera is not None and array.shape != (camera.height, camera.width):
        raise LabelsError(f'labels are {array.shape[1]}x{array.shape[0]}, the camera is '
                          f'{camera.width}x{camera.height}')
    if array.dtype != np.uint8:
        if array.min() < 0 or array.max() > 255:
            raise LabelsError('labels must be label ids 0-255')
        array = array.astype(np.uint8)
    return array


def _spans(numbers: Sequence[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    spans: list[str] = []
    start = prev = numbers[0]
    for n in [*numbers[1:], None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        spans.append(str(start) if start == prev else f'{start}-{prev}')
        if n is not None:
            start = prev = n
    return ', '.join(spans)


__all__ = ['BELOW_VIEW', 'BEYOND_RANGE', 'DEFAULT_GUARD_FILE', 'GUARD_MODES', 'MOVING',
           'NOT_REMEMBERED', 'OUTSIDE_IMAGE', 'PADDING', 'FootprintSamples', 'GroundMemory',
           'GuardConfig', 'GuardMode', 'GuardResult', 'LabelsError', 'MovingConflict',
           'PlanGuard', 'StepCheck', 'Verdict', 'camera_problem', 'check_labels',
           'load_guard_config']
