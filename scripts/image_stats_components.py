"""How many PCA components should the image-statistics residual keep? A measurement on the choose
roles only, not a stage (its answer is the default of ``encode.obstacles.novelty.image_stats_components``
and ``image_stats_fine_components``).

For each k: a PCA of the image statistics fitted on the novelty channels' fit sample
(:func:`stages.encode.experience.novelty_fit_rows`), each frame scored by its squared reconstruction
error, and the AUROC of calibrate frames against each choose set (the shift world's new objects, its
new condition, each mode of the calibrate fault episodes). No report-role frame is decoded.

    python -m scripts.image_stats_components [--components 20,50,100,150,300,500,800]
"""
from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from stages import artifacts
from stages.encode import experience
from stages.encode import familiarity_report as report
from stages.encode.ood_scores import ImageStatsProbe, image_statistics
from stages.params import EncodeObstacleParams, load_params
from stages.record.recording import read_obstacle_recording
from stages.record.roles import CHOOSE_ROLES, REPORT_ROLES
from stages.simulate.frames import FRAMES_SCHEMA

OUT = artifacts.PLOTS_DIR / "choices" / "image_stats_components.csv"     # not a stage output: no stage rewrites it


def choose_sets(meta: pd.DataFrame) -> dict[str, np.ndarray]:
    """Name -> mask of each out-of-distribution choose set (calibrate is the in-distribution side)."""
    masks = report.choose_masks(meta)
    sets = {"shift_objects": masks["shift_objects_vs_calibrate"][1],
            "shift_condition": masks["shift_condition_vs_calibrate"][1]}
    faults = masks["fault_vs_calibrate"][1]
    for mode in sorted(set(meta["fault_mode"][faults].astype(str))):
        sets[f"fault_{mode}"] = faults & (meta["fault_mode"].astype(str).to_numpy() == mode)
    return sets


def sweep(stats: np.ndarray, fit: np.ndarray, cal: np.ndarray, sets: dict[str, np.ndarray],
          components: list[int], grid: tuple[int, int], seed: int) -> pd.DataFrame:
    """One row per k: the AUROC (calibrate positive) of the residual against each choose set."""
    rows = []
    for k in components:
        probe = ImageStatsProbe(grid[0], grid[1], min(k, len(fit) - 1), seed).fit_features(stats[fit])
        score = probe.score_features(stats)           # higher = more familiar
        row = {"components": k}
        for name, out in sets.items():
            y = np.r_[np.ones(cal.sum()), np.zeros(out.sum())]
            row[name] = round(float(roc_auc_score(y, np.r_[score[cal], score[out]])), 4)
        rows.append(row)
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--components", default="20,50,100,150,300,500,800")
    args = ap.parse_args()
    params = load_params(EncodeObstacleParams, "encode.obstacles")
    rec, _ = read_obstacle_recording("record/obstacle_activations")
    meta = rec[["frame_id", "world", "path", "step", "property", "condition", "fault", "fault_mode", "role"]]
    fit = experience.novelty_fit_rows(meta, params)
    role = meta["role"].to_numpy()
    read = np.zeros(len(meta), bool)
    read[fit] = True
    read |= np.isin(role, CHOOSE_ROLES)
    if np.isin(role[read], REPORT_ROLES).any():
        raise RuntimeError("image_stats_components: a report-role frame is among the frames read")
    idx = np.flatnonzero(read)
    frames = artifacts.read("simulate/obstacle_frames", FRAMES_SCHEMA, columns=["frame_id", "png"])
    pngs = frames.column("png").to_pylist()
    grid = (params.novelty.grid_rows, params.novelty.grid_cols)
    read_stats = image_statistics(experience.decode_frames([pngs[i] for i in idx], [int(i) for i in idx]), *grid)
    stats = np.zeros((len(meta), read_stats.shape[1]))
    stats[idx] = read_stats
    table = sweep(stats, fit, role == "calibrate", choose_sets(meta),
                  [int(k) for k in args.components.split(",")], grid, params.seed)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    artifacts.write_csv(table, OUT)
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
