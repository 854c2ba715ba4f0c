"""Stage predict_obstacles: the competency predictors, their conditions, the analyzer and the triage.

    python -m stages.predict.obstacles

From a frame's topics predict how (strategy) and how well (performance) the classifier will do, say
why (SHAP conditions) and decide whether a human should take over (Chapter 4 §5–7).

Frames and their roles — nothing is chosen or calibrated on a frame that reports:
- fit (the classifier's own training paths): fits every predictor and baseline;
- calibrate (half the held-out train-world paths, drawn once by record_obstacles) chooses the model
  kinds and the analyzer's threshold; with the validation-shift world (``shift``, choose-only) it
  chooses the performance predictor's features and fits its calibration map; ``holdout`` only reports;
- test world and the report fault episodes (``fault``): only report.
Each step below takes the masks of the roles it may read.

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

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from stages import artifacts
from stages.params import PredictObstacleParams, load_params
from stages.predict.obstacles import analyzer, failure, inputs, performance_predictor, plots, strategy
from stages.timing import timed

log = logging.getLogger(__name__)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(PredictObstacleParams, "predict.obstacles")
    torch.set_num_threads(params.threads)
    # torch and scikit-learn each ship an OpenMP runtime; capping both keeps a tree fit after a torch
    # fit from slowing down tenfold (measured) on a 2-core machine.
    threadpool_limits(params.threads)
    timings: dict[str, float] = {}
    with timed(timings, "stage_s"):
        frames = inputs.load_inputs()
        role, correct = frames.role, frames.column("correct", bool)
        fit, cal, hold = frames.masks("fit", "calibrate", "holdout")
        report = np.isin(role, ("holdout", "test"))
        encoder_version = inputs.bank_encoder_version()
        prior_accuracy = float(correct[fit].mean())
        with timed(timings, "strategy_fit_s"):
            s = strategy.fit_strategy(frames, frames.column("strategy", np.int64), fit, cal, params.strategy,
                                      params.seed, encoder_version)
        with timed(timings, "strategy_sensitivity_s"):
            s.metrics["sensitivity_k"] = strategy.sensitivity_to_k(frames, s, fit, hold, params)

        pp = params.performance
        x_sets = performance_predictor.feature_sets(frames, prior_accuracy)
        groups = (frames.table["world"].astype(str) + "/" + frames.table["path"].astype(str)).to_numpy()
        familiar = analyzer.familiar_frames(frames, params.analyzer.min_similar)
        familiarity = frames.column("familiarity", np.float64)
        with timed(timings, "performance_fit_s"):
            perf = performance_predictor.fit_performance(
                x_sets, correct, fit, pool=np.isin(role, pp.unseen_roles), choose=np.isin(role, pp.choose_roles),
                calib=np.isin(role, pp.calibration_roles), groups=groups, familiar=familiar,
                familiarity=familiarity, role=role, pp=pp,
                seed=params.seed, encoder_version=encoder_version)
        x_perf = x_sets[perf.features]
        base = failure.practitioner_baselines(frames, fit, params.baselines, params.seed, timings)
        scores, probabilities = failure.all_scores(frames, perf, base, familiar)
        fail = failure.failure_report(correct, role, groups, scores, probabilities, cal, familiar, familiarity,
                                      perf, pp, params.seed)

        thresholds, ltt = analyzer.choose_thresholds(probabilities["competency"], correct, familiar, cal,
                                                     params.analyzer)
        rng = np.random.default_rng(params.seed)      # draws, in order: background, triage, beeswarms
        model, background = analyzer.build_model(frames, s, perf, x_perf, fit, thresholds, prior_accuracy,
                                                 encoder_version, params.explain, rng)
        analyzer.save_models(model, s, perf, background)
        with timed(timings, "assess_all_s"):
            assessed = analyzer.assess_frames(frames, model, encoder_version)
        timings["assess_ms_per_frame"] = 1000 * timings["assess_all_s"] / len(assessed)
        expected = perf.predictors["competency"].calibrated(x_perf, familiar, familiarity)
        expected_sim = perf.predictors["competency_similarity"].calibrated(x_sets["topics_p_blocked_similarity"],
                                                                           familiar, familiarity)
        analyzer.write_assessments(frames, assessed, s, expected, expected_sim, base, familiar, params)
        with timed(timings, "gini_s"):
            conditions = analyzer.conditions_metrics(frames, assessed, model, s, x_perf, fit, report,
                                                     params.explain, params.seed)
        triage = analyzer.triage_experiment(role, correct, familiar, assessed, base.msp, params.triage, rng)
        decision = np.asarray([a.decision for a in assessed])
        artifacts.write_metrics("predict_obstacles", {
            "roles": {r: int((role == r).sum()) for r in ("fit", "calibrate", "shift", "holdout", "test", "fault")},
            "strategy": s.metrics, "performance": fail.metrics, "conditions": conditions,
            "analyzer": analyzer.analyzer_metrics(thresholds, ltt, params.analyzer, decision, correct, role),
            "triage": triage})
        plots.write_figures(frames, s, model, fail, assessed, x_perf, conditions["gini_performance"], report,
                            params.explain.beeswarm_rows, rng)
    artifacts.write_json({k: round(v, 3) for k, v in timings.items()}, inputs.OUT / "obstacle_timings.json")
    log.info("strategy %s: holdout %.3f test %.3f; performance %s: test AUROC %s (MSP %s); triage passed acc %s; %s",
             s.kind, s.metrics["holdout"]["accuracy"], s.metrics["test"]["accuracy"], perf.kind,
             fail.metrics["test"]["competency"]["auroc"], fail.metrics["test"]["msp"]["auroc"],
             triage["competency"]["passed_accuracy"], {k: round(v, 1) for k, v in timings.items()})


if __name__ == "__main__":
    main()
