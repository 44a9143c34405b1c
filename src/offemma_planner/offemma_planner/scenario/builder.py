"""Scenario bags: a short span of a source bag with an obstacle drawn into its camera frames.

Each case bag holds what a replay needs (the camera as rgb8 Image with its camera_info, the
odometry from `lead_in_s` before the first frame to `tail_s` after the last) and the ground
truth: `/offemma/scenario/obstacles` (visualization_msgs/MarkerArray in the odometry frame,
one per camera frame with its stamp; DELETEALL before a sudden obstacle's onset) and
`/offemma/scenario/labels` (mono8, the legend's obstacle id on the drawn pixels). Stamps are
copied in integer nanoseconds; odometry is rewritten from the indexed states (position, yaw,
body-frame speed and yaw rate), so a ROS1 source can give an mcap case and back. Everything
a case is made of is in its manifest line, so the same line gives the same bytes again.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

from offemma_msgs_py import compressed_to_rgb, image_to_rgb, numpy_to_image, topics
from offemma_msgs_py.legend import load_legend
from offemma_msgs_py.odometry import yaw_to_quaternion
from offemma_msgs_py.types import MsgTypes, typestore_types
from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation.bags import (
    BagError,
    BagIndex,
    FrameRef,
    TopicSelection,
    camera_info_field,
    index_bags,
    iter_frames,
)
from offemma_planner.evaluation.make_bag import BagSpec, _open_writer, camera_info_msg, odometry_msg
from offemma_planner.evaluation.shards import Shard
from offemma_planner.scenario.model import (
    MANIFEST_FILE,
    SCENE_TYPES,
    Case,
    Manifest,
    Obstacle,
    ScenarioSettings,
)
from offemma_planner.scenario.placement import PlacementError, place
from offemma_planner.scenario.sprites import (
    Sprite,
    SpriteError,
    draw,
    person_sprite,
    procedural_sprite,
)
from offemma_planner.scenario.suite_folder import BuildError, check_out, staged

MARKER_NS = 'offemma_scenario'
CASE_COMPRESSION = {'ros1': 'lz4', 'mcap': 'zstd'}   # fast to write, small
MARKER_RGBA = (1.0, 0.1, 0.1, 0.8)
MAX_CASES_PER_TYPE = 100


@dataclass(frozen=True)
class BuildRequest:
    """What `offemma-scenario build` was asked for."""

    out: Path
    sources: tuple[Path, ...]
    types: tuple[str, ...] = SCENE_TYPES
    cases_per_type: int = 20
    seed: int = 0
    seeds: tuple[int, ...] = ()
    fmt: str | None = None
    person_from: Path | None = None
    force: bool = False
    shard: Shard | None = None


def case_seed(seed: int, scene_type: str, number: int) -> int:
    """A case's own seed from the suite seed, its type and its number (stable, independent)."""
    state = np.random.SeedSequence([seed, SCENE_TYPES.index(scene_type), number])
    return int(state.generate_state(1, dtype=np.uint32)[0])


def camera_for(index: BagIndex, mount: Mapping[str, float], scale: float) -> CameraModel:
    """The bag's camera (camera_info K, the configured mount), scaled by `scale`."""
    base = CameraModel.from_mount(mount)
    info = index.camera_info
    camera = base.with_intrinsics(camera_info_field(info, 'k'), int(info.width),
                                  int(info.height)) if info is not None else base
    if scale == 1.0:
        return camera
    width, height = max(16, round(camera.width * scale)), max(16, round(camera.height * scale))
    sx, sy = width / camera.width, height / camera.height
    return replace(camera, width=width, height=height, fx=camera.fx * sx, fy=camera.fy * sy,
                   cx=camera.cx * sx, cy=camera.cy * sy)


def _header(types: MsgTypes, ns: int, frame_id: str) -> Any:
    stamp = types.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    if 'seq' in getattr(types.Header, '__dataclass_fields__', {}):  # ROS 1 Header
        return types.Header(seq=0, stamp=stamp, frame_id=frame_id)
    return types.Header(stamp=stamp, frame_id=frame_id)


def _default(typestore: Any, msgtype: str) -> Any:
    """A message of `msgtype` with every field at its zero value (rosbags dataclasses need all
    fields; Marker's differ between ROS 1 and ROS 2)."""
    _, fields = typestore.fielddefs[msgtype]
    values: dict[str, Any] = {}
    for name, (node, detail) in fields:
        if node == Nodetype.BASE:
            values[name] = _zero(detail[0])
        elif node == Nodetype.NAME:
            values[name] = _default(typestore, detail)
        else:
            (inner, inner_detail), count = detail
            if inner == Nodetype.BASE and inner_detail[0] != 'string':
                values[name] = np.zeros(count if node == Nodetype.ARRAY else 0,
                                        dtype=_dtype(inner_detail[0]))
            elif node == Nodetype.ARRAY:
                values[name] = [_zero(inner_detail[0]) if inner == Nodetype.BASE
                                else _default(typestore, inner_detail) for _ in range(count)]
            else:
                values[name] = []
    return typestore.types[msgtype](**values)


def _zero(kind: str) -> Any:
    if kind == 'string':
        return ''
    if kind == 'bool':
        return False
    return 0.0 if kind.startswith('float') else 0


def _dtype(kind: str) -> np.dtype:
    names = {'bool': 'bool', 'byte': 'uint8', 'char': 'uint8', 'octet': 'uint8',
             'float32': 'float32', 'float64': 'float64'}
    return np.dtype(names.get(kind, kind))


def obstacle_markers(typestore: Any, obstacle: Obstacle, ns: int, *, kind_text: str) -> Any:
    """The MarkerArray of one camera frame: the obstacle where it is at the stamp, or a
    DELETEALL while it does not exist yet."""
    types = typestore_types(typestore)
    marker = _default(typestore, 'visualization_msgs/msg/Marker')
    marker.header = _header(types, ns, 'odom')
    marker.ns = MARKER_NS
    stamp = ns * 1e-9
    if not bool(obstacle.present(stamp)):
        marker.action = 3  # DELETEALL
    else:
        (x, y), = obstacle.centre_at(stamp)
        marker.type = 1 if obstacle.is_box else 3  # CUBE, CYLINDER
        marker.pose.position.x, marker.pose.position.y = float(x), float(y)
        marker.pose.position.z = obstacle.height / 2.0
        qx, qy, qz, qw = yaw_to_quaternion(obstacle.yaw)
        o = marker.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        sx, sy = (obstacle.length, obstacle.depth) if obstacle.is_box else \
            (2.0 * obstacle.radius,) * 2
        marker.scale.x, marker.scale.y, marker.scale.z = sx, sy, obstacle.height
        c = marker.color
        c.r, c.g, c.b, c.a = MARKER_RGBA
        marker.text = kind_text
    return types.MarkerArray(markers=[marker])


@dataclass
class SpriteSource:
    """The person cut-out (when given) and the procedural sprites, by case."""

    person: Sprite | None = None

    def for_case(self, case: Case) -> Sprite:
        if case.obstacle.kind == 'person':
            if self.person is None:
                raise BuildError(f'case {case.case_id} draws the RELLIS-3D person: pass '
                                 '--person-from with the frame it was cut from')
            if case.person_sha256 and self.person.digest() != case.person_sha256:
                raise BuildError(f'case {case.case_id}: the person cut-out differs from the '
                                 'one the suite was built with (another frame?)')
            return self.person
        return procedural_sprite(case.obstacle, case.seed)


def load_person(frame_dir: Path | None, settings: ScenarioSettings) -> Sprite | None:
    if frame_dir is None:
        return None
    try:
        return person_sprite(frame_dir, settings.person_label_ids)
    except SpriteError as exc:
        raise BuildError(str(exc)) from exc


def _index(paths: Sequence[str | Path], topic_selection: TopicSelection) -> BagIndex:
    try:
        return index_bags(list(paths), topic_selection)
    except BagError as exc:
        raise BuildError(str(exc)) from exc


def _kinds_for(settings: ScenarioSettings, scene_type: str, person: Sprite | None
               ) -> list[str]:
    """The scene type's kinds; without the person cut-out its place goes to the walker
    (dynamic) or to the other kinds."""
    kinds = list(settings.kinds.get(scene_type, ()))
    if person is None and 'person' in kinds:
        kinds.remove('person')
        if scene_type == 'dynamic' and 'walker' not in kinds:
            kinds.append('walker')
    return kinds


def plan_cases(request: BuildRequest, settings: ScenarioSettings,
               indexes: Sequence[BagIndex], person: Sprite | None,
               mount: Mapping[str, float] | None = None) -> list[Case]:
    """Every case of a new suite: its span, its obstacle, its decision frames."""
    fmt = request.fmt or ('ros1' if indexes[0].ros1 else 'mcap')
    cameras = [camera_for(index, mount or {}, settings.image_scale) for index in indexes]
    seeds = request.seeds or (request.seed,)
    cases = []
    for suite_seed in seeds:
        for scene_type in request.types:
            used: dict[int, set[int]] = {k: set() for k in range(len(indexes))}
            for number in range(request.cases_per_type):
                cases.append(_plan_case(request, settings, indexes, person, fmt=fmt,
                                        cameras=cameras, used=used, suite_seed=suite_seed,
                                        scene_type=scene_type, number=number,
                                        several=len(seeds) > 1))
    return cases


def _plan_case(request: BuildRequest, settings: ScenarioSettings,
               indexes: Sequence[BagIndex], person: Sprite | None, *, fmt: str,
               cameras: Sequence[CameraModel], used: dict[int, set[int]], suite_seed: int,
               scene_type: str, number: int, several: bool) -> Case:
    kinds = _kinds_for(settings, scene_type, person)
    seed = case_seed(suite_seed, scene_type, number)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(indexes))
    errors = []
    for which in (int(k) for k in order):
        index = indexes[which]
        try:
            placed = place(scene_type, index.frames, index.odometry, settings=settings,
                           rng=rng, kinds=kinds, camera=cameras[which], used=used[which])
        except PlacementError as exc:
            errors.append(f'{index.paths[0]}: {exc}')
            continue
        used[which].add(placed.start_index)
        case_id = f'{scene_type}_s{suite_seed}_{number:03d}' if several \
            else f'{scene_type}_{number:03d}'
        return Case(
            case_id=case_id, scene_type=scene_type, seed=seed,
            sources=tuple(str(p) for p in index.paths),
            start_ns=placed.frames[0].stamp_ns, end_ns=placed.frames[-1].stamp_ns,
            frames=len(placed.frames), anchor_stamp=placed.anchor_stamp,
            decision_frames=placed.decision_frames, obstacle=placed.obstacle,
            bag=f'{case_id}.bag' if fmt == 'ros1' else case_id, fmt=fmt,
            image_scale=settings.image_scale, lateral_offset_m=settings.lateral_offset_m,
            person_sha256=person.digest() if placed.obstacle.kind == 'person'
            and person is not None else None,
            blind_avoids=placed.blind_avoids, suite_seed=suite_seed)
    raise BuildError(f'{scene_type} case {number} (seed {suite_seed}): {"; ".join(errors)}')


def write_case(path: Path, case: Case, index: BagIndex, *, settings: ScenarioSettings,
               mount: Mapping[str, float], sprite: Sprite,
               pixels: Mapping[int, np.ndarray]) -> None:
    """Write one case bag at `path` (beside it first, then renamed); `pixels` holds the
    decoded source frames of its span by ordinal."""
    refs = span_of(case, index)
    camera = camera_for(index, mount, case.image_scale)
    ros1 = case.fmt == 'ros1'
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    types = typestore_types(typestore)
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    obstacle_id = kind_label_id(settings, case.obstacle.kind)
    first, last = refs[0].stamp, refs[-1].stamp
    odom_from, odom_to = first - settings.lead_in_s - 1e-9, last + settings.tail_s + 1e-9
    track = index.odometry
    odom = [k for k, ns in enumerate(index.odometry_stamps_ns)
            if odom_from <= ns * 1e-9 <= odom_to]
    events: list[tuple[int, int, int]] = [(index.odometry_stamps_ns[k], 1, k) for k in odom]
    events += [(ref.stamp_ns, 0, n) for n, ref in enumerate(refs)]
    events.sort()
    workdir = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', dir=path.parent))
    partial = workdir / path.name
    try:
        writer = _open_writer(partial, BagSpec(fmt=case.fmt,
                                               compression=CASE_COMPRESSION[case.fmt]))
        conns = {
            'camera': (topics.CAMERA_IMAGE, 'sensor_msgs/msg/Image'),
            'info': (topics.CAMERA_INFO, 'sensor_msgs/msg/CameraInfo'),
            'odom': (topics.ODOMETRY, 'nav_msgs/msg/Odometry'),
            'markers': (settings.obstacles_topic, 'visualization_msgs/msg/MarkerArray'),
            'labels': (settings.labels_topic, 'sensor_msgs/msg/Image')}
        conn = {role: writer.add_connection(topic, msgtype, typestore=typestore)
                for role, (topic, msgtype) in conns.items()}

        def put(role: str, ns: int, msg: Any) -> None:
            writer.write(conn[role], ns, serialize(msg, conns[role][1]))

        for ns, kind, k in events:
            if kind == 1:
                msg = odometry_msg(typestore, _header(types, ns, 'odom'), x=float(track.x[k]),
                                   y=float(track.y[k]), yaw=float(track.yaw[k]),
                                   speed=float(track.speed[k]),
                                   yaw_rate=float(track.yaw_rate[k]))
                put('odom', ns, msg)
                continue
            ref = refs[k]
            rgb = pixels[ref.index]
            if rgb.shape[:2] != (camera.height, camera.width):
                rgb = cv2.resize(rgb, (camera.width, camera.height),
                                 interpolation=cv2.INTER_AREA)
            stamp = ns * 1e-9
            x, y, yaw = (float(v[0]) for v in track.pose_at(np.array([stamp])))
            drawn, mask = draw(rgb, camera, case.obstacle, sprite, stamp=stamp,
                               pose=(x, y, yaw))
            header = _header(types, ns, 'pylon_camera')
            put('camera', ns, numpy_to_image(types, drawn, 'rgb8', header))
            put('info', ns, camera_info_msg(typestore, camera, _header(types, ns,
                                                                       'pylon_camera')))
            put('markers', ns, obstacle_markers(typestore, case.obstacle, ns,
                                                kind_text=case.obstacle.kind))
            labels = np.where(mask, obstacle_id, 0).astype(np.uint8)
            put('labels', ns, numpy_to_image(types, labels, 'mono8',
                                             _header(types, ns, 'pylon_camera')))
        writer.close()
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        partial.rename(path)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def kind_label_id(settings: ScenarioSettings, kind: str) -> int:
    """The legend id a kind is drawn with in the labels topic (output.kind_labels, names
    the settings checked against the legend)."""
    return load_legend().by_name(settings.kind_labels.get(kind, 'obstacle')).id


def span_of(case: Case, index: BagIndex) -> list[FrameRef]:
    """The source frames of a case; BuildError when the bag does not match the manifest."""
    refs = [f for f in index.frames if case.start_ns <= f.stamp_ns <= case.end_ns]
    if len(refs) != case.frames:
        raise BuildError(f'case {case.case_id}: {index.paths[0]} has {len(refs)} frames in '
                         f'the span the manifest gives, not {case.frames}: another bag?')
    return refs


def write_suite(manifest: Manifest, indexes: Mapping[tuple[str, ...], BagIndex],
                sprites: SpriteSource) -> None:
    """Every case bag of the manifest into manifest.root, then manifest.yaml.

    Each source is read once: a case is written as soon as the last frame of its span has
    been decoded, and a frame is dropped when no case still to be written needs it."""
    root = manifest.root
    for sources, index in indexes.items():
        pending = sorted((c for c in manifest.cases if c.sources == sources),
                         key=lambda c: (c.end_ns, c.case_id))
        spans = {c.case_id: [f.index for f in span_of(c, index)] for c in pending}
        wanted = {i for span in spans.values() for i in span}
        pixels: dict[int, np.ndarray] = {}
        for ref, msg in iter_frames(index, wanted):
            pixels[ref.index] = compressed_to_rgb(msg) if index.compressed \
                else image_to_rgb(msg)
            while pending and spans[pending[0].case_id][-1] <= ref.index:
                case = pending.pop(0)
                write_case(root / case.bag, case, index, settings=manifest.settings,
                           mount=manifest.camera_mount, sprite=sprites.for_case(case),
                           pixels=pixels)
                needed = {i for c in pending for i in spans[c.case_id]}
                pixels = {i: p for i, p in pixels.items() if i in needed}
            if not pending:
                break   # the rest of the bag is not needed
        if pending:
            raise BuildError(f'{index.paths[0]}: frames of case {pending[0].case_id} could '
                             'not be read')
    text = manifest.to_text()
    tmp = root / f'.{MANIFEST_FILE}.tmp'
    tmp.write_text(text, encoding='utf-8')
    tmp.replace(root / MANIFEST_FILE)


def _write_staged(manifest: Manifest, indexes: Mapping[tuple[str, ...], BagIndex],
                  sprites: SpriteSource) -> None:
    """write_suite into a hidden folder, moved into OUT when every bag and the manifest are
    written (suite_folder.staged): a build stopped before leaves OUT as it was."""
    with staged(Path(manifest.root)) as staging:
        write_suite(replace(manifest, root=staging), indexes, sprites)


def _absolute(path: str | Path) -> str:
    """A source as the manifest records it: absolute (symlinks kept as given), so that a
    rebuild from any working directory finds it."""
    return os.path.abspath(path)


def _found_sources(case: Case, root: Path) -> tuple[str, ...]:
    """The case's sources as absolute paths: a relative one (a manifest written before they
    were absolute, or by hand) beside the manifest, else in the working directory as such a
    manifest meant; BuildError when neither holds it."""
    found = []
    for source in case.sources:
        if Path(source).is_absolute():
            found.append(source)
            continue
        beside, here = root / source, Path(source)
        if not beside.exists() and not here.exists():
            raise BuildError(f'case {case.case_id}: source {source} is neither beside the '
                             f'manifest ({beside}) nor in the working directory '
                             f'({_absolute(here)})')
        found.append(_absolute(beside if beside.exists() else here))
    return tuple(found)


def _shard_of(cases: Sequence[Case], shard: Shard | None) -> list[Case]:
    """The shard's contiguous block of the cases (all of them without --shard)."""
    if shard is None:
        return list(cases)
    block = shard.block(cases)
    if not block:
        raise BuildError(f'--shard {shard}: the suite has {len(cases)} cases, none for this '
                         'shard; use fewer shards')
    return block


def check_request(request: BuildRequest) -> None:
    """The request's own problems, in one line each (BuildError)."""
    if not 1 <= request.cases_per_type <= MAX_CASES_PER_TYPE:
        raise BuildError(f'--cases-per-type must be 1 to {MAX_CASES_PER_TYPE}, not '
                         f'{request.cases_per_type}')
    unknown = [t for t in request.types if t not in SCENE_TYPES]
    if unknown or not request.types:
        raise BuildError(f'--types takes {",".join(SCENE_TYPES)}, not {",".join(unknown)}')
    twice = sorted({t for t in request.types if request.types.count(t) > 1})
    if twice:
        raise BuildError(f'--types lists {", ".join(twice)} more than once (case ids must be '
                         'unique; use --cases-per-type for more cases)')
    if len(set(request.seeds)) != len(request.seeds):
        raise BuildError('--seeds lists a seed more than once')
    if not request.sources:
        raise BuildError('no source bag (--from BAG)')


def build_suite(request: BuildRequest, settings: ScenarioSettings, mount: Mapping[str, float],
                topic_selection: TopicSelection | None = None) -> Manifest:
    """Plan and write a new suite (with a shard: its block of the cases); BuildError (one
    line) before any bag is written. Sources are recorded as absolute paths."""
    check_request(request)
    check_out(request.out, request.force)
    selection = topic_selection or TopicSelection()
    indexes = [_index([_absolute(p)], selection) for p in request.sources]
    person = load_person(request.person_from, settings)
    cases = _shard_of(plan_cases(request, settings, indexes, person, mount), request.shard)
    manifest = Manifest(settings=settings, camera_mount=dict(mount), cases=tuple(cases),
                        root=request.out)
    _write_staged(manifest, {tuple(str(p) for p in i.paths): i for i in indexes},
                  SpriteSource(person))
    return manifest


def rebuild_suite(manifest: Manifest, out: Path, person_from: Path | None, *, force: bool,
                  topic_selection: TopicSelection | None = None,
                  shard: Shard | None = None) -> Manifest:
    """The manifest's cases (with a shard: its block) written again into `out`: the same
    bytes for the same sources, found from any working directory."""
    same_place = out.resolve() == manifest.root.resolve()
    check_out(out, force or same_place)
    cases = [replace(c, sources=_found_sources(c, manifest.root))
             for c in _shard_of(manifest.cases, shard)]
    selection = topic_selection or TopicSelection()
    indexes = {sources: _index(list(sources), selection)
               for sources in dict.fromkeys(c.sources for c in cases)}
    person = load_person(person_from, manifest.settings) if any(
        c.obstacle.kind == 'person' for c in cases) else None
    sprites = SpriteSource(person)
    for case in cases:   # every sprite is available before anything is written
        sprites.for_case(case)
    rebuilt = replace(manifest, cases=tuple(cases), root=out)
    _write_staged(rebuilt, indexes, sprites)
    return rebuilt
