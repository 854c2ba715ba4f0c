"""The performance predictor of predict_obstacles: "will the classifier be right on this frame?" from
its topics, p(blocked) and (as chosen) its familiarity score or the deep-KNN familiarity of the
classifier's features, with the text's predictor and two ablations
fitted beside it on the same frames.

Roles: every model is fitted on its source's frames (``fit``, or the ``unseen`` pool, cross-fitted by
path: :mod:`stages.predict.performance`); the source, feature set and kind are chosen by failure AUROC
on the ``choose`` roles; the calibration map is fitted on the ``calibration`` roles, on honest scores,
pooled, per familiarity verdict, per familiarity tier or logistic in the familiarity score, as
held-out ECE on those roles chooses (:mod:`stages.predict.calibration`).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from stages.predict import calibration, risk
from stages.predict.models import Predictor, make_model
from stages.predict.obstacles import features as feat
from stages.predict.obstacles.inputs import Frames
from stages.predict.obstacles.strategy import KINDS
from stages.predict.performance import SOURCES, SourceFit, fit_source
from stages.params import PerformancePredictorParams

log = logging.getLogger(__name__)
PERFORMANCE_SETS = ("topics_p_blocked", "topics_p_blocked_familiarity", "topics_p_blocked_knn")
# the rows of the failure-prediction tables: the chosen predictor, the text's (topics + p(blocked)
# fitted on the classifier's training frames), with the memory bank's answer, and topics alone
ROW_SETS = {"competency": None, "competency_text": "topics_p_blocked",
            "competency_similarity": "topics_p_blocked_similarity", "competency_topics_only": "topics"}


def performance_predictor(kind: str, fitted: SourceFit, feature_set: str, n_topics: int, correct: np.ndarray,
                          calib: np.ndarray, method: str, rule: str, familiar: np.ndarray, familiarity: np.ndarray,
                          encoder_version: str) -> Predictor:
    """A fitted performance model as a Predictor, its calibration map (``rule``, one of
    calibration.RULES, on every frame's verdict ``familiar`` and score ``familiarity``) fitted on the
    honest (out-of-fold where the model saw them) scores of the ``calib`` rows."""
    pred = Predictor(kind, fitted.model, feat.feature_names(feature_set, n_topics), [False, True],
                     info={"encoder_version": encoder_version, "feature_set": feature_set, "source": fitted.source})
    pred.calibration = calibration.fit_rule(rule, method, fitted.honest[calib], correct[calib], familiar[calib],
                                            familiarity[calib])
    return pred


def feature_sets(frames: Frames, prior_accuracy: float) -> dict[str, np.ndarray]:
    """Every candidate input matrix of the performance predictor, for every frame."""
    t = frames.table
    return {f: feat.build(f, frames.topics, t["p_blocked"].to_numpy(np.float64), t["similar_count"].to_numpy(),
                          t["historical_accuracy"].to_numpy(np.float64), prior_accuracy,
                          familiarity=t["familiarity"].to_numpy(np.float64), knn=t["knn"].to_numpy(np.float64))
            for f in ("topics", *PERFORMANCE_SETS, "topics_p_blocked_similarity")}


@dataclass
class PerformanceFit:
    """The chosen (source, features, kind), each table row's fit and Predictor, and the choice's AUROCs."""

    source: str
    features: str
    kind: str
    fits: dict[str, SourceFit]          # by ROW_SETS key
    predictors: dict[str, Predictor]    # by ROW_SETS key, calibrated
    choose_auroc: dict[tuple[str, str, str], float | None]
    calibration_by: str = "pooled"       # a calibration.rule_names name
    calibration_cv: dict | None = None   # each rule's held-out ECE on the calibration roles

    def feature_set(self, row: str) -> str:
        return ROW_SETS[row] or self.features


def fit_performance(x_sets: dict[str, np.ndarray], correct: np.ndarray, fit: np.ndarray, pool: np.ndarray,
                    choose: np.ndarray, calib: np.ndarray, groups: np.ndarray, familiar: np.ndarray,
                    familiarity: np.ndarray, role: np.ndarray, pp: PerformancePredictorParams, seed: int,
                    encoder_version: str | None) -> PerformanceFit:
    """Fit every candidate on its source (``fit`` rows, or the ``pool`` cross-fitted by path ``groups``),
    choose on the honest scores of the ``choose`` rows, calibrate on the ``calib`` rows (pooled, per
    familiarity verdict ``familiar``, per tier of it and the score ``familiarity`` or logistic in that
    score, as ``pp.calibration_by`` says or held-out ECE on those rows, by ``role``, chooses)."""
    def source_fit(source: str, feature_set: str, kind: str) -> SourceFit:
        return fit_source(source, make_model(kind, pp.tree, pp.mlp, seed), x_sets[feature_set], correct,
                          fit, pool, groups, pp.folds)

    fits = {}
    for src in (SOURCES if pp.source == "auto" else (pp.source,)):
        for f in (pp.feature_candidates if pp.features == "auto" else (pp.features,)):
            for k in (KINDS if pp.model == "auto" else (pp.model,)):
                try:
                    fits[(src, f, k)] = source_fit(src, f, k)
                except ValueError as exc:
                    if pp.source != "auto" or src == "fit":
                        raise
                    log.warning("performance predictor: the %s source is skipped: %s", src, exc)
    choose_auroc = {c: risk.failure_auroc(correct[choose], r.honest[choose]) for c, r in fits.items()}
    p_src, p_feat, p_kind = max(choose_auroc, key=lambda c: (-1.0 if choose_auroc[c] is None else choose_auroc[c],
                                                             c[2] == "hgb", c[1] == "topics_p_blocked", c[0] == "fit"))
    row_fits = {"competency": fits[(p_src, p_feat, p_kind)],
                "competency_text": fits.get(("fit", "topics_p_blocked", p_kind))
                or source_fit("fit", "topics_p_blocked", p_kind),
                "competency_similarity": source_fit(p_src, "topics_p_blocked_similarity", p_kind),
                "competency_topics_only": source_fit(p_src, "topics", p_kind)}
    n_topics = x_sets["topics"].shape[1]
    calib_by, calib_cv = pp.calibration_by, None
    if calib_by in ("auto", "familiarity_tiers"):      # the rule, or the tiers' k, by path CV
        c = np.flatnonzero(calib)
        candidates = (calibration.rule_names(pp.calibration_tiers) if calib_by == "auto"
                      else calibration.tier_names(pp.calibration_tiers))
        calib_by, calib_cv = calibration.choose_calibration(pp.calibration, row_fits["competency"].honest[c],
                                                            correct[c], familiar[c], familiarity[c], role[c],
                                                            groups[c], pp.folds, candidates, pp.calibration_choice)
    # every row calibrated the same way: the rows differ in their features only
    rows = {k: performance_predictor(p_kind, f, ROW_SETS[k] or p_feat, n_topics, correct, calib, pp.calibration,
                                     calib_by, familiar, familiarity, encoder_version)
            for k, f in row_fits.items()}
    log.info("performance predictor: choose-role AUROC %s → %s on %s from %s frames", choose_auroc, p_kind,
             p_feat, p_src)
    return PerformanceFit(p_src, p_feat, p_kind, row_fits, rows, choose_auroc, calib_by, calib_cv)
