"""The strategy predictor of predict_obstacles: a frame's topics (+ the classifier's p(blocked)) →
the strategy the clusterer gave its behaviour. Candidates are fitted on the ``fit`` frames and
chosen on the ``calibrate`` frames; the report sets only report."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import joblib
import numpy as np

from stages.cluster.obstacles.frames import CLUSTERER as CLUSTERER_PATH
from stages.cluster.strategies import _as_series
from stages.predict import evaluation as ev
from stages.predict.models import Predictor, make_model
from stages.predict.obstacles import features as feat
from stages.predict.obstacles.inputs import EVAL_SETS, Frames
from stages.params import PredictObstacleParams, StrategyPredictorParams

log = logging.getLogger(__name__)
KINDS = ("hgb", "mlp")


def fit_kinds(kind: str, X: np.ndarray, y: np.ndarray, tree, mlp, seed: int) -> dict[str, object]:
    """The candidate models fitted on the fit frames: both kinds for "auto", else the one asked."""
    return {k: make_model(k, tree, mlp, seed).fit(X, y) for k in (KINDS if kind == "auto" else (kind,))}


@dataclass
class StrategyFit:
    """The chosen strategy predictor, its inputs and its answer for every frame, and the metrics."""

    predictor: Predictor
    features: str
    kind: str
    x: np.ndarray               # (frames × inputs) the chosen feature set
    proba: np.ndarray           # (frames × classes)
    predicted: np.ndarray       # (frames,) the most probable strategy
    classes: list[int]
    metrics: dict = field(default_factory=dict)


def fit_strategy(frames: Frames, strategy: np.ndarray, fit: np.ndarray, choose: np.ndarray,
                 sp: StrategyPredictorParams, seed: int, encoder_version: str | None) -> StrategyFit:
    """Fit the candidates (feature set × kind) on ``fit`` rows, keep the most accurate on ``choose``
    rows (ties: the tree, then topics alone), and report it on the frames of every role."""
    topics, p_blocked, role = frames.topics, frames.column("p_blocked", np.float64), frames.role
    sets = ("topics", "topics_p_blocked") if sp.features == "auto" else (sp.features,)
    x_sets = {f: feat.build(f, topics, p_blocked) for f in sets}
    cands = {(f, k): m for f in sets for k, m in fit_kinds(sp.model, x_sets[f][fit], strategy[fit], sp.tree,
                                                           sp.mlp, seed).items()}
    cal_acc = {c: float((m.predict(x_sets[c[0]][choose]) == strategy[choose]).mean()) for c, m in cands.items()}
    s_feat, s_kind = max(cal_acc, key=lambda c: (cal_acc[c], c[1] == "hgb", c[0] == "topics"))
    classes = sorted(int(c) for c in np.unique(strategy[fit]))
    pred = Predictor(s_kind, cands[(s_feat, s_kind)], feat.feature_names(s_feat, topics.shape[1]), classes,
                     info={"encoder_version": encoder_version})
    log.info("strategy predictor: calibrate accuracy %s → %s on %s", cal_acc, s_kind, s_feat)
    proba = pred.proba(x_sets[s_feat])
    s_hat = np.asarray(classes)[np.argmax(proba, axis=1)]
    merge_map = ev.merge_confusable(ev.confusion(strategy[choose], s_hat[choose], classes), sp.merge_groups)
    hold = role == "holdout"
    # The confound: how much of the strategy the classifier's own output already gives.
    p_only = make_model("hgb", sp.tree, sp.mlp, seed).fit(p_blocked[fit, None], strategy[fit])
    metrics = {"model": s_kind, "features": s_feat, "k": len(classes), "merge_groups": sp.merge_groups,
               "calibrate_accuracy": {f"{f}.{k}": ev.r4(v) for (f, k), v in cal_acc.items()},
               "holdout_accuracy_by_candidate": {
                   f"{f}.{k}": ev.r4((m.predict(x_sets[f][hold]) == strategy[hold]).mean())
                   for (f, k), m in cands.items()},
               "p_blocked_only_accuracy": {name: ev.r4((p_only.predict(p_blocked[role == name, None])
                                                        == strategy[role == name]).mean())
                                           for name in ("holdout", "test")},
               "merge_map": {f"s{c:02d}": int(g) for c, g in zip(classes, merge_map)}}
    for name in EVAL_SETS:
        m = role == name
        metrics[name] = ev.strategy_report(strategy[m], s_hat[m], proba[m], classes, merge_map)
    return StrategyFit(pred, s_feat, s_kind, x_sets[s_feat], proba, s_hat, classes, metrics)


def strategy_sensitivity(clusterer, frames: Frames, X: np.ndarray, fit: np.ndarray, hold: np.ndarray,
                         params: PredictObstacleParams) -> list[dict]:
    """Strategy-predictor accuracy (the tree model on the chosen features ``X``, fitted on ``fit``,
    reported on ``hold``) when k-means on the same 2-D embedding uses another k; the majority share is
    its chance level."""
    emb = frames.table[["x", "y"]].to_numpy(np.float64)
    if clusterer.embedding_.shape[1] != 2:
        return []
    fitted = clusterer.embedding_
    rows = []
    p = params.strategy
    for k in p.sensitivity_k:
        if k >= len(fitted):
            continue
        km = clusterer._kmeans(int(k)).fit(_as_series(fitted))
        labels = np.asarray(km.predict(_as_series(emb)), np.int64)
        m = make_model("hgb", p.tree, p.mlp, params.seed).fit(X[fit], labels[fit])
        pred = m.predict(X[hold])
        rows.append({"k": int(k), "holdout_accuracy": ev.r4((pred == labels[hold]).mean()),
                     "majority_share": ev.r4(np.bincount(labels[hold]).max() / hold.sum())})
    return rows


def sensitivity_to_k(frames: Frames, s: StrategyFit, fit: np.ndarray, hold: np.ndarray,
                     params: PredictObstacleParams) -> list[dict]:
    """:func:`strategy_sensitivity` with the clusterer cluster_obstacles saved."""
    t = time.perf_counter()
    rows = strategy_sensitivity(joblib.load(CLUSTERER_PATH), frames, s.x, fit, hold, params)
    log.info("sensitivity to k (%.1f s): %s", time.perf_counter() - t, rows)
    return rows
