"""The performance predictor's training sources: the unseen pool is cross-fitted by path, so no honest
score comes from a model that saw its frame."""
import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from stages.predict.performance import fit_source


def _frames(seed=0):
    rng = np.random.default_rng(seed)
    n = 240
    groups = np.repeat(np.arange(24), 10)
    X = rng.normal(size=(n, 3))
    correct = X[:, 0] + rng.normal(0, 0.7, n) > -0.8
    fit = groups < 12
    pool = groups >= 12
    return X, correct, fit, pool, groups


def test_fit_source_scores_every_frame_with_the_model_fitted_on_the_fit_rows():
    X, correct, fit, pool, groups = _frames()
    out = fit_source("fit", LogisticRegression(), X, correct, fit, pool, groups, folds=3)
    ref = LogisticRegression().fit(X[fit], correct[fit])
    np.testing.assert_allclose(out.honest, ref.predict_proba(X)[:, 1])
    assert out.rows == fit.sum() and out.source == "fit"


def test_unseen_source_is_cross_fitted_by_path_and_refitted_on_the_pool():
    X, correct, fit, pool, groups = _frames()
    out = fit_source("unseen", LogisticRegression(), X, correct, fit, pool, groups, folds=3)
    # the deployed model: refitted on the whole pool; frames outside the pool get its score
    ref = LogisticRegression().fit(X[pool], correct[pool])
    np.testing.assert_allclose(out.model.predict_proba(X)[:, 1], ref.predict_proba(X)[:, 1])
    np.testing.assert_allclose(out.honest[~pool], ref.predict_proba(X[~pool])[:, 1])
    # a pool frame's score comes from a model that never saw its path: changing one path's outcomes
    # moves every other path's score and none of its own
    flipped = correct.copy()
    path = pool & (groups == 20)
    flipped[path] = ~flipped[path]
    again = fit_source("unseen", LogisticRegression(), X, flipped, fit, pool, groups, folds=3)
    np.testing.assert_allclose(again.honest[path], out.honest[path])
    assert not np.allclose(again.honest[pool & ~path], out.honest[pool & ~path])


def test_fit_source_names_what_is_wrong():
    X, correct, fit, pool, groups = _frames()
    with pytest.raises(ValueError, match="source must be one of"):
        fit_source("holdout", LogisticRegression(), X, correct, fit, pool, groups, 3)
    with pytest.raises(ValueError, match="fewer than the 20 folds"):
        fit_source("unseen", LogisticRegression(), X, correct, fit, pool, groups, 20)
    with pytest.raises(ValueError, match="one outcome only"):
        fit_source("fit", LogisticRegression(), X, np.ones(len(X), bool), fit, pool, groups, 3)


def test_a_fold_with_one_outcome_gets_that_outcome():
    X, correct, fit, pool, groups = _frames()
    correct = correct.copy()
    correct[pool] = True
    last = groups == 23
    correct[last] = np.arange(last.sum()) % 2 == 0        # only the last path holds errors
    out = fit_source("unseen", LogisticRegression(), X, correct, fit, pool, groups, folds=2)
    # the fold holding the last path trains on the other fold's paths: all right, so it guesses "right"
    np.testing.assert_array_equal(out.honest[last], 1.0)
    assert np.isfinite(out.honest).all()
