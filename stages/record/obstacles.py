"""Stage record_obstacles: the classifier over every frame (train, test and faults), with behaviours.

Reads data/simulate/obstacle_frames.parquet, data/train/obstacle_classifier.pt and params.yaml
``record.obstacles``; writes data/record/obstacle_activations.parquet (p(blocked), prediction,
correctness and the 4096 post-ReLU penultimate activations per frame),
metrics/record_obstacles.json (accuracy per world, property and fault mode) and
plots/obstacles_accuracy_by_property.csv.
"""
from __future__ import annotations

import logging
import time

import numpy as np
import pandas as pd
import pyarrow as pa
import torch

from stages import artifacts
from types import SimpleNamespace

from stages.params import FAULT_MODES, ObstacleTrainParams, RecordObstacleParams, load_params, to_dict
from stages.simulate.camera import decode_png
from stages.simulate.frames import FRAMES_SCHEMA
from stages.train.classifier import (PENULTIMATE, infer_with_activations, load_model, split_names,
                                     split_train_world, to_tensor)

log = logging.getLogger(__name__)

FRAMES = "simulate/obstacle_frames"
MODEL = artifacts.DATA_DIR / "train" / "obstacle_classifier.pt"
ACTIVATIONS = "record/obstacle_activations"
ACCURACY_CSV = artifacts.PLOTS_DIR / "obstacles_accuracy_by_property.csv"
META = ["frame_id", "world", "path", "step", "property", "fault", "fault_mode", "blocked", "obstacle_kind"]


def activation_schema(width: int, dtype: str) -> artifacts.Schema:
    """Schema of the recorded behaviours: one fixed-size list of ``width`` activations per frame."""
    value = pa.float16() if dtype == "float16" else pa.float32()
    fields = [f for f in FRAMES_SCHEMA.arrow if f.name in META]
    return artifacts.Schema("obstacle_activations", 2, pa.schema([
        *fields,
        pa.field("split", pa.string(), nullable=False),  # fit / val (held-out train paths) / test / fault
        pa.field("p_blocked", pa.float32(), nullable=False),
        pa.field("predicted_blocked", pa.bool_(), nullable=False),
        pa.field("correct", pa.bool_(), nullable=False),
        pa.field("activations", pa.list_(value, width), nullable=False),
    ]))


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


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(RecordObstacleParams, "record.obstacles")
    train_params = load_params(ObstacleTrainParams, "train.obstacles")
    torch.set_num_threads(params.threads)
    model = load_model(MODEL)
    pf = artifacts.read(FRAMES, FRAMES_SCHEMA, columns=META + ["png"])
    # the classifier's own split, so later stages tell held-out train-world frames from fitted ones
    splits = split_names(split_train_world(SimpleNamespace(
        world=np.asarray(pf.column("world").to_pylist()), path=pf.column("path").to_numpy(),
        fault=pf.column("fault").to_numpy(zero_copy_only=False)), train_params.val_fraction, train_params.seed))
    width = model.config["hidden"]
    schema = activation_schema(width, params.activation_dtype)
    np_dtype = np.float16 if params.activation_dtype == "float16" else np.float32
    metas, zero_share = [], []
    start = time.perf_counter()
    with artifacts.table_writer(artifacts.artifact_path(ACTIVATIONS), schema, to_dict(params)) as writer:
        for lo in range(0, pf.num_rows, params.batch_size):
            batch = pf.slice(lo, params.batch_size)
            images = to_tensor(np.stack([decode_png(b) for b in batch.column("png").to_pylist()]))
            p, a = infer_with_activations(model, images, params.batch_size, PENULTIMATE)
            zero_share.append(float((a == 0).mean()))
            meta = batch.select(META).to_pandas()
            meta["split"] = splits[lo:lo + batch.num_rows]
            meta["p_blocked"] = p.astype(np.float32)
            meta["predicted_blocked"] = p >= 0.5
            meta["correct"] = meta["predicted_blocked"] == meta["blocked"]
            values = pa.array(a.astype(np_dtype).reshape(-1))
            cols = {c: pa.array(meta[c].to_numpy(), type=schema.arrow.field(c).type) for c in meta.columns}
            cols["activations"] = pa.FixedSizeListArray.from_arrays(values, width)
            writer.write_table(pa.table([cols[f.name] for f in schema.arrow], schema=writer.schema))
            metas.append(meta)
    seconds = time.perf_counter() - start
    meta = pd.concat(metas, ignore_index=True)
    table = accuracy_table(meta)
    artifacts.write_csv(table, ACCURACY_CSV)
    healthy = meta[~meta["fault"]]
    metrics = {
        "frames": int(len(meta)),
        "accuracy": {w: round(float(g["correct"].mean()), 4) for w, g in healthy.groupby("world")},
        "accuracy_by_split": {s: round(float(g["correct"].mean()), 4) for s, g in meta.groupby("split")},
        "accuracy_by_kind": kind_accuracy(meta),
        # the test world's shift: held-out train-world paths minus the test world, in points
        "shift_points": round(100 * (float(meta.loc[meta["split"] == "val", "correct"].mean())
                                     - float(meta.loc[meta["split"] == "test", "correct"].mean())), 1)
        if {"val", "test"} <= set(meta["split"]) else None,
        "fault_accuracy": round(float(meta[meta["fault"]]["correct"].mean()), 4) if meta["fault"].any() else None,
        "accuracy_by_property": {f"{r.world}.{r.property}": r.accuracy for r in table.itertuples()},
        "activation_width": width,
        "activation_dtype": params.activation_dtype,
        "activation_zero_share": round(float(np.mean(zero_share)), 4),
        "activations_file_mb": round(artifacts.artifact_path(ACTIVATIONS).stat().st_size / 2**20, 1),
    }
    artifacts.write_metrics("record_obstacles", metrics)
    # wall-clock figures beside the recording, not in the metrics
    artifacts.write_json({"seconds": round(seconds, 1), "inference_images_per_second": round(len(meta) / seconds, 1)},
                         artifacts.DATA_DIR / "record" / "obstacle_timings.json")


if __name__ == "__main__":
    main()
