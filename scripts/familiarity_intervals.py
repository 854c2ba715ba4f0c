#!/usr/bin/env python
"""How sure are the familiarity headline figures? 95 % path-bootstrap intervals of the AUROCs that
issue 20's targets name, from the committed artifacts. A measurement, not a stage.

The point figures are ``metrics/encode_obstacles.json``'s: per frame, ``familiarity.<task>.familiarity``
for the target tasks (test world, train-world faults overall and per mode, against holdout paths;
the own-ground and other-ground test paths apart), and over a window,
``familiarity_window.n<N>.<task>.auroc`` (each path's first N frames, the chosen aggregate). The
script recomputes each from ``data/encode/obstacle_familiarity.parquet`` with the stage's own task
masks and windows, and stops when one differs from the metrics (the artifacts are not the committed
run's). The interval resamples whole paths, the in-distribution paths and the out-of-distribution
ones apart (each side keeps its path count): a path's frames are not independent. Writes
plots/checks/familiarity_intervals.csv: task, per frame or over a window of N frames, the issue's
target, AUROC, interval, paths per side.

    python -m scripts.familiarity_intervals [--boot 1000]
"""
from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd

from stages import artifacts
from stages.bootstrap import group_resample_counts, weighted_auroc
from stages.encode import familiarity_report as fr
from stages.encode.experience import path_keys
from stages.record.recording import read_obstacle_metadata

FAMILIARITY = artifacts.DATA_DIR / "encode" / "obstacle_familiarity.parquet"
OUT = artifacts.PLOTS_DIR / "checks" / "familiarity_intervals.csv"
# issue 20's targets: per frame, test world ≥ 0.90, faults ≥ 0.99 overall and ≥ 0.95 per mode; a
# 10-frame window ≥ 0.99 for the test world (own-ground paths reported apart, no target of their own)
FRAME_TARGETS = {"test_vs_holdout": 0.90, "fault_vs_holdout": 0.99}
MODE_TARGET = 0.95
WINDOW_TARGETS = {"test_vs_holdout": {10: 0.99}}


def auroc_interval(inside: np.ndarray, outside: np.ndarray, group_in: np.ndarray, group_out: np.ndarray,
                   n_boot: int = 1000, confidence: float = 0.95, seed: int = 0) -> dict:
    """AUROC of telling ``inside`` (higher = familiar) from ``outside``, and its percentile interval
    over ``n_boot`` resamples that draw each side's groups (paths) with replacement, apart."""
    inside, outside = np.asarray(inside, np.float64), np.asarray(outside, np.float64)
    group_in, group_out = np.asarray(group_in), np.asarray(group_out)
    if inside.shape != group_in.shape or outside.shape != group_out.shape or not len(inside) or not len(outside):
        raise ValueError(f"auroc_interval: {inside.shape} inside scores with {group_in.shape} groups and "
                         f"{outside.shape} outside scores with {group_out.shape} groups (both sides non-empty)")
    if not 0 < confidence < 1 or n_boot < 1:
        raise ValueError(f"auroc_interval: confidence must be in (0, 1) and n_boot ≥ 1, got {confidence}, {n_boot}")
    y = np.r_[np.ones(len(inside), bool), np.zeros(len(outside), bool)]
    score = np.r_[inside, outside]
    c_in, _ = group_resample_counts(group_in, n_boot, seed)
    c_out, _ = group_resample_counts(group_out, n_boot, seed + 1)
    boot = weighted_auroc(y, score, np.hstack([c_in, c_out]))
    lo, hi = np.quantile(boot, [(1 - confidence) / 2, (1 + confidence) / 2])
    return {"auroc": float(weighted_auroc(y, score, np.ones(len(y)))[0]), "ci_low": float(lo), "ci_high": float(hi),
            "paths_in": int(len(np.unique(group_in))), "paths_out": int(len(np.unique(group_out)))}


def frame_rows(familiarity: np.ndarray, meta: pd.DataFrame, key: np.ndarray, n_boot: int, seed: int) -> list[dict]:
    """The per-frame target tasks: the test world (all, own ground, other ground) and the faults
    (all, each mode), each against holdout."""
    report, _ = fr.task_masks(meta)
    tasks = ["test_vs_holdout", "test_own_ground_vs_holdout", "test_other_ground_vs_holdout", "fault_vs_holdout"]
    tasks += sorted(t for t in report if t.startswith("fault_") and t.endswith("_vs_holdout") and t not in tasks)
    rows = []
    for task in tasks:
        m_in, m_out = report[task]
        res = auroc_interval(familiarity[m_in], familiarity[m_out], key[m_in], key[m_out], n_boot, seed=seed)
        target = FRAME_TARGETS.get(task, MODE_TARGET if task.startswith("fault_") and task != "fault_vs_holdout" else None)
        rows.append({"task": task, "over": "frame", "frames": None, "target": target, **res})
    return rows


def window_rows(familiarity: np.ndarray, meta: pd.DataFrame, sizes: tuple[int, ...], aggregate: str,
                n_boot: int, seed: int) -> list[dict]:
    """The window tasks at each size: each path's first N frames by ``aggregate``, one score a path."""
    paths = fr._Paths.of(meta)                 # the stage's own windows, so the figures are the metrics'
    rows = []
    for n in sizes:
        w = paths.windows(familiarity, n, ("holdout",) + tuple(s for _, s in fr.WINDOW_TASKS))
        for task, out_set in fr.WINDOW_TASKS:
            if "holdout" not in w or out_set not in w:
                continue
            a, b = w["holdout"], w[out_set]
            res = auroc_interval(a[aggregate].to_numpy(), b[aggregate].to_numpy(), a.index.to_numpy(),
                                 b.index.to_numpy(), n_boot, seed=seed)
            rows.append({"task": task, "over": "window", "frames": n, "target": WINDOW_TARGETS.get(task, {}).get(n), **res})
    return rows


def check_against_metrics(rows: list[dict], metrics: dict) -> None:
    """Stop when a recomputed AUROC is not the committed metrics' (4 decimals)."""
    for r in rows:
        if r["over"] == "frame":
            committed = metrics["familiarity"][r["task"]]["familiarity"]["auroc"]
        else:
            committed = metrics["familiarity_window"][f"n{r['frames']}"][r["task"]]["auroc"]
        if round(r["auroc"], 4) != round(committed, 4):
            where = "per frame" if r["over"] == "frame" else f"over {r['frames']} frames"
            raise SystemExit(f"{r['task']} {where}: AUROC {r['auroc']:.4f} from {FAMILIARITY}, "
                             f"{committed:.4f} in the metrics: the artifacts are not the committed run's "
                             "(dvc pull or dvc repro encode_obstacles)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--boot", type=int, default=1000, help="path-bootstrap resamples")
    ap.add_argument("--metrics", default="metrics/encode_obstacles.json")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    metrics = json.loads(open(args.metrics).read())
    meta = read_obstacle_metadata()
    fam = pd.read_parquet(FAMILIARITY, columns=["frame_id", "familiarity"])
    if not np.array_equal(fam["frame_id"].to_numpy(), meta["frame_id"].to_numpy()):
        raise SystemExit(f"{FAMILIARITY}: frame ids do not match the recording (rerun encode_obstacles)")
    familiarity = fam["familiarity"].to_numpy(np.float64)
    key = path_keys(meta)
    aggregate = metrics["familiarity_window"]["aggregate"]["chosen"]
    sizes = tuple(sorted(int(k[1:]) for k in metrics["familiarity_window"] if k[0] == "n" and k[1:].isdigit()))
    rows = frame_rows(familiarity, meta, key, args.boot, 0) + window_rows(familiarity, meta, sizes, aggregate,
                                                                          args.boot, 0)
    check_against_metrics(rows, metrics)
    out = pd.DataFrame(rows).astype({"frames": "Int64"})
    for c in ("auroc", "ci_low", "ci_high"):
        out[c] = out[c].round(4)
    artifacts.write_csv(out, args.out)
    print(out.to_string(index=False))


if __name__ == "__main__":
    main()
