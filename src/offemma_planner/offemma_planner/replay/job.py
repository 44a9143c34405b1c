"""What session's steps hand on: a replay prepared to run (Prepared) and how its run step
ended (RunResult)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offemma_planner.backends.kinematic import KinematicBackend
from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation.bags import FrameRef
from offemma_planner.replay.settings import EXIT_OK, RunSpec


@dataclass
class Prepared:
    """A replay ready to run: where it goes, what the planner runs, which frames are left."""

    run: RunSpec
    out: Path
    planner: dict[str, Any]
    identity: dict[str, Any]
    selected: list[FrameRef]
    previous: list[dict[str, Any]]
    keep_rgb: set[int]
    camera: CameraModel

    @property
    def done(self) -> set[int]:
        return {int(r['index']) for r in self.previous}

    @property
    def todo(self) -> list[FrameRef]:
        done = self.done
        return [f for f in self.selected if f.index not in done]

    @property
    def run_info(self) -> dict[str, Any]:
        """What the records say when the graph's own reasoning record does not."""
        info = {key: self.planner.get(key) for key in ('backend', 'model', 'method', 'samples')}
        if info['backend'] == KinematicBackend.name:   # it runs no model, whatever `model` says
            info['model'] = KinematicBackend.model
        return info


@dataclass
class RunResult:
    """How the run step ended, and what it recorded."""

    status: int = EXIT_OK
    interrupted: bool = False
    error: str | None = None
    replay_s: float = 0.0
    new_records: list[dict[str, Any]] = field(default_factory=list)
    recording: Path | None = None
    startup: dict[str, float] = field(default_factory=dict)   # step -> wall time (Unix s)
