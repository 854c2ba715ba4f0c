#!/usr/bin/env python
"""A new user's check of the competency system on shifts nobody chose anything on.

Issue 20 asks that familiarity follow what the classifier has not seen, not only the test world.
This renders worlds with the project's own simulator (the stage's functions, a seed no stage uses)
that differ from the train world in one scene factor, a control that differs in none (a fresh train
world: only its layout and paths are new), and takes crops of real photographs (scikit-learn's two
sample photos). Each frame goes through the online assessment (`caml assess`'s OnlineAssessor)
on the default artifacts; the held-out train-world frames (role ``holdout``) are the reference.

Per world it prints and writes: the classifier's accuracy (rendered worlds: the LiDAR truth), the
share of frames flagged unfamiliar, familiarity AUROC against holdout (world = positive for
"unfamiliar", i.e. lower familiarity) beside the softmax's (MSP), their paired difference with a 95 %
interval over paths, the share of paths whose 10-frame window (the stream verdict, as
`caml assess DIR`) says "unfamiliar environment" at least once, the analyzer's passes ("continue
normal operation": share and accuracy), and failure prediction within the world (issue 21: will the
classifier be right on this frame?): AUROC of the competency predictor's raw score and of the
softmax, their paired difference over paths, and the expected accuracy's ECE. Then what ingesting
does (issue 20 §2): ``--adapt-paths`` of the world's paths are ingested with their outcomes, as
``POST /experiences`` does, into a fresh store, and the world's other paths are assessed again:
their familiar share, the analyzer's passes and their accuracy, before and after, and after without
the analyzer's ingested-outcome gate (the same answers, that one reason removed). Nothing here is chosen: no param reads these
frames, and the stages never see them.

    python scripts/unseen_shifts.py [--paths 60] [--adapt-paths 10] [--out plots/checks/unseen_shifts.csv]
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from stages.bootstrap import paired_auroc_difference, paired_difference, weighted_auroc  # noqa: E402
from stages.params import ObstacleWorldParams, load_params  # noqa: E402
from stages.predict import evaluation  # noqa: E402
from stages.predict.obstacles.assess import CONTINUE, INGESTED_REASON  # noqa: E402

OUT = Path("plots/checks/unseen_shifts.csv")
SEED_OFFSET = 7919          # a seed no stage uses: new layouts and paths
WINDOW_FRAMES = 10          # the window the issue reports (each path's first N frames)


def worlds(params: ObstacleWorldParams) -> dict[str, tuple[str, dict]]:
    """name -> (what differs from the train world, the train layout's fields that change)."""
    return {
        "control_new_train_layout": ("nothing but a new layout and new paths", {}),
        "gravel_ground": ("a ground no world shows (gravel)", {"ground": "gravel"}),
        "test_kinds_on_train_ground": ("the test world's obstacle kinds on the train ground",
                                       {"kinds": list(params.test.kinds)}),
        "test_kinds_on_gravel": ("the test world's obstacle kinds on gravel",
                                 {"kinds": list(params.test.kinds), "ground": "gravel"}),
    }


def render_world(params: ObstacleWorldParams, changes: dict, n_paths: int) -> pd.DataFrame:
    """The frames of a train-world variant (``changes`` to its layout), as simulate_obstacles renders."""
    from stages.simulate.frames import build_world, render_group

    layout_params = dataclasses.replace(params.train, n_paths=n_paths, fault_paths_per_mode=0,
                                        condition="none", condition_share=1.0, **changes)
    p = dataclasses.replace(params, seed=params.seed + SEED_OFFSET, train=layout_params)
    layout, paths = build_world("train", p)
    tables = [render_group(layout, list(run), prop, p, 0).to_pandas()
              for prop, run in itertools.groupby(paths, key=lambda q: q.property)]
    return pd.concat(tables, ignore_index=True)[["path", "step", "property", "blocked", "png"]]


def photo_crops(size: int) -> list[np.ndarray]:
    """Square crops of scikit-learn's two sample photographs (two whole-height crops, at the left and
    right edge, then 2 × 2 and 3 × 3 grids: 15 a photograph), resized to the camera's frame size with
    OpenCV's area filter."""
    import cv2
    from sklearn.datasets import load_sample_images

    out = []
    for img in load_sample_images().images:
        h, w = img.shape[:2]
        for k in (1, 2, 3):
            side = min(h, w) // k
            for y in np.linspace(0, h - side, k).astype(int):
                for x in np.linspace(0, w - side, max(k, 2)).astype(int):
                    out.append(cv2.resize(img[y:y + side, x:x + side], (size, size), interpolation=cv2.INTER_AREA))
    return out


def assess(assessor, images: list[np.ndarray], batch: int = 64) -> list[dict]:
    out = []
    for lo in range(0, len(images), batch):
        out += assessor.assess_images(np.stack(images[lo:lo + batch]))
    return out


def holdout_reference(root: Path) -> pd.DataFrame:
    """The held-out train-world frames' familiarity, softmax, correctness and decision (the stages')."""
    roles = pq.read_table(root / "data/predict/obstacle_assessments.parquet",
                          columns=["frame_id", "role", "correct", "decision", "familiar"]).to_pandas()
    fam = pq.read_table(root / "data/encode/obstacle_familiarity.parquet",
                        columns=["frame_id", "familiarity", "msp"]).to_pandas()
    frames = pq.read_table(root / "data/simulate/obstacle_frames.parquet",
                           columns=["frame_id", "world", "path", "step"]).to_pandas()
    d = roles[roles["role"] == "holdout"].merge(fam, on="frame_id").merge(frames, on="frame_id")
    d["group"] = "holdout/" + d["world"] + "/" + d["path"].astype(str)
    return d


def window_flagged(assessor, d: pd.DataFrame) -> float:
    """Share of paths whose window says "unfamiliar environment" within their first WINDOW_FRAMES frames."""
    flagged = []
    for _, g in d.sort_values(["group", "step"]).groupby("group", sort=False):
        w = assessor.stream_window()
        verdicts = [w.update(f)["verdict"] for f in g["familiarity"].head(WINDOW_FRAMES)]
        flagged.append("unfamiliar environment" in verdicts)
    return float(np.mean(flagged))


def summarise(name: str, changes: str, d: pd.DataFrame, ref: pd.DataFrame, assessor, labelled: bool,
              streams: bool) -> dict:
    both = pd.concat([d.assign(shifted=True), ref.assign(shifted=False)], ignore_index=True)
    # positive = the shifted frame; a score that says "familiar" high must rank it low: use −score
    y = both["shifted"].to_numpy()
    fam, msp = -both["familiarity"].to_numpy(), -both["msp"].to_numpy()
    diff = paired_auroc_difference(y, fam, msp, both["group"].to_numpy(), seed=0)
    one = np.ones(len(y))
    passed = d["decision"] == CONTINUE
    r4 = evaluation.r4
    return {
        "world": name, "differs_by": changes, "frames": len(d), "paths": d["group"].nunique(),
        "accuracy": r4(d["correct"].mean()) if labelled else None,
        "holdout_accuracy": r4(ref["correct"].mean()),
        "unfamiliar_share": r4((~d["familiar"]).mean()),
        "holdout_unfamiliar_share": r4((~ref["familiar"]).mean()),
        "auroc_familiarity": r4(weighted_auroc(y, fam, one)[0]),
        "auroc_msp": r4(weighted_auroc(y, msp, one)[0]),
        "familiarity_minus_msp": diff.get("mean"), "ci_low": diff.get("ci_low"), "ci_high": diff.get("ci_high"),
        "window10_unfamiliar_paths": r4(window_flagged(assessor, d)) if streams else None,
        "holdout_window10_unfamiliar_paths": r4(window_flagged(assessor, ref)) if streams else None,
        "continue_share": r4(passed.mean()),
        "accuracy_on_continue": r4(d.loc[passed, "correct"].mean()) if labelled and passed.any() else None,
        **(failure_prediction(d) if labelled else {}),
    }


def failure_prediction(d: pd.DataFrame) -> dict:
    """Within the world: right vs wrong frames by the competency predictor's raw score and by the
    softmax (the predict stage's metrics, on these frames), the difference over paths, and ECE."""
    correct = d["correct"].to_numpy(bool)
    m = evaluation.failure_scores(correct, {"competency": d["competency_score"].to_numpy(), "msp": d["msp"].to_numpy()},
                                  {"competency": d["expected_accuracy"].to_numpy()})
    diff = evaluation.paired_difference(correct, d["competency_score"].to_numpy(), d["msp"].to_numpy(),
                                        d["group"].to_numpy())
    return {"errors": int((~correct).sum()), "failure_auroc_competency": m["competency"]["auroc"],
            "failure_auroc_msp": m["msp"]["auroc"], "failure_competency_minus_msp": diff.get("mean"),
            "failure_ci_low": diff.get("ci_low"), "failure_ci_high": diff.get("ci_high"),
            "ece_expected_accuracy": m["competency"]["ece"], "mean_expected_accuracy": round(float(
                d["expected_accuracy"].mean()), 4)}


def frame_table(answers: list[dict], meta: pd.DataFrame | None, prefix: str) -> pd.DataFrame:
    d = pd.DataFrame({"familiarity": [a["familiarity"] for a in answers],
                      "msp": [max(a["p_blocked"], 1 - a["p_blocked"]) for a in answers],
                      "familiar": [bool(a["familiar"]) for a in answers],
                      "competency_score": [a["competency_score"] for a in answers],
                      "expected_accuracy": [a["expected_accuracy"] for a in answers],
                      "decision": [a["decision"] for a in answers],
                      "ml_blocked": [a["ml_decision"] == "blocked" for a in answers]})
    if meta is None:                       # photographs: no truth, one group per crop
        d["group"], d["step"], d["correct"] = [f"{prefix}/{i}" for i in range(len(d))], 0, np.nan
        return d
    d["group"] = prefix + "/" + meta["path"].astype(str).to_numpy()
    d["step"] = meta["step"].to_numpy()
    d["correct"] = (d["ml_blocked"] == meta["blocked"].to_numpy()).astype(float)
    return d


def adaptation(root: Path, images: list[np.ndarray], d: pd.DataFrame, n_paths: int) -> dict:
    """Ingest ``n_paths`` of the world's paths (seeded choice) with their outcomes into a fresh store;
    the other paths' familiar share, passes and accuracy on passes before and after."""
    from stages.online.assessor import OnlineAssessor

    groups = np.random.default_rng(0).permutation(np.sort(d["group"].unique()))
    seen = d["group"].isin(groups[:n_paths]).to_numpy()
    rest = d[~seen]
    with tempfile.TemporaryDirectory() as tmp:
        a = OnlineAssessor(root, Path(tmp) / "store.sqlite")
        for i in np.flatnonzero(seen):
            a.ingest(images[i], bool(d["correct"].iloc[i]), "scripts/unseen_shifts.py")
        after = assess(a, [images[i] for i in np.flatnonzero(~seen)])
    familiar = np.array([x["familiar"] for x in after])
    passed = np.array([x["decision"] == CONTINUE for x in after])
    # the ablation of the analyzer's ingested-outcome gate, on the same answers: its reason removed
    passed_no_gate = np.array([not (set(x["reasons"]) - {INGESTED_REASON}) for x in after])
    correct = rest["correct"].to_numpy(bool)
    before_passed = (rest["decision"] == CONTINUE).to_numpy()
    # accuracy on passed frames with the gate minus without it, paired by path (95 % interval)
    on_passed = lambda y, m: float(y[m].mean()) if m.any() else None  # noqa: E731
    gain = paired_difference(on_passed, correct, passed, passed_no_gate, rest["group"].to_numpy(), seed=0)
    r4 = evaluation.r4
    acc = lambda m: r4(correct[m].mean()) if m.any() else None  # noqa: E731
    return {"adapt_ingested_frames": int(seen.sum()), "adapt_other_frames": int((~seen).sum()),
            "adapt_familiar_before": r4(rest["familiar"].mean()), "adapt_familiar_after": r4(familiar.mean()),
            "adapt_with_history_after": r4(np.mean([x["historical_accuracy"] is not None for x in after])),
            "adapt_continue_before": r4(before_passed.mean()), "adapt_continue_after": r4(passed.mean()),
            "adapt_accuracy_on_continue_before": acc(before_passed), "adapt_accuracy_on_continue_after": acc(passed),
            "adapt_continue_after_no_gate": r4(passed_no_gate.mean()),
            "adapt_accuracy_on_continue_after_no_gate": acc(passed_no_gate),
            **{f"adapt_gate_accuracy_gain{k}": gain.get(v) for k, v in (("", "mean"), ("_ci_low", "ci_low"),
                                                                        ("_ci_high", "ci_high"))}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=Path("."), help="the checkout whose data/ holds the artifacts")
    ap.add_argument("--paths", type=int, default=60, help="paths per rendered world (default %(default)s)")
    ap.add_argument("--adapt-paths", type=int, default=10,
                    help="paths of each rendered world ingested with their outcomes (default %(default)s; 0: none)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.paths < 1 or not 0 <= args.adapt_paths < args.paths:
        ap.error("--paths must be ≥ 1 and --adapt-paths in [0, --paths)")
    from stages.online.assessor import OnlineAssessor, decode_image

    params = load_params(ObstacleWorldParams, "simulate.obstacles", args.root / "params.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        assessor = OnlineAssessor(args.root, Path(tmp) / "store.sqlite")   # an empty store: the stages' bank only
        ref = holdout_reference(args.root)
        rows = []
        for name, (changes, fields) in worlds(params).items():
            frames = render_world(params, fields, args.paths)
            images = [decode_image(p, assessor.image_size) for p in frames["png"]]
            d = frame_table(assess(assessor, images), frames, name)
            rows.append(summarise(name, changes, d, ref, assessor, labelled=True, streams=True)
                        | (adaptation(args.root, images, d, args.adapt_paths) if args.adapt_paths else {}))
            print(rows[-1], flush=True)
        crops = photo_crops(assessor.image_size)
        d = frame_table(assess(assessor, crops), None, "photographs")
        rows.append(summarise("photographs", "real photographs (scikit-learn's china.jpg, flower.jpg), square crops",
                              d, ref, assessor, labelled=False, streams=False))
        print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".csv.tmp")
    table.to_csv(tmp_out, index=False)
    os.replace(tmp_out, args.out)          # a killed run leaves the previous table, not half of one
    print(table.drop(columns=["differs_by"]).to_string(index=False))
    print(f"→ {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
