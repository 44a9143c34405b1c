"""What every model backend takes and returns.

A backend turns one prompt into N sampled replies. It never parses them: the planner parses
every reply the same way, whichever backend wrote it. A chained method (openemma, lightemma)
is several requests per frame, one per call and chain, each naming its call; the backend
answers each like any other request.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from offemma_planner.core.history import EgoHistory


class BackendError(RuntimeError):
    """The backend could not produce replies (server down, timeout, model error)."""


@dataclass(frozen=True)
class GenerationRequest:
    """One question to the model: a frame's prompt, or one call of a chained method.

    images: RGB uint8 arrays (empty for a text-only run or a call without the image).
    samples: how many independent chains to sample (COT-SC's N). history is given so that
    model-free backends (kinematic) can answer; model backends only see it through the prompt
    text. call: the call's name in a chained method ('' for a single-call method);
    first_chain: the chain index of the first reply (a later call of a chained method is
    asked once per chain), so that recordings key each reply by its chain.
    """

    system_prompt: str
    user_prompt: str
    images: tuple[np.ndarray, ...]
    samples: int
    history: EgoHistory
    stamp: float
    prompt_hash: str
    max_new_tokens: int = 512
    temperature: float = 0.7
    top_p: float = 0.9
    seed: int = 0
    extra: dict[str, object] = field(default_factory=dict)
    call: str = ''
    first_chain: int = 0


class Backend(Protocol):
    """A source of replies; `name` is the backend kind, `model` the model it runs."""

    name: str
    model: str

    def generate(self, request: GenerationRequest) -> list[str]:
        """Exactly request.samples reply texts; raises BackendError when none can be had."""
        ...

    def close(self) -> None:
        """Release the model or connections."""
        ...
