"""Stage predict_obstacles: the competency predictors, their conditions, the analyzer and the triage.

From a frame's topics predict how (strategy) and how well (performance) the classifier will do, say
why (SHAP conditions) and decide whether a human should take over (Chapter 4 §5–7).

Frames and their roles — nothing is chosen or calibrated on a frame that reports:
- fit (the classifier's own training paths): fits every predictor and baseline;
- calibrate (half the held-out train-world paths, drawn once by record_obstacles) chooses the model
  kinds and the analyzer's threshold; with the validation-shift world (``shift``, choose-only) it
  chooses the performance predictor's features and fits its calibration map; ``holdout`` only reports;
- test world and the report fault episodes (``fault``): only report.

Reads data/encode/{obstacle_topics, obstacle_familiarity, obstacle_topic_labels}.parquet,
data/record/obstacle_activations.parquet, data/cluster/obstacle_strategies.parquet,
data/cluster/obstacle_clusterer.joblib, data/cluster/obstacle_memory_bank.parquet and params.yaml
predict.obstacles. Writes data/predict/obstacle_assessments.parquet (per frame: predictions,
scores, decision, statements), data/predict/obstacle_shap.parquet, data/predict/obstacle_models/
(the fitted predictors and the competency-model manifest the online service loads),
metrics/predict_obstacles.json and plots/predict_obstacles/.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import joblib
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from sklearn.decomposition import PCA
from threadpoolctl import threadpool_limits

from stages import artifacts
from stages.cluster.obstacles import STRATEGIES, STRATEGIES_SCHEMA
from stages.cluster.obstacles import CLUSTERER as CLUSTERER_PATH
from stages.cluster.strategies import _as_series
from stages.encode import bank as bank_mod
from stages.encode.bank import FAMILIARITY_SCHEMA
from stages.encode.interpreter import TopicExpression, topic_names
from stages.predict import evaluation as ev
from stages.predict import features as feat
from stages.predict import figures, risk
from stages.predict.explain import gini_comparison
from stages.predict.assess import CompetencyModel, FrameEvidence, Thresholds, assess_batch
from stages.predict.confidnet import ConfidNet, true_class_probability
from stages.predict.models import Calibration, Predictor, make_model
from stages.predict.performance import SOURCES, SourceFit, fit_source
from stages.predict.trust import TrustScore
from stages.params import PredictObstacleParams, load_params, to_dict
from stages.record.recording import read_obstacle_recording

log = logging.getLogger(__name__)
OUT = artifacts.DATA_DIR / "predict"
MODELS = OUT / "obstacle_models"
PLOTS = artifacts.PLOTS_DIR / "predict_obstacles"
TOPICS = "encode/obstacle_topics"
FAMILIARITY = "encode/obstacle_familiarity"
TOPIC_LABELS = "encode/obstacle_topic_labels"
BANK = "cluster/obstacle_memory_bank"
ASSESSMENTS = "predict/obstacle_assessments"
SHAP_VALUES = "predict/obstacle_shap"
KINDS = ("hgb", "mlp")
PERFORMANCE_SETS = ("topics_p_blocked", "topics_p_blocked_familiarity")
EVAL_SETS = ("holdout", "test", "fault")


def assessments_schema() -> artifacts.Schema:
    return artifacts.Schema("obstacle_assessments", 1, pa.schema([
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("role", pa.string(), nullable=False),        # roles(): fit / calibrate / holdout / test / fault / ...
        pa.field("property", pa.string(), nullable=False),
        pa.field("correct", pa.bool_(), nullable=False),
        pa.field("strategy", pa.int32(), nullable=False),     # the clusterer's (the truth to predict)
        pa.field("predicted_strategy", pa.int32(), nullable=False),
        pa.field("strategy_probability", pa.float32(), nullable=False),
        pa.field("expected_accuracy", pa.float32(), nullable=False),
        pa.field("expected_accuracy_similarity", pa.float32(), nullable=False),
        pa.field("msp", pa.float32(), nullable=False),
        pa.field("trust_score", pa.float32(), nullable=False),
        pa.field("confidnet", pa.float32(), nullable=False),
        pa.field("knn", pa.float32(), nullable=False),
        pa.field("similar_count", pa.int64(), nullable=False),
        pa.field("familiar", pa.bool_(), nullable=False),
        pa.field("decision", pa.string(), nullable=False),
        pa.field("reasons", pa.list_(pa.string()), nullable=False),
        pa.field("statements", pa.list_(pa.string()), nullable=False),
    ]))


def shap_schema(n_perf: int, n_strategy: int) -> artifacts.Schema:
    return artifacts.Schema("obstacle_shap", 1, pa.schema([
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("performance", pa.list_(pa.float32(), n_perf), nullable=False),
        pa.field("strategy", pa.list_(pa.float32(), n_strategy), nullable=False),  # of the predicted strategy
    ]))


def roles(frame_role: np.ndarray, fault: np.ndarray) -> np.ndarray:
    """This stage's role of each frame, from the recording's (stages.record.roles): the broken frames
    of both report sets of fault episodes are its ``fault``; their healthy frames before the knock are
    ``before_fault`` (reported nowhere here), and the choose-only fault and shift frames it does not use."""
    role = np.asarray(frame_role, dtype=object).copy()
    episode = np.isin(role, ("fault_holdout", "fault_test"))
    role[episode & np.asarray(fault, bool)] = "fault"
    role[episode & ~np.asarray(fault, bool)] = "before_fault"
    for need in ("fit", "calibrate", "holdout"):
        if not (role == need).any():
            raise ValueError(f"predict_obstacles: no {need!r} frames in the recording's roles "
                             "(rerun record_obstacles with more held-out paths)")
    return role


def load_inputs() -> pd.DataFrame:
    """One row per frame: recording, topics, familiarity and strategy, joined and checked by frame id."""
    meta, acts = read_obstacle_recording()
    tp = artifacts.artifact_path(TOPICS)
    sch = pq.read_schema(tp)
    topics = artifacts.read(TOPICS, bank_mod.topics_schema(sch.field("topics").type.list_size,
                                                            sch.field("layout").type.list_size),
                            columns=["frame_id", "topics"])
    fam = artifacts.read(FAMILIARITY, FAMILIARITY_SCHEMA).to_pandas()
    strat = artifacts.read(STRATEGIES, STRATEGIES_SCHEMA, columns=["frame_id", "strategy", "strategy_label",
                                                                   "x", "y"]).to_pandas()
    ids = meta["frame_id"].to_numpy()
    for name, other in ((TOPICS, topics.column("frame_id").to_numpy()), (FAMILIARITY, fam["frame_id"].to_numpy()),
                        (STRATEGIES, strat["frame_id"].to_numpy())):
        if not np.array_equal(ids, other):
            raise artifacts.ArtifactError(f"{artifacts.artifact_path(name)}: frame ids do not match the recording "
                                          "(rerun the stages upstream: dvc repro)")
    frame = pd.concat([meta.reset_index(drop=True), fam.drop(columns="frame_id"),
                       strat.drop(columns="frame_id")], axis=1)
    frame.attrs["topics"] = bank_mod.topic_matrix(topics).astype(np.float64)
    frame.attrs["acts"] = acts
    return frame


def fit_kinds(kind: str, X: np.ndarray, y: np.ndarray, tree, mlp, seed: int) -> dict[str, object]:
    """The candidate models fitted on the fit frames: both kinds for "auto", else the one asked."""
    return {k: make_model(k, tree, mlp, seed).fit(X, y) for k in (KINDS if kind == "auto" else (kind,))}


def performance_predictor(kind: str, fitted: SourceFit, feature_set: str, n_topics: int, correct: np.ndarray,
                          calib: np.ndarray, method: str, encoder_version: str) -> Predictor:
    """A fitted performance model as a Predictor, its calibration map fitted on the honest (out-of-fold
    where the model saw them) scores of the ``calib`` rows."""
    pred = Predictor(kind, fitted.model, feat.feature_names(feature_set, n_topics), [False, True],
                     info={"encoder_version": encoder_version, "feature_set": feature_set, "source": fitted.source})
    pred.calibration = Calibration.fit(method, fitted.honest[calib], correct[calib])
    return pred


def strategy_sensitivity(clusterer, frame: pd.DataFrame, X: np.ndarray, role: np.ndarray,
                         params: PredictObstacleParams) -> list[dict]:
    """Strategy-predictor accuracy (the tree model on the chosen features ``X``, holdout) when k-means
    on the same 2-D embedding uses another k; the majority share is its chance level."""
    emb = frame[["x", "y"]].to_numpy(np.float64)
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
        fit, hold = role == "fit", role == "holdout"
        m = make_model("hgb", p.tree, p.mlp, params.seed).fit(X[fit], labels[fit])
        pred = m.predict(X[hold])
        rows.append({"k": int(k), "holdout_accuracy": ev.r4((pred == labels[hold]).mean()),
                     "majority_share": ev.r4(np.bincount(labels[hold]).max() / hold.sum())})
    return rows


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(PredictObstacleParams, "predict.obstacles")
    torch.set_num_threads(params.threads)
    # torch and scikit-learn each ship an OpenMP runtime; capping both keeps a tree fit after a torch
    # fit from slowing down tenfold (measured) on a 2-core machine.
    threadpool_limits(params.threads)
    start = time.perf_counter()
    timings: dict[str, float] = {}
    frame = load_inputs()
    topics, acts = frame.attrs["topics"], frame.attrs["acts"]
    n_topics = topics.shape[1]
    role = roles(frame["role"].to_numpy(), frame["fault"].to_numpy(bool))
    correct = frame["correct"].to_numpy(bool)
    p_blocked = frame["p_blocked"].to_numpy(np.float64)
    strategy = frame["strategy"].to_numpy(np.int64)
    fit, cal = role == "fit", role == "calibrate"
    bank_path = artifacts.artifact_path(BANK)
    encoder_version = (artifacts.read_params(bank_path) or {}).get("encoder_version")
    bank_strat = pq.read_table(bank_path, columns=["strategy"]).column("strategy").to_numpy()
    if np.isnan(bank_strat.astype(float)).any():
        raise artifacts.ArtifactError(f"{bank_path}: memory bank has experiences without a strategy "
                                      "(rerun cluster_obstacles)")
    names_by_id = dict(zip(frame["strategy"].astype(int), frame["strategy_label"]))
    prior_accuracy = float(correct[fit].mean())

    # ---- strategy predictor: topics (+ p(blocked)) → strategy ----------------------------------
    sp = params.strategy
    t = time.perf_counter()
    sets = ("topics", "topics_p_blocked") if sp.features == "auto" else (sp.features,)
    x_sets = {f: feat.build(f, topics, p_blocked) for f in sets}
    cands = {(f, k): m for f in sets for k, m in fit_kinds(sp.model, x_sets[f][fit], strategy[fit], sp.tree,
                                                           sp.mlp, params.seed).items()}
    cal_acc = {c: float((m.predict(x_sets[c[0]][cal]) == strategy[cal]).mean()) for c, m in cands.items()}
    s_feat, s_kind = max(cal_acc, key=lambda c: (cal_acc[c], c[1] == "hgb", c[0] == "topics"))
    classes = sorted(int(c) for c in np.unique(strategy[fit]))
    x_strat = x_sets[s_feat]
    s_pred = Predictor(s_kind, cands[(s_feat, s_kind)], feat.feature_names(s_feat, n_topics), classes,
                       info={"encoder_version": encoder_version})
    timings["strategy_fit_s"] = time.perf_counter() - t
    log.info("strategy predictor: calibrate accuracy %s → %s on %s (%.1f s)", cal_acc, s_kind, s_feat,
             timings["strategy_fit_s"])
    s_proba = s_pred.proba(x_strat)
    s_hat = np.asarray(classes)[np.argmax(s_proba, axis=1)]
    merge_map = ev.merge_confusable(ev.confusion(strategy[cal], s_hat[cal], classes), sp.merge_groups)
    hold = role == "holdout"
    # The confound: how much of the strategy the classifier's own output already gives.
    p_only = make_model("hgb", sp.tree, sp.mlp, params.seed).fit(p_blocked[fit, None], strategy[fit])
    strat_metrics = {"model": s_kind, "features": s_feat, "k": len(classes), "merge_groups": sp.merge_groups,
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
        strat_metrics[name] = ev.strategy_report(strategy[m], s_hat[m], s_proba[m], classes, merge_map)
    t = time.perf_counter()
    clusterer = joblib.load(CLUSTERER_PATH)
    strat_metrics["sensitivity_k"] = strategy_sensitivity(clusterer, frame, x_strat, role, params)
    timings["strategy_sensitivity_s"] = time.perf_counter() - t
    log.info("sensitivity to k: %s", strat_metrics["sensitivity_k"])

    # ---- performance predictor: topics + p(blocked) (+ familiarity) → correct? ------------------
    pp = params.performance
    fam_score = frame["familiarity"].to_numpy(np.float64)
    choose, calib = np.isin(role, pp.choose_roles), np.isin(role, pp.calibration_roles)
    pool = np.isin(role, pp.unseen_roles)
    groups = (frame["world"].astype(str) + "/" + frame["path"].astype(str)).to_numpy()
    x_sets = {f: feat.build(f, topics, p_blocked, frame["similar_count"].to_numpy(),
                            frame["historical_accuracy"].to_numpy(np.float64), prior_accuracy, familiarity=fam_score)
              for f in ("topics", *PERFORMANCE_SETS, "topics_p_blocked_similarity")}
    t = time.perf_counter()

    def source_fit(source: str, feature_set: str, kind: str) -> SourceFit:
        return fit_source(source, make_model(kind, pp.tree, pp.mlp, params.seed), x_sets[feature_set], correct,
                          fit, pool, groups, pp.folds)

    fits = {}
    for src in (SOURCES if pp.source == "auto" else (pp.source,)):
        for f in (PERFORMANCE_SETS if pp.features == "auto" else (pp.features,)):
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
    x_perf = x_sets[p_feat]

    def predictor(fitted: SourceFit, feature_set: str) -> Predictor:
        return performance_predictor(p_kind, fitted, feature_set, n_topics, correct, calib, pp.calibration,
                                     encoder_version)

    row_fits = {"competency": fits[(p_src, p_feat, p_kind)],
                # the text's predictor: topics + p(blocked), fitted on the classifier's training frames
                "competency_text": fits.get(("fit", "topics_p_blocked", p_kind))
                or source_fit("fit", "topics_p_blocked", p_kind),
                "competency_similarity": source_fit(p_src, "topics_p_blocked_similarity", p_kind),
                "competency_topics_only": source_fit(p_src, "topics", p_kind)}
    row_sets = {"competency": p_feat, "competency_text": "topics_p_blocked",
                "competency_similarity": "topics_p_blocked_similarity", "competency_topics_only": "topics"}
    rows = {k: predictor(f, row_sets[k]) for k, f in row_fits.items()}
    perf, perf_sim = rows["competency"], rows["competency_similarity"]
    timings["performance_fit_s"] = time.perf_counter() - t
    log.info("performance predictor: choose-role AUROC %s → %s on %s from %s frames (%.1f s)", choose_auroc, p_kind,
             p_feat, p_src, timings["performance_fit_s"])

    # ---- the practitioner's baselines on the same frames ----------------------------------------
    t = time.perf_counter()
    b = params.baselines
    msp = np.maximum(p_blocked, 1 - p_blocked)
    blocked = frame["blocked"].to_numpy(bool)
    predicted = frame["predicted_blocked"].to_numpy(bool)
    n_pca = min(b.trust_pca, int(fit.sum()), acts.shape[1])
    reducer = PCA(n_components=n_pca, random_state=params.seed).fit(acts[fit]) if b.trust_pca else None
    z = reducer.transform(acts) if reducer is not None else acts
    trust = TrustScore(k=b.trust_k, alpha=b.trust_alpha).fit(z[fit], blocked[fit]).score(z, predicted)
    timings["trust_score_s"] = time.perf_counter() - t
    t = time.perf_counter()
    cn = ConfidNet(hidden=tuple(b.confidnet_hidden), epochs=b.confidnet_epochs, seed=params.seed)
    cn.fit(acts[fit], true_class_probability(p_blocked[fit], blocked[fit]))
    confid = cn.predict(acts)
    timings["confidnet_s"] = time.perf_counter() - t
    log.info("baselines: trust score %.1f s, confidnet %.1f s", timings["trust_score_s"], timings["confidnet_s"])
    expected = perf.calibrated(x_perf)
    expected_sim = perf_sim.calibrated(x_sets["topics_p_blocked_similarity"])
    # ranking on each model's raw score, calibration (ECE) on its calibrated probability; both honest
    # (out-of-fold where a model was fitted on the frame), as are the analyzer's calibrate frames below
    scores = {k: f.honest for k, f in row_fits.items()}
    probabilities = {k: rows[k].calibration(f.honest) for k, f in row_fits.items()}
    scores.update({"msp": msp, "trust_score": trust, "confidnet": confid,
                   "familiarity": fam_score, "knn_familiarity": frame["knn"].to_numpy(np.float64)})
    probabilities.update({"msp": msp, "confidnet": confid})
    calibrate_only = Calibration.fit(pp.calibration, scores["competency"][cal], correct[cal])
    perf_metrics = {"model": p_kind, "features": p_feat, "source": p_src, "calibration": pp.calibration,
                    "fitted_frames": row_fits["competency"].rows, "choose_roles": list(pp.choose_roles),
                    "calibration_roles": list(pp.calibration_roles), "unseen_roles": list(pp.unseen_roles),
                    "choose_auroc": {".".join(c): ev.r4(v) for c, v in choose_auroc.items()}}
    curves, reliab = [], {}
    for name in EVAL_SETS[:2] + ("holdout_and_test",):
        m = np.isin(role, ("holdout", "test")) if name == "holdout_and_test" else role == name
        perf_metrics[name] = ev.failure_scores(correct[m], {k: v[m] for k, v in scores.items()},
                                               {k: v[m] for k, v in probabilities.items()})
        perf_metrics[name]["competency"]["ece_calibrate_only_map"] = ev.r4(risk.expected_calibration_error(
            correct[m], np.clip(calibrate_only(scores["competency"][m]), 0, 1), 15))
        for other in ("msp", "competency_text", "confidnet"):
            for metric in ev.RANKING_METRICS:
                key = f"competency_minus_{other}" + ("" if metric == "auroc" else f"_{metric}")
                perf_metrics[name][key] = ev.paired_difference(correct[m], scores["competency"][m], scores[other][m],
                                                               groups[m], metric, pp.bootstrap, seed=params.seed)
        if name == "test":
            for k, v in scores.items():
                rc = risk.risk_coverage(correct[m], v[m])
                rc = pd.DataFrame({"coverage": rc["coverage"], "risk": rc["risk"]})
                step = max(1, len(rc) // 200)
                curves.append(rc.iloc[::step].assign(score=k))
            reliab = {k: pd.DataFrame(risk.reliability_table(correct[m], np.clip(probabilities[k][m], 0, 1), 15))
                      for k in ("competency", "msp", "confidnet")}

    # ---- the analyzer's threshold, on the calibration frames ------------------------------------
    an = params.analyzer
    # familiar: similar stored experiences (Eq. 21) and the familiarity score's verdict (encode_obstacles)
    familiar = (frame["similar_count"].to_numpy() >= an.min_similar) & frame["familiar"].to_numpy(bool)
    ltt: dict = {}
    if an.min_expected_accuracy:
        min_expected = an.min_expected_accuracy
    else:
        # the honest expected accuracy of the calibrate frames (out-of-fold if the predictor saw them)
        min_expected, ltt = ev.choose_min_expected(probabilities["competency"][cal], correct[cal], familiar[cal],
                                                   an.target_passed_accuracy, an.confidence_level,
                                                   an.candidate_thresholds)
    thresholds = Thresholds(an.min_similar, float(min_expected))

    # ---- the competency model, saved as the service loads it; every frame assessed -------------
    lift_path = artifacts.artifact_path(TOPIC_LABELS)
    lift = pq.read_table(lift_path).to_pandas()
    interp = (artifacts.read_params(lift_path) or {}).get("interpreter", {})
    tnames = topic_names(lift, n_topics, interp.get("top_labels", 3), interp.get("min_lift", 1.5))
    feature_label = {f"topic_{k:02d}": (f"topic {k} ({n})" if n else f"topic {k}") for k, n in enumerate(tnames)}
    feature_label.update({"p_blocked": "the classifier's p(blocked)",
                          "familiarity": "the familiarity score"})
    ex = params.explain
    stats = TopicExpression.fit(topics[fit], ex.n_sigma)
    rng = np.random.default_rng(params.seed)
    background = x_perf[np.sort(rng.choice(np.flatnonzero(fit), min(ex.mlp_background, int(fit.sum())), replace=False))]
    model = CompetencyModel(s_pred, perf, p_feat, s_feat, stats, feature_label, names_by_id, thresholds,
                            encoder_version, prior_accuracy, ex.top_conditions)
    model.attach_explainers(background)
    MODELS.mkdir(parents=True, exist_ok=True)
    suffix = {"hgb": ".joblib", "mlp": ".pt"}
    s_file, p_file = f"strategy{suffix[s_kind]}", f"performance{suffix[p_kind]}"
    for stale in MODELS.iterdir():
        if stale.name not in {s_file, p_file, f"{s_file}.json", f"{p_file}.json", "competency.json",
                              "background.npy", f"performance_similarity{suffix[p_kind]}",
                              f"performance_similarity{suffix[p_kind]}.json"}:
            stale.unlink()
    s_pred.save(MODELS / s_file)
    perf.save(MODELS / p_file)
    perf_sim.save(MODELS / f"performance_similarity{suffix[p_kind]}")
    with artifacts.atomic_path(MODELS / "background.npy", suffix=".npy") as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, background, allow_pickle=False)
    model.save_manifest(MODELS / "competency.json", s_file, p_file, {"background_file": "background.npy"})

    t = time.perf_counter()
    evidence = FrameEvidence(topics, p_blocked, frame["similar_count"].to_numpy(),
                             frame["historical_accuracy"].to_numpy(np.float64), encoder_version,
                             frame["familiar"].to_numpy(bool), fam_score)
    assessed = assess_batch(evidence, model)
    timings["assess_all_s"] = time.perf_counter() - t
    timings["assess_ms_per_frame"] = 1000 * timings["assess_all_s"] / len(assessed)
    log.info("assessed %d frames: %.2f ms each", len(assessed), timings["assess_ms_per_frame"])
    shap_p = np.asarray([a.performance_shap for a in assessed])
    shap_s = np.asarray([a.strategy_shap for a in assessed])
    decision = np.asarray([a.decision for a in assessed])
    low = np.asarray(["low expected performance" in a.reasons for a in assessed])
    table = pd.DataFrame({
        "frame_id": frame["frame_id"], "role": role, "property": frame["property"], "correct": correct,
        "strategy": strategy.astype(np.int32), "predicted_strategy": s_hat.astype(np.int32),
        "strategy_probability": s_proba.max(axis=1), "expected_accuracy": expected,
        "expected_accuracy_similarity": expected_sim, "msp": msp, "trust_score": trust, "confidnet": confid,
        "knn": frame["knn"], "similar_count": frame["similar_count"].astype(np.int64), "familiar": familiar,
        "decision": decision, "reasons": [list(a.reasons) for a in assessed],
        "statements": [list(a.statements) for a in assessed]})
    artifacts.write(pa.Table.from_pandas(table, preserve_index=False), ASSESSMENTS, assessments_schema(),
                    {"predict": to_dict(params)})
    artifacts.write({"frame_id": frame["frame_id"].to_numpy(), "performance": list(shap_p.astype(np.float32)),
                     "strategy": list(shap_s.astype(np.float32))}, SHAP_VALUES,
                    shap_schema(shap_p.shape[1], shap_s.shape[1]), {"predict": to_dict(params)})

    # ---- conditions: Gini comparison, beeswarms ------------------------------------------------
    t = time.perf_counter()
    report = np.isin(role, ("holdout", "test"))
    gini_perf = ev_gini(x_perf, correct, shap_p, perf.feature_names, fit, report, ex, params.seed)
    gini_strat = ev_gini(x_strat, strategy, shap_s, s_pred.feature_names, fit, report, ex, params.seed)
    timings["gini_s"] = time.perf_counter() - t
    expr = stats.levels(topics)
    cond_metrics = {"n_sigma": ex.n_sigma,
                    "high_share_test": ev.r4((expr[role == "test"] > 0).mean()),
                    "high_share_holdout": ev.r4((expr[role == "holdout"] > 0).mean()),
                    "gini_performance": gini_perf, "gini_strategy": gini_strat,
                    "top_performance_conditions": top_named(shap_p[report], perf.feature_names, feature_label),
                    "top_strategy_conditions": top_named(shap_s[report], s_pred.feature_names, feature_label)}

    # ---- triage: the text's 1,000-image scenario -------------------------------------------------
    tr = params.triage
    pick = []
    for name, n in (("holdout", tr.train_world), ("test", tr.test_world), ("fault", tr.fault)):
        pool = np.flatnonzero(role == name)
        pick.append(np.sort(rng.choice(pool, min(n, pool.size), replace=False)) if n and pool.size else pool[:0])
    sel = np.concatenate(pick)
    triage = ev.triage(correct[sel], ~familiar[sel], low[sel], msp[sel], role[sel] == "holdout")
    triage["composition"] = {"train_world": int(len(pick[0])), "test_world": int(len(pick[1])),
                             "fault": int(len(pick[2]))}

    passed = decision == "continue normal operation"
    metrics = {"roles": {r: int((role == r).sum()) for r in ("fit", "calibrate", "shift", "holdout", "test", "fault")},
               "strategy": strat_metrics, "performance": perf_metrics, "conditions": cond_metrics,
               "analyzer": {"min_similar": thresholds.min_similar,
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
                            "override_share": {r: ev.r4((decision[role == r] != "continue normal operation").mean())
                                               for r in ("holdout", "test", "fault")}},
               "triage": triage}
    artifacts.write_metrics("predict_obstacles", metrics)

    # ---- figures and series ----------------------------------------------------------------------
    test = role == "test"
    hold = role == "holdout"
    for name, m in (("holdout", hold), ("test", test)):
        artifacts.save_figure(figures.confusion(ev.confusion(strategy[m], s_hat[m], classes), classes, names_by_id,
                                                f"strategy predictor ({s_kind}), {name} frames"),
                              PLOTS / f"fig53_confusion_{name}.png")
    artifacts.save_figure(figures.roc_by_class(strategy[hold], s_proba[hold], classes, names_by_id,
                                               "strategy predictor ROC by class, holdout"), PLOTS / "fig50_roc_holdout.png")
    rc = pd.concat(curves, ignore_index=True)
    artifacts.write_csv(rc, PLOTS / "risk_coverage_test.csv")
    artifacts.save_figure(figures.risk_coverage(rc, "risk–coverage, test world"), PLOTS / "risk_coverage_test.png")
    rel = pd.concat([t_.assign(score=k) for k, t_ in reliab.items()], ignore_index=True)
    artifacts.write_csv(rel, PLOTS / "reliability_test.csv")
    artifacts.save_figure(figures.reliability(reliab, "reliability, test world"), PLOTS / "reliability_test.png")
    rows = np.flatnonzero(report)
    rows = np.sort(rng.choice(rows, min(ex.beeswarm_rows, rows.size), replace=False))
    labels_p = [feature_label.get(f, f)[:40] for f in perf.feature_names]
    artifacts.save_figure(figures.beeswarm(shap_p[rows], x_perf[rows], labels_p,
                                           "performance predictor: SHAP (log-odds of correct)"),
                          PLOTS / "fig57_performance_beeswarm.png")
    artifacts.save_figure(figures.importance_comparison(gini_perf["gini"], gini_perf["mean_abs_shap"], feature_label,
                                                        "performance: Gini vs SHAP"), PLOTS / "fig57_gini_vs_shap.png")
    for c in classes:
        r = rows[s_hat[rows] == c]
        if len(r) >= 5:
            artifacts.save_figure(figures.beeswarm(shap_s[r], x_strat[r], labels_p[:x_strat.shape[1]],
                                                   f"strategy {c} ({names_by_id.get(c, '')}): SHAP"),
                                  PLOTS / f"fig59_strategy_{c:02d}_beeswarm.png")
    artifacts.write_csv(pd.DataFrame(strat_metrics["sensitivity_k"]), PLOTS / "strategy_sensitivity_k.csv")
    timings["stage_s"] = time.perf_counter() - start
    artifacts.write_json({k: round(v, 3) for k, v in timings.items()}, OUT / "obstacle_timings.json")
    log.info("strategy %s: holdout %.3f test %.3f; performance %s: test AUROC %s (MSP %s); triage passed acc %s; %s",
             s_kind, strat_metrics["holdout"]["accuracy"], strat_metrics["test"]["accuracy"], p_kind,
             perf_metrics["test"]["competency"]["auroc"], perf_metrics["test"]["msp"]["auroc"],
             triage["competency"]["passed_accuracy"], {k: round(v, 1) for k, v in timings.items()})


def ev_gini(X, y, shap_values, names, fit, report, ex, seed) -> dict:
    """Gini importances of a forest fitted on the fit frames vs mean |SHAP| on the reporting frames."""
    rng = np.random.default_rng(seed)
    rows = np.flatnonzero(fit)
    rows = np.sort(rng.choice(rows, min(rows.size, 5000), replace=False))
    out = gini_comparison(X[rows], y[rows], shap_values[report], names, ex.forest_trees, ex.forest_depth, seed)
    return out


def top_named(shap_values: np.ndarray, names: list[str], label: dict[str, str], top: int = 5) -> list[str]:
    order = np.argsort(-np.abs(shap_values).mean(axis=0))[:top]
    return [label.get(names[i], names[i]) for i in order]


if __name__ == "__main__":
    main()
