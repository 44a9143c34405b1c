"""The reasoning record: what the planner thought, as JSON in a std_msgs/String.

Versioned so that recordings stay readable when fields are added; a reader checks the major
version and ignores fields it does not know.
"""

from __future__ import annotations

import json
import math
from typing import Any

REASONING_SCHEMA = 'offemma.reasoning/1'

REQUIRED_FIELDS = ('schema', 'stamp', 'frame_id', 'backend', 'model', 'method', 'samples',
                   'trajectory', 'chains', 'failure', 'timings_ms')
CHAIN_FIELDS = ('index', 'text', 'actions', 'trajectory', 'failure')


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: such numbers become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def encode_reasoning(record: dict[str, Any]) -> str:
    """The record as compact JSON; raises ValueError when a required field is missing."""
    record = {'schema': REASONING_SCHEMA, **record}
    missing = [f for f in REQUIRED_FIELDS if f not in record]
    if missing:
        raise ValueError(f'reasoning record lacks {", ".join(missing)}')
    for chain in record['chains']:
        lacking = [f for f in CHAIN_FIELDS if f not in chain]
        if lacking:
            raise ValueError(f'reasoning chain lacks {", ".join(lacking)}')
    try:   # the usual record has no NaN: walking it for them cost more than the dump
        return json.dumps(record, allow_nan=False, separators=(',', ':'))
    except ValueError:
        return json.dumps(_finite(record), allow_nan=False, separators=(',', ':'))


def decode_reasoning(text: str) -> dict[str, Any]:
    """Parse a record; raises ValueError for non-JSON, another schema, or missing fields."""
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f'reasoning record is not JSON: {exc}') from exc
    if not isinstance(record, dict):
        raise ValueError('reasoning record is not a JSON object')
    schema = str(record.get('schema', ''))
    if _major(schema) != _major(REASONING_SCHEMA):
        raise ValueError(f'unknown reasoning schema {schema!r} (expected {REASONING_SCHEMA})')
    missing = [f for f in REQUIRED_FIELDS if f not in record]
    if missing:
        raise ValueError(f'reasoning record lacks {", ".join(missing)}')
    return record


def _major(schema: str) -> tuple[str, str]:
    """('offemma.reasoning', '1') of 'offemma.reasoning/1.2'."""
    name, _, version = schema.partition('/')
    return name, version.split('.', maxsplit=1)[0]
