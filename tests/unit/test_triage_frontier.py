"""scripts.triage_frontier: the pass sets, their coverage and accuracy, and the certificate, on constructed cases."""
import numpy as np
import pandas as pd
import pytest

from scripts.triage_frontier import accuracy_at_coverage, coverage_at_accuracy, frontier_rows, pass_curve

SCORE = np.array([0.9, 0.9, 0.8, 0.7, 0.6])
CORRECT = np.array([True, True, False, True, True])
FAMILIAR = np.array([True, True, True, False, True])


def test_pass_sets_follow_the_thresholds_and_never_pass_an_unfamiliar_frame():
    cov, acc = pass_curve(SCORE, CORRECT, FAMILIAR, np.ones(5))
    # t = 0.9 passes the tie (2 frames), 0.8 adds the error, 0.6 the last familiar frame; 0.7 is unfamiliar
    np.testing.assert_allclose(cov[0], [0.4, 0.6, 0.8])
    np.testing.assert_allclose(acc[0], [1.0, 2 / 3, 0.75])


def test_a_weight_is_a_repeated_row():
    w = np.array([[1.0, 1.0, 2.0, 1.0, 1.0]])
    cov, acc = pass_curve(SCORE, CORRECT, FAMILIAR, w)
    rep = np.r_[0, 1, 2, 2, 3, 4]
    cov_r, acc_r = pass_curve(SCORE[rep], CORRECT[rep], FAMILIAR[rep], np.ones((1, 6)))
    np.testing.assert_allclose(cov, cov_r)
    np.testing.assert_allclose(acc, acc_r)


def test_accuracy_at_coverage_and_coverage_at_accuracy():
    cov, acc = pass_curve(SCORE, CORRECT, FAMILIAR, np.ones(5))
    assert accuracy_at_coverage(cov, acc, 0.5)[0] == pytest.approx(2 / 3)      # the strictest set covering ≥ 0.5
    assert np.isnan(accuracy_at_coverage(cov, acc, 0.9)[0])                    # the familiar frames cover 0.8
    assert coverage_at_accuracy(cov, acc, 0.7)[0] == pytest.approx(0.8)        # 0.75 ≥ 0.7 at the widest set
    assert coverage_at_accuracy(cov, acc, 0.99)[0] == pytest.approx(0.4)
    assert coverage_at_accuracy(cov, np.zeros_like(acc), 0.5)[0] == 0.0                 # no set reaches it


def _table(n_paths: int, frames: int, seed: int) -> tuple[pd.DataFrame, np.ndarray]:
    rng = np.random.default_rng(seed)
    rows, groups = [], []
    for role in ("calibrate", "holdout"):
        for p in range(n_paths):
            for _ in range(frames):
                good = rng.random()
                rows.append({"role": role, "correct": rng.random() < 0.5 + 0.5 * good, "familiar": True,
                             "expected_accuracy": good, "msp": good, "confidnet": rng.random(), "knn": good})
                groups.append(f"{role}/{p}")
    return pd.DataFrame(rows), np.array(groups)


def test_a_score_that_ranks_errors_last_passes_more_than_a_random_one_and_the_certificate_costs():
    table, groups = _table(n_paths=40, frames=50, seed=0)
    rows = {(r["role"], r["score"]): r for r in frontier_rows(table, groups, 0.5, 0.9, 0.9, 100, 200, 0)}
    ranked, noise = rows[("calibrate", "msp")], rows[("calibrate", "confidnet")]       # confidnet is noise here
    assert ranked["accuracy_at_coverage"] > noise["accuracy_at_coverage"] + 0.1
    assert ranked["coverage_at_accuracy"] > noise["coverage_at_accuracy"]
    assert 0 < ranked["ltt_passed_share"] <= ranked["coverage_at_accuracy"]          # a guarantee costs frames
    assert noise["ltt_passed_share"] == 0.0
    assert ranked["accuracy_ci_low"] <= ranked["accuracy_at_coverage"] <= ranked["accuracy_ci_high"]
    assert rows[("holdout", "msp")]["ltt_passed_share"] is None                      # no choice on holdout
    assert ranked["paths"] == 40 and ranked["frames"] == 2000


def test_the_certificate_reads_calibrate_alone():
    table, groups = _table(n_paths=40, frames=50, seed=0)
    hold = (table["role"] == "holdout").to_numpy()
    flipped = table.copy()
    flipped.loc[hold, "correct"] = ~flipped.loc[hold, "correct"]
    a = {(r["role"], r["score"]): r for r in frontier_rows(table, groups, 0.5, 0.9, 0.9, 100, 50, 0)}
    b = {(r["role"], r["score"]): r for r in frontier_rows(flipped, groups, 0.5, 0.9, 0.9, 100, 50, 0)}
    for key in a:
        if key[0] == "calibrate":
            assert a[key] == b[key]                    # a holdout outcome moves nothing chosen on calibrate
    assert a[("holdout", "msp")]["accuracy_at_coverage"] != b[("holdout", "msp")]["accuracy_at_coverage"]
