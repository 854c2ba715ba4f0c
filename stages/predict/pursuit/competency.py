"""The pursuit agent's capture predictors and their scores, over in-memory records (pure).

Predictors of P(capture):

* ``BinnedRate``: the history's capture rate in each (initial distance × target speed) cell
  (Figure 12 as a look-up), with a Beta(1, 1) prior so an empty cell reads ½;
* gradient-boosted trees (scikit-learn) on any feature matrix — the conditions, the observation when
  pursuit starts, the prefix features, the topic mix of a prefix — wrapped as the obstacle world's
  :class:`~stages.predict.models.Predictor` and calibrated on held-out history games.

Scores: AUROC (scikit-learn), Brier score (scikit-learn) and ECE / reliability (stages.predict.risk).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import brier_score_loss, roc_auc_score

from stages.params import TreeModelParams
from stages.predict.models import Calibration, Predictor, make_model
from stages.predict.risk import expected_calibration_error, reliability_table

# The manifest predict_pursuit writes beside its models and the online replay reads.
MANIFEST_SCHEMA, MANIFEST_VERSION = "caml.pursuit_competency", 1


@dataclass
class BinnedRate:
    """Capture rate per (distance bin × speed bin) of the history, Beta(1, 1)-smoothed."""

    distance_edges: np.ndarray
    speed_edges: np.ndarray
    rate: np.ndarray | None = None
    count: np.ndarray | None = None

    def _cells(self, distance, speed) -> tuple[np.ndarray, np.ndarray]:
        d = np.clip(np.digitize(distance, self.distance_edges) - 1, 0, len(self.distance_edges) - 2)
        s = np.clip(np.digitize(speed, self.speed_edges) - 1, 0, len(self.speed_edges) - 2)
        return d, s

    def fit(self, distance, speed, win) -> "BinnedRate":
        d, s = self._cells(distance, speed)
        shape = (len(self.distance_edges) - 1, len(self.speed_edges) - 1)
        wins, count = np.zeros(shape), np.zeros(shape)
        np.add.at(wins, (d, s), np.asarray(win, float))
        np.add.at(count, (d, s), 1.0)
        self.rate, self.count = (wins + 1.0) / (count + 2.0), count
        return self

    def predict(self, distance, speed) -> np.ndarray:
        d, s = self._cells(distance, speed)
        return self.rate[d, s]


@dataclass
class ConstantRate:
    """P(capture) = the fit rows' rate, whatever the features: what a history with a single outcome
    supports (gradient boosting needs both classes)."""

    rate: float

    def predict_proba(self, X) -> np.ndarray:
        n = len(np.asarray(X))
        return np.c_[np.full(n, 1.0 - self.rate), np.full(n, self.rate)]


@dataclass
class ConstantClass:
    """Predicts one class whatever the features (a history whose fit rows hold a single class)."""

    label: int

    def predict_proba(self, X) -> np.ndarray:
        return np.ones((len(np.asarray(X)), 1))

    def predict(self, X) -> np.ndarray:
        return np.full(len(np.asarray(X)), self.label)


def tree_for(y: np.ndarray, tree: TreeModelParams) -> TreeModelParams:
    """``tree`` without early stopping where a class is too rare for its internal stratified split."""
    _, counts = np.unique(np.asarray(y), return_counts=True)
    return dataclasses.replace(tree, early_stopping=False) if tree.early_stopping and counts.min() < 10 else tree


def fit_calibrated(X_fit: np.ndarray, y_fit: np.ndarray, X_cal: np.ndarray, y_cal: np.ndarray,
                   feature_names: list[str], tree: TreeModelParams, calibration: str, seed: int) -> Predictor:
    """A gradient-boosted P(capture) fitted on one split of the history and calibrated on another
    (a constant rate where the fit split has one outcome; uncalibrated where the calibration split does)."""
    y_fit, y_cal = np.asarray(y_fit, int), np.asarray(y_cal, int)
    if len(np.unique(y_fit)) < 2:
        model = ConstantRate(float(y_fit.mean()) if len(y_fit) else 0.0)
        kind = "constant"
    else:
        model = make_model("hgb", tree_for(y_fit, tree), None, seed).fit(np.asarray(X_fit, float), y_fit)
        kind = "hgb"
    pred = Predictor(kind, model, list(feature_names), [0, 1])
    if len(np.unique(y_cal)) == 2 and kind == "hgb":
        pred.calibration = Calibration.fit(calibration, pred.proba(X_cal)[:, 1], y_cal)
    return pred


def score_auroc(win, score) -> float | None:
    """AUROC of any score (higher = capture) for the outcomes, NaN scores left out; None with one class."""
    score = np.asarray(score, float)
    ok = ~np.isnan(score)
    w = np.asarray(win, bool)[ok]
    if not len(w) or w.all() or not w.any():
        return None
    return float(roc_auc_score(w, score[ok]))


def probability_scores(win, p, bins: int = 10) -> dict:
    """AUROC, Brier score and ECE of capture probabilities ``p`` for outcomes ``win``."""
    win = np.asarray(win, bool)
    p = np.clip(np.asarray(p, float), 0.0, 1.0)
    out = {"games": int(len(win)), "base_rate": float(win.mean()) if len(win) else None,
           "auroc": None, "brier": None, "ece": None}
    out["auroc"] = score_auroc(win, p)
    if len(win):
        out["brier"] = float(brier_score_loss(win, p))
        out["ece"] = float(expected_calibration_error(win, p, bins))
    return out


def reliability(win, p, bins: int = 10) -> dict[str, np.ndarray]:
    """The reliability diagram's table (per bin: mean probability, observed rate, count)."""
    return reliability_table(np.asarray(win, bool), np.clip(np.asarray(p, float), 0, 1), bins)
