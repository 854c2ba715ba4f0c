"""The analyzer of predict_obstacles: its threshold (chosen on the ``calibrate`` frames), the competency
model it decides with (saved as the online service loads it), every frame's assessment, the SHAP
conditions, the triage experiment and the analyzer's metrics."""
from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from stages import artifacts
from stages.encode.interpreter import TopicExpression, topic_names
from stages.predict import evaluation as ev
from stages.predict.explain import gini_comparison
from stages.predict.obstacles.assess import (CONTINUE, Assessment, CompetencyModel, FrameEvidence, Thresholds,
                                             assess_batch, familiar_verdict)
from stages.predict.obstacles.failure import Baselines
from stages.predict.obstacles.inputs import (ASSESSMENTS, MODELS, SHAP_VALUES, TOPIC_LABELS, Frames,
                                             assessments_schema, shap_schema)
from stages.predict.obstacles.performance_predictor import PerformanceFit
from stages.predict.obstacles.strategy import StrategyFit
from stages.params import AnalyzerParams, ExplainParams, PredictObstacleParams, TriageParams, to_dict

log = logging.getLogger(__name__)
MODEL_SUFFIX = {"hgb": ".joblib", "mlp": ".pt"}


def familiar_frames(frames: Frames, min_similar: int) -> np.ndarray:
    """Each frame's familiarity verdict, as the online assessment gives it (:func:`familiar_verdict`)."""
    return familiar_verdict(frames.column("similar_count"), frames.column("familiar", bool), min_similar)


def choose_thresholds(expected: np.ndarray, correct: np.ndarray, familiar: np.ndarray, calib: np.ndarray,
                      an: AnalyzerParams) -> tuple[Thresholds, dict]:
    """The analyzer's rule; unless params fix it, the expected-accuracy threshold is chosen by
    Learn-then-Test on the ``calib`` frames' honest expected accuracy (out-of-fold where the predictor saw
    them). Also the test's record (empty when fixed)."""
    ingested = {"ingested_min_similar": an.ingested_min_similar, "ingested_confidence": an.ingested_confidence}
    if an.min_expected_accuracy:
        return Thresholds(an.min_similar, float(an.min_expected_accuracy), **ingested), {}
    min_expected, ltt = ev.choose_min_expected(expected[calib], correct[calib], familiar[calib],
                                               an.target_passed_accuracy, an.confidence_level,
                                               an.candidate_thresholds)
    return Thresholds(an.min_similar, float(min_expected), **ingested), ltt


def feature_labels(n_topics: int) -> dict[str, str]:
    """Each predictor input's name for a user: a topic by the labels it lifts (encode_obstacles)."""
    lift_path = artifacts.artifact_path(TOPIC_LABELS)
    lift = pq.read_table(lift_path).to_pandas()
    interp = (artifacts.read_params(lift_path) or {}).get("interpreter", {})
    tnames = topic_names(lift, n_topics, interp.get("top_labels", 3), interp.get("min_lift", 1.5))
    label = {f"topic_{k:02d}": (f"topic {k} ({n})" if n else f"topic {k}") for k, n in enumerate(tnames)}
    label.update({"p_blocked": "the classifier's p(blocked)", "familiarity": "the familiarity score",
                  "knn": "the classifier's features near its training frames (deep KNN)"})
    return label


def build_model(frames: Frames, s: StrategyFit, perf: PerformanceFit, x_perf: np.ndarray, fit: np.ndarray,
                thresholds: Thresholds, prior_accuracy: float, encoder_version: str | None,
                ex: ExplainParams, rng: np.random.Generator) -> tuple[CompetencyModel, np.ndarray]:
    """The competency model: the predictors, the topics' train-world levels and the MLP explainer's
    background, both from ``fit`` frames only. Returns it with that background."""
    stats = TopicExpression.fit(frames.topics[fit], ex.n_sigma)
    names_by_id = dict(zip(frames.table["strategy"].astype(int), frames.table["strategy_label"]))
    background = x_perf[np.sort(rng.choice(np.flatnonzero(fit), min(ex.mlp_background, int(fit.sum())),
                                           replace=False))]
    model = CompetencyModel(s.predictor, perf.predictors["competency"], perf.features, s.features, stats,
                            feature_labels(frames.topics.shape[1]), names_by_id, thresholds, encoder_version,
                            prior_accuracy, ex.top_conditions)
    model.attach_explainers(background)
    return model, background


def save_models(model: CompetencyModel, s: StrategyFit, perf: PerformanceFit, background: np.ndarray) -> None:
    """data/predict/obstacle_models/: both predictors, the similarity variant, the explainer's background
    and the manifest the online service loads (files of other kinds from an earlier run removed)."""
    MODELS.mkdir(parents=True, exist_ok=True)
    s_file, p_file = f"strategy{MODEL_SUFFIX[s.kind]}", f"performance{MODEL_SUFFIX[perf.kind]}"
    sim_file = f"performance_similarity{MODEL_SUFFIX[perf.kind]}"
    keep = {s_file, p_file, f"{s_file}.json", f"{p_file}.json", "competency.json", "background.npy",
            sim_file, f"{sim_file}.json"}
    for stale in MODELS.iterdir():
        if stale.name not in keep:
            stale.unlink()
    s.predictor.save(MODELS / s_file)
    perf.predictors["competency"].save(MODELS / p_file)
    perf.predictors["competency_similarity"].save(MODELS / sim_file)
    with artifacts.atomic_path(MODELS / "background.npy", suffix=".npy") as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, background, allow_pickle=False)
    model.save_manifest(MODELS / "competency.json", s_file, p_file, {"background_file": "background.npy"})


def assess_frames(frames: Frames, model: CompetencyModel, encoder_version: str | None) -> list[Assessment]:
    """Every frame through the same batch assessment the online service runs."""
    t = frames.table
    evidence = FrameEvidence(frames.topics, t["p_blocked"].to_numpy(np.float64), t["similar_count"].to_numpy(),
                             t["historical_accuracy"].to_numpy(np.float64), encoder_version,
                             t["familiar"].to_numpy(bool), t["familiarity"].to_numpy(np.float64),
                             knn=t["knn"].to_numpy(np.float64))
    return assess_batch(evidence, model)


def write_assessments(frames: Frames, assessed: list[Assessment], s: StrategyFit, expected: np.ndarray,
                      expected_similarity: np.ndarray, base: Baselines, familiar: np.ndarray,
                      params: PredictObstacleParams) -> None:
    """data/predict/obstacle_assessments.parquet (every frame's predictions, scores and decision) and
    data/predict/obstacle_shap.parquet."""
    t = frames.table
    shap_p = np.asarray([a.performance_shap for a in assessed])
    shap_s = np.asarray([a.strategy_shap for a in assessed])
    table = pd.DataFrame({
        "frame_id": t["frame_id"], "role": frames.role, "property": t["property"],
        "correct": t["correct"].to_numpy(bool), "strategy": t["strategy"].to_numpy(np.int64).astype(np.int32),
        "predicted_strategy": s.predicted.astype(np.int32), "strategy_probability": s.proba.max(axis=1),
        "expected_accuracy": expected, "expected_accuracy_similarity": expected_similarity, "msp": base.msp,
        "trust_score": base.trust, "confidnet": base.confidnet, "knn": t["knn"],
        "similar_count": t["similar_count"].astype(np.int64), "familiar": familiar,
        "decision": np.asarray([a.decision for a in assessed]), "reasons": [list(a.reasons) for a in assessed],
        "statements": [list(a.statements) for a in assessed]})
    artifacts.write(pa.Table.from_pandas(table, preserve_index=False), ASSESSMENTS, assessments_schema(),
                    {"predict": to_dict(params)})
    artifacts.write({"frame_id": t["frame_id"].to_numpy(), "performance": list(shap_p.astype(np.float32)),
                     "strategy": list(shap_s.astype(np.float32))}, SHAP_VALUES,
                    shap_schema(shap_p.shape[1], shap_s.shape[1]), {"predict": to_dict(params)})


def ev_gini(X, y, shap_values, names, fit, report, ex, seed) -> dict:
    """Gini importances of a forest fitted on the fit frames vs mean |SHAP| on the reporting frames."""
    rng = np.random.default_rng(seed)
    rows = np.flatnonzero(fit)
    rows = np.sort(rng.choice(rows, min(rows.size, 5000), replace=False))
    return gini_comparison(X[rows], y[rows], shap_values[report], names, ex.forest_trees, ex.forest_depth, seed)


def top_named(shap_values: np.ndarray, names: list[str], label: dict[str, str], top: int = 5) -> list[str]:
    order = np.argsort(-np.abs(shap_values).mean(axis=0))[:top]
    return [label.get(names[i], names[i]) for i in order]


def conditions_metrics(frames: Frames, assessed: list[Assessment], model: CompetencyModel, s: StrategyFit,
                       x_perf: np.ndarray, fit: np.ndarray, report: np.ndarray, ex: ExplainParams,
                       seed: int) -> dict:
    """The conditions (Chapter 4 §6): how often topics are high, and SHAP's drivers against a forest's
    Gini importances (the forest fitted on ``fit`` frames, SHAP averaged over the ``report`` frames)."""
    shap_p = np.asarray([a.performance_shap for a in assessed])
    shap_s = np.asarray([a.strategy_shap for a in assessed])
    correct, strategy = frames.column("correct", bool), frames.column("strategy", np.int64)
    perf_names, label = model.performance.feature_names, model.topic_names
    gini_perf = ev_gini(x_perf, correct, shap_p, perf_names, fit, report, ex, seed)
    gini_strat = ev_gini(s.x, strategy, shap_s, s.predictor.feature_names, fit, report, ex, seed)
    expr = model.topic_stats.levels(frames.topics)
    return {"n_sigma": ex.n_sigma,
            "high_share_test": ev.r4((expr[frames.role == "test"] > 0).mean()),
            "high_share_holdout": ev.r4((expr[frames.role == "holdout"] > 0).mean()),
            "gini_performance": gini_perf, "gini_strategy": gini_strat,
            "top_performance_conditions": top_named(shap_p[report], perf_names, label),
            "top_strategy_conditions": top_named(shap_s[report], s.predictor.feature_names, label)}


def triage_experiment(role: np.ndarray, correct: np.ndarray, familiar: np.ndarray, assessed: list[Assessment],
                      msp: np.ndarray, tr: TriageParams, rng: np.random.Generator) -> dict:
    """The text's 1,000-image scenario: a seeded mix of holdout, test-world and fault frames, triaged by
    the analyzer and by a softmax threshold on the same frames."""
    low = np.asarray(["low expected performance" in a.reasons for a in assessed])
    pick = []
    for name, n in (("holdout", tr.train_world), ("test", tr.test_world), ("fault", tr.fault)):
        pool = np.flatnonzero(role == name)
        pick.append(np.sort(rng.choice(pool, min(n, pool.size), replace=False)) if n and pool.size else pool[:0])
    sel = np.concatenate(pick)
    triage = ev.triage(correct[sel], ~familiar[sel], low[sel], msp[sel], role[sel] == "holdout")
    triage["composition"] = {"train_world": int(len(pick[0])), "test_world": int(len(pick[1])),
                             "fault": int(len(pick[2]))}
    return triage


def analyzer_metrics(thresholds: Thresholds, ltt: dict, an: AnalyzerParams, decision: np.ndarray,
                     correct: np.ndarray, role: np.ndarray) -> dict:
    """What the analyzer passes and overrides on each report set."""
    passed = decision == CONTINUE
    return {"min_similar": thresholds.min_similar,
            "min_expected_accuracy": ev.r4(thresholds.min_expected_accuracy),
            "chosen_on_calibrate": not an.min_expected_accuracy,
            "learn_then_test": {**ltt, "target_passed_accuracy": an.target_passed_accuracy,
                                "confidence_level": an.confidence_level},
            # no None values: `dvc exp show` drops them, so a metrics file would not
            # read back as it was written (a role with nothing passed has no accuracy)
            "passed": {r: {"share": ev.r4(passed[role == r].mean()),
                           **({"accuracy": ev.r4(correct[passed & (role == r)].mean())}
                              if (passed & (role == r)).any() else {})}
                       for r in ("holdout", "test", "fault") if (role == r).any()},
            "override_share": {r: ev.r4((decision[role == r] != CONTINUE).mean())
                               for r in ("holdout", "test", "fault")}}
