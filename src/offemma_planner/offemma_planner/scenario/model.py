"""Obstacles, cases and the suite manifest that makes every case reproducible.

An obstacle is a body standing on the ground plane in the odometry frame: a footprint (a disc
of `radius`, or a box `length` x `depth` turned by `yaw`), a height, a velocity (dynamic ones)
and an onset stamp before which it does not exist (sudden ones). A case is one short sequence
cut from a source bag with one obstacle in it. The manifest holds the settings the suite was
built with and one line per case with every parameter, so a rebuild needs nothing else (but
the source bags, and the person cut-out for cases that draw one).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from offemma_msgs_py.config import load_yaml
from offemma_msgs_py.legend import load_legend
from offemma_planner.core.vehicle import (
    DEFAULT_VEHICLE_FILE,
    VehicleSpec,
    load_vehicle_spec,
    vehicle_from_mapping,
)
from offemma_planner.scenario.checks import (
    MAX_AHEAD_M,
    MAX_FRAMES,
    MAX_SAMPLES,
    MAX_SECONDS,
    MAX_SIZE_M,
    MAX_SPEED_MPS,
    MIN_STEP_S,
    case_values,
    integer,
    number,
    obstacle_numbers,
)

SCENE_TYPES = ('static', 'dynamic', 'sudden')
KINDS = ('rock', 'barrier', 'pole', 'person', 'walker', 'cart')
#: The legend label each kind is drawn with in a case's labels topic, as RELLIS-3D's
#: ontology and OFFSEG's groups class them: rock (rubble, log), barrier and pole are
#: non-traversable terrain; person and vehicle are obstacles, the class that may move.
KIND_LABELS = {'rock': 'non_traversable', 'barrier': 'non_traversable',
               'pole': 'non_traversable', 'person': 'obstacle', 'walker': 'obstacle',
               'cart': 'obstacle'}
FORMATS = ('ros1', 'mcap')
MANIFEST_FILE = 'manifest.yaml'
MANIFEST_VERSION = 1
CONFIG_FILE = 'scenario.yaml'


class ManifestError(ValueError):
    """A manifest or a scenario config that cannot be used; str() is one line."""


@dataclass(frozen=True)
class Obstacle:
    """A body on the ground plane, odometry frame; at (x, y) at stamp t_ref, moving (vx, vy)."""

    kind: str
    x: float
    y: float
    t_ref: float
    height: float
    radius: float = 0.0
    length: float = 0.0
    depth: float = 0.0
    yaw: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    onset: float | None = None

    @property
    def is_box(self) -> bool:
        return self.radius <= 0.0

    @property
    def width(self) -> float:
        """Its widest horizontal extent (a billboard of this width is what the camera sees)."""
        return self.length if self.is_box else 2.0 * self.radius

    def present(self, t: np.ndarray | float) -> np.ndarray:
        """Whether it exists at stamp(s) t."""
        times = np.asarray(t, dtype=float)
        if self.onset is None:
            return np.ones(times.shape, dtype=bool)
        return times >= self.onset - 1e-9

    def centre_at(self, t: np.ndarray | float) -> np.ndarray:
        """(n, 2) footprint centres at stamps t (constant velocity)."""
        times = np.atleast_1d(np.asarray(t, dtype=float)) - self.t_ref
        return np.stack([self.x + self.vx * times, self.y + self.vy * times], axis=1)

    def distance(self, points: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Distance from each (n, 2) point to the footprint at its stamp (0 inside it);
        infinite where the obstacle does not exist yet."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        rel = pts - self.centre_at(t)
        if self.is_box:
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            along = np.abs(c * rel[:, 0] + s * rel[:, 1]) - self.length / 2.0
            across = np.abs(-s * rel[:, 0] + c * rel[:, 1]) - self.depth / 2.0
            out = np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))
        else:
            out = np.maximum(np.hypot(rel[:, 0], rel[:, 1]) - self.radius, 0.0)
        return np.where(self.present(np.broadcast_to(t, out.shape)), out, np.inf)


@dataclass(frozen=True)
class Case:
    """One scenario: a span of a source bag, one obstacle, the bag it is written to.

    anchor_stamp is when the recorded drive reaches the point of its path the obstacle was
    placed from (static, sudden) or where its track crosses the path (dynamic); decision
    frames (docs/scenarios.md) are found from it. Stamps are bag seconds (header stamps).
    """

    case_id: str
    scene_type: str
    seed: int
    sources: tuple[str, ...]
    start_ns: int
    end_ns: int
    frames: int
    anchor_stamp: float
    decision_frames: tuple[int, ...]
    obstacle: Obstacle
    bag: str
    fmt: str = 'ros1'
    image_scale: float = 1.0
    lateral_offset_m: float = 0.0
    person_sha256: str | None = None
    blind_avoids: bool | None = None
    suite_seed: int | None = None

    def to_line(self) -> dict[str, Any]:
        data = asdict(self)
        data['sources'] = list(self.sources)
        data['decision_frames'] = list(self.decision_frames)
        for key in ('blind_avoids', 'suite_seed'):   # absent from suites built before them
            if data[key] is None:
                del data[key]
        data['obstacle'] = {k: v for k, v in asdict(self.obstacle).items()
                            if v is not None and (v != 0.0 or k in ('x', 'y', 't_ref'))}
        return data

    @classmethod
    def from_line(cls, data: Mapping[str, Any]) -> Case:
        _check_keys(cls, data, 'keys')
        case_values(dict(data))
        obstacle_data = dict(data['obstacle'])
        _check_keys(Obstacle, obstacle_data, 'obstacle keys')
        obstacle_numbers(obstacle_data)
        obstacle = Obstacle(**obstacle_data)
        case = cls(**{**data, 'sources': tuple(data['sources']),
                      'decision_frames': tuple(data['decision_frames']),
                      'obstacle': obstacle})
        case.check()
        return case

    def check(self) -> None:
        """ValueError unless every field is of a usable value."""
        ob = self.obstacle
        if self.scene_type not in SCENE_TYPES:
            raise ValueError(f'scene_type {self.scene_type!r} is not one of '
                             f'{", ".join(SCENE_TYPES)}')
        if ob.kind not in KINDS:
            raise ValueError(f'obstacle kind {ob.kind!r} is not one of {", ".join(KINDS)}')
        if self.fmt not in FORMATS:
            raise ValueError(f'format {self.fmt!r} is not one of {", ".join(FORMATS)}')
        numbers = [ob.x, ob.y, ob.t_ref, ob.height, ob.radius, ob.length, ob.depth, ob.yaw,
                   ob.vx, ob.vy, self.anchor_stamp, self.image_scale, self.lateral_offset_m]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers):
            raise ValueError('every number must be finite')
        if ob.height <= 0 or (ob.radius <= 0 and (ob.length <= 0 or ob.depth <= 0)):
            raise ValueError('an obstacle needs a height and a radius or a length and depth')
        if not 0 < self.image_scale <= 1.0:
            raise ValueError('image_scale must be in (0, 1]')
        if self.frames < 1 or self.end_ns < self.start_ns or not self.sources:
            raise ValueError('a case needs sources, frames and a span that does not end '
                             'before it starts')
        if not self.decision_frames or not all(0 <= i < self.frames
                                               for i in self.decision_frames):
            raise ValueError('decision_frames must name frames of the case')
        if not self.bag or Path(self.bag).is_absolute() or '..' in Path(self.bag).parts:
            raise ValueError(f'bag {self.bag!r} must be a name inside the suite folder')


def _check_keys(cls: type, data: Mapping[str, Any], what: str) -> None:
    """ValueError naming the unknown and the missing keys of a dataclass's fields."""
    names = {f.name for f in fields(cls)}
    required = {f.name for f in fields(cls)
                if f.default is MISSING and f.default_factory is MISSING}
    unknown, missing = sorted(set(data) - names), sorted(required - set(data))
    if unknown:
        raise ValueError(f'unknown {what} {", ".join(unknown)}')
    if missing:
        raise ValueError(f'missing {what} {", ".join(missing)}')


@dataclass(frozen=True)
class ScenarioSettings:
    """config/scenario.yaml, checked; a suite keeps the settings it was built with."""

    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    horizon_s: float = 5.0
    step_s: float = 0.05
    visible_fraction: float = 0.5
    frames: int = 8
    lead_in_s: float = 2.0
    warmup_s: float = 1.0
    tail_s: float = 3.2
    min_speed_mps: float = 0.5
    ahead_m: tuple[float, float] = (6.0, 15.0)
    crossing_speed_mps: tuple[float, float] = (1.0, 2.0)
    min_crossing_m: float = 1.0
    lateral_offset_m: float = 0.0
    sudden_frames: int = 2
    kinds: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: {
        'static': ('rock', 'barrier', 'pole'), 'dynamic': ('person', 'walker', 'cart'),
        'sudden': ('rock', 'barrier', 'person')})
    sprites: Mapping[str, Mapping[str, tuple[float, float]]] = field(default_factory=dict)
    person_label_ids: tuple[int, ...] = (17,)
    kind_labels: Mapping[str, str] = field(default_factory=lambda: dict(KIND_LABELS))
    image_scale: float = 1.0
    obstacles_topic: str = '/offemma/scenario/obstacles'
    labels_topic: str = '/offemma/scenario/labels'

    @classmethod
    def from_config(cls, data: Mapping[str, Any], where: str = CONFIG_FILE,
                    vehicle: VehicleSpec | None = None) -> ScenarioSettings:
        """From the nested layout of config/scenario.yaml (its `vehicle`, as a manifest
        records it, else `vehicle`, else the default spec); ManifestError naming `where`."""
        def real(section: Mapping[str, Any], name: str, key: str) -> float:
            return number(section.get(key, getattr(cls, key)), f'{name}.{key}')

        def whole(section: Mapping[str, Any], name: str, key: str) -> int:
            return integer(section.get(key, getattr(cls, key)), f'{name}.{key}')

        try:
            success = data.get('success', {})
            case, place = data.get('case', {}), data.get('placement', {})
            sprites, output = dict(data.get('sprites', {})), data.get('output', {})
            person_ids = tuple(integer(i, 'sprites.person_label_ids', 0, 255)
                               for i in sprites.pop('person_label_ids', (17,)))
            sizes = {kind: {key: _pair(value) for key, value in dict(spec).items()}
                     for kind, spec in sprites.items()}
            kinds = {scene: tuple(str(k) for k in names)
                     for scene, names in dict(place.get('kinds', {})).items()}
            recorded = data.get('vehicle')
            spec = vehicle_from_mapping(recorded) if recorded is not None \
                else vehicle or VehicleSpec()
            settings = cls(
                vehicle=spec,
                horizon_s=real(success, 'success', 'horizon_s'),
                step_s=real(success, 'success', 'step_s'),
                visible_fraction=real(success, 'success', 'visible_fraction'),
                frames=whole(case, 'case', 'frames'),
                lead_in_s=real(case, 'case', 'lead_in_s'),
                warmup_s=real(case, 'case', 'warmup_s'),
                tail_s=real(case, 'case', 'tail_s'),
                min_speed_mps=real(case, 'case', 'min_speed_mps'),
                ahead_m=_pair(place.get('ahead_m', cls.ahead_m)),
                crossing_speed_mps=_pair(place.get('crossing_speed_mps',
                                                   cls.crossing_speed_mps)),
                min_crossing_m=real(place, 'placement', 'min_crossing_m'),
                lateral_offset_m=real(place, 'placement', 'lateral_offset_m'),
                sudden_frames=whole(place, 'placement', 'sudden_frames'),
                kinds=kinds or cls().kinds, sprites=sizes, person_label_ids=person_ids,
                kind_labels={**KIND_LABELS, **{str(k): str(v) for k, v in
                                               dict(output.get('kind_labels', {})).items()}},
                image_scale=real(output, 'output', 'image_scale'),
                obstacles_topic=str(output.get('obstacles_topic', cls.obstacles_topic)),
                labels_topic=str(output.get('labels_topic', cls.labels_topic)))
        except (AttributeError, TypeError, ValueError, KeyError) as exc:
            raise ManifestError(f'{where}: bad scenario settings ({exc})') from exc
        settings.check(where)
        return settings

    def check(self, where: str = CONFIG_FILE) -> None:
        problems = []
        numbers = [self.horizon_s, self.step_s, self.visible_fraction, self.lead_in_s,
                   self.warmup_s,
                   self.tail_s, self.min_speed_mps, *self.ahead_m, *self.crossing_speed_mps,
                   self.min_crossing_m, self.lateral_offset_m, self.image_scale]
        if not all(math.isfinite(v) for v in numbers):
            raise ManifestError(f'{where}: every number must be finite (not nan or inf)')
        if not 0 < self.visible_fraction <= 1:
            problems.append('success.visible_fraction must be in (0, 1]')
        if self.min_crossing_m < 0 or self.min_speed_mps <= 0:
            problems.append('placement.min_crossing_m >= 0 and case.min_speed_mps > 0')
        if not 0 < self.horizon_s <= MAX_SECONDS or not MIN_STEP_S <= self.step_s \
                <= self.horizon_s or self.horizon_s / self.step_s > MAX_SAMPLES:
            problems.append(f'success.horizon_s must be in (0, {MAX_SECONDS:g}] s and step_s '
                            f'at least {MIN_STEP_S:g} s, at most horizon_s and at least '
                            f'horizon_s / {MAX_SAMPLES}')
        if not 1 <= self.frames <= MAX_FRAMES or not 1 <= self.sudden_frames <= self.frames:
            problems.append(f'case.frames 1 to {MAX_FRAMES} and 1 <= placement.sudden_frames '
                            '<= frames')
        if not 3.0 <= self.tail_s <= MAX_SECONDS or not 0 <= self.lead_in_s <= MAX_SECONDS \
                or not 0 <= self.warmup_s <= MAX_SECONDS:
            problems.append(f'case.tail_s must be 3 s (the L2 horizon) to {MAX_SECONDS:g} s, '
                            f'lead_in_s and warmup_s 0 to {MAX_SECONDS:g} s')
        if self.min_speed_mps > MAX_SPEED_MPS or abs(self.lateral_offset_m) > MAX_SIZE_M \
                or self.min_crossing_m > MAX_SIZE_M:
            problems.append(f'case.min_speed_mps at most {MAX_SPEED_MPS:g} m/s, '
                            f'placement.lateral_offset_m and min_crossing_m at most '
                            f'{MAX_SIZE_M:g} m')
        if not 0 < self.ahead_m[0] <= self.ahead_m[1] <= MAX_AHEAD_M:
            problems.append('placement.ahead_m must be [min, max] with 0 < min <= max')
        if not 0 < self.crossing_speed_mps[0] <= self.crossing_speed_mps[1] <= MAX_SPEED_MPS:
            problems.append('placement.crossing_speed_mps must be [min, max] with 0 < min '
                            f'<= max <= {MAX_SPEED_MPS:g}')
        if not all(0 < low <= high <= MAX_SIZE_M for spec in self.sprites.values()
                   for low, high in spec.values()):
            problems.append(f'sprites sizes must be [min, max] with 0 < min <= max <= '
                            f'{MAX_SIZE_M:g} m')
        for scene, names in self.kinds.items():
            if scene not in SCENE_TYPES or not names or not set(names) <= set(KINDS):
                problems.append(f'placement.kinds.{scene} must list kinds of {KINDS}')
        if not set(self.kind_labels) <= set(KINDS):
            problems.append(f'output.kind_labels must name kinds of {KINDS}')
        legend_names = {label.name for label in load_legend().labels}
        problems += [f'output.kind_labels.{kind}: {name!r} is not a label of the legend '
                     '(config/legend.yaml)' for kind, name in sorted(self.kind_labels.items())
                     if name not in legend_names]
        if not 0 < self.image_scale <= 1.0:
            problems.append('output.image_scale must be in (0, 1]')
        if problems:
            raise ManifestError(f'{where}: {"; ".join(problems)}')

    def to_config(self) -> dict[str, Any]:
        """The nested layout again (what a manifest stores)."""
        sprites: dict[str, Any] = {kind: {k: list(v) for k, v in spec.items()}
                                   for kind, spec in self.sprites.items()}
        sprites['person_label_ids'] = list(self.person_label_ids)
        return {
            'vehicle': self.vehicle.as_dict(),
            'success': {'horizon_s': self.horizon_s, 'step_s': self.step_s,
                        'visible_fraction': self.visible_fraction},
            'case': {'frames': self.frames, 'lead_in_s': self.lead_in_s,
                     'warmup_s': self.warmup_s,
                     'tail_s': self.tail_s, 'min_speed_mps': self.min_speed_mps},
            'placement': {'ahead_m': list(self.ahead_m),
                          'crossing_speed_mps': list(self.crossing_speed_mps),
                          'min_crossing_m': self.min_crossing_m,
                          'lateral_offset_m': self.lateral_offset_m,
                          'sudden_frames': self.sudden_frames,
                          'kinds': {k: list(v) for k, v in self.kinds.items()}},
            'sprites': sprites,
            'output': {'image_scale': self.image_scale,
                       'kind_labels': dict(self.kind_labels),
                       'obstacles_topic': self.obstacles_topic,
                       'labels_topic': self.labels_topic},
        }

    def size_range(self, kind: str, key: str, default: tuple[float, float]
                   ) -> tuple[float, float]:
        return tuple(self.sprites.get(kind, {}).get(key, default))  # type: ignore[return-value]


def _pair(value: Any) -> tuple[float, float]:
    items = value if isinstance(value, (list, tuple)) else [value, value]
    if len(items) != 2 or not all(not isinstance(v, bool) and isinstance(v, (int, float))
                                  and math.isfinite(v) for v in items):
        raise ValueError(f'expected [min, max] of two finite numbers, got {value!r}')
    return float(items[0]), float(items[1])


def load_settings(name: str | Path = CONFIG_FILE,
                  vehicle_file: str | Path = DEFAULT_VEHICLE_FILE) -> ScenarioSettings:
    """config/scenario.yaml (or another file) with the vehicle of config/vehicle.yaml (or
    another); ManifestError in one line."""
    try:
        data = load_yaml(name) or {}
        vehicle = load_vehicle_spec(vehicle_file)
    except (FileNotFoundError, ValueError) as exc:
        raise ManifestError(str(exc)) from exc
    if not isinstance(data, dict):
        raise ManifestError(f'{name}: a scenario config is a mapping')
    return ScenarioSettings.from_config(data, str(name), vehicle)


@dataclass(frozen=True)
class Manifest:
    """A suite: the settings, the camera mount and every case, bags beside the manifest."""

    settings: ScenarioSettings
    camera_mount: Mapping[str, float]
    cases: tuple[Case, ...]
    root: Path = Path()

    def bag_path(self, case: Case) -> Path:
        return self.root / case.bag

    def to_text(self) -> str:
        """YAML: the settings as blocks, then one flow-style line per case."""
        head = yaml.safe_dump({'offemma_scenario_manifest': MANIFEST_VERSION,
                               'settings': self.settings.to_config(),
                               'camera_mount': dict(self.camera_mount)},
                              sort_keys=False, default_flow_style=False)
        lines = [yaml.safe_dump(case.to_line(), sort_keys=False, default_flow_style=True,
                                width=1 << 20).strip() for case in self.cases]
        return head + 'cases:\n' + ''.join(f'- {line}\n' for line in lines)


def load_manifest(path: str | Path) -> Manifest:
    """Read and check a manifest; ManifestError naming the file (and the case) in one line."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_FILE
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise ManifestError(f'{path}: cannot read the manifest ({exc.strerror or exc})'
                            ) from exc
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else 'bad YAML'
        raise ManifestError(f'{path}: not valid YAML ({first})') from exc
    if not isinstance(data, dict) or data.get('offemma_scenario_manifest') != MANIFEST_VERSION:
        raise ManifestError(f'{path}: not an offemma-scenario manifest (version '
                            f'{MANIFEST_VERSION} expected in offemma_scenario_manifest)')
    settings = ScenarioSettings.from_config(data.get('settings') or {}, str(path))
    mount = data.get('camera_mount') or {}
    if not isinstance(mount, dict) or not all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            for v in mount.values()):
        raise ManifestError(f'{path}: camera_mount must map x, y, z, pitch to finite numbers')
    raw_cases = data.get('cases')
    if not isinstance(raw_cases, list) or not raw_cases:
        raise ManifestError(f'{path}: no cases')
    cases = []
    for position, entry in enumerate(raw_cases, start=1):
        name = entry.get('case_id', f'#{position}') if isinstance(entry, dict) else f'#{position}'
        try:
            if not isinstance(entry, dict):
                raise ValueError('a case is a mapping')
            cases.append(Case.from_line(entry))
        except (KeyError, TypeError, ValueError) as exc:
            text = f'missing key {exc}' if isinstance(exc, KeyError) else str(exc)
            raise ManifestError(f'{path}: case {name}: {text}') from exc
    ids = [c.case_id for c in cases]
    if len(set(ids)) != len(ids) or len({c.bag for c in cases}) != len(cases):
        raise ManifestError(f'{path}: case ids and bag names must be unique')
    return Manifest(settings=settings, camera_mount={k: float(v) for k, v in mount.items()},
                    cases=tuple(cases), root=path.parent)


def cases_of_type(cases: Sequence[Case], scene_type: str) -> list[Case]:
    return [c for c in cases if c.scene_type == scene_type]
