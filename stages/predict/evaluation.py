"""How well the competency predictions work: strategy accuracy and confusions, failure detection
compared across scores, the analyzer's threshold and the triage experiment. Pure functions of
arrays; the stage supplies the frames.
"""
from __future__ import annotations

import numpy as np
from sklearn.metrics import confusion_matrix, roc_auc_score

from stages import bootstrap
from stages.predict import risk


def r4(x) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), 4)


# ---------------------------------------------------------------------------------- strategies
def per_class_auc(y_true: np.ndarray, proba: np.ndarray, classes) -> dict[str, float | None]:
    """One-vs-rest ROC AUC of each class (None where the class is absent or alone)."""
    out = {}
    for j, c in enumerate(classes):
        pos = np.asarray(y_true) == c
        out[f"s{int(c):02d}"] = r4(roc_auc_score(pos, proba[:, j])) if 0 < pos.sum() < len(pos) else None
    return out


def merge_confusable(confusion: np.ndarray, groups: int) -> np.ndarray:
    """Greedy merge of the two groups most confused with each other (off-diagonal counts both ways,
    as a share of the pair's rows) until ``groups`` remain. Returns each class's group id (0…groups−1,
    numbered by their smallest class)."""
    c = np.asarray(confusion, dtype=np.float64)
    n = c.shape[0]
    group = np.arange(n)
    while len(np.unique(group)) > max(1, groups):
        ids = np.unique(group)
        best, pair = -1.0, None
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                ia, ib = group == ids[a], group == ids[b]
                mixed = c[np.ix_(ia, ib)].sum() + c[np.ix_(ib, ia)].sum()
                share = mixed / max(1.0, c[ia].sum() + c[ib].sum())
                if share > best:
                    best, pair = share, (ids[a], ids[b])
        group[group == pair[1]] = pair[0]
    _, relabelled = np.unique(group, return_inverse=True)
    return relabelled


def strategy_report(y_true: np.ndarray, y_pred: np.ndarray, proba: np.ndarray, classes,
                    merge_map: np.ndarray | None = None) -> dict:
    """Accuracy, chance (the majority class share), per-class AUC, and the accuracy after merging."""
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    if len(y_true) == 0:
        return {"frames": 0}
    _, counts = np.unique(y_true, return_counts=True)
    out = {"frames": int(len(y_true)), "accuracy": r4((y_true == y_pred).mean()),
           "majority_share": r4(counts.max() / len(y_true)), "auc": per_class_auc(y_true, proba, classes)}
    if merge_map is not None:
        pos = {c: i for i, c in enumerate(classes)}
        gt = merge_map[[pos[c] for c in y_true]]
        gp = merge_map[[pos[c] for c in y_pred]]
        out["merged_accuracy"] = r4((gt == gp).mean())
    return out


def confusion(y_true, y_pred, classes) -> np.ndarray:
    return confusion_matrix(y_true, y_pred, labels=list(classes))


# ------------------------------------------------------------------------- failure detection
RANKING_METRICS = {"auroc": risk.failure_auroc, "aurc": risk.aurc, "augrc": risk.augrc}
"""How well a score ranks failures (AUROC: higher is better; AURC and AUGRC: lower is better)."""


def failure_scores(correct: np.ndarray, scores: dict[str, np.ndarray], probabilities: dict[str, np.ndarray],
                   n_bins: int = 15) -> dict[str, dict]:
    """Per score (higher = more likely correct): failure AUROC, AURC, excess AURC and AUGRC on the
    score itself, and ECE on ``probabilities[name]`` (its calibrated probability of being correct) where
    it has one. Ranking is judged on the raw score: a calibration map is a step function whose ties
    would cost a continuous score nothing and a calibrated one its resolution. Every score on the same frames."""
    correct = np.asarray(correct, bool)
    out = {}
    for name, s in scores.items():
        s = np.asarray(s, np.float64)
        if s.shape != correct.shape:
            raise ValueError(f"score {name!r} has {s.shape} values for {correct.shape} frames")
        out[name] = {**{k: r4(f(correct, s)) for k, f in RANKING_METRICS.items()},
                     "excess_aurc": r4(risk.excess_aurc(correct, s))}
        if name in probabilities:
            out[name]["ece"] = r4(risk.expected_calibration_error(correct, np.clip(probabilities[name], 0, 1), n_bins))
    out["_frames"] = {"n": int(len(correct)), "errors": int((~correct).sum())}
    return out


def paired_difference(correct: np.ndarray, a: np.ndarray, b: np.ndarray, groups: np.ndarray, metric: str = "auroc",
                      n_boot: int = 1000, confidence: float = 0.95, seed: int = 0) -> dict:
    """metric(a) − metric(b) of failure prediction on the same frames, with a paired bootstrap interval
    over ``groups`` (paths; :func:`stages.bootstrap.paired_difference`)."""
    if metric not in RANKING_METRICS:
        raise ValueError(f"metric must be one of {', '.join(RANKING_METRICS)}, got {metric!r}")
    correct = np.asarray(correct, bool)
    out = bootstrap.paired_difference(RANKING_METRICS[metric], correct, a, b, groups, n_boot, confidence, seed)
    return {**out, "metric": metric}


# -------------------------------------------------------------------------------- the analyzer
def choose_min_expected(expected: np.ndarray, correct: np.ndarray, familiar: np.ndarray, target: float,
                        confidence: float = 0.9, n_candidates: int = 200) -> tuple[float, dict]:
    """The analyzer's expected-accuracy threshold by Learn-then-Test (Angelopoulos et al. 2021), with
    MAPIE's ``BinaryClassificationController``: among thresholds t (quantiles of the familiar frames'
    expected accuracy), those for which "accuracy on passed frames (familiar, expected ≥ t) ≥ ``target``"
    holds with probability ≥ ``confidence`` (MAPIE's Hoeffding–Bentkus p-values, fixed-sequence
    testing from the strictest candidate down); the lowest of them, which passes the most frames. The guarantee holds on frames
    exchangeable with these (calibrate ↔ holdout), not under shift.

    Returns the threshold (1.0, passing almost nothing, when no candidate is valid) and what was found:
    ``valid_thresholds``, ``guaranteed`` (a valid one existed), ``calibrate_passed_share``.
    """
    import warnings

    from mapie.risk_control import BinaryClassificationController

    familiar = np.asarray(familiar, bool)
    e = np.asarray(expected, np.float64)[familiar]
    c = np.asarray(correct, bool)[familiar].astype(int)
    info = {"valid_thresholds": 0, "guaranteed": False, "calibrate_passed_share": 0.0}
    if e.size == 0:
        return 1.0, info
    # strictest first: fixed-sequence testing walks from the threshold that passes fewest frames to
    # looser ones and stops at the first it cannot certify (accuracy on passed frames falls as the
    # threshold drops, so the order is known in advance and no multiplicity correction is paid)
    # ... and it starts where certifying is possible at all: even a perfect record on n frames has a
    # Hoeffding–Bentkus p-value of about e·targetⁿ, so fewer than ln((1 − confidence)/e) / ln(target)
    # passed frames can never be certified
    n_min = int(np.ceil(np.log((1.0 - confidence) / np.e) / np.log(target)))
    if n_min > e.size:
        return 1.0, info
    top = 1.0 - n_min / e.size
    cands = np.unique(np.quantile(e, np.linspace(0.0, top, n_candidates)))[::-1]
    ctrl = BinaryClassificationController(lambda x: np.c_[1.0 - np.ravel(x), np.ravel(x)], "precision", target,
                                          confidence, best_predict_param_choice="predicted_positive_fraction",
                                          list_predict_params=cands, fwer_method="fixed_sequence")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)          # "no valid threshold": said by the return
        ctrl.calibrate(e.reshape(-1, 1), c)
    valid = np.asarray(ctrl.valid_predict_params, np.float64).ravel()
    if valid.size == 0:
        return 1.0, info
    t = float(valid.min())
    return t, {"valid_thresholds": int(valid.size), "guaranteed": True,
               "calibrate_passed_share": r4((e >= t).mean())}


def triage(correct: np.ndarray, unfamiliar: np.ndarray, low_expected: np.ndarray, msp: np.ndarray,
           in_distribution: np.ndarray) -> dict:
    """The text's 1,000-image scenario on one mixed set: flagged unfamiliar, flagged for low expected
    performance (among the familiar), passed; the classifier's accuracy on passed frames vs all; the
    share of its errors caught; and an MSP threshold passing the same number of frames."""
    correct = np.asarray(correct, bool)
    unfamiliar = np.asarray(unfamiliar, bool)
    low = np.asarray(low_expected, bool) & ~unfamiliar
    passed = ~unfamiliar & ~low
    n, errors = len(correct), int((~correct).sum())
    k = int(passed.sum())
    order = np.argsort(-np.asarray(msp, np.float64), kind="stable")
    msp_pass = np.zeros(n, bool)
    msp_pass[order[:k]] = True
    ind = np.asarray(in_distribution, bool)

    def side(p: np.ndarray) -> dict:
        return {"passed": int(p.sum()), "passed_accuracy": r4(correct[p].mean()) if p.any() else None,
                "errors_caught_share": r4((~correct & ~p).sum() / errors) if errors else None,
                "in_distribution_passed_share": r4(p[ind].mean()) if ind.any() else None}

    return {"frames": n, "errors": errors, "accuracy_all": r4(correct.mean()),
            "flagged_unfamiliar": int(unfamiliar.sum()), "flagged_low_expected": int(low.sum()),
            "competency": side(passed), "msp_equal_coverage": side(msp_pass)}
