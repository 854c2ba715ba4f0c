"""Does MC dropout see the classifier's failures that its softmax misses? A measurement, not a stage.

AlexNet's dropout sits before fc6 and fc7, so T stochastic passes rerun only fc6–fc8 on the conv
output of one ordinary forward pass. T fixed masks (seeded) make every frame's passes the same
subnetworks, whatever the batch. Per frame: the mean p(blocked) over passes (its max-class
probability, "MC-MSP"), the passes' spread, and the mutual information (BALD: entropy of the mean
minus mean entropy); each is scored as a failure detector (AUROC, wrong = positive) beside the
deployed softmax on the same frames of calibrate, the validation shift and the test world.

    python -m scripts.mc_dropout_probe [--frames 1000] [--passes 16]
"""
from __future__ import annotations

import argparse

import numpy as np
import pyarrow.parquet as pq
import torch
from sklearn.metrics import roc_auc_score

from stages.simulate.camera import decode_png
from stages.train.classifier import load_model, to_tensor


@torch.no_grad()
def mc_passes(model, images: torch.Tensor, passes: int, seed: int, batch: int = 200) -> np.ndarray:
    """(passes, n) p(blocked) of each frame under ``passes`` fixed dropout masks of fc6's and fc7's inputs."""
    c = model.classifier
    g = torch.Generator().manual_seed(seed)
    keep6, keep7 = 1 - c.drop6.p, 1 - c.drop7.p
    out = []
    for lo in range(0, len(images), batch):
        x = images[lo:lo + batch].float() / 255.0
        flat = torch.flatten(model.features((x - model.mean) / model.std), 1)
        if lo == 0:
            m6 = (torch.rand(passes, 1, flat.shape[1], generator=g) < keep6).float() / keep6
            m7 = (torch.rand(passes, 1, c.fc7.in_features, generator=g) < keep7).float() / keep7
        h = torch.relu(c.fc7(torch.relu(c.fc6(flat[None] * m6)) * m7))
        out.append(torch.softmax(c.fc8(h), -1)[..., 1])
    return torch.cat(out, dim=1).numpy()


def _entropy(q: np.ndarray) -> np.ndarray:
    q = np.clip(np.asarray(q, np.float64), 1e-12, 1 - 1e-12)     # float32 would round 1 − 1e-12 to 1
    return -(q * np.log(q) + (1 - q) * np.log(1 - q))


def mc_signals(p: np.ndarray, passes: np.ndarray) -> dict[str, np.ndarray]:
    """Confidence scores (higher = more likely right) from the deployed p(blocked) ``p`` (n,) and the
    (passes, n) MC-dropout p(blocked): the softmax response, the mean's response, minus the passes'
    spread, minus the mutual information."""
    mean = passes.mean(axis=0)
    return {"msp": np.maximum(p, 1 - p), "mc_msp": np.maximum(mean, 1 - mean), "mc_std": -passes.std(axis=0),
            "mc_mi": -(_entropy(mean) - _entropy(passes).mean(axis=0))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames drawn per role (seeded)")
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    model = load_model("data/train/obstacle_classifier.pt")
    rec = pq.read_table("data/record/obstacle_activations.parquet",
                        columns=["frame_id", "role", "p_blocked", "correct"]).to_pandas()
    png = pq.read_table("data/simulate/obstacle_frames.parquet", columns=["frame_id", "png"]).to_pandas()
    if not np.array_equal(rec["frame_id"].to_numpy(), png["frame_id"].to_numpy()):
        raise SystemExit("the recording and the frames table disagree on frame ids (rerun dvc repro)")
    rng = np.random.default_rng(a.seed)
    print(f"| role (frames, accuracy) | MSP | MC-MSP | −spread | −mutual information |  ({a.passes} passes)")
    print("|---|---|---|---|---|")
    for role in ("calibrate", "shift", "test"):
        pool = np.flatnonzero(rec["role"].to_numpy() == role)
        idx = np.sort(rng.choice(pool, min(a.frames, len(pool)), replace=False))
        images = to_tensor(np.stack([decode_png(b) for b in png["png"].iloc[idx]]))
        pb = mc_passes(model, images, a.passes, a.seed)
        p = rec["p_blocked"].to_numpy()[idx]
        wrong = ~rec["correct"].to_numpy(bool)[idx]
        scores = mc_signals(p, pb)
        cells = " | ".join(f"{roc_auc_score(wrong, -s):.3f}" for s in scores.values())
        print(f"| {role} ({len(idx):,}, {1 - wrong.mean():.3f}) | {cells} |")


if __name__ == "__main__":
    main()
