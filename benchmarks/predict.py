"""Benchmark of the competency assessment at the default params (prints figures; nothing is asserted).

* SHAP ms per frame, one frame at a time as online, for each predictor the stage saved (the tree
  model's TreeExplainer; the MLP's DeepExplainer if an MLP was chosen) — target ≤ 10 ms;
* the whole ``assess`` of one frame (features, both predictions, both SHAP explanations,
  conditions, statements, decision), one frame at a time;
* the same per frame in a batch of 1,000 (how the stage runs it).

Uses the stage's saved competency model and artifacts (run ``dvc repro predict_obstacles`` first).

    python -m benchmarks.predict [--frames 300]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import pyarrow.parquet as pq
from threadpoolctl import threadpool_limits

from stages import artifacts
from stages.encode.bank import topic_matrix
from stages.predict.obstacles import features as feat
from stages.predict.obstacles.assess import CompetencyModel, FrameEvidence, assess, assess_batch
from stages.predict.obstacles.inputs import FAMILIARITY, MODELS, TOPICS


def per_frame_ms(fn, rows: int) -> float:
    for i in range(min(5, rows)):        # warm-up
        fn(i)
    t = time.perf_counter()
    for i in range(rows):
        fn(i)
    return 1000 * (time.perf_counter() - t) / rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    threadpool_limits(1)
    model = CompetencyModel.load(MODELS / "competency.json")
    topics = topic_matrix(pq.read_table(artifacts.artifact_path(TOPICS), columns=["topics"])).astype(np.float64)
    fam = pq.read_table(artifacts.artifact_path(FAMILIARITY)).to_pandas()
    p = pq.read_table(artifacts.artifact_path("record/obstacle_activations"), columns=["p_blocked"]) \
        .column("p_blocked").to_numpy().astype(np.float64)
    rows = np.random.default_rng(0).choice(len(topics), min(args.frames, len(topics)), replace=False)
    t, pb = topics[rows], p[rows]
    count = fam["similar_count"].to_numpy()[rows]
    hist = fam["historical_accuracy"].to_numpy(np.float64)[rows]
    xs = feat.build(model.strategy_features, t, pb)
    xp = feat.build(model.performance_features, t, pb, count, hist, model.prior_accuracy)
    print(f"strategy predictor: {model.strategy.kind} on {model.strategy_features}; "
          f"performance predictor: {model.performance.kind} on {model.performance_features}")
    s_ms = per_frame_ms(lambda i: model.strategy_explainer.values(xs[i:i + 1]), len(rows))
    p_ms = per_frame_ms(lambda i: model.performance_explainer.values(xp[i:i + 1]), len(rows))
    print(f"SHAP, one frame: strategy {s_ms:.2f} ms, performance {p_ms:.2f} ms (target ≤ 10 ms with the tree model)")

    def one(i: int):
        return assess(FrameEvidence(t[i], pb[i], int(count[i]), hist[i], model.encoder_version), model)

    a_ms = per_frame_ms(one, len(rows))
    print(f"assess, one frame at a time: {a_ms:.2f} ms per frame")
    n = min(1000, len(topics))
    tic = time.perf_counter()
    assess_batch(FrameEvidence(topics[:n], p[:n], fam["similar_count"].to_numpy()[:n],
                               fam["historical_accuracy"].to_numpy(np.float64)[:n], model.encoder_version), model)
    print(f"assess_batch of {n}: {1000 * (time.perf_counter() - tic) / n:.2f} ms per frame")
    print("example statements:")
    for s in one(0).statements:
        print("  ", s)


if __name__ == "__main__":
    main()
