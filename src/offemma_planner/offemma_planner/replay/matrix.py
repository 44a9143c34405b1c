"""A matrix of configurations over the same bags, printed as rows of one table.

The YAML has `common` (applied first) and `rows`, each row a mapping with name, method,
vp (on | off), visual_prompt, samples, backend, model, set (NODE:NAME=VALUE list) and
config (params file). Row k goes to <out>/<name>; the table goes to <out>/matrix.md and
matrix.json and is printed (the paper's Table 1 and Table 3 layouts, each row naming its
backend).
"""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from offemma_msgs_py.config import load_yaml
from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagIndex
from offemma_planner.replay.graph_runs import shared_graph
from offemma_planner.replay.session import replay_one
from offemma_planner.replay.settings import (
    EXIT_OK,
    METHODS,
    ReplaySettings,
    RunSpec,
    UsageError,
    vp_to_visual_prompt,
)

ROW_KEYS = {'name', 'method', 'vp', 'visual_prompt', 'samples', 'backend', 'model', 'set',
            'config'}


def load_matrix(path: Path, base: RunSpec) -> list[RunSpec]:
    """The rows of a matrix file as RunSpecs (the command line's options underneath)."""
    try:
        data = load_yaml(path) or {}
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    if not isinstance(data, dict) or not isinstance(data.get('rows'), list) or not data['rows']:
        raise UsageError(f'{path}: a matrix needs a non-empty list of rows')
    common = data.get('common') or {}
    specs: list[RunSpec] = []
    names: set[str] = set()
    for i, raw in enumerate(data['rows']):
        if not isinstance(raw, dict):
            raise UsageError(f'{path}: row {i + 1} is not a mapping')
        row = {**common, **raw}
        unknown = sorted(set(row) - ROW_KEYS)
        if unknown:
            raise UsageError(f'{path}: row {i + 1}: unknown keys {", ".join(unknown)}')
        name = str(row.get('name') or f'row{i + 1}')
        if not re.fullmatch(r'[A-Za-z0-9._+-]+', name) or name in names:
            raise UsageError(f'{path}: row {i + 1}: name {name!r} must be unique and use '
                             'letters, digits, . _ + -')
        names.add(name)
        method = row.get('method', base.method)
        if method is not None and method not in METHODS:
            raise UsageError(f'{path}: row {name}: method {method!r} (one of '
                             f'{", ".join(METHODS)})')
        params_file = str(row.get('config', base.params_file))
        vp = row.get('vp')
        if isinstance(vp, bool):  # YAML reads a bare on/off as a boolean
            vp = 'on' if vp else 'off'
        visual_prompt = row.get('visual_prompt') or (
            vp_to_visual_prompt(vp, params_file) if vp is not None else base.visual_prompt)
        samples = row.get('samples', base.samples)
        sets = row.get('set') or []
        if isinstance(sets, str):
            sets = [sets]
        specs.append(replace(base, name=name, params_file=params_file, method=method,
                             samples=int(samples) if samples is not None else None,
                             visual_prompt=visual_prompt,
                             backend=row.get('backend', base.backend),
                             model=row.get('model', base.model),
                             sets=(*base.sets, *(str(s) for s in sets))))
    return specs


def run_matrix(settings: ReplaySettings, rows: list[RunSpec], index: BagIndex) -> int:
    """Replay every row, then print and write the combined table."""
    settings.out.mkdir(parents=True, exist_ok=True)
    table_rows: list[rep.TableRow] = []
    reports: dict[str, Any] = {}
    status = EXIT_OK
    # rows that start the same graph share it, each a new run on it (graph_runs); a row
    # that needs another graph stops this one and starts its own
    with shared_graph(settings.out / 'graph.log', settings.external_graph) as shared:
        for spec in rows:
            code, row, report = replay_one(settings, spec, settings.out / spec.name, index,
                                           shared)
            table_rows.append(row)
            reports[spec.name] = {k: v for k, v in report.items()
                                  if k not in ('versions', 'bags', 'configuration')}
            reports[spec.name]['configuration'] = report['configuration']
            if code != EXIT_OK:
                status = code
                break
    horizons = settings.scoring.horizons
    markdown = rep.render_markdown(
        table_rows, horizons, 'offemma-replay matrix',
        notes=[f'Bags: {", ".join(str(p) for p in settings.bags)}',
               f'Rows: {", ".join(r.name for r in table_rows)} (each in its own directory).'])
    rep.write_atomic(settings.out / 'matrix.md', markdown)
    rep.write_json(settings.out / 'matrix.json', {'rows': reports})
    print(rep.table1(table_rows, horizons))
    print()
    print(rep.table3(table_rows, horizons))
    print(f'offemma-replay: matrix of {len(table_rows)} rows in {settings.out}', file=sys.stderr)
    return status
