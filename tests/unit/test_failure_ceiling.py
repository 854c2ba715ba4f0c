"""scripts.failure_ceiling: cell accuracies with their fallbacks, folds by path, the oracle scores."""
import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import roc_auc_score

from scripts.failure_ceiling import cell_accuracy, ceiling_scores, msp_bins, path_folds


def test_cells_fall_back_to_the_coarser_key_then_to_all_fit_rows():
    correct = np.array([1, 0, 1, 1, 0, 0], bool)
    a = np.array(["x", "x", "x", "y", "y", "z"])
    b = np.array([0, 0, 1, 0, 1, 0])
    fit = np.array([True, True, True, True, True, False])
    query = np.ones(6, bool)
    np.testing.assert_allclose(cell_accuracy(correct, [a], fit, query), [2 / 3] * 3 + [0.5] * 2 + [3 / 5])
    # (x,0): 1/2, (x,1): 1, (y,0): 1, (y,1): 0; z was never fitted: all fit rows' 3/5
    np.testing.assert_allclose(cell_accuracy(correct, [a, b], fit, query), [0.5, 0.5, 1.0, 1.0, 0.0, 0.6])


def test_msp_bins_follow_the_edges():
    np.testing.assert_array_equal(msp_bins(np.array([0.5, 0.7, 0.71, 0.99]), np.array([0.7, 0.9])), [0, 1, 1, 2])


def test_folds_keep_a_path_together_and_every_property_in_every_fold():
    path = np.repeat([f"p{i}" for i in range(20)], 3)
    prop = np.repeat(np.array(["a", "b"] * 10), 3)
    fold = path_folds(path, prop, folds=5, seed=0)
    for p in np.unique(path):
        assert len(set(fold[path == p])) == 1
    for q in ("a", "b"):
        assert set(fold[prop == q]) == set(range(5))


def _world(n_paths: int, rng, hard: str):
    rows = []
    for i in range(n_paths):
        prop = ["easy", hard][i % 2]
        for _ in range(10):
            rows.append({"path": f"{hard}{i}", "property": prop, "msp": rng.uniform(0.5, 1.0),
                         "correct": rng.random() < (0.95 if prop == "easy" else 0.3)})
    return pd.DataFrame(rows)


def test_an_error_rate_set_by_property_is_what_the_oracle_sees_and_the_softmax_does_not():
    rng = np.random.default_rng(0)
    test, shift = _world(40, rng, "hard"), _world(40, rng, "hard")
    s = ceiling_scores(test, shift, folds=4, seed=0)
    wrong = ~test["correct"].to_numpy(bool)
    auc = {k: roc_auc_score(wrong, -v) for k, v in s.items()}
    assert auc["msp"] == pytest.approx(0.5, abs=0.07)
    assert auc["oracle_property"] > 0.8
    assert auc["oracle_property_msp"] >= auc["oracle_property_msp_crossfit"] - 0.02   # in-sample is optimistic
    assert auc["shift_property_msp"] > 0.75        # here the shift world's hard property is the test world's


def test_the_shift_world_row_reads_no_test_outcome():
    # the one row a predictor could have: its cells are filled by the shift world alone
    rng = np.random.default_rng(1)
    test, shift = _world(20, rng, "hard"), _world(20, rng, "hard")
    flipped = test.assign(correct=~test["correct"])
    a, b = ceiling_scores(test, shift, 4, 0), ceiling_scores(flipped, shift, 4, 0)
    np.testing.assert_array_equal(a["shift_property_msp"], b["shift_property_msp"])
    assert not np.array_equal(a["oracle_property"], b["oracle_property"])       # the oracle does read them
