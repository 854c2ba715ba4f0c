"""Failure prediction in predict_obstacles: the practitioner's confidence scores beside the competency
predictors (fitted on the ``fit`` frames), every score's ranking and calibration on the report sets,
and the risk–coverage and reliability series of the test world."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd
from sklearn.decomposition import PCA

from stages import bootstrap
from stages.predict import calibration
from stages.predict import evaluation as ev
from stages.predict import risk
from stages.predict.confidnet import ConfidNet, true_class_probability
from stages.predict.models import Calibration
from stages.predict.obstacles.inputs import EVAL_SETS, Frames
from stages.predict.obstacles.performance_predictor import PerformanceFit
from stages.predict.trust import TrustScore
from stages.params import BaselineScoreParams, PerformancePredictorParams
from stages.timing import timed

log = logging.getLogger(__name__)


@dataclass
class Baselines:
    """Per frame: the max softmax probability, Trust Score and ConfidNet's confidence."""

    msp: np.ndarray
    trust: np.ndarray
    confidnet: np.ndarray


def practitioner_baselines(frames: Frames, fit: np.ndarray, b: BaselineScoreParams, seed: int,
                           timings: dict[str, float]) -> Baselines:
    """The confidence scores a practitioner would pick, fitted on the ``fit`` frames' activations."""
    p_blocked, acts = frames.column("p_blocked", np.float64), frames.acts
    blocked, predicted = frames.column("blocked", bool), frames.column("predicted_blocked", bool)
    with timed(timings, "trust_score_s"):
        n_pca = min(b.trust_pca, int(fit.sum()), acts.shape[1])
        reducer = PCA(n_components=n_pca, random_state=seed).fit(acts[fit]) if b.trust_pca else None
        z = reducer.transform(acts) if reducer is not None else acts
        trust = TrustScore(k=b.trust_k, alpha=b.trust_alpha).fit(z[fit], blocked[fit]).score(z, predicted)
    with timed(timings, "confidnet_s"):
        cn = ConfidNet(hidden=tuple(b.confidnet_hidden), epochs=b.confidnet_epochs, seed=seed)
        cn.fit(acts[fit], true_class_probability(p_blocked[fit], blocked[fit]))
        confid = cn.predict(acts)
    log.info("baselines: trust score %.1f s, confidnet %.1f s", timings["trust_score_s"], timings["confidnet_s"])
    return Baselines(np.maximum(p_blocked, 1 - p_blocked), trust, confid)


def all_scores(frames: Frames, perf: PerformanceFit, base: Baselines, familiar: np.ndarray) -> tuple[dict, dict]:
    """Every score for ranking (raw: the models' honest scores, out-of-fold where a model was fitted on
    the frame) and for calibration (the models' calibrated probabilities of those scores, with each
    frame's familiarity verdict ``familiar``)."""
    scores = {k: f.honest for k, f in perf.fits.items()}
    familiarity = frames.column("familiarity", np.float64)
    probabilities = {k: perf.predictors[k].calibration(f.honest, familiar, familiarity) for k, f in perf.fits.items()}
    scores.update({"msp": base.msp, "trust_score": base.trust, "confidnet": base.confidnet,
                   "familiarity": familiarity,
                   "knn_familiarity": frames.column("knn", np.float64)})
    probabilities.update({"msp": base.msp, "confidnet": base.confidnet})
    return scores, probabilities


def _ece(correct: np.ndarray, prob: np.ndarray) -> float:
    return risk.expected_calibration_error(correct, np.clip(prob, 0, 1), 15)


@dataclass
class FailureReport:
    metrics: dict
    risk_coverage: pd.DataFrame     # the test world's curves, thinned to ~200 points per score
    reliability: dict[str, pd.DataFrame]


def failure_report(correct: np.ndarray, role: np.ndarray, groups: np.ndarray, scores: dict, probabilities: dict,
                   calib: np.ndarray, familiar: np.ndarray, familiarity: np.ndarray, perf: PerformanceFit,
                   pp: PerformancePredictorParams, seed: int) -> FailureReport:
    """Failure detection of every score on holdout, test and both together (paired bootstrap
    differences by path ``groups``), plus the chosen predictor's ECE with each map that differs from
    the deployed one in one thing: fitted on ``calib`` only (the same rule), without the tiers (the
    verdict's maps) or without the familiarity score (the logistic map of the score alone); and the
    practitioner's map, one isotonic map for every frame of the calibration roles."""
    c, score = np.flatnonzero(calib), scores["competency"]
    rule, _ = calibration.parse_rule(perf.calibration_by)
    by_fam = rule != "pooled"
    ablations = {"ece_calibrate_only_map": calibration.fit_rule(perf.calibration_by, pp.calibration, score[c],
                                                                correct[c], familiar[c], familiarity[c])}
    calib_rows = np.flatnonzero(np.isin(role, pp.calibration_roles))
    if by_fam:
        ablations["ece_pooled_map"] = Calibration.fit(pp.calibration, score[calib_rows], correct[calib_rows])
    if rule == "familiarity_logistic":    # the familiarity score removed: logistic in logit(score) alone
        ablations["ece_score_only_logistic_map"] = Calibration.fit_familiarity_logistic(
            score[calib_rows], correct[calib_rows], None)
    if rule == "familiarity_tiers":       # the tiers removed, the verdict's map kept
        ablations["ece_verdict_map"] = calibration.fit_rule("familiarity", pp.calibration, score[calib_rows],
                                                            correct[calib_rows], familiar[calib_rows],
                                                            familiarity[calib_rows])
    metrics = {"model": perf.kind, "features": perf.features, "source": perf.source, "calibration": pp.calibration,
               "calibration_by": perf.calibration_by, "calibration_cv": perf.calibration_cv,
               "fitted_frames": perf.fits["competency"].rows, "choose_roles": list(pp.choose_roles),
               "calibration_roles": list(pp.calibration_roles), "unseen_roles": list(pp.unseen_roles),
               "choose_auroc": {".".join(c): ev.r4(v) for c, v in perf.choose_auroc.items()}}
    # the choice's margin where it was made: the chosen predictor minus the text's, paired by path
    choose = np.isin(role, pp.choose_roles)
    metrics["choose_minus_text"] = ev.paired_difference(correct[choose], perf.fits["competency"].honest[choose],
                                                        perf.fits["competency_text"].honest[choose], groups[choose],
                                                        "auroc", pp.bootstrap, seed=seed)
    curves, reliab = [], {}
    for name in EVAL_SETS[:2] + ("holdout_and_test",):
        m = np.isin(role, ("holdout", "test")) if name == "holdout_and_test" else role == name
        metrics[name] = ev.failure_scores(correct[m], {k: v[m] for k, v in scores.items()},
                                          {k: v[m] for k, v in probabilities.items()})
        for key, cal in ablations.items():
            metrics[name]["competency"][key] = ev.r4(_ece(correct[m], cal(score[m], familiar[m], familiarity[m])))
        # what the map by familiarity buys over one map (and the tiers over the verdict's, the
        # familiarity score over the logistic map of the score alone), with a path-bootstrap interval
        for key in ("pooled_map", "verdict_map", "score_only_logistic_map"):
            if f"ece_{key}" in ablations:
                other = ablations[f"ece_{key}"](score[m], familiar[m], familiarity[m])
                metrics[name][f"competency_minus_{key}_ece"] = {**bootstrap.paired_difference(
                    _ece, correct[m], probabilities["competency"][m], other, groups[m], pp.bootstrap, seed=seed),
                    "metric": "ece"}
        for other in ("msp", "competency_text", "confidnet"):
            for metric in ev.RANKING_METRICS:
                key = f"competency_minus_{other}" + ("" if metric == "auroc" else f"_{metric}")
                metrics[name][key] = ev.paired_difference(correct[m], scores["competency"][m], scores[other][m],
                                                          groups[m], metric, pp.bootstrap, seed=seed)
        if name == "test":
            for k, v in scores.items():
                rc = risk.risk_coverage(correct[m], v[m])
                rc = pd.DataFrame({"coverage": rc["coverage"], "risk": rc["risk"]})
                step = max(1, len(rc) // 200)
                curves.append(rc.iloc[::step].assign(score=k))
            reliab = {k: pd.DataFrame(risk.reliability_table(correct[m], np.clip(probabilities[k][m], 0, 1), 15))
                      for k in ("competency", "msp", "confidnet")}
    return FailureReport(metrics, pd.concat(curves, ignore_index=True), reliab)
