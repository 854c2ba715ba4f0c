"""The performance predictor's training sources: which frames' errors it learns from.

"Will the classifier be right on this frame?" is learned from frames with known outcomes. The
classifier's own training frames (``fit``) are the text's choice, but their errors are in-sample: the
classifier is right on 92–95 % of them against ~89 % on held-out paths, so the errors the predictor
learns from are not the ones it will meet. The other source is the pool of frames the classifier never
trained on that no report reads (``unseen``: calibrate, the validation-shift world, the calibrate
fault episodes): honest errors, fewer frames. To choose, calibrate and report a predictor fitted on
that pool without reading its own training rows, it is cross-fitted by path: K models, each fitted on
K − 1 path folds of the pool, score the fold they did not see (out-of-fold scores); the deployed model
is then refitted on the whole pool (as ``cross_val_predict`` + refit, or
``CalibratedClassifierCV(ensemble=False)``, do; the folds are scikit-learn's ``GroupKFold``, the
loop is written out so that a fold whose training paths hold one outcome gets that outcome instead
of an error).

Domain-agnostic: a feature matrix, outcomes, row masks and path groups in; fitted models and scores out.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from sklearn.base import clone
from sklearn.model_selection import GroupKFold

log = logging.getLogger(__name__)

SOURCES = ("fit", "unseen")


@dataclass
class SourceFit:
    """A performance model fitted on one source, and the honest raw score of every frame: the deployed
    model's P(correct) where it never saw the frame, the out-of-fold score where it did (pool frames)."""

    model: object
    honest: np.ndarray
    source: str
    rows: int


def fit_source(source: str, model, X: np.ndarray, correct: np.ndarray, fit_rows: np.ndarray,
               pool_rows: np.ndarray, groups: np.ndarray, folds: int) -> SourceFit:
    """Fit ``model`` (an unfitted scikit-learn classifier, cloned) on ``source``'s rows (boolean masks)."""
    if source not in SOURCES:
        raise ValueError(f"performance source must be one of {', '.join(SOURCES)}, got {source!r}")
    correct = np.asarray(correct, bool)
    rows = fit_rows if source == "fit" else pool_rows
    if not rows.any():
        raise ValueError(f"performance source {source!r}: no frames to fit on")
    if len(np.unique(correct[rows])) < 2:
        raise ValueError(f"performance source {source!r}: its {int(rows.sum())} frames hold one outcome only")
    fitted = clone(model).fit(X[rows], correct[rows])
    honest = fitted.predict_proba(X)[:, 1].astype(np.float64)
    if source == "unseen":
        idx = np.flatnonzero(rows)
        n_groups = len(np.unique(groups[idx]))
        if n_groups < folds:
            raise ValueError(f"performance source 'unseen': {n_groups} paths in the pool, fewer than the "
                             f"{folds} folds of its cross-fitting")
        for train, held in GroupKFold(n_splits=folds).split(idx, groups=groups[idx]):
            y = correct[idx[train]]
            if len(np.unique(y)) < 2:
                # a fold whose training paths hold one outcome only (tiny runs): its best guess is that outcome
                log.warning("performance source 'unseen': a cross-fitting fold trains on one outcome only; "
                            "its %d held-out frames get %s", len(held), float(y[0]))
                honest[idx[held]] = float(y[0])
                continue
            honest[idx[held]] = clone(model).fit(X[idx[train]], y).predict_proba(X[idx[held]])[:, 1]
    return SourceFit(fitted, honest, source, int(rows.sum()))
