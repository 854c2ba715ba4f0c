"""Paired bootstrap over groups (paths): is one score better than another on the same frames?

Frames of one path are not independent (a path's frames share its world, its light and its
obstacles), so a resample draws whole paths with replacement and scores both candidates on the same
rows. Used by encode (familiarity against each baseline) and predict (failure prediction against the
softmax); the metric is the caller's.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

Metric = Callable[[np.ndarray, np.ndarray], "float | None"]


def paired_difference(metric: Metric, y: np.ndarray, a: np.ndarray, b: np.ndarray, groups: np.ndarray,
                      n_boot: int = 1000, confidence: float = 0.95, seed: int = 0) -> dict:
    """metric(y, a) − metric(y, b) on all rows (``mean``) and its percentile interval over ``n_boot``
    resamples of whole groups. A resample where the metric is undefined (None: one class only) is
    skipped and counted (``skipped``). Empty dict-like ``{"frames": n}`` when it is undefined on all rows."""
    y, a, b, groups = (np.asarray(v) for v in (y, a, b, groups))
    if not (a.shape == b.shape == y.shape == groups.shape) or y.ndim != 1:
        raise ValueError(f"paired_difference: y {y.shape}, a {a.shape}, b {b.shape} and groups {groups.shape} "
                         "must be the same 1-D rows")
    if not 0 < confidence < 1 or n_boot < 1:
        raise ValueError(f"paired_difference: confidence must be in (0, 1) and n_boot ≥ 1, got {confidence}, {n_boot}")
    observed = metric(y, a), metric(y, b)
    if None in observed:
        return {"frames": int(len(y))}
    ids, inverse = np.unique(groups, return_inverse=True)
    members = np.split(np.argsort(inverse, kind="stable"), np.cumsum(np.bincount(inverse))[:-1])
    rng = np.random.default_rng(seed)
    diffs, skipped = [], 0
    for _ in range(n_boot):
        rows = np.concatenate([members[g] for g in rng.integers(len(ids), size=len(ids))])
        fa, fb = metric(y[rows], a[rows]), metric(y[rows], b[rows])
        if fa is None or fb is None:
            skipped += 1
            continue
        diffs.append(fa - fb)
    if not diffs:
        return {"frames": int(len(y)), "skipped": int(skipped)}
    lo, hi = np.quantile(diffs, [(1 - confidence) / 2, (1 + confidence) / 2])
    r4 = lambda x: round(float(x), 4)  # noqa: E731
    return {"mean": r4(observed[0] - observed[1]), "ci_low": r4(lo), "ci_high": r4(hi),
            "groups": int(len(ids)), "n_boot": int(len(diffs)), "skipped": int(skipped)}


def group_resample_counts(groups: np.ndarray, n_boot: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The resamples :func:`paired_difference` draws, as counts: (n_boot, rows) how often each row is in
    each resample (its group's draws), and the group index of each row. Same seed, same resamples."""
    ids, inverse = np.unique(np.asarray(groups), return_inverse=True)
    rng = np.random.default_rng(seed)
    counts = np.stack([np.bincount(rng.integers(len(ids), size=len(ids)), minlength=len(ids))
                       for _ in range(n_boot)])
    return counts[:, inverse].astype(np.float64), inverse


def weighted_auroc(y: np.ndarray, score: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """AUROC (``y`` true positive) of ``score`` under each row of ``weights`` (k, rows): what
    roc_auc_score gives with ``sample_weight``, i.e. on rows repeated as often as their weight. Ties
    count one half. NaN where a weighting leaves one class only."""
    y, score = np.asarray(y, bool), np.asarray(score, np.float64)
    W = np.atleast_2d(np.asarray(weights, np.float64))
    order = np.argsort(score, kind="stable")
    s, pos = score[order], y[order]
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])       # the first row of each tied value
    Ws = W[:, order]
    p = np.add.reduceat(Ws * pos, starts, axis=1)                # positive weight per tied value
    n = np.add.reduceat(Ws * ~pos, starts, axis=1)               # negative weight per tied value
    below = np.cumsum(n, axis=1) - n                             # negatives strictly below each value
    wp, wn = p.sum(axis=1), n.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        auc = (p * (below + 0.5 * n)).sum(axis=1) / (wp * wn)
    return np.where((wp > 0) & (wn > 0), auc, np.nan)


def paired_auroc_difference(y: np.ndarray, a: np.ndarray, b: np.ndarray, groups: np.ndarray,
                            n_boot: int = 1000, confidence: float = 0.95, seed: int = 0,
                            counts: np.ndarray | None = None) -> dict:
    """:func:`paired_difference` for AUROC, the same resamples and the same answer, vectorised over
    resamples (a resample is a weighting of the rows: :func:`weighted_auroc`). ``counts``: the
    resamples of :func:`group_resample_counts`, when many scores are compared on the same rows."""
    y, a, b, groups = (np.asarray(v) for v in (y, a, b, groups))
    if not (a.shape == b.shape == y.shape == groups.shape) or y.ndim != 1:
        raise ValueError(f"paired_auroc_difference: y {y.shape}, a {a.shape}, b {b.shape} and groups "
                         f"{groups.shape} must be the same 1-D rows")
    if not 0 < confidence < 1 or n_boot < 1:
        raise ValueError(f"paired_auroc_difference: confidence must be in (0, 1) and n_boot ≥ 1, got "
                         f"{confidence}, {n_boot}")
    y = y.astype(bool)
    if y.all() or not y.any():
        return {"frames": int(len(y))}
    observed = weighted_auroc(y, a, np.ones(len(y)))[0] - weighted_auroc(y, b, np.ones(len(y)))[0]
    if counts is None:
        counts, _ = group_resample_counts(groups, n_boot, seed)
    diffs = weighted_auroc(y, a, counts) - weighted_auroc(y, b, counts)
    kept = diffs[np.isfinite(diffs)]
    skipped = int(len(diffs) - len(kept))
    if not len(kept):
        return {"frames": int(len(y)), "skipped": skipped}
    lo, hi = np.quantile(kept, [(1 - confidence) / 2, (1 + confidence) / 2])
    r4 = lambda x: round(float(x), 4)  # noqa: E731
    return {"mean": r4(observed), "ci_low": r4(lo), "ci_high": r4(hi),
            "groups": int(len(np.unique(groups))), "n_boot": int(len(kept)), "skipped": skipped}
