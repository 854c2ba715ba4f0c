"""Stage train_obstacles: the AlexNet-shaped blocked/free classifier on the train world.

Reads data/simulate/obstacle_frames.parquet and params.yaml ``train.obstacles``; trains on the
train world's healthy frames (faults excluded, ``val_fraction`` of its paths held out); writes
data/train/obstacle_classifier.pt, metrics/train_obstacles.json and dvclive curves under
dvclive/train_obstacles/.
"""
from __future__ import annotations

import functools
import logging

from stages import artifacts
from stages.params import ObstacleTrainParams, load_params
from stages.simulate.frames import FRAMES_SCHEMA
from stages.train.classifier import (accuracy, load_frames, predict_proba, save_model,
                                     split_train_world, train_classifier)

FRAMES = "simulate/obstacle_frames"
MODEL = artifacts.DATA_DIR / "train" / "obstacle_classifier.pt"
LIVE_DIR = "dvclive/train_obstacles"
TIMINGS = artifacts.DATA_DIR / "train" / "obstacle_timings.json"


def log_epoch(live, _epoch: int, record: dict) -> None:
    """One epoch's training record as a dvclive step."""
    for key, value in record.items():
        if key != "epoch":
            live.log_metric(key, value)
    live.next_step()


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(ObstacleTrainParams, "train.obstacles")
    frames = load_frames(artifacts.read(FRAMES, FRAMES_SCHEMA,
                                        columns=["world", "path", "fault", "property", "png", "blocked"]))
    split = split_train_world(frames, params.val_fraction, params.seed)

    from dvclive import Live

    with Live(LIVE_DIR, dvcyaml=None, save_dvc_exp=False, report=None) as live:
        result = train_classifier(frames.images[split.fit], frames.blocked[split.fit], params,
                                  frames.images[split.val], frames.blocked[split.val],
                                  functools.partial(log_epoch, live))
    save_model(result.model, MODEL)

    metrics = {"frames": {"fit": int(split.fit.sum()), "val": int(split.val.sum()), "test": int(split.test.sum())},
               "steps": result.steps}
    # wall-clock figures beside the model, not in the metrics (a metrics diff shows only results)
    artifacts.write_json({"train_seconds": round(result.seconds, 1),
                          "train_images_per_second": round(result.images_per_second, 1)}, TIMINGS)
    for name, mask in (("fit", split.fit), ("val", split.val), ("test", split.test)):
        p = predict_proba(result.model, frames.images[mask], params.eval_batch_size)
        metrics[f"{name}_accuracy"] = accuracy(p, frames.blocked[mask])
    artifacts.write_metrics("train_obstacles", metrics)


if __name__ == "__main__":
    main()
