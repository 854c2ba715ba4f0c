#!/usr/bin/env python
"""How far can "where am I, and how sure is the classifier" take failure prediction on the test
world? A ceiling for issue 21's target, from the committed artifacts. A measurement, not a stage.

Issue 21 asks for test-world failure AUROC ≥ 0.80. The default predictor and the softmax (MSP) sit
near 0.70. Under shift the errors depend on the shift: this script asks how much of them an
*oracle* would catch that knows what no predictor can know at assessment time, each test frame's
environment property and the test world's own accuracy there.

Scores (higher = more likely right), each scored against the classifier's test-world errors:

- ``msp``: the softmax response, the baseline;
- ``oracle_property``: the test world's own accuracy on the frame's property, filled by all test
  frames, its own included (10 numbers read off the answers);
- ``oracle_property_msp``: the same per (property, MSP decile) cell (deciles of the test world's
  MSP; 100 cells of about 40 frames filled in-sample, so the figure is optimistic: an upper bound
  for a predictor whose knowledge is where the frame is and how sure the classifier is);
- ``oracle_property_msp_crossfit``: the same cells filled on the other test paths (``--folds``
  folds of paths, each property's paths dealt evenly: no frame is scored by cells its own path
  filled), the bound without its optimism;
- ``shift_property_msp``: the same cells filled by the shift world's frames instead (the choose role
  a predictor may learn from): what this kind of knowledge buys when it comes from another shift.

Each with the paired path-bootstrap difference to ``msp`` (95 %). A second table gives each
property's accuracy on holdout, the shift world and the test world: which properties a shift hurts
is the shift's own. Nothing here is chosen: no param reads these figures. Writes
plots/checks/failure_ceiling.csv and plots/checks/failure_ceiling_properties.csv.

    python -m scripts.failure_ceiling [--folds 5] [--boot 1000]
"""
from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from scripts.triage_frontier import recorded_paths
from stages import artifacts
from stages.bootstrap import paired_auroc_difference

ASSESSMENTS = artifacts.DATA_DIR / "predict" / "obstacle_assessments.parquet"
OUT = artifacts.PLOTS_DIR / "checks" / "failure_ceiling.csv"
OUT_PROPERTIES = artifacts.PLOTS_DIR / "checks" / "failure_ceiling_properties.csv"
DECILES = 10


def msp_bins(msp: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Each frame's MSP bin by the inner ``edges`` (len = bins − 1)."""
    return np.searchsorted(edges, np.asarray(msp, np.float64), side="right")


def cell_accuracy(correct: np.ndarray, keys: list[np.ndarray], fit: np.ndarray, query: np.ndarray) -> np.ndarray:
    """For the ``query`` rows, the accuracy of the ``fit`` rows that share their cell (the tuple of
    ``keys``); where no fit row shares it, the first key's accuracy, then the fit rows' overall."""
    correct = np.asarray(correct, np.float64)
    out = np.full(int(query.sum()), correct[fit].mean())
    for depth in range(1, len(keys) + 1):                     # coarse to fine: a finer cell overrides
        fit_df = pd.DataFrame({f"k{i}": k[fit] for i, k in enumerate(keys[:depth])} | {"c": correct[fit]})
        means = fit_df.groupby([f"k{i}" for i in range(depth)])["c"].mean()
        q = (pd.Index(keys[0][query]) if depth == 1 else
             pd.MultiIndex.from_arrays([k[query] for k in keys[:depth]]))
        hit = means.reindex(q).to_numpy()
        out = np.where(np.isnan(hit), out, hit)
    return out


def path_folds(path: np.ndarray, prop: np.ndarray, folds: int, seed: int) -> np.ndarray:
    """Each row's fold: a path's rows share one; each property's paths are dealt round-robin after a
    seeded shuffle, so every fold holds every property."""
    paths = pd.DataFrame({"path": path, "prop": prop}).drop_duplicates("path")
    rng = np.random.default_rng(seed)
    fold_of = {}
    for _, g in paths.groupby("prop", sort=True):
        fold_of.update({p: i % folds for i, p in enumerate(rng.permutation(g["path"].to_numpy()))})
    return np.array([fold_of[p] for p in path])


def ceiling_scores(test: pd.DataFrame, shift: pd.DataFrame, folds: int, seed: int) -> dict[str, np.ndarray]:
    """The module docstring's scores on the ``test`` rows (columns correct, msp, property, path)."""
    edges = np.quantile(test["msp"].to_numpy(), np.linspace(0, 1, DECILES + 1)[1:-1])
    prop, mbin = test["property"].to_numpy(), msp_bins(test["msp"], edges)
    correct = test["correct"].to_numpy(bool)
    every = np.ones(len(test), bool)
    fold = path_folds(test["path"].to_numpy(), prop, folds, seed)
    crossfit = np.empty(len(test))
    for f in range(folds):
        crossfit[fold == f] = cell_accuracy(correct, [prop, mbin], fold != f, fold == f)
    out = {"msp": test["msp"].to_numpy(np.float64),
           "oracle_property": cell_accuracy(correct, [prop], every, every),
           "oracle_property_msp": cell_accuracy(correct, [prop, mbin], every, every),
           "oracle_property_msp_crossfit": crossfit}
    both = pd.concat([shift[["correct", "property", "msp"]], test[["correct", "property", "msp"]]], ignore_index=True)
    b_prop, b_bin = both["property"].to_numpy(), msp_bins(both["msp"], edges)
    is_shift = np.r_[np.ones(len(shift), bool), np.zeros(len(test), bool)]
    out["shift_property_msp"] = cell_accuracy(both["correct"].to_numpy(bool), [b_prop, b_bin], is_shift, ~is_shift)
    return out


def ceiling_table(test: pd.DataFrame, scores: dict[str, np.ndarray], n_boot: int, seed: int) -> pd.DataFrame:
    wrong = ~test["correct"].to_numpy(bool)
    groups = test["path"].to_numpy()
    rows = []
    for name, s in scores.items():
        d = paired_auroc_difference(wrong, -s, -scores["msp"], groups, n_boot, seed=seed)
        rows.append({"score": name, "frames": int(len(test)), "errors": int(wrong.sum()),
                     "paths": int(len(np.unique(groups))), "auroc": round(float(roc_auc_score(wrong, -s)), 4),
                     "minus_msp": d.get("mean"), "ci_low": d.get("ci_low"), "ci_high": d.get("ci_high")})
    return pd.DataFrame(rows)


def property_table(table: pd.DataFrame) -> pd.DataFrame:
    acc = table.pivot_table(index="property", columns="role", values="correct", aggfunc="mean")
    return acc[["holdout", "shift", "test"]].round(4).reset_index()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--folds", type=int, default=5, help="folds of test paths the cross-fitted cells are filled on")
    ap.add_argument("--boot", type=int, default=1000, help="path-bootstrap resamples")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.folds < 2:
        raise SystemExit(f"--folds must be at least 2 (a frame is scored by the other folds), got {args.folds}")
    table = pd.read_parquet(ASSESSMENTS, columns=["frame_id", "role", "property", "correct", "msp"])
    table["path"] = recorded_paths(table["frame_id"].to_numpy(), ASSESSMENTS)
    test, shift = table[table["role"] == "test"], table[table["role"] == "shift"]
    if test.empty or shift.empty:
        raise SystemExit(f"{ASSESSMENTS}: no test or no shift frames")
    out = ceiling_table(test, ceiling_scores(test, shift, args.folds, args.seed), args.boot, args.seed)
    props = property_table(table[table["role"].isin(["holdout", "shift", "test"])])
    artifacts.write_csv(out, OUT)
    artifacts.write_csv(props, OUT_PROPERTIES)
    print(out.to_string(index=False))
    print(props.to_string(index=False))


if __name__ == "__main__":
    main()
