"""Failure-prediction metrics (risk–coverage, AURC, AUROC, ECE) and the Trust Score, against hand computations."""
import numpy as np
import pytest
from scipy.spatial.distance import cdist

from stages.predict.evaluation import paired_difference
from stages.predict.risk import (augrc, aurc, coverage_at_risk, excess_aurc, expected_calibration_error, failure_auroc,
                                 optimal_aurc, reliability_table, risk_at_coverage, risk_coverage)
from stages.predict.trust import TrustScore

# 4 rows, distinct confidences, most confident first.
CONF = np.array([0.9, 0.8, 0.7, 0.6])
RIGHT = np.array([1, 0, 1, 0])


def test_aurc_worked_example():
    # Accepting the top k = 1..4: errors 0, 1, 1, 2 -> risks 0, 1/2, 1/3, 1/2; AURC = their mean = 1/3.
    curve = risk_coverage(RIGHT, CONF)
    np.testing.assert_allclose(curve["risk"], [0, 1 / 2, 1 / 3, 1 / 2])
    np.testing.assert_allclose(curve["coverage"], [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(curve["n_errors"], [0, 1, 1, 2])
    assert aurc(RIGHT, CONF) == pytest.approx((0 + 0.5 + 1 / 3 + 0.5) / 4)
    # Optimal: both right rows first, then risks 1/3, 2/4 -> (1/3 + 1/2) / 4 = 5/24; excess 1/3 − 5/24 = 1/8.
    assert optimal_aurc(RIGHT) == pytest.approx(5 / 24)
    assert excess_aurc(RIGHT, CONF) == pytest.approx(1 / 8)


def test_ties_are_accepted_together():
    # The 0.8 pair is one group: after it 3 accepted, 1 wrong -> risk 1/3 for both of its rows.
    conf = np.array([0.9, 0.8, 0.8, 0.6])
    curve = risk_coverage(RIGHT, conf)
    np.testing.assert_allclose(curve["threshold"], [0.9, 0.8, 0.6])
    np.testing.assert_array_equal(curve["n_accepted"], [1, 3, 4])
    np.testing.assert_allclose(curve["risk"], [0, 1 / 3, 1 / 2])
    # AURC = (0 + 1/3 + 1/3 + 1/2) / 4 = 7/24, whichever order the tied rows come in.
    assert aurc(RIGHT, conf) == pytest.approx(7 / 24)
    assert aurc(RIGHT[[0, 2, 1, 3]], conf[[0, 2, 1, 3]]) == pytest.approx(7 / 24)


def test_augrc_worked_example_and_ties():
    # Errors among the top k = 1..4: 0, 1, 1, 2 -> joint risks /4; AUGRC = (0 + 1 + 1 + 2) / 16.
    assert augrc(RIGHT, CONF) == pytest.approx(0.25)
    # Without ties it is (1/n) Σ_k (k/n) · risk(k), Traub et al.'s coverage-weighted selective risk.
    curve = risk_coverage(RIGHT, CONF)
    assert augrc(RIGHT, CONF) == pytest.approx(np.mean(curve["coverage"] * curve["risk"]))
    # The tied 0.8 pair is accepted whole: both rows take 1 error; the order within the tie does not matter.
    conf = np.array([0.9, 0.8, 0.8, 0.6])
    assert augrc(RIGHT, conf) == pytest.approx((0 + 1 + 1 + 2) / 16)
    assert augrc(RIGHT[[0, 2, 1, 3]], conf[[0, 2, 1, 3]]) == pytest.approx(0.25)
    # A constant score is one group: the error rate; the best ranking of 2 errors in 5 rows: (1 + 2) / 25.
    right = np.array([1, 1, 1, 0, 0])
    assert augrc(right, np.full(5, 0.3)) == pytest.approx(0.4)
    assert augrc(right, np.array([5.0, 4.0, 3.0, 2.0, 1.0])) == pytest.approx(3 / 25)


def test_paired_difference_resamples_whole_paths():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(40), 10)
    right = rng.random(400) < 0.8
    good = right + rng.normal(0, 0.5, 400)            # ranks failures well
    noise = rng.random(400)                            # does not
    same = paired_difference(right, good, good, groups, "auroc", n_boot=50)
    assert same["mean"] == 0 and same["ci_low"] == 0 and same["ci_high"] == 0
    d = paired_difference(right, good, noise, groups, "auroc", n_boot=200)
    assert d["groups"] == 40 and d["n_boot"] + d["skipped"] == 200
    assert 0 < d["ci_low"] <= d["mean"] <= d["ci_high"]
    # lower AURC is better: the good score's difference is negative, its interval too
    assert paired_difference(right, good, noise, groups, "aurc", n_boot=200)["ci_high"] < 0
    # one path only: every resample is the same rows, the interval collapses onto the difference
    one = paired_difference(right, good, noise, np.zeros(400), "augrc", n_boot=20)
    assert one["ci_low"] == one["ci_high"] == one["mean"]
    with pytest.raises(ValueError, match="metric must be one of"):
        paired_difference(right, good, noise, groups, "ece")
    with pytest.raises(ValueError, match="must be the same 1-D rows"):
        paired_difference(right, good, noise[:-1], groups)


def test_constant_confidence_is_one_group():
    right = np.array([1, 1, 1, 0, 0])
    conf = np.full(5, 0.3)
    assert aurc(right, conf) == pytest.approx(0.4)             # the error rate
    assert failure_auroc(right, conf) == pytest.approx(0.5)
    assert risk_at_coverage(right, conf, 0.2) == pytest.approx(0.4)   # the whole group comes in


def test_perfect_ranking_has_no_excess():
    right = np.array([1, 0, 1, 1, 0])
    conf = np.array([5.0, 1.0, 4.0, 3.0, 2.0])                # right rows strictly on top
    # Risks 0, 0, 0, 1/4, 2/5 -> AURC = 0.65 / 5 = 0.13.
    assert aurc(right, conf) == pytest.approx(0.13)
    assert excess_aurc(right, conf) == pytest.approx(0.0, abs=1e-15)
    # confidence = correct ties the two wrong rows: risk 2/5 for both -> AURC (2/5)² = 0.16, above the optimum.
    assert aurc(right, right.astype(float)) == pytest.approx(0.16)
    assert excess_aurc(right, right.astype(float)) == pytest.approx(0.03)


def test_excess_aurc_is_never_negative():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        right = rng.random(n) < rng.random()
        conf = np.round(rng.random(n), 1)                     # coarse, so ties are common
        assert excess_aurc(right, conf) >= -1e-12


def test_failure_auroc():
    # Failures 0.8, 0.6 vs successes 0.9, 0.7: a failure lies below a success in 3 of the 4 pairs.
    assert failure_auroc(RIGHT, CONF) == pytest.approx(0.75)
    assert failure_auroc(RIGHT, RIGHT * 2.0 - 1.0) == pytest.approx(1.0)
    assert failure_auroc(RIGHT, 1.0 - RIGHT) == pytest.approx(0.0)
    assert failure_auroc(np.ones(4, dtype=bool), CONF) is None
    assert failure_auroc(np.zeros(4, dtype=bool), CONF) is None


def test_risk_at_coverage():
    assert risk_at_coverage(RIGHT, CONF, 0.5) == pytest.approx(0.5)
    assert risk_at_coverage(RIGHT, CONF, 0.6) == pytest.approx(1 / 3)      # ceil(2.4) = 3 rows
    assert risk_at_coverage(RIGHT, CONF, 1.0) == pytest.approx(0.5)
    # Tie group straddling k = 2 (coverage 0.5): rows 2 and 3 come in together -> 3 accepted, risk 1/3.
    assert risk_at_coverage(RIGHT, [0.9, 0.8, 0.8, 0.6], 0.5) == pytest.approx(1 / 3)
    # 0.7 · 10 is 7.000000000000001 in floating point: still 7 rows (all right), not 8.
    right = np.r_[np.ones(7), np.zeros(3)]
    assert risk_at_coverage(right, np.arange(10, 0, -1.0), 0.7) == 0.0
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="coverage must be"):
            risk_at_coverage(RIGHT, CONF, bad)


def test_coverage_at_risk():
    # Risks 0, 1/2, 1/3, 1/2 at coverage 1/4 … 1.
    assert coverage_at_risk(RIGHT, CONF, 0.4) == pytest.approx(0.75)
    assert coverage_at_risk(RIGHT, CONF, 0.0) == pytest.approx(0.25)
    assert coverage_at_risk(RIGHT, CONF, 0.5) == pytest.approx(1.0)
    assert coverage_at_risk([0, 1], [0.9, 0.1], 0.0) == 0.0           # the most confident row is wrong
    with pytest.raises(ValueError, match="risk must be"):
        coverage_at_risk(RIGHT, CONF, -0.1)


# 6 rows in 3 equal bins [0, 1/3), [1/3, 2/3), [2/3, 1]:
#   bin 0: p 0.1, 0.2 (1 right) -> conf 0.15, acc 0.5, gap 0.35
#   bin 1: p 0.5, 0.6 (1 right) -> conf 0.55, acc 0.5, gap 0.05
#   bin 2: p 0.9, 1.0 (2 right) -> conf 0.95, acc 1.0, gap 0.05
#   ECE = (2·0.35 + 2·0.05 + 2·0.05) / 6 = 0.15
PROB = np.array([0.1, 0.2, 0.5, 0.6, 0.9, 1.0])
HIT = np.array([0, 1, 1, 0, 1, 1])


def test_ece_worked_example():
    assert expected_calibration_error(HIT, PROB, n_bins=3) == pytest.approx(0.15)
    t = reliability_table(HIT, PROB, n_bins=3)
    np.testing.assert_allclose(t["lower"], [0, 1 / 3, 2 / 3])
    np.testing.assert_allclose(t["upper"], [1 / 3, 2 / 3, 1])
    np.testing.assert_array_equal(t["count"], [2, 2, 2])
    np.testing.assert_allclose(t["confidence"], [0.15, 0.55, 0.95])
    np.testing.assert_allclose(t["accuracy"], [0.5, 0.5, 1.0])


def test_empty_bins_and_edges():
    # Four bins: [0.25, 0.5) is empty; 0.5 sits on an edge and goes up; 1.0 goes in the last bin.
    t = reliability_table(HIT, PROB, n_bins=4)
    np.testing.assert_array_equal(t["count"], [2, 0, 2, 2])
    assert np.isnan(t["confidence"][1]) and np.isnan(t["accuracy"][1])
    np.testing.assert_allclose(t["confidence"][[0, 2, 3]], [0.15, 0.55, 0.95])
    assert expected_calibration_error(HIT, PROB, n_bins=4) == pytest.approx(0.15)
    np.testing.assert_array_equal(reliability_table([1, 0], [0.5, 1.0], n_bins=2)["count"], [0, 2])
    assert expected_calibration_error([1, 1], [1.0, 1.0]) == 0.0


def test_ece_matches_a_direct_loop():
    rng = np.random.default_rng(0)
    p = rng.random(500)
    hit = rng.random(500) < p ** 2                            # overconfident
    ece = 0.0
    for b in range(10):
        inside = (p >= b / 10) & ((p < (b + 1) / 10) if b < 9 else (p <= 1))
        if inside.any():
            ece += inside.sum() / 500 * abs(hit[inside].mean() - p[inside].mean())
    assert expected_calibration_error(hit, p, n_bins=10) == pytest.approx(ece)
    assert ece > 0.1


def test_quantile_bins_hold_equal_counts():
    p = np.linspace(0.05, 0.95, 12)
    t = reliability_table(np.ones(12), p, n_bins=3, strategy="quantile")
    np.testing.assert_array_equal(t["count"], [4, 4, 4])
    assert t["lower"][0] == 0.0 and t["upper"][-1] == 1.0
    with pytest.raises(ValueError, match="strategy"):
        reliability_table(np.ones(12), p, strategy="kmeans")


@pytest.mark.parametrize("correct, score, match", [
    ([1, 0, 1], [0.1, 0.2], "confidence has 2 values but correct has 3"),
    ([], [], "correct is empty"),
    ([1, 2], [0.1, 0.2], "correct must be bool or 0/1"),
    ([1, np.nan], [0.1, 0.2], "correct must be bool or 0/1"),
    (["yes", "no"], [0.1, 0.2], "correct must be bool or 0/1"),
    ([[1, 0]], [[0.1, 0.2]], "correct must be 1-D"),
    ([1, 0], [0.1, np.nan], "confidence must be finite"),
    ([1, 0], [0.1, np.inf], "confidence must be finite"),
])
def test_bad_inputs_are_named(correct, score, match):
    with pytest.raises(ValueError, match=match):
        aurc(correct, score)


def test_bad_probabilities_are_named():
    with pytest.raises(ValueError, match=r"prob must be probabilities in \[0, 1\]; 1 value"):
        expected_calibration_error([1, 0], [0.5, 1.2])
    with pytest.raises(ValueError, match="n_bins"):
        expected_calibration_error([1, 0], [0.5, 0.2], n_bins=0)


# Trust Score. Class 0 at (0,0), (0,1); class 1 at (3,0); class 2 at (1,3).
TRAIN_X = np.array([[0.0, 0.0], [0.0, 1.0], [3.0, 0.0], [1.0, 3.0]])
TRAIN_Y = np.array([0, 0, 1, 2])


def test_trust_score_by_hand():
    ts = TrustScore().fit(TRAIN_X[:3], TRAIN_Y[:3])
    # Query (1,0): 1 from (0,0), 2 from (3,0).
    np.testing.assert_allclose(ts.score([[1.0, 0.0]], [0]), [2.0])
    np.testing.assert_allclose(ts.score([[1.0, 0.0]], [1]), [0.5])
    ts3 = TrustScore().fit(TRAIN_X, TRAIN_Y)
    # Distances from (1,0) to classes 0, 1, 2: 1, 2, 3; the other class is the nearest one not predicted.
    np.testing.assert_allclose(ts3.class_distances([[1.0, 0.0]]), [[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(ts3.score([[1.0, 0.0]] * 3, [0, 1, 2]), [2.0, 0.5, 1 / 3])
    # On a training row of the predicted class only min_dist keeps it finite.
    assert ts3.score([[3.0, 0.0]], [1])[0] == pytest.approx(3.0 / 1e-12)   # class 0 at (0,0) is 3 away


def test_trust_score_matches_brute_force():
    rng = np.random.default_rng(1)
    X, y = rng.normal(size=(60, 4)), rng.integers(0, 3, 60)
    Q, pred = rng.normal(size=(25, 4)), rng.integers(0, 3, 25)
    d = np.column_stack([cdist(Q, X[y == c]).min(axis=1) for c in range(3)])
    d_pred = d[np.arange(25), pred]
    d_other = np.where(np.arange(3) == pred[:, None], np.inf, d).min(axis=1)
    np.testing.assert_allclose(TrustScore().fit(X, y).score(Q, pred), d_other / (d_pred + 1e-12))


def test_alpha_filters_the_outlier():
    square = [[0, 0], [1, 0], [0, 1], [1, 1]]
    X = np.array(square + [[10, 10]] + [[x + 5, y] for x, y in square], dtype=float)
    y = np.array([0] * 5 + [1] * 4)
    # k = 2 counts the row itself, so the radius is the nearest other row: 1 in each square, 9√2 for
    # (10,10). Class 0's 80th percentile is 1 + 0.2·(9√2 − 1) ≈ 3.35: the outlier goes, the ties stay.
    kept = TrustScore(k=2, alpha=0.2).fit(X, y)
    np.testing.assert_array_equal(kept.n_kept_, [4, 4])
    np.testing.assert_array_equal(TrustScore(k=2).fit(X, y).n_kept_, [5, 4])
    # Query on the outlier, predicted 0: unfiltered it is a training row (huge score); filtered, the
    # nearest class-0 row is (1,1) at 9√2 and class 1's (6,1) is at √97.
    assert TrustScore(k=2).fit(X, y).score([[10, 10]], [0])[0] > 1e9
    np.testing.assert_allclose(kept.score([[10, 10]], [0]), [np.sqrt(97) / (9 * np.sqrt(2))])


def test_trust_score_errors():
    ts = TrustScore().fit(TRAIN_X, TRAIN_Y)
    with pytest.raises(ValueError, match=r"not seen in fit: \[7\]"):
        ts.score([[0.0, 0.0]], [7])
    with pytest.raises(ValueError, match="X has 3 features, but TrustScore was fitted with 2"):
        ts.score([[0.0, 0.0, 0.0]], [0])
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        ts.score([[0.0, 0.0]], [0, 1])
    # Density filtering with k = 3 needs 3 rows per class; class 0 has two. Without alpha k is unused.
    with pytest.raises(ValueError, match="class 0 has 2 training rows, fewer than k = 3"):
        TrustScore(k=3, alpha=0.1).fit(TRAIN_X, TRAIN_Y)
    assert TrustScore(k=3).fit(TRAIN_X, TRAIN_Y).n_kept_.tolist() == [2, 1, 1]
    with pytest.raises(ValueError, match="at least 2 classes"):
        TrustScore().fit(TRAIN_X, np.zeros(4))
    with pytest.raises(ValueError, match="alpha must be"):
        TrustScore(alpha=1.0).fit(TRAIN_X, TRAIN_Y)
    with pytest.raises(ValueError, match="Input X contains NaN"):
        ts.score([[np.nan, 0.0]], [0])
