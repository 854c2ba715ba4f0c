"""The paired path bootstrap: the vectorised AUROC path gives the loop's answer, and its AUROC is
scikit-learn's."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from stages import bootstrap


def _auroc(y, s):
    return float(roc_auc_score(y, s)) if 0 < y.sum() < len(y) else None


@pytest.fixture(scope="module")
def rows():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(40), rng.integers(1, 12, size=40))
    y = rng.random(len(groups)) < 0.3
    a = np.round(y * 0.8 + rng.normal(size=len(y)), 1)          # rounded: many ties
    b = np.round(y * 0.3 + rng.normal(size=len(y)), 1)
    return y, a, b, groups


def test_weighted_auroc_is_scikit_learns_with_sample_weights(rows):
    y, a, _, groups = rows
    counts, _ = bootstrap.group_resample_counts(groups, 20, seed=3)
    got = bootstrap.weighted_auroc(y, a, counts)
    for w, g in zip(counts, got):
        np.testing.assert_allclose(g, roc_auc_score(y, a, sample_weight=w), rtol=1e-12)
    only_positive = np.where(y, 1.0, 0.0)
    assert np.isnan(bootstrap.weighted_auroc(y, a, only_positive[None])[0])


def test_the_vectorised_auroc_difference_is_the_loops_answer(rows):
    y, a, b, groups = rows
    loop = bootstrap.paired_difference(_auroc, y, a, b, groups, n_boot=300, seed=5)
    fast = bootstrap.paired_auroc_difference(y, a, b, groups, n_boot=300, seed=5)
    assert fast == loop
    assert fast["ci_low"] < fast["mean"] < fast["ci_high"]


def test_a_resample_with_one_class_is_skipped_and_counted():
    y = np.array([True, False, False, False])
    groups = np.array([0, 1, 2, 3])                                   # the one positive is one path
    a, b = np.array([0.9, 0.1, 0.2, 0.3]), np.array([0.1, 0.9, 0.2, 0.3])
    loop = bootstrap.paired_difference(_auroc, y, a, b, groups, n_boot=200, seed=1)
    fast = bootstrap.paired_auroc_difference(y, a, b, groups, n_boot=200, seed=1)
    assert fast == loop and fast["skipped"] > 0
    assert bootstrap.paired_auroc_difference(np.ones(4, bool), a, b, groups) == {"frames": 4}
