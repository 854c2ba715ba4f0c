"""Failure prediction and calibration metrics: how well a confidence score tells right from wrong predictions.

Pure numpy/scikit-learn; one row per prediction, no paths, nothing read or written. Every function takes
``correct`` (was the prediction right: bool, or 0/1) and a per-row score:

* ``confidence``: any finite real, **higher = more likely correct** (a softmax maximum, a Trust Score,
  a ConfidNet output). Only its ranking matters, except for ties.
* ``prob``: a probability in [0, 1] that the prediction is correct, for calibration.

Metrics:

* :func:`failure_auroc`: AUROC of detecting failures (positive class = incorrect) from the confidence;
* :func:`risk_coverage`, :func:`aurc`, :func:`excess_aurc`, :func:`risk_at_coverage`,
  :func:`coverage_at_risk`: selective classification (Geifman & El-Yaniv 2017; AURC and E-AURC from
  Geifman, Uziel & El-Yaniv 2019, "Bias-reduced uncertainty estimation for deep neural classifiers";
  AURC as benchmarked by Jaeger et al. 2023, "A call to reflect on evaluation practices for failure
  detection in image classification");
* :func:`expected_calibration_error`, :func:`reliability_table`: binned calibration (Guo et al. 2017).

**Ties.** A selective classifier accepts every row whose confidence is at or above a threshold, so rows
with equal confidence are accepted or rejected together. The risk–coverage curve therefore has one point
per distinct confidence value, and no tie-breaking order (which would be arbitrary, and would let a
constant score look good or bad by row order) ever enters a metric.
"""
from __future__ import annotations

import math

import numpy as np
from sklearn.metrics import roc_auc_score


def as_correct(correct, name: str = "correct") -> np.ndarray:
    """``correct`` as a 1-D bool array, refusing anything but bools or the numbers 0 and 1.

    Raises
    ------
    ValueError
        If it is not 1-D, is empty, or holds any other value (NaN included); the message names ``name``.
    """
    c = np.asarray(correct)
    if c.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {c.shape}")
    if c.size == 0:
        raise ValueError(f"{name} is empty: need at least one row")
    if c.dtype == bool:
        return c
    if not np.issubdtype(c.dtype, np.number):
        raise ValueError(f"{name} must be bool or 0/1, got dtype {c.dtype}")
    bad = (c != 0) & (c != 1)                               # NaN is unequal to both, so it is caught too
    if bad.any():
        raise ValueError(f"{name} must be bool or 0/1; {int(bad.sum())} value(s) are not, e.g. {c[bad][0]!r}")
    return c == 1


def as_scores(scores, name: str, n: int, *, probability: bool = False) -> np.ndarray:
    """``scores`` as a 1-D float64 array of length ``n``: finite, and within [0, 1] if ``probability``.

    Raises
    ------
    ValueError
        Naming ``name``, for a wrong shape or length, NaN, infinity, or (``probability``) a value
        outside [0, 1].
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {s.shape}")
    if s.size != n:
        raise ValueError(f"{name} has {s.size} values but correct has {n}: they must have equal lengths")
    if not np.isfinite(s).all():
        raise ValueError(f"{name} must be finite; {int((~np.isfinite(s)).sum())} value(s) are NaN or infinite")
    if probability:
        bad = (s < 0) | (s > 1)
        if bad.any():
            raise ValueError(f"{name} must be probabilities in [0, 1]; {int(bad.sum())} value(s) are not, "
                             f"e.g. {s[bad][0]!r}")
    return s


def _checked(correct, confidence, name: str = "confidence", *,
             probability: bool = False) -> tuple[np.ndarray, np.ndarray]:
    c = as_correct(correct)
    return c, as_scores(confidence, name, c.size, probability=probability)


def failure_auroc(correct, confidence) -> float | None:
    """AUROC of detecting failures from the confidence (positive class = incorrect).

    ``roc_auc_score(~correct, -confidence)``: the probability that a random wrong row has lower
    confidence than a random right one, ties counting ½. 1 = failures all below successes, 0.5 = chance
    (a constant score gives exactly 0.5), 0 = reversed.

    Returns
    -------
    float, or None
        None when every row is right or every row is wrong: AUROC is undefined with one class, and None
        (rather than NaN) makes a caller handle it instead of averaging it in silently.
    """
    c, s = _checked(correct, confidence)
    if c.all() or not c.any():
        return None
    return float(roc_auc_score(~c, -s))


def risk_coverage(correct, confidence) -> dict[str, np.ndarray]:
    """The risk–coverage curve, one point per distinct confidence value, most confident first.

    At threshold t every row with confidence ≥ t is accepted; coverage is the accepted share, selective
    risk the share of accepted rows that are wrong. Thresholds run over the distinct confidence values in
    descending order, so the last point accepts everything (coverage 1, risk = the overall error rate).

    Returns
    -------
    dict of ndarray, each of length m = the number of distinct confidence values
        ``threshold`` (float, descending), ``n_accepted`` (int, increasing to n), ``n_errors`` (int,
        errors among them), ``coverage`` (n_accepted / n), ``risk`` (n_errors / n_accepted).
        ``pandas.DataFrame(curve)`` makes a table of it.
    """
    c, s = _checked(correct, confidence)
    order = np.argsort(-s, kind="stable")
    s_sorted = s[order]
    cum_errors = np.cumsum(~c[order])
    # The last row of each tie group: where the next value differs, and the very last row.
    ends = np.flatnonzero(np.r_[s_sorted[1:] != s_sorted[:-1], True])
    n_accepted = ends + 1
    n_errors = cum_errors[ends]
    return {"threshold": s_sorted[ends], "n_accepted": n_accepted, "n_errors": n_errors,
            "coverage": n_accepted / c.size, "risk": n_errors / n_accepted}


def aurc(correct, confidence) -> float:
    """Area under the risk–coverage curve: the mean selective risk over the n coverage steps k/n.

    AURC = (1/n) Σ_{k=1..n} risk(k), risk(k) the error share among the k most confident rows. A tie group
    is accepted whole, so each of its rows takes the risk at the group's end: AURC = Σ_groups (group
    size / n) × risk at the group's threshold. Lower is better; it mixes ranking quality with the overall
    error rate (see :func:`excess_aurc` for the ranking part alone). A constant score gives the error rate.
    """
    curve = risk_coverage(correct, confidence)
    sizes = np.diff(curve["n_accepted"], prepend=0)
    return float(np.dot(sizes, curve["risk"]) / curve["n_accepted"][-1])


def augrc(correct, confidence) -> float:
    """Area under the generalized risk–coverage curve (Traub et al. 2024): the mean over the n coverage
    steps k/n of the *joint* risk, errors among the k most confident rows / n (the share of all rows that
    are accepted and wrong), so the most confident few rows weigh no more than their share.

    AUGRC = (1/n) Σ_{k=1..n} errors(k)/n with a tie group accepted whole (each of its rows takes the
    errors at the group's end, as in :func:`aurc`). Lower is better; a constant score gives the error
    rate, a perfect ranking e²/2 with e the error rate (up to O(1/n)).
    """
    curve = risk_coverage(correct, confidence)
    n = curve["n_accepted"][-1]
    sizes = np.diff(curve["n_accepted"], prepend=0)
    return float(np.dot(sizes, curve["n_errors"]) / (n * n))


def optimal_aurc(correct) -> float:
    """The smallest AURC any confidence score can reach on these rows (Geifman et al. 2019's AURC of κ*).

    A perfect ranking puts all n_c right rows first, then the wrong ones one at a time:
    (1/n) Σ_{k=n_c+1..n} (k − n_c)/k. This is the minimum over every score, ties included: any score's
    risk at step k is at least max(0, k − n_c)/k, and a tie group's end-of-group risk is at least that,
    since (k − n_c)/k grows with k. Note that the score ``confidence = correct`` does *not* reach it:
    it ties all wrong rows into one group whose risk at the end, the error rate, applies to all of them.
    """
    c = as_correct(correct)
    n, n_c = c.size, int(c.sum())
    k = np.arange(n_c + 1, n + 1)
    return float(np.sum((k - n_c) / k) / n)


def excess_aurc(correct, confidence) -> float:
    """E-AURC = AURC − :func:`optimal_aurc`: the part of AURC due to ranking, ≥ 0, 0 for a perfect ranking."""
    return aurc(correct, confidence) - optimal_aurc(correct)


def risk_at_coverage(correct, confidence, coverage: float) -> float:
    """Selective risk when accepting (at least) the most confident ``coverage`` share of rows.

    With k = ⌈coverage · n⌉, the threshold is the confidence of the k-th most confident row and every row
    at or above it is accepted; a tie group straddling k is accepted whole, so the coverage achieved can
    exceed the one asked for (never fall short of it).

    Parameters
    ----------
    coverage : float in (0, 1]
    """
    if not (isinstance(coverage, (int, float, np.integer, np.floating)) and 0 < coverage <= 1):
        raise ValueError(f"coverage must be a number in (0, 1], got {coverage!r}")
    curve = risk_coverage(correct, confidence)
    n = int(curve["n_accepted"][-1])
    # Round first: 0.7 * 10 is 7.000000000000001, and a bare ceil would ask for 8 rows.
    k = max(1, math.ceil(round(coverage * n, 9)))
    return float(curve["risk"][np.searchsorted(curve["n_accepted"], k)])


def coverage_at_risk(correct, confidence, risk: float) -> float:
    """The largest coverage whose selective risk is at most ``risk``, over the curve's thresholds.

    Returns 0.0 when no threshold is that safe (even the most confident tie group errs more often).

    Parameters
    ----------
    risk : float in [0, 1]
    """
    if not (isinstance(risk, (int, float, np.integer, np.floating)) and 0 <= risk <= 1):
        raise ValueError(f"risk must be a number in [0, 1], got {risk!r}")
    curve = risk_coverage(correct, confidence)
    ok = curve["risk"] <= risk
    return float(curve["coverage"][ok].max()) if ok.any() else 0.0


def _bin_edges(prob: np.ndarray, n_bins: int, strategy: str) -> np.ndarray:
    if not (isinstance(n_bins, (int, np.integer)) and n_bins >= 1):
        raise ValueError(f"n_bins must be an int ≥ 1, got {n_bins!r}")
    if strategy == "uniform":
        return np.linspace(0.0, 1.0, n_bins + 1)
    if strategy == "quantile":
        edges = np.quantile(prob, np.linspace(0.0, 1.0, n_bins + 1))
        edges[0], edges[-1] = 0.0, 1.0                      # the bins still cover all of [0, 1]
        return edges
    raise ValueError(f"strategy must be 'uniform' or 'quantile', got {strategy!r}")


def reliability_table(correct, prob, n_bins: int = 15, strategy: str = "uniform") -> dict[str, np.ndarray]:
    """Per-bin count, mean confidence and accuracy of probabilities of being correct.

    Bins: ``uniform`` splits [0, 1] into ``n_bins`` equal widths; ``quantile`` puts the inner edges at
    the quantiles of ``prob`` (equal counts but for ties; a tie spanning several edges leaves empty bins).
    **Edge convention**: bin b holds lower_b ≤ p < upper_b, except the last, which is closed, so p = 1.0
    falls in the last bin. A value is compared with the edges as reported, so the table is self-consistent.

    Returns
    -------
    dict of ndarray, each of length n_bins
        ``lower``, ``upper`` (edges), ``count`` (int), ``confidence`` (mean prob) and ``accuracy``
        (share correct); an empty bin has count 0 and NaN means.
    """
    c, p = _checked(correct, prob, "prob", probability=True)
    edges = _bin_edges(p, n_bins, strategy)
    idx = np.minimum(np.searchsorted(edges, p, side="right") - 1, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):   # empty bins: 0/0 is the NaN wanted
        confidence = np.bincount(idx, weights=p, minlength=n_bins) / count
        accuracy = np.bincount(idx, weights=c.astype(np.float64), minlength=n_bins) / count
    return {"lower": edges[:-1], "upper": edges[1:], "count": count,
            "confidence": confidence, "accuracy": accuracy}


def expected_calibration_error(correct, prob, n_bins: int = 15, strategy: str = "uniform") -> float:
    """ECE = Σ_b (n_b / n) |accuracy_b − confidence_b| over the bins of :func:`reliability_table`.

    The default 15 equal-width bins are Guo et al.'s (2017). 0 = calibrated at this resolution.
    """
    t = reliability_table(correct, prob, n_bins, strategy)
    full = t["count"] > 0
    gaps = np.abs(t["accuracy"][full] - t["confidence"][full])
    return float(np.dot(t["count"][full], gaps) / t["count"].sum())
