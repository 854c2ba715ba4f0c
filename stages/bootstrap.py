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
