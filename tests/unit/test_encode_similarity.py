"""Environment similarity (Eq. 21): the vectorised KL against scipy, exclusion, thresholds, familiarity."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import entropy

from stages.encode import similarity


def _dists(rng, n, k, conc=0.3):
    return rng.dirichlet(np.full(k, conc), size=n)


def test_vectorised_kl_equals_scipy_entropy_pair_by_pair():
    rng = np.random.default_rng(0)
    p, q = _dists(rng, 7, 12), _dists(rng, 9, 12)
    eps = 1e-3
    bank = similarity.Bank.from_topics(q, eps)
    kl = similarity.kl_to_bank(p, bank)
    ps, qs = similarity.smooth(p, eps), similarity.smooth(q, eps)
    for i in range(len(p)):
        for j in range(len(q)):
            assert kl[i, j] == pytest.approx(entropy(ps[i], qs[j]), rel=1e-10, abs=1e-12)


def test_kl_of_a_distribution_to_itself_is_zero_and_smoothing_removes_log0():
    p = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0]])
    kl = similarity.kl_to_bank(p, similarity.Bank.from_topics(p, 1e-3))
    assert np.all(np.isfinite(kl))
    assert np.allclose(np.diag(kl), 0.0, atol=1e-12)
    assert kl[0, 1] > 0 and kl[1, 0] > 0


def test_a_floored_bank_is_exactly_the_dense_kl_of_its_floored_topics():
    rng = np.random.default_rng(7)
    p, q = _dists(rng, 5, 8, conc=0.1), _dists(rng, 40, 8, conc=0.1)
    eps, floor = 1e-3, 0.02
    sparse_bank = similarity.Bank.from_topics(q, eps, floor=floor, blocks=2)
    floored = np.where(q >= floor, q, 0.0)
    dense = similarity.Bank.from_topics(floored, eps, blocks=2)
    assert sparse_bank.s.nnz < 0.8 * q.size
    assert np.allclose(similarity.kl_to_bank(p, sparse_bank), similarity.kl_to_bank(p, dense), rtol=1e-12)
    ps, qs = similarity.smooth(p, eps, 2), similarity.smooth(floored, eps, 2)
    want = entropy(ps[1, :4], qs[3, :4]) + entropy(ps[1, 4:], qs[3, 4:])
    assert similarity.kl_to_bank(p, sparse_bank)[1, 3] == pytest.approx(want, rel=1e-10)


def test_same_group_rows_are_excluded():
    rng = np.random.default_rng(1)
    q = _dists(rng, 6, 5)
    bank = similarity.Bank.from_topics(q, 1e-3, groups=np.array([0, 0, 1, 1, 2, 2]))
    kl = similarity.kl_to_bank(q[:2], bank, query_groups=np.array([0, -1]))
    assert np.isinf(kl[0, :2]).all() and np.isfinite(kl[0, 2:]).all()
    assert np.isfinite(kl[1]).all() and kl[1, 1] == pytest.approx(0.0, abs=1e-12)


def test_wrong_topic_length_names_the_mismatch():
    bank = similarity.Bank.from_topics(np.full((3, 4), 0.25), 1e-3)
    with pytest.raises(ValueError, match="length 5 does not match the memory bank's 4"):
        similarity.kl_to_bank(np.full((1, 5), 0.2), bank)


def test_bad_rows_are_named():
    with pytest.raises(ValueError, match="row 1"):
        similarity.smooth(np.array([[0.5, 0.5], [np.nan, 1.0]]), 1e-3)


def test_familiarity_counts_and_historical_accuracy_on_a_constructed_bank():
    # three stored kinds of experience: A (right 3 of 4 times), B (always wrong), C (far away)
    a, b, c = np.array([0.9, 0.05, 0.05]), np.array([0.05, 0.9, 0.05]), np.array([0.05, 0.05, 0.9])
    stored = np.stack([a, a, a, a, b, b, c])
    correct = np.array([1, 1, 1, 0, 0, 0, 1], bool)
    strategies = np.array([0, 0, 1, 1, 2, 2, -1])
    bank = similarity.Bank.from_topics(stored, 1e-3)
    fam = similarity.familiarity(np.stack([a, b, np.array([1 / 3] * 3)]), bank, correct, threshold=0.05,
                                 strategies=strategies, n_strategies=3, block=2)
    assert fam.similar_count.tolist() == [4, 2, 0]
    assert fam.historical_accuracy[0] == pytest.approx(0.75)
    assert fam.historical_accuracy[1] == pytest.approx(0.0)
    assert np.isnan(fam.historical_accuracy[2])
    assert fam.strategy_counts.tolist() == [[2, 2, 0], [0, 0, 2], [0, 0, 0]]
    assert fam.min_kl[0] == pytest.approx(0.0, abs=1e-12) and fam.min_kl[2] > 0.05


def test_a_layout_kl_is_the_sum_of_its_blocks_kls():
    rng = np.random.default_rng(5)
    p, q = _dists(rng, 4, 6), _dists(rng, 3, 6)
    p2, q2 = _dists(rng, 4, 6), _dists(rng, 3, 6)
    eps = 1e-3
    layout = similarity.kl_to_bank(np.hstack([p, p2]), similarity.Bank.from_topics(np.hstack([q, q2]), eps, blocks=2))
    parts = similarity.kl_to_bank(p, similarity.Bank.from_topics(q, eps)) + \
        similarity.kl_to_bank(p2, similarity.Bank.from_topics(q2, eps))
    assert np.allclose(layout, parts, rtol=1e-12)
    with pytest.raises(ValueError, match="not 4 equal blocks"):
        similarity.smooth(np.ones((1, 6)), eps, blocks=4)


def test_kth_kl_is_the_kth_smallest():
    rng = np.random.default_rng(6)
    bank = similarity.Bank.from_topics(_dists(rng, 30, 4), 1e-3)
    q = _dists(rng, 5, 4)
    fam = similarity.familiarity(q, bank, np.ones(30, bool), threshold=0.1, kth=7)
    assert np.allclose(fam.kth_kl, np.sort(similarity.kl_to_bank(q, bank), axis=1)[:, 6])


def test_threshold_choice_prefers_the_threshold_that_predicts_correctness():
    rng = np.random.default_rng(3)
    # two regimes: near topic 0 the machine is right, near topic 1 it is wrong
    centres = np.array([[0.95, 0.04, 0.01], [0.04, 0.95, 0.01]])
    def draw(n, which):
        return np.stack([rng.dirichlet(200 * centres[w]) for w in which])
    which_b = rng.integers(0, 2, 400)
    which_q = rng.integers(0, 2, 100)
    bank = similarity.Bank.from_topics(draw(400, which_b), 1e-3)
    t, table = similarity.choose_threshold(draw(100, which_q), bank, which_b == 0, which_q == 0, None,
                                           quantiles=(0.01, 0.1, 0.3, 0.9), min_coverage=0.9)
    best = min((r for r in table if r["coverage"] >= 0.9), key=lambda r: r["brier"])
    assert t == best["threshold"]
    # a threshold that lets in the other regime (the 0.9 quantile) predicts worse
    assert best["brier"] < table[-1]["brier"]
    assert best["brier"] < 0.05
