"""COT-SC fusion: the paper's rule (eqs. 6-10), its N <= 5 property, and the robust rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from offemma_planner import fuse_cot_sc, integrate_actions
from offemma_planner.core.cot_sc import fuse_cot_sc_result


def test_hand_computed_sigma_example() -> None:
    # One step, six samples. x: 0,0,0,0,0,6 -> mu 1, sigma sqrt((5*1 + 25)/6) = sqrt(5)
    # = 2.236; 2 sigma + eps = 4.482 < |6 - 1| = 5: the 6 is dropped, x = 0.
    # y: 1,2,3,4,5,6 -> mu 3.5, sigma sqrt(17.5/6) = 1.708; 2 sigma = 3.416 >= 2.5: all kept.
    xs = [0, 0, 0, 0, 0, 6]
    ys = [1, 2, 3, 4, 5, 6]
    chains = [np.array([[x, y]], dtype=float) for x, y in zip(xs, ys, strict=True)]
    result = fuse_cot_sc_result(chains, 'sigma', eps=0.01)
    assert np.allclose(result.trajectory, [[0.0, 3.5]])
    assert result.kept[:, 0, 0].tolist() == [True] * 5 + [False]
    assert result.kept[:, 0, 1].all()
    assert result.chain_kept == (True,) * 5 + (False,)
    assert result.kept_fraction[-1] == 0.5


def test_eps_decides_the_borderline() -> None:
    # x: 0 x9 and 10: mu 1, sigma 3, 2 sigma = 6 < 9: dropped whatever small eps.
    chains = [np.array([[0.0, 0.0]])] * 9 + [np.array([[10.0, 0.0]])]
    assert fuse_cot_sc(chains)[0, 0] == 0.0
    # with eps 3.1 the threshold 9.1 keeps it: plain mean
    assert fuse_cot_sc(chains, eps=3.1)[0, 0] == pytest.approx(1.0)


chain_strategy = st.integers(min_value=2, max_value=5).flatmap(
    lambda n_chains: st.integers(min_value=1, max_value=6).flatmap(
        lambda steps: arrays(np.float64, (n_chains, steps, 2),
                             # millimetres: near the float limit (1e-308) sigma underflows
                             # to 0, an artefact of floats, not of the rule
                             elements=st.integers(-10**6, 10**6).map(lambda mm: mm / 1000))))


@settings(max_examples=300, deadline=None)
@given(chain_strategy)
def test_sigma_rule_is_a_plain_mean_for_n_up_to_5(samples: np.ndarray) -> None:
    """DESIGN.md section 5: |x - mu| <= sqrt(N-1) sigma <= 2 sigma for N <= 5."""
    result = fuse_cot_sc_result(list(samples), 'sigma', eps=0.01)
    assert result.kept.all()
    assert np.allclose(result.trajectory, samples.mean(axis=0), rtol=1e-12, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(chain_strategy.filter(lambda s: s.shape[0] <= 4))
def test_for_n_up_to_4_even_eps_zero_keeps_all(samples: np.ndarray) -> None:
    # sqrt(3) < 2 leaves room for rounding; N = 5 reaches 2 sigma exactly (one apart, four
    # equal), which is why eps matters there.
    assert fuse_cot_sc_result(list(samples), 'sigma', eps=0.0).kept.all()


def test_the_n5_bound_is_tight() -> None:
    samples = [np.array([[a, 0.0]]) for a in (5.0, 0.0, 0.0, 0.0, 0.0)]
    mu, sigma = 1.0, 2.0  # |5 - 1| = 4 = 2 sigma exactly
    assert np.mean([s[0, 0] for s in samples]) == mu
    assert np.std([s[0, 0] for s in samples]) == sigma
    assert fuse_cot_sc_result(samples, eps=0.01).kept.all()


def test_sigma_rule_drops_with_enough_samples() -> None:
    rng = np.random.default_rng(1)
    truth = integrate_actions([(2.0, 0.05)] * 5, 1.0)
    chains = [truth + rng.normal(0, 0.05, truth.shape) for _ in range(11)]
    chains.append(truth + 20.0)  # N = 12: sqrt(11) > 2, so the rule can drop
    result = fuse_cot_sc_result(chains, 'sigma')
    assert not result.kept[-1].any()
    assert result.kept[:-1].all()
    assert np.abs(result.trajectory - truth).max() < 0.1


def _chains_with_outliers(rng: np.random.Generator, truth: np.ndarray, n_good: int,
                          n_bad: int) -> list[np.ndarray]:
    good = [truth + rng.normal(0, 0.1, truth.shape) for _ in range(n_good)]
    bad = [integrate_actions([(8.0, -0.3)] * len(truth), 1.0) for _ in range(n_bad)]
    return good + bad


@pytest.mark.parametrize(('n_good', 'n_bad'), [(4, 1), (3, 2), (6, 4), (8, 2)])
def test_robust_rule_is_much_closer_to_the_truth_than_sigma(n_good: int, n_bad: int) -> None:
    rng = np.random.default_rng(n_good * 10 + n_bad)
    truth = integrate_actions([(2.0, 0.05)] * 5, 1.0)
    chains = _chains_with_outliers(rng, truth, n_good, n_bad)
    sigma_error = np.linalg.norm(fuse_cot_sc(chains, 'sigma') - truth, axis=1).mean()
    robust = fuse_cot_sc_result(chains, 'robust', mad_k=3.0)
    robust_error = np.linalg.norm(robust.trajectory - truth, axis=1).mean()
    assert robust.chain_kept == (True,) * n_good + (False,) * n_bad
    assert robust_error < 0.15
    assert sigma_error > 5 * robust_error


def test_with_n_8_the_sigma_rule_also_drops_a_single_outlier() -> None:
    rng = np.random.default_rng(71)
    truth = integrate_actions([(2.0, 0.05)] * 5, 1.0)
    chains = _chains_with_outliers(rng, truth, 7, 1)
    for rule in ('sigma', 'robust'):
        result = fuse_cot_sc_result(chains, rule)
        assert result.chain_kept == (True,) * 7 + (False,), rule
        assert np.linalg.norm(result.trajectory - truth, axis=1).mean() < 0.15


def test_robust_rule_has_no_majority_to_trust_in_a_tie() -> None:
    rng = np.random.default_rng(22)
    truth = integrate_actions([(2.0, 0.05)] * 5, 1.0)
    chains = _chains_with_outliers(rng, truth, 2, 2)
    assert all(fuse_cot_sc_result(chains, 'robust').chain_kept)


def test_robust_rule_keeps_everything_when_chains_agree() -> None:
    rng = np.random.default_rng(3)
    truth = integrate_actions([(2.0, 0.0)] * 5, 1.0)
    for _ in range(200):
        chains = [truth + rng.normal(0, 0.1, truth.shape) for _ in range(5)]
        result = fuse_cot_sc_result(chains, 'robust')
        assert all(result.chain_kept)
        assert np.allclose(result.trajectory, np.mean(chains, axis=0))
    identical = [truth] * 3
    assert np.allclose(fuse_cot_sc(identical, 'robust'), truth)
    assert np.allclose(fuse_cot_sc([truth, truth + 1.0], 'robust'), truth + 0.5)


def test_a_single_chain_is_its_own_fusion() -> None:
    truth = integrate_actions([(2.0, 0.1)] * 5, 1.0)
    for rule in ('sigma', 'robust'):
        assert np.array_equal(fuse_cot_sc([truth], rule), truth)


def test_bad_inputs() -> None:
    one = np.zeros((5, 2))
    with pytest.raises(ValueError, match='at least one'):
        fuse_cot_sc([])
    with pytest.raises(ValueError, match='same shape'):
        fuse_cot_sc([one, np.zeros((4, 2))])
    with pytest.raises(ValueError, match=r'\(n, 2\)'):
        fuse_cot_sc([np.zeros((5, 3))])
    with pytest.raises(ValueError, match='finite'):
        fuse_cot_sc([one, np.full((5, 2), np.nan)])
    with pytest.raises(ValueError, match='unknown fusion rule'):
        fuse_cot_sc([one], rule='median')
    with pytest.raises(ValueError, match='eps'):
        fuse_cot_sc([one], eps=-1.0)
    with pytest.raises(ValueError, match='mad_k'):
        fuse_cot_sc([one], rule='robust', mad_k=0.0)
