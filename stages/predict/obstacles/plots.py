"""predict_obstacles' figures and series: Figures 50, 53, 57 and 59, risk–coverage, reliability."""
from __future__ import annotations

import numpy as np
import pandas as pd

from stages import artifacts
from stages.predict import evaluation as ev
from stages.predict import figures
from stages.predict.obstacles.assess import Assessment, CompetencyModel
from stages.predict.obstacles.failure import FailureReport
from stages.predict.obstacles.inputs import PLOTS, Frames
from stages.predict.obstacles.strategy import StrategyFit


def write_figures(frames: Frames, s: StrategyFit, model: CompetencyModel, failure: FailureReport,
                  assessed: list[Assessment], x_perf: np.ndarray, gini_perf: dict, report: np.ndarray,
                  beeswarm_rows: int, rng: np.random.Generator) -> None:
    """Every figure from the ``holdout`` / ``test`` / ``report`` frames; ``rng`` draws the beeswarms' rows."""
    strategy, role = frames.column("strategy", np.int64), frames.role
    names_by_id, label = model.strategy_names, model.topic_names
    hold, test = role == "holdout", role == "test"
    for name, m in (("holdout", hold), ("test", test)):
        artifacts.save_figure(figures.confusion(ev.confusion(strategy[m], s.predicted[m], s.classes), s.classes,
                                                names_by_id, f"strategy predictor ({s.kind}), {name} frames"),
                              PLOTS / f"fig53_confusion_{name}.png")
    artifacts.save_figure(figures.roc_by_class(strategy[hold], s.proba[hold], s.classes, names_by_id,
                                               "strategy predictor ROC by class, holdout"), PLOTS / "fig50_roc_holdout.png")
    artifacts.write_csv(failure.risk_coverage, PLOTS / "risk_coverage_test.csv")
    artifacts.save_figure(figures.risk_coverage(failure.risk_coverage, "risk–coverage, test world"),
                          PLOTS / "risk_coverage_test.png")
    rel = pd.concat([t_.assign(score=k) for k, t_ in failure.reliability.items()], ignore_index=True)
    artifacts.write_csv(rel, PLOTS / "reliability_test.csv")
    artifacts.save_figure(figures.reliability(failure.reliability, "reliability, test world"),
                          PLOTS / "reliability_test.png")
    shap_p = np.asarray([a.performance_shap for a in assessed])
    shap_s = np.asarray([a.strategy_shap for a in assessed])
    rows = np.flatnonzero(report)
    rows = np.sort(rng.choice(rows, min(beeswarm_rows, rows.size), replace=False))
    labels_p = [label.get(f, f)[:40] for f in model.performance.feature_names]
    artifacts.save_figure(figures.beeswarm(shap_p[rows], x_perf[rows], labels_p,
                                           "performance predictor: SHAP (log-odds of correct)"),
                          PLOTS / "fig57_performance_beeswarm.png")
    artifacts.save_figure(figures.importance_comparison(gini_perf["gini"], gini_perf["mean_abs_shap"], label,
                                                        "performance: Gini vs SHAP"), PLOTS / "fig57_gini_vs_shap.png")
    for c in s.classes:
        r = rows[s.predicted[rows] == c]
        if len(r) >= 5:
            artifacts.save_figure(figures.beeswarm(shap_s[r], s.x[r], labels_p[:s.x.shape[1]],
                                                   f"strategy {c} ({names_by_id.get(c, '')}): SHAP"),
                                  PLOTS / f"fig59_strategy_{c:02d}_beeswarm.png")
    artifacts.write_csv(pd.DataFrame(s.metrics["sensitivity_k"]), PLOTS / "strategy_sensitivity_k.csv")
