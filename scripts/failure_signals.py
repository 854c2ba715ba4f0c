"""Which signals of model uncertainty predict the classifier's errors? A measurement on the choose
roles only (the failure-prediction issue's groundwork: what an ensemble or MC dropout would buy
before either enters the pipeline), not a stage.

Each signal is scored against the deployed classifier's errors on calibrate, the shift world and the
calibrate fault episodes:
- ``msp``: the deployed classifier's softmax response (the baseline);
- MC dropout (Gal & Ghahramani 2016; ``scripts.mc_dropout_probe``'s fixed masks over fc6–fc8 on
  one forward pass): the mean softmax's response (``mc_msp``), minus the spread of p(blocked) over
  the passes (``mc_std``), minus the mutual information (BALD, ``mc_mi``);
- a member: the classifier retrained with the same params but another seed on a seeded half of the
  fit paths (stratified by property), so it costs about half a training: the two-model mean
  softmax's response (``pair_msp``) and minus the two models' disagreement |p − p_member|
  (``pair_agreement``). Its own accuracy on each role says how far it is from the deployed model.
Per signal and role: the failure AUROC and its paired path-bootstrap difference to ``msp`` (95 %).
No report-role frame is decoded. Writes plots/choices/failure_signals.csv.

    python -m scripts.failure_signals [--passes 20] [--member-fraction 0.5]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import pandas as pd
import torch
from sklearn.metrics import roc_auc_score

from scripts.mc_dropout_probe import mc_passes, mc_signals
from stages import artifacts
from stages.bootstrap import paired_auroc_difference
from stages.params import ObstacleTrainParams, load_params
from stages.record.recording import read_obstacle_recording
from stages.record.roles import CHOOSE_ROLES, REPORT_ROLES
from stages.sampling import stratified_draw
from stages.simulate.frames import FRAMES_SCHEMA
from stages.train.classifier import load_frames, load_model, predict_proba, train_classifier

OUT = artifacts.PLOTS_DIR / "choices" / "failure_signals.csv"     # not a stage output: no stage rewrites it
MODEL = artifacts.DATA_DIR / "train" / "obstacle_classifier.pt"


def signals(p: np.ndarray, mc: np.ndarray, p_member: np.ndarray) -> dict[str, np.ndarray]:
    """Confidence scores (higher = more likely right): MC dropout's (``mc``: (passes, n)) and the pair's."""
    msp = lambda q: np.maximum(q, 1 - q)  # noqa: E731
    return mc_signals(p, mc) | {"pair_msp": msp((p + p_member) / 2), "pair_agreement": -np.abs(p - p_member)}


def score_table(conf: dict[str, np.ndarray], wrong: np.ndarray, role: np.ndarray, groups: np.ndarray,
                member_right: np.ndarray) -> pd.DataFrame:
    """One row per (role, signal): frames, errors, failure AUROC, its paired difference to msp."""
    rows = []
    for r in CHOOSE_ROLES:
        m = role == r
        for name, c in conf.items():
            d = paired_auroc_difference(wrong[m], -c[m], -conf["msp"][m], groups[m])
            rows.append({"role": r, "signal": name, "frames": int(m.sum()), "errors": int(wrong[m].sum()),
                         "deployed_accuracy": round(float(1 - wrong[m].mean()), 4),
                         "member_accuracy": round(float(member_right[m].mean()), 4),
                         "auroc": round(float(roc_auc_score(wrong[m], -c[m])), 4), "minus_msp": d.get("mean"),
                         "ci_low": d.get("ci_low"), "ci_high": d.get("ci_high")})
    return pd.DataFrame(rows)


def train_member(frames, fit: np.ndarray, fraction: float, params: ObstacleTrainParams) -> torch.nn.Module:
    """The classifier on a seeded, property-stratified ``fraction`` of the fit paths (seed + 1)."""
    rng = np.random.default_rng(params.seed + 1)
    drawn = stratified_draw(frames.path[fit], frames.property[fit], fraction, rng)
    rows = fit & np.isin(frames.path, list(drawn))
    return train_classifier(frames.images[rows], frames.blocked[rows],
                            dataclasses.replace(params, seed=params.seed + 1)).model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=20, help="MC-dropout passes (default 20)")
    ap.add_argument("--member-fraction", type=float, default=0.5, help="share of fit paths the member trains on")
    args = ap.parse_args()
    params = load_params(ObstacleTrainParams, "train.obstacles")
    torch.set_num_threads(params.threads)
    meta, _ = read_obstacle_recording("record/obstacle_activations")
    role = meta["role"].to_numpy().astype(str)
    fit, choose = role == "fit", np.isin(role, CHOOSE_ROLES)
    read = fit | choose
    if np.isin(role[read], REPORT_ROLES).any():
        raise RuntimeError("failure_signals: a report-role frame is among the frames read")
    table = artifacts.read("simulate/obstacle_frames", FRAMES_SCHEMA,
                           columns=["frame_id", "world", "path", "fault", "property", "png", "blocked"])
    if table.column("frame_id").to_pylist() != meta["frame_id"].tolist():
        raise RuntimeError("failure_signals: the recording's frames are not the simulated frames in order")
    frames = load_frames(table.take(np.flatnonzero(read)))
    fit_r, choose_r = fit[read], choose[read]
    tic = time.perf_counter()
    member = train_member(frames, fit_r, args.member_fraction, params)
    print(f"member trained in {time.perf_counter() - tic:.0f} s")
    images = frames.images[choose_r]
    p = meta["p_blocked"].to_numpy()[choose].astype(np.float64)
    p_member = predict_proba(member, images, params.eval_batch_size).astype(np.float64)
    mc = mc_passes(load_model(MODEL), images, args.passes, params.seed).astype(np.float64)
    blocked = frames.blocked[choose_r].astype(bool)
    wrong = ~meta["correct"].to_numpy().astype(bool)[choose]
    groups = (meta["world"].astype(str) + "/" + meta["path"].astype(str)).to_numpy()[choose]
    out = score_table(signals(p, mc, p_member), wrong, role[choose], groups, (p_member >= 0.5) == blocked)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    artifacts.write_csv(out, OUT)
    print(out.to_string(index=False))


if __name__ == "__main__":
    main()
