#!/usr/bin/env python
"""How much can the analyzer pass at 98 % accuracy, and what stops it? A measurement, not a stage.

Issue 20 §6 asks the analyzer to pass ≥ 70 % of in-distribution frames at ≥ 98 % accuracy on the
passed frames, with Learn-then-Test's guarantee ("≥ 98 % with probability ≥ 90 %") chosen on
calibrate. This script separates the two things that can stop it, on the train-world roles only
(calibrate, where the analyzer chooses, and holdout, where the triage reports; no shifted frame):

- **the ranking**: a pass set is the familiar frames whose score is at least a threshold (the
  analyzer's rule; unfamiliar frames never pass). Per score: the passed accuracy of the smallest
  such set that covers the target share of the role's frames (``accuracy_at_coverage``), and the
  largest share whose passed accuracy still reaches the target (``coverage_at_accuracy``), each with
  a 95 % interval over paths (whole paths resampled: a path's frames are not independent);
- **the guarantee** (calibrate only): the share of calibrate frames Learn-then-Test certifies (the
  analyzer's own function, ``stages.predict.evaluation.choose_min_expected``, on the score's ranks,
  which keep its pass sets), against the share the ranking reaches without a certificate.

Scores (higher = more likely right), as ``data/predict/obstacle_assessments.parquet`` stores them:
the analyzer's ``expected_accuracy`` (its calibration map was fitted on calibrate, so there it is
in-sample for the map; the analyzer's own certificate, on the out-of-fold score, is
``analyzer.learn_then_test`` in ``metrics/predict_obstacles.json``, a share of the familiar frames
where this script's shares are of all the role's frames), the softmax response ``msp``,
``confidnet`` and the deep-KNN familiarity ``knn``. Writes plots/checks/triage_frontier.csv.

    python -m scripts.triage_frontier [--coverage 0.7] [--boot 1000]
"""
from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from scipy.stats import rankdata

from stages import artifacts
from stages.bootstrap import group_resample_counts
from stages.encode.experience import path_keys
from stages.params import PredictObstacleParams, load_params
from stages.predict.evaluation import choose_min_expected
from stages.record.recording import read_obstacle_metadata

ASSESSMENTS = artifacts.DATA_DIR / "predict" / "obstacle_assessments.parquet"
OUT = artifacts.PLOTS_DIR / "checks" / "triage_frontier.csv"
SCORES = ("expected_accuracy", "msp", "confidnet", "knn")
ROLES = ("calibrate", "holdout")


def pass_curve(score: np.ndarray, correct: np.ndarray, familiar: np.ndarray, weights: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Coverage and passed accuracy of every pass set "familiar and score ≥ t" (t over the familiar
    frames' distinct scores, strictest first), under each row of ``weights`` (k, rows): coverage is
    the passed weight over all the rows' weight. Both (k, thresholds); accuracy NaN where nothing passes."""
    score, correct = np.asarray(score, np.float64), np.asarray(correct, bool)
    familiar = np.asarray(familiar, bool)
    W = np.atleast_2d(np.asarray(weights, np.float64))
    if not familiar.any():
        return np.zeros((len(W), 0)), np.zeros((len(W), 0))
    idx = np.flatnonzero(familiar)
    order = idx[np.argsort(-score[idx], kind="stable")]
    s = score[order]
    ends = np.flatnonzero(np.r_[s[1:] != s[:-1], True])       # the last row of each tied value
    passed = np.cumsum(W[:, order], axis=1)[:, ends]
    right = np.cumsum(W[:, order] * correct[order], axis=1)[:, ends]
    with np.errstate(invalid="ignore", divide="ignore"):
        return passed / W.sum(axis=1, keepdims=True), right / passed


def accuracy_at_coverage(coverage: np.ndarray, accuracy: np.ndarray, target: float) -> np.ndarray:
    """Per weighting (row), the passed accuracy of the strictest pass set covering ≥ ``target``
    (NaN where even every familiar frame covers less)."""
    reach = coverage >= target
    first = np.argmax(reach, axis=1)
    out = accuracy[np.arange(len(accuracy)), first] if accuracy.shape[1] else np.full(len(accuracy), np.nan)
    return np.where(reach.any(axis=1), out, np.nan)


def coverage_at_accuracy(coverage: np.ndarray, accuracy: np.ndarray, target: float) -> np.ndarray:
    """Per weighting (row), the largest coverage whose passed accuracy is ≥ ``target`` (0 if none)."""
    ok = np.where(accuracy >= target, coverage, 0.0)
    return ok.max(axis=1) if ok.shape[1] else np.zeros(len(ok))


def frontier_rows(table: pd.DataFrame, groups: np.ndarray, coverage: float, target: float, confidence: float,
                  n_candidates: int, n_boot: int, seed: int) -> list[dict]:
    """One row per (role, score) of :data:`ROLES` × :data:`SCORES` (module docstring)."""
    rows = []
    for role in ROLES:
        m = (table["role"] == role).to_numpy()
        if not m.any():
            continue
        t = table[m]
        correct, familiar = t["correct"].to_numpy(bool), t["familiar"].to_numpy(bool)
        counts, _ = group_resample_counts(groups[m], n_boot, seed)
        for name in SCORES:
            score = t[name].to_numpy(np.float64)
            cov, acc = pass_curve(score, correct, familiar, np.ones(len(t)))
            bcov, bacc = pass_curve(score, correct, familiar, counts)
            a_obs = float(accuracy_at_coverage(cov, acc, coverage)[0])
            c_obs = float(coverage_at_accuracy(cov, acc, target)[0])
            a_lo, a_hi = np.nanquantile(accuracy_at_coverage(bcov, bacc, coverage), [0.025, 0.975])
            c_lo, c_hi = np.quantile(coverage_at_accuracy(bcov, bacc, target), [0.025, 0.975])
            row = {"role": role, "score": name, "frames": int(len(t)), "paths": int(len(np.unique(groups[m]))),
                   "errors": int((~correct).sum()), "familiar_share": r4(familiar.mean()),
                   "accuracy_at_coverage": r4(a_obs), "accuracy_ci_low": r4(a_lo), "accuracy_ci_high": r4(a_hi),
                   "coverage_at_accuracy": r4(c_obs), "coverage_ci_low": r4(c_lo), "coverage_ci_high": r4(c_hi),
                   "ltt_passed_share": None}
            if role == "calibrate":
                ranks = rankdata(score) / len(score)          # order kept, ties kept: the same pass sets
                thr, info = choose_min_expected(ranks, correct, familiar, target, confidence, n_candidates)
                row["ltt_passed_share"] = r4((familiar & (ranks >= thr)).mean()) if info["guaranteed"] else 0.0
            rows.append(row)
    return rows


def recorded_paths(frame_ids: np.ndarray, source) -> np.ndarray:
    """Each frame's path key (``experience.path_keys``), for a table in the recording's frame order."""
    meta = read_obstacle_metadata()
    if not np.array_equal(np.asarray(frame_ids), meta["frame_id"].to_numpy()):
        raise SystemExit(f"{source}: its frames are not the recording's (rerun the stage that wrote it)")
    return path_keys(meta)


def r4(x) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--coverage", type=float, default=0.7, help="the target share of passed frames")
    ap.add_argument("--boot", type=int, default=1000, help="path-bootstrap resamples")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    if not 0 < args.coverage <= 1:
        raise SystemExit(f"--coverage must be in (0, 1], got {args.coverage}")
    params = load_params(PredictObstacleParams, "predict.obstacles")
    an = params.analyzer
    table = pd.read_parquet(ASSESSMENTS, columns=["frame_id", "role", "correct", "familiar", *SCORES])
    groups = recorded_paths(table["frame_id"].to_numpy(), ASSESSMENTS)
    rows = frontier_rows(table, groups, args.coverage, an.target_passed_accuracy, an.confidence_level,
                         an.candidate_thresholds, args.boot, params.seed)
    out = pd.DataFrame(rows)
    out.insert(2, "target_coverage", args.coverage)
    out.insert(3, "target_accuracy", an.target_passed_accuracy)
    artifacts.write_csv(out, args.out)
    print(out.to_string(index=False))


if __name__ == "__main__":
    main()
