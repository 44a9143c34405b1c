"""Record every reply of a backend to JSONL, and replay such a file as a backend.

A recording makes a model run reproducible without the model: replaying it through the
planner gives the same parses, trajectories and scores, so a CI job can check the planner,
the fusion and the scorer against a real model's answers. One JSON object per line and chain:

    {"stamp": 1581791678.4, "stamp_ns": 1581791678400000000, "prompt_hash": "…",
     "chain": 0, "text": "…", "backend": "transformers", "model": "Qwen/…"}

A call of a chained method (openemma, lightemma) adds "call": its name, so each of a frame's
calls is recorded and replayed on its own. Replies are keyed by (stamp in nanoseconds, prompt
hash, call, chain index): a changed prompt template changes the hash, so a stale recording
fails loudly instead of answering the wrong question.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path
from typing import IO, Any

from offemma_planner.backends.base import Backend, BackendError, GenerationRequest

RecordKey = tuple[int, str, str, int]


def stamp_ns(stamp: float) -> int:
    """The stamp in integer nanoseconds: an exact key, whatever float printing does."""
    return round(stamp * 1e9)


class RecordingBackend:
    """Any backend, with each reply appended to a JSONL file (flushed once per frame)."""

    def __init__(self, inner: Backend, path: str | Path) -> None:
        self.inner = inner
        self.name = inner.name
        self.model = inner.model
        self.path = Path(path).expanduser()
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[str] | None = self.path.open('a', encoding='utf-8')
        except OSError as exc:
            raise BackendError(f'cannot open the record file {self.path}: {exc}') from exc

    def generate(self, request: GenerationRequest) -> list[str]:
        texts = self.inner.generate(request)
        call = {'call': request.call} if request.call else {}
        lines = [
            json.dumps(
                {
                    'stamp': request.stamp,
                    'stamp_ns': stamp_ns(request.stamp),
                    'prompt_hash': request.prompt_hash,
                    **call,
                    'chain': request.first_chain + index,
                    'text': text,
                    'backend': self.name,
                    'model': self.model,
                },
                ensure_ascii=False,
            )
            for index, text in enumerate(texts)
        ]
        with self._lock:
            if self._file is None:
                raise BackendError(f'the record file {self.path} is closed')
            try:
                self._file.write(''.join(line + '\n' for line in lines))
                self._file.flush()
            except OSError as exc:
                raise BackendError(f'cannot write the record file {self.path}: {exc}') from exc
        return texts

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
        self.inner.close()

    def __repr__(self) -> str:
        return f'RecordingBackend({self.inner!r}, path={str(self.path)!r})'


def load_records(path: str | Path) -> dict[RecordKey, str]:
    """The replies of a record file by (stamp_ns, prompt_hash, call, chain); later lines
    win. A line without `call` is the reply of a single-call method (call '')."""
    path = Path(path).expanduser()
    try:
        stream = path.open(encoding='utf-8')
    except OSError as exc:
        raise BackendError(f'cannot read the recorded replies {path}: {exc}') from exc
    records: dict[RecordKey, str] = {}
    with stream:
        for number, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                key = _key_of(record)
            except (ValueError, TypeError, KeyError) as exc:
                raise BackendError(f'{path}:{number}: malformed record: {exc}') from exc
            records[key] = record['text']
    return records


def _key_of(record: Any) -> RecordKey:
    if not isinstance(record, dict):
        raise TypeError('a record is a JSON object')
    for name in ('prompt_hash', 'chain', 'text'):
        if name not in record:
            raise KeyError(f'missing field {name!r}')
    if 'stamp_ns' in record:
        ns = record['stamp_ns']
        if not isinstance(ns, int) or isinstance(ns, bool):
            raise TypeError('stamp_ns must be an integer')
    else:
        stamp = record.get('stamp')
        if not isinstance(stamp, (int, float)) or isinstance(stamp, bool) or not math.isfinite(
            stamp
        ):
            raise TypeError("missing or non-numeric field 'stamp'")
        ns = stamp_ns(float(stamp))
    chain = record['chain']
    if not isinstance(chain, int) or isinstance(chain, bool) or chain < 0:
        raise TypeError('chain must be a non-negative integer')
    if not isinstance(record['text'], str):
        raise TypeError('text must be a string')
    if not isinstance(record['prompt_hash'], str):
        raise TypeError('prompt_hash must be a string')
    call = record.get('call', '')
    if not isinstance(call, str):
        raise TypeError('call must be a string')
    return ns, record['prompt_hash'], call, chain


class RecordedBackend:
    """Replays the replies of a RecordingBackend file, for deterministic regression."""

    name = 'recorded'

    def __init__(self, path: str | Path, model: str = 'recorded') -> None:
        self.path = Path(path).expanduser()
        self.model = model
        self._records = load_records(self.path)

    def __len__(self) -> int:
        return len(self._records)

    def generate(self, request: GenerationRequest) -> list[str]:
        ns = stamp_ns(request.stamp)
        texts = []
        call = f'call {request.call}, ' if request.call else ''
        for chain in range(request.first_chain, request.first_chain + request.samples):
            key = (ns, request.prompt_hash, request.call, chain)
            if key not in self._records:
                raise BackendError(
                    f'{self.path} has no reply for stamp {request.stamp!r} '
                    f'(prompt hash {request.prompt_hash}, {call}chain {chain}); it holds '
                    f'{len(self._records)} replies: was it recorded with the same prompts '
                    'and N?'
                )
            texts.append(self._records[key])
        return texts

    def close(self) -> None:
        """Nothing to release: the replies were read at construction."""

    def __repr__(self) -> str:
        return f'RecordedBackend(path={str(self.path)!r}, model={self.model!r})'
