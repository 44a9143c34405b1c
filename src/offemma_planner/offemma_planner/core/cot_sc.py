"""COT-SC fusion: N sampled trajectories of one frame -> one trajectory.

Rule 'sigma' is the paper's equations 6-10, exactly: per time step and per axis, the
population mean and standard deviation of the N samples; samples with |x - mu| <= 2 sigma
+ eps are kept and averaged. Note (DESIGN.md section 5): with the population sigma no sample
lies farther than sqrt(N-1) sigma from the mean, so for N <= 5 this rule keeps everything and
is a plain mean; it only rejects anything from N = 6 on.

Rule 'robust' rejects whole chains: the median chain is the per-step, per-axis median of
the samples; each chain's deviation d_i from it is the mean over steps of the Euclidean
distance; the median of the d_i is the chains' median absolute deviation (MAD) from the
median chain, and a chain is dropped when d_i > mad_k * 1.4826 * MAD + eps (1.4826 scales a
MAD to a standard deviation for normal data). The kept chains are averaged. Fewer than
half the chains may be outliers (two against two: the median lies between them and nothing
is dropped); chains that agree are all kept (with N = 5 normal chains and mad_k = 3, none
of 20 000 simulated frames dropped one). When most chains give the very same answer the
MAD is 0 and only that answer is kept: a majority vote, as self-consistency intends. Whole
chains, because a chain is one line of reasoning: a chain whose answer is far off is wrong at
every step, and mixing its steps with others' makes a trajectory no chain proposed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

FUSION_RULES = ('sigma', 'robust')
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class FusionResult:
    """trajectory: (n, 2) fused. kept: (N, n, 2) bool, which sample values were averaged.
    chain_kept: per chain, whether all its values were kept."""

    trajectory: np.ndarray
    kept: np.ndarray
    rule: str

    @property
    def chain_kept(self) -> tuple[bool, ...]:
        flat = np.asarray(self.kept).reshape(len(self.kept), -1)
        return tuple(bool(np.all(row)) for row in flat)

    @property
    def kept_fraction(self) -> tuple[float, ...]:
        return tuple(float(k) for k in self.kept.reshape(len(self.kept), -1).mean(axis=1))


def _stack(trajectories: Sequence[np.ndarray]) -> np.ndarray:
    if len(trajectories) == 0:
        raise ValueError('COT-SC fusion needs at least one trajectory')
    arrays = [np.asarray(t, dtype=float) for t in trajectories]
    shape = arrays[0].shape
    if len(shape) != 2 or shape[1] != 2:
        raise ValueError(f'trajectories must be (n, 2) arrays, got shape {shape}')
    if any(a.shape != shape for a in arrays):
        raise ValueError('all trajectories must have the same shape '
                         f'({sorted({a.shape for a in arrays})})')
    stacked = np.stack(arrays)
    if not np.all(np.isfinite(stacked)):
        raise ValueError('trajectories must be finite')
    return stacked


def _sigma_keep(samples: np.ndarray, eps: float) -> np.ndarray:
    mu = samples.mean(axis=0)                             # eq. 6
    sigma = samples.std(axis=0)                           # eq. 7, population (1/N)
    keep = np.abs(samples - mu) <= 2.0 * sigma + eps      # eq. 8 and the 2 sigma + eps test
    # The sample nearest the mean always lies within sigma of it, so in exact arithmetic
    # something is kept; guard the eps = 0 rounding case anyway.
    none_kept = ~keep.any(axis=0)
    keep[:, none_kept] = True
    return np.asarray(keep)


def _robust_keep(samples: np.ndarray, eps: float, mad_k: float) -> np.ndarray:
    median_chain = np.median(samples, axis=0)
    deviation = np.linalg.norm(samples - median_chain, axis=2).mean(axis=1)
    mad = np.median(deviation)
    chain_keep = deviation <= mad_k * MAD_TO_SIGMA * mad + eps
    return np.broadcast_to(chain_keep[:, None, None], samples.shape).copy()


def fuse_cot_sc_result(trajectories: Sequence[np.ndarray], rule: str = 'sigma',
                       eps: float = 0.01, mad_k: float = 3.0) -> FusionResult:
    """Fuse N (n, 2) trajectories; also says which samples were kept."""
    if rule not in FUSION_RULES:
        raise ValueError(f'unknown fusion rule {rule!r}; known: {", ".join(FUSION_RULES)}')
    if not (np.isfinite(eps) and eps >= 0):
        raise ValueError(f'fusion eps must be >= 0, got {eps!r}')
    if not (np.isfinite(mad_k) and mad_k > 0):
        raise ValueError(f'fusion mad_k must be > 0, got {mad_k!r}')
    samples = _stack(trajectories)
    keep = _sigma_keep(samples, eps) if rule == 'sigma' else _robust_keep(samples, eps, mad_k)
    count = keep.sum(axis=0)
    fused = np.where(keep, samples, 0.0).sum(axis=0) / count   # eqs. 9-10
    return FusionResult(trajectory=fused, kept=keep, rule=rule)


def fuse_cot_sc(trajectories: Sequence[np.ndarray], rule: str = 'sigma', eps: float = 0.01,
                mad_k: float = 3.0) -> np.ndarray:
    """The fused (n, 2) trajectory of N sampled (n, 2) trajectories (see module doc)."""
    return fuse_cot_sc_result(trajectories, rule, eps, mad_k).trajectory
