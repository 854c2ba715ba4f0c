"""Familiarity of the environment over a window: a path's frames so far, aggregated.

A robot that drives a path should know after a few frames that it is somewhere new. The per-frame
familiarity of the frames so far (the last N, fewer at a path's start: a partial window, and its
verdict says so) is aggregated two ways:

* ``mean``: the window's mean familiarity;
* ``ks``: a two-sample Kolmogorov–Smirnov test of the window's familiarities against the calibrate
  frames' (Rabanser et al. 2019, "Failing Loudly"), one-sided (the window less familiar), scored as
  log p (higher = more familiar).

Which one a stream's verdict uses is chosen on the choose roles (:func:`choose_aggregate`).

Failing Loudly's own window tests are baselines beside them (:func:`ks_log_p`, two-sided, on the
classifier's softmax, :func:`mmd2` on the topic layouts): they test the window against the
calibrate frames, not through the familiarity score. When the
frames scored are themselves the KS reference's (calibrate paths, which set the alarm threshold and
sit on the in-distribution side of the choice), each path is tested against the reference without its
own frames (``reference_path``): a window tested against itself would look more familiar than any
new in-distribution path.

Pure and domain-agnostic: scores, path keys and steps in; per-path window scores out.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats
from sklearn.metrics import pairwise_distances
from sklearn.metrics.pairwise import rbf_kernel

AGGREGATES = ("mean", "ks")


def _ordered(score: np.ndarray, path: np.ndarray, step: np.ndarray) -> pd.DataFrame:
    score, path, step = np.asarray(score, np.float64), np.asarray(path), np.asarray(step)
    if not (len(score) == len(path) == len(step)):
        raise ValueError(f"window: {len(score)} scores, {len(path)} path keys and {len(step)} steps differ")
    if np.isnan(score).any():
        raise ValueError(f"window: {int(np.isnan(score).sum())} NaN familiarity score(s)")
    return pd.DataFrame({"score": score, "path": path, "step": step}).sort_values(["path", "step"], kind="stable")


def first_frames(score, path, step, n: int) -> pd.DataFrame:
    """Each path's first ``n`` frames (by step): one row per path with ``mean`` and ``frames`` (≤ n)
    and the list of scores (``values``), in path order."""
    if n < 1:
        raise ValueError(f"window length must be ≥ 1, got {n}")
    d = _ordered(score, path, step)
    head = d.groupby("path", sort=True).head(n)
    g = head.groupby("path", sort=True)["score"]
    return pd.DataFrame({"mean": g.mean(), "frames": g.size(), "values": g.apply(lambda s: s.to_numpy())})


def first_rows(path, step, n: int) -> pd.Series:
    """Each path's first ``n`` rows (by step) as an array of row positions, in path order."""
    if n < 1:
        raise ValueError(f"window length must be ≥ 1, got {n}")
    path, step = np.asarray(path), np.asarray(step)
    if len(path) != len(step):
        raise ValueError(f"window: {len(path)} path keys and {len(step)} steps differ")
    d = pd.DataFrame({"row": np.arange(len(path)), "path": path, "step": step}).sort_values(["path", "step"],
                                                                                          kind="stable")
    return d.groupby("path", sort=True).head(n).groupby("path", sort=True)["row"].apply(lambda s: s.to_numpy())


def rbf_gamma(reference: np.ndarray) -> float:
    """The RBF kernel's γ by the median heuristic: 1 / the median squared distance between reference rows."""
    d2 = pairwise_distances(np.asarray(reference, np.float64), metric="sqeuclidean")
    med = float(np.median(d2[np.triu_indices_from(d2, k=1)]))
    if not med > 0:
        raise ValueError("rbf_gamma: the reference rows are all equal (median distance 0)")
    return 1.0 / med


def kernel_within(a: np.ndarray, gamma: float) -> float:
    """The mean RBF kernel exp(−γ‖a_i − a_j‖²) over pairs i ≠ j of one sample (MMD²'s unbiased
    within-sample term); a sample of one row: k(a, a) = 1."""
    a = np.atleast_2d(np.asarray(a, np.float64))
    if len(a) < 2:
        return 1.0
    k = rbf_kernel(a, gamma=gamma)
    return float((k.sum() - np.trace(k)) / (len(a) * (len(a) - 1)))


def mmd2(x: np.ndarray, y: np.ndarray, gamma: float, yy: float | None = None) -> float:
    """Squared maximum mean discrepancy (Gretton et al. 2012) of a window ``x`` and the reference ``y``
    under the RBF kernel: the within-sample terms of :func:`kernel_within` minus twice the mean
    cross kernel. ``yy``: the reference's within term, when computed once for many windows."""
    x, y = np.atleast_2d(np.asarray(x, np.float64)), np.atleast_2d(np.asarray(y, np.float64))
    yy = kernel_within(y, gamma) if yy is None else yy
    return kernel_within(x, gamma) + yy - 2.0 * float(rbf_kernel(x, y, gamma=gamma).mean())


def ks_log_p(values: np.ndarray, reference: np.ndarray, alternative: str = "greater") -> float:
    """log p of the two-sample KS test of a window against the reference: by default one-sided, "the
    window is less familiar than the reference"; ``"two-sided"`` for a window's softmax output
    (Rabanser et al. 2019's univariate test; a binary classifier's softmax is one number)."""
    res = stats.ks_2samp(values, reference, alternative=alternative, method="asymp")
    return float(np.log(max(res.pvalue, 1e-300)))


def aggregate(values: np.ndarray, name: str, reference: np.ndarray | None = None) -> float:
    """One window's score by the aggregate ``name`` (:data:`AGGREGATES`; ``ks`` needs ``reference``)."""
    if name == "mean":
        return float(np.mean(values))
    if name == "ks":
        if reference is None or not len(reference):
            raise ValueError("window aggregate 'ks' needs the reference familiarities (calibrate frames)")
        return ks_log_p(values, reference)
    raise ValueError(f"unknown window aggregate {name!r} (one of {', '.join(AGGREGATES)})")


class _References:
    """The KS reference of each path: all of ``reference``, or without the path's own frames."""

    def __init__(self, reference, reference_path=None) -> None:
        self.ref = np.asarray(reference, np.float64)
        self.path = None if reference_path is None else np.asarray(reference_path)
        if self.path is not None and len(self.path) != len(self.ref):
            raise ValueError(f"window: {len(self.ref)} reference scores but {len(self.path)} reference paths")
        self._cache: dict = {}

    def of(self, path) -> np.ndarray:
        if self.path is None:
            return self.ref
        if path not in self._cache:
            self._cache[path] = self.ref[self.path != path]
        return self._cache[path]


def window_scores(score, path, step, n: int, reference: np.ndarray, reference_path=None) -> pd.DataFrame:
    """Per path, its first-``n``-frames window scored by each of :data:`AGGREGATES` (higher = familiar).
    ``reference_path``: the path of each reference frame, when the scored paths are among them."""
    w = first_frames(score, path, step, n)
    refs = _References(reference, reference_path)
    w["ks"] = [ks_log_p(v, refs.of(p)) for p, v in zip(w.index, w["values"])]
    return w


def running_scores(score, path, step, n: int, name: str = "mean", reference: np.ndarray | None = None,
                   reference_path=None) -> pd.DataFrame:
    """The aggregate ``name`` of each path's last ``n`` frames at every step (``window_score``;
    ``partial`` while fewer than n frames have been seen), rows in (path, step) order."""
    d = _ordered(score, path, step)
    g = d.groupby("path", sort=False)["score"]
    if name == "mean":
        d["window_score"] = g.transform(lambda s: s.rolling(n, min_periods=1).mean())
    else:
        refs = _References(np.zeros(0) if reference is None else reference, reference_path)
        values = d["score"].to_numpy()
        out = np.empty(len(d))
        start = 0
        for p, size in d.groupby("path", sort=False).size().items():
            ref = refs.of(p)
            for i in range(start, start + size):
                out[i] = aggregate(values[max(start, i + 1 - n): i + 1], name, ref)
            start += size
        d["window_score"] = out
    d["frames"] = g.cumcount() + 1
    d["partial"] = d["frames"] < n
    return d.reset_index(drop=True)


def alarm_threshold(run_in: pd.DataFrame, false_alarm: float) -> float:
    """τ such that ``false_alarm`` of the in-distribution paths' running scores ever fall below it:
    the quantile of each path's lowest running score."""
    return float(np.quantile(run_in.groupby("path")["window_score"].min().to_numpy(), false_alarm))


def choose_aggregate(w_in: pd.DataFrame, w_out: list[pd.DataFrame], candidates: tuple[str, ...] = AGGREGATES
                     ) -> tuple[str, dict]:
    """The aggregate whose windows best tell the in-distribution paths (``w_in``, :func:`window_scores`
    of calibrate paths) from each out-of-distribution set's (``w_out``): the highest mean AUROC over
    the sets (ties: the earlier candidate). Returns it and each candidate's mean AUROC."""
    from sklearn.metrics import roc_auc_score

    if not w_out:
        raise ValueError("choose_aggregate: no out-of-distribution window set to choose on")
    table = {}
    for name in candidates:
        a = w_in[name].to_numpy()
        table[name] = float(np.mean([roc_auc_score(np.r_[np.ones(len(a)), np.zeros(len(o))],
                                                   np.r_[a, o[name].to_numpy()]) for o in w_out]))
    best = max(candidates, key=lambda c: (table[c], -candidates.index(c)))
    return best, table


def detection_delay(run_in: pd.DataFrame, run_out: pd.DataFrame, false_alarm: float,
                    run_check: pd.DataFrame | None = None) -> dict:
    """Frames until a shifted path is flagged, at a threshold that lets ``false_alarm`` of the
    in-distribution paths (``run_in``, e.g. calibrate) ever alarm.

    The threshold τ is the ``false_alarm`` quantile of each in-path's lowest running score
    (:func:`running_scores`); an out-path is detected at its first frame whose running score < τ. ``run_check`` (e.g. holdout paths) reports
    the false-alarm share actually met. Returns τ, the median frames to detection over out-paths (a
    path never detected counts as never: the median is None when over half are never detected), the
    share detected, and the check's false-alarm share.
    """
    tau = alarm_threshold(run_in, false_alarm)
    alarms = run_out[run_out["window_score"] < tau]
    first = alarms.groupby("path")["frames"].min()
    n_out = run_out["path"].nunique()
    delays = np.full(n_out, np.inf)
    delays[:len(first)] = np.sort(first.to_numpy())
    median = float(np.median(delays))
    out = {"threshold": tau, "median_frames_to_detection": None if not np.isfinite(median) else median,
           "detected_share": float(len(first) / max(1, n_out)), "paths": int(n_out)}
    if run_check is not None:
        check_low = run_check.groupby("path")["window_score"].min()
        out["false_alarm_share_check"] = float((check_low < tau).mean())
    return out


def _finite(familiarity) -> float:
    """A familiarity as a float; anything else (a bool, a string, NaN, ±inf, an int past float range)
    is a ValueError that says so."""
    bad = f"familiarity must be a number, and finite; got {str(familiarity)[:40]}"
    if isinstance(familiarity, (bool, np.bool_)):
        raise ValueError(bad)
    try:
        value = float(familiarity)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(bad) from None
    if not np.isfinite(value):
        raise ValueError(f"familiarity must be finite, got {familiarity!r}")
    return value


class StreamWindow:
    """A live stream's window (:func:`running_scores`, one frame at a time): the aggregate of its last
    ``n`` familiarities and its verdict against ``threshold`` (:func:`alarm_threshold` of calibrate
    paths). ``reference``: the calibrate familiarities, for the ``ks`` aggregate. ``history``: the
    familiarities of the stream's frames before this window was made, oldest first (a client that keeps
    its stream itself, e.g. the UI over a stateless service); only the last n − 1 can matter."""

    def __init__(self, n: int, threshold: float, name: str = "mean", reference: np.ndarray | None = None,
                 history=()) -> None:
        if n < 1:
            raise ValueError(f"window length must be ≥ 1, got {n}")
        aggregate(np.zeros(1), name, reference)                 # an unknown name or a missing reference: now
        self.n, self.threshold, self.name = int(n), float(threshold), name
        self.reference = None if reference is None else np.asarray(reference, np.float64)
        self._last: list[float] = [_finite(f) for f in history][-(self.n - 1):] if self.n > 1 else []

    def update(self, familiarity: float) -> dict:
        """Add one frame's familiarity; the window's verdict after it."""
        self._last = (self._last + [_finite(familiarity)])[-self.n:]
        score = aggregate(np.asarray(self._last), self.name, self.reference)
        return {"frames": len(self._last), "partial": len(self._last) < self.n,
                "mean_familiarity": float(np.mean(self._last)), "aggregate": self.name, "score": score,
                "threshold": self.threshold,
                "verdict": "familiar environment" if score >= self.threshold else "unfamiliar environment"}
