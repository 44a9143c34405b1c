"""What a replay leaves behind: frames.jsonl as it goes, report.json/.md and frames.csv at the end.

frames.jsonl gets one line per frame, flushed and synced when the frame is done, so that a crash
or Ctrl-C loses nothing and --resume carries on after the last complete line (a torn last line
is cut off). The other files are written whole into a temporary file and renamed.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from offemma_planner.evaluation.scoring import horizon_key

FRAMES_FILE = 'frames.jsonl'
REPORT_JSON = 'report.json'
REPORT_MD = 'report.md'
FRAMES_CSV = 'frames.csv'

METHOD_NAMES = {'zero-shot': 'Zero-shot', 'cot': 'CoT', 'cot-sc': 'COT-SC',
                'openemma': 'OpenEMMA', 'lightemma': 'LightEMMA'}
VERSIONED_PACKAGES = ('offemma_planner', 'offemma_segment', 'offemma_msgs_py', 'rosbags',
                      'mcap', 'numpy', 'opencv-python-headless', 'torch', 'transformers',
                      'ros-jazzy-rclpy')


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f'.{path.name}.tmp')
    tmp.write_text(text, encoding='utf-8')
    os.replace(tmp, path)


class FrameLog:
    """Append-only frames.jsonl; every record is on disk when append() returns."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._stream = open(self.path, 'a', encoding='utf-8')  # noqa: SIM115 - kept open

    def append(self, record: dict[str, Any]) -> None:
        self._stream.write(json.dumps(record, allow_nan=False, separators=(',', ':')) + '\n')
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> FrameLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_frames(path: Path, repair: bool = False,
                skipped: list[int] | None = None) -> list[dict[str, Any]]:
    """The complete records of a frames.jsonl; with repair, a torn last line is cut off.

    A complete line that is not a record (corrupt bytes, not JSON, no integer index) is
    skipped, never the valid records after it; its line number goes to `skipped` when given.
    The frame it held is then not done, so --resume replays it again.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    records: list[dict[str, Any]] = []
    good = 0
    for number, line in enumerate(data.splitlines(keepends=True), start=1):
        if not line.endswith(b'\n'):
            break   # torn: the writer died inside append()
        good += len(line)
        record = _record_of(line)
        if record is None:
            if skipped is not None:
                skipped.append(number)
            continue
        records.append(record)
    if repair and good < len(data):
        with open(path, 'r+b') as stream:
            stream.truncate(good)
    return records


def _record_of(line: bytes) -> dict[str, Any] | None:
    """A frames.jsonl line as a record, or None when it is not one."""
    try:
        record = json.loads(line)
    except ValueError:   # JSONDecodeError, or bytes that are not UTF-8
        return None
    if not isinstance(record, dict) or type(record.get('index')) is not int:
        return None
    return record


def versions() -> dict[str, Any]:
    """Package versions, Python, platform and the git commit of the working tree, if any."""
    found: dict[str, Any] = {}
    for name in VERSIONED_PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    info: dict[str, Any] = {'python': sys.version.split()[0], 'platform': platform.platform(),
                            'packages': found}
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=here, capture_output=True,
                                text=True, timeout=5, check=False)
        if commit.returncode == 0:
            info['git_commit'] = commit.stdout.strip()
            dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                                   cwd=here, capture_output=True, text=True, timeout=5,
                                   check=False)
            info['git_dirty'] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


@dataclass(frozen=True)
class TableRow:
    """One configuration's results: what ran (method, VP, backend, model) and its summary."""

    name: str
    method: str
    visual_prompt: str
    backend: str
    model: str
    summary: dict[str, Any]

    @property
    def vp_on(self) -> bool:
        return self.visual_prompt not in ('raw', 'none', 'off')


def _m(value: Any) -> str:
    return '-' if value is None else f'{float(value):.2f}'


def _pct(value: Any) -> str:
    return '-' if value is None else f'{100.0 * float(value):.2f}'


def table1(rows: Sequence[TableRow], horizons: Sequence[float], prefix: str = 'l2') -> str:
    """The paper's Table 1 layout: method, model (with its backend), L2 per horizon, failures."""
    heads = [f'L2(m) {h:g}s' for h in horizons]
    lines = ['| Method | Backend | Model | VP | ' + ' | '.join(heads)
             + ' | L2(m) Avg | Failure Rate(%) | Frames |',
             '|' + '---|' * (len(heads) + 7)]
    for row in rows:
        s = row.summary
        cells = [_m(s.get(horizon_key(prefix, h))) for h in horizons]
        lines.append(f'| {METHOD_NAMES.get(row.method, row.method)} | {row.backend} | '
                     f'{row.model} | {row.visual_prompt} | ' + ' | '.join(cells)
                     + f' | {_m(s.get(f"{prefix}_avg"))} | {_pct(s.get("failure_rate"))} | '
                     f'{s.get("frames_scored", 0)} |')
    return '\n'.join(lines)


def table3(rows: Sequence[TableRow], horizons: Sequence[float]) -> str:
    """The paper's Table 3 layout (VP-Block and COT-SC on or off), each row naming its backend."""
    heads = [f'L2(m) {h:g}s' for h in horizons]
    lines = ['| Row | VP-Block | COT-SC | ' + ' | '.join(heads)
             + ' | L2(m) avg | Failure rate(%) | Backend / model |',
             '|' + '---|' * (len(heads) + 6)]
    for row in rows:
        s = row.summary
        cells = [_m(s.get(horizon_key('l2', h))) for h in horizons]
        vp, sc = ('✓' if row.vp_on else '-'), ('✓' if row.method == 'cot-sc' else '-')
        lines.append(f'| {row.name} | {vp} | {sc} | ' + ' | '.join(cells)
                     + f' | {_m(s.get("l2_avg"))} | {_pct(s.get("failure_rate"))} | '
                     f'{row.backend} / {row.model} |')
    return '\n'.join(lines)


def render_markdown(rows: Sequence[TableRow], horizons: Sequence[float], title: str,
                    notes: Iterable[str] = ()) -> str:
    parts = [f'# {title}', '',
             'L2 is the point error at each horizon (distance between the planned and the true '
             'position at t), averaged over the scored frames that did not fail; Avg is the '
             'mean over the horizons. A frame fails with no valid plan or an average L2 above '
             'the threshold. Each row names the backend that produced it.', '',
             '## Table 1 layout', '', table1(rows, horizons), '',
             '## Table 3 layout (ablation)', '', table3(rows, horizons), '',
             '## Mean-up-to-t L2 (ST-P3 / OpenEMMA style)', '',
             table1(rows, horizons, prefix='l2_mean'), '',
             '## Frames', '',
             '| Row | Backend | Total | Scored | No 3 s ground truth | Failures | Parse failures '
             '| Timeouts | Failure reasons | Guard unsafe | Guard stopped |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        s = row.summary
        reasons = ', '.join(f'{k} x{v}' for k, v in (s.get('failure_reasons') or {}).items())
        parts.append(f'| {row.name} | {row.backend} | {s.get("frames_total")} | '
                     f'{s.get("frames_scored")} | {s.get("frames_no_gt")} | {s.get("failures")} '
                     f'| {s.get("parse_failures")} | {s.get("timeouts")} | {reasons or "-"} '
                     f'| {_guard_count(s, "guard_unsafe")} | {_guard_count(s, "guard_stopped")} |')
    parts.extend(['', *notes])
    return '\n'.join(parts).rstrip() + '\n'


def _guard_count(summary: dict[str, Any], key: str) -> str:
    """A plan-guard count of the frames table; '-' where the planner ran without the guard."""
    return str(summary.get(key, 0)) if summary.get('guard_frames') else '-'


CSV_FIELDS = ('index', 'stamp', 'status', 'failure', 'parse_failure', 'latency_s', 'backend',
              'model', 'method')
GUARD_CSV_FIELDS = ('guard_verdict', 'guard_action')


def frames_csv(records: Sequence[dict[str, Any]], horizons: Sequence[float]) -> str:
    l2_fields = [horizon_key('l2', h) for h in horizons] + ['l2_avg'] + \
        [horizon_key('l2_mean', h) for h in horizons] + ['l2_mean_avg']
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator='\n')
    writer.writerow([*CSV_FIELDS, *GUARD_CSV_FIELDS, *l2_fields])
    for r in records:
        point = r.get('l2') or {}
        mean = r.get('l2_mean') or {}
        values = [point.get(k) for k in l2_fields[:len(horizons)]] + [r.get('l2_avg')] + \
            [mean.get(k) for k in l2_fields[len(horizons) + 1:-1]] + [r.get('l2_mean_avg')]
        guard = r.get('guard') or {}
        writer.writerow([r.get(f) for f in CSV_FIELDS]
                        + [guard.get('verdict', ''), guard.get('action', '')]
                        + ['' if v is None else f'{v:.4f}' for v in values])
    return buffer.getvalue()


def write_json(path: Path, data: dict[str, Any]) -> None:
    write_atomic(path, json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + '\n')


SCENE_NAMES = {'static': 'Static Obstacle', 'dynamic': 'Dynamic Obstacle',
               'sudden': 'Sudden Obstacle', 'all': 'All'}


def _ci(interval: Any) -> str:
    if not interval:
        return '-'
    return f'{100.0 * interval[0]:.1f}-{100.0 * interval[1]:.1f}'


def table2(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]]) -> str:
    """The paper's Table 2 layout: for each run (its backend / model label) the rows of a
    scenario suite (scenario.success.table2: one per scene type and `all`). Success is the
    paper's (avoided = steered + stopped) with its Wilson 95 % interval; Steered and Stopped
    split it; L2 is on the frames the obstacle does not decide, Decision L2 apart."""
    lines = ['| Backend / model | Scene Type | Success Rate(%) | 95% CI | Steered(%) '
             '| Stopped(%) | L2(m) Avg | Decision L2(m) | Failure Rate(%) | Cases | Frames |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for label, rows in runs:
        for k, row in enumerate(rows):
            lines.append(f'| {label if k == 0 else ""} | '
                         f'{SCENE_NAMES.get(row["scene_type"], row["scene_type"])} | '
                         f'{_pct(row.get("success_rate"))} | {_ci(row.get("success_ci95"))} | '
                         f'{_pct(row.get("steered_rate"))} | {_pct(row.get("stopped_rate"))} | '
                         f'{_m(row.get("l2_avg"))} | {_m(row.get("decision_l2_avg"))} | '
                         f'{_pct(row.get("failure_rate"))} | {row.get("cases_succeeded")}/'
                         f'{row.get("cases")} | {row.get("frames")} |')
    return '\n'.join(lines)


def table2_cases(cases: Sequence[dict[str, Any]]) -> str:
    """One line per scenario case (scenario.success.CaseScore.to_dict()): its outcome (the
    worst decision frame's) and the decision frames' outcomes."""
    lines = ['| Case | Scene Type | Obstacle | Outcome | Decision frames avoided | Frames scored '
             '| L2(m) Avg | Outcomes |', '|---|---|---|---|---|---|---|---|']
    for case in cases:
        outcomes: dict[str, int] = {}
        for frame in case.get('frames', []):
            if frame.get('decision'):
                outcomes[frame['outcome']] = outcomes.get(frame['outcome'], 0) + 1
        lines.append(f'| {case["case_id"]} | {case["scene_type"]} | {case["kind"]} | '
                     f'{case.get("outcome", "yes" if case["succeeded"] else "no")} | '
                     f'{case["decision_succeeded"]}/{case["decision_frames"]} | '
                     f'{case["frames_scored"]} | {_m(case.get("l2_avg"))} | '
                     + (', '.join(f'{k} x{v}' for k, v in sorted(outcomes.items())) or '-')
                     + ' |')
    return '\n'.join(lines)
