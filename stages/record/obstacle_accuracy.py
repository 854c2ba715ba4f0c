"""What the obstacle recording says about the classifier: accuracy per world, split, obstacle kind,
property and fault mode (metrics/record_obstacles.json and the by-property plot)."""
from __future__ import annotations

import pandas as pd

from stages.params import FAULT_MODES


def kind_accuracy(meta: pd.DataFrame) -> dict[str, float]:
    """Accuracy of healthy frames per world and nearest obstacle kind ("none": nothing in range)."""
    healthy = meta[~meta["fault"]]
    return {f"{w}.{k}": round(float(g["correct"].mean()), 4)
            for (w, k), g in healthy.groupby(["world", "obstacle_kind"])}


def accuracy_table(meta: pd.DataFrame) -> pd.DataFrame:
    """Accuracy per world and property (healthy frames) and per world and fault mode."""
    healthy = meta[~meta["fault"]].groupby(["world", "property"])["correct"].agg(["mean", "size"])
    faults = meta[meta["fault"]].groupby(["world", "fault_mode"])["correct"].agg(["mean", "size"])
    faults.index = faults.index.set_names(["world", "property"])
    faults = faults.rename(index=lambda v: f"fault_{v}" if v in FAULT_MODES else v)
    out = pd.concat([healthy, faults]).reset_index().rename(columns={"mean": "accuracy", "size": "frames"})
    out["accuracy"] = out["accuracy"].round(4)
    out.insert(0, "group", out["world"] + " " + out["property"])
    return out


def accuracy_metrics(meta: pd.DataFrame, table: pd.DataFrame) -> dict:
    """The recording's accuracy figures; ``table`` is :func:`accuracy_table` of ``meta``."""
    healthy = meta[~meta["fault"]]
    splits = set(meta["split"])
    return {
        "frames": int(len(meta)),
        "accuracy": {w: round(float(g["correct"].mean()), 4) for w, g in healthy.groupby("world")},
        "accuracy_by_split": {s: round(float(g["correct"].mean()), 4) for s, g in meta.groupby("split")},
        "accuracy_by_kind": kind_accuracy(meta),
        # the test world's shift: held-out train-world paths minus the test world, in points
        "shift_points": round(100 * (float(meta.loc[meta["split"] == "val", "correct"].mean())
                                     - float(meta.loc[meta["split"] == "test", "correct"].mean())), 1)
        if {"val", "test"} <= splits else None,
        "fault_accuracy": round(float(meta[meta["fault"]]["correct"].mean()), 4) if meta["fault"].any() else None,
        "accuracy_by_property": {f"{r.world}.{r.property}": r.accuracy for r in table.itertuples()},
    }
