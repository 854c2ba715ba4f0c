"""Stage encode_obstacles: frames → ORB words → HDP topics; memory bank; environment similarity.

Reads data/simulate/obstacle_frames.parquet, data/record/obstacle_activations.parquet and params.yaml
``encode.obstacles``. Writes data/encode/obstacle_topics.parquet (every frame's topic distribution),
data/encode/obstacle_encoder.npz (the fitted encoder), data/encode/obstacle_memory_bank.parquet (the
train world's experiences), data/encode/obstacle_familiarity.parquet (similar count, min KL,
historical accuracy and the baseline scores per frame), data/encode/obstacle_topic_labels.parquet
(the Element Interpreter's lift table),
data/encode/obstacle_timings.json, metrics/encode_obstacles.json and plots/encode_obstacles/.
"""
from __future__ import annotations

import logging
import time

import numpy as np
import pandas as pd
import pyarrow as pa
import torch

from stages import artifacts
from stages.encode import bank as bank_mod
from stages.encode import experience, figures
from stages.encode import familiarity_report as report
from stages.params import ENVIRONMENT_PROPERTIES, EncodeObstacleParams, load_params, to_dict
from stages.record.recording import read_obstacle_recording
from stages.simulate.frames import FRAMES_SCHEMA
from stages.train.classifier import load_model

log = logging.getLogger(__name__)

FRAMES = "simulate/obstacle_frames"
ACTIVATIONS = "record/obstacle_activations"
OUT = artifacts.DATA_DIR / "encode"
ENCODER = OUT / "obstacle_encoder.npz"
TOPICS = "encode/obstacle_topics"
BANK = "encode/obstacle_memory_bank"
FAMILIARITY = "encode/obstacle_familiarity"
TOPIC_LABELS = "encode/obstacle_topic_labels"
NOVELTY = OUT / "obstacle_novelty.joblib"
CLASSIFIER = artifacts.DATA_DIR / "train" / "obstacle_classifier.pt"
TIMINGS = OUT / "obstacle_timings.json"
PLOTS = artifacts.PLOTS_DIR / "encode_obstacles"
FRAME_COLUMNS = ["frame_id", "world", "path", "step", "property", "fault", "fault_mode", "blocked", "labels", "png"]
LIFT_SCHEMA = artifacts.Schema("obstacle_topic_labels", 1, pa.schema([
    ("topic", pa.int32()), ("label", pa.string()), ("support", pa.int64()), ("topic_high", pa.int64()),
    ("p_label_given_high", pa.float64()), ("p_label", pa.float64()), ("lift", pa.float64()),
]))


def r4(x: float) -> float:
    return round(float(x), 4)


def read_inputs() -> tuple[pd.DataFrame, np.ndarray, list[np.ndarray], list, float]:
    """The recording (metadata, activations), the decoded frames, their expert labels and the mean PNG
    size, checked by frame id."""
    frames = artifacts.read(FRAMES, FRAMES_SCHEMA, columns=FRAME_COLUMNS)
    rec, acts = read_obstacle_recording(ACTIVATIONS)
    if not np.array_equal(rec["frame_id"].to_numpy(), frames.column("frame_id").to_numpy()):
        raise artifacts.ArtifactError(f"{artifacts.artifact_path(ACTIVATIONS)}: frame ids do not match "
                                      f"{artifacts.artifact_path(FRAMES)} (rerun record_obstacles)")
    pngs = frames.column("png").to_pylist()
    images = experience.decode_frames(pngs, frames.column("frame_id").to_pylist())
    meta = rec[["frame_id", "world", "path", "step", "property", "condition", "fault", "fault_mode", "blocked",
                "split", "role", "p_blocked", "predicted_blocked", "correct"]].copy()
    return meta, acts, images, frames.column("labels").to_pylist(), float(np.mean([len(b) for b in pngs]))


def write_topics(meta: pd.DataFrame, enc, topics: np.ndarray, layout: np.ndarray, params: EncodeObstacleParams) -> None:
    """data/encode/obstacle_topics.parquet: every frame's topic mix and block layout."""
    cols = {c: meta[c].to_numpy() for c in ("frame_id", "world", "path", "step", "property", "split", "fault",
                                             "fault_mode")}
    artifacts.write({**cols, "topics": _fixed(topics), "layout": _fixed(layout), "token_count": enc.token_count,
                     "orb_tokens": enc.orb_tokens}, TOPICS, bank_mod.topics_schema(enc.encoder.n_topics, layout.shape[1]),
                    to_dict(params))


def write_bank(meta: pd.DataFrame, fit: np.ndarray, topics: np.ndarray, layout: np.ndarray, labels: list,
               encoder, fam, params: EncodeObstacleParams):
    """data/encode/obstacle_memory_bank.parquet: the ``fit`` frames as experiences (strategy filled by
    cluster_obstacles), with the similarity settings they were stored under. Returns its path."""
    bank_cols = {c: meta[c].to_numpy()[fit] for c in ("frame_id", "world", "path", "step", "property", "split",
                                                       "blocked", "p_blocked", "correct")}
    bank_cols.update(topics=_fixed(topics[fit]), layout=_fixed(layout[fit]), strategy=pa.nulls(int(fit.sum()), pa.int32()),
                     labels=[labels[i] for i in np.flatnonzero(fit)])
    sim = {"kl_threshold": fam.threshold, "eps": params.similarity.eps, "sparse_floor": params.similarity.sparse_floor,
           "kth": params.similarity.kth, "blocks": encoder.blocks}
    return artifacts.write(bank_cols, BANK, bank_mod.bank_schema(encoder.n_topics, layout.shape[1]),
                           bank_mod.bank_metadata(encoder.version_, to_dict(params), sim))


def write_familiarity(f: pd.DataFrame, params: EncodeObstacleParams) -> None:
    """data/encode/obstacle_familiarity.parquet: every frame's familiarity, similar count and scores."""
    artifacts.write({**{c: f[c].to_numpy() for c in f.columns if c != "historical_accuracy"},
                     "historical_accuracy": pa.array(f["historical_accuracy"].to_numpy(), pa.float32(),
                                                     from_pandas=True)},
                    FAMILIARITY, bank_mod.FAMILIARITY_SCHEMA, to_dict(params))


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(EncodeObstacleParams, "encode.obstacles")
    torch.set_num_threads(params.threads)
    start = time.perf_counter()
    meta, acts, images, labels, png_bytes = read_inputs()
    role = meta["role"].to_numpy()
    fit = role == "fit"
    enc = experience.encode_frames(images, role, params)
    # Everything downstream (and the online service) sees the stored float32 values, so offline and
    # online similarity agree to the bit.
    encoder = enc.encoder
    layout = enc.layout.astype(np.float32).astype(np.float64)
    topics = encoder.frame_topics(layout)
    encoder.save(ENCODER)
    write_topics(meta, enc, topics, layout, params)
    fam = experience.assess_familiarity(layout, meta, acts, params, encoder.blocks, enc, images,
                                        classifier_head(CLASSIFIER))
    fam.novelty.encoder_version = encoder.version_
    bank_path = write_bank(meta, fit, topics, layout, labels, encoder, fam, params)
    write_familiarity(fam.frame, params)
    consec, grid, summary = experience.stability(layout, meta, params, encoder.blocks)
    expr, lift, names = experience.interpret(topics, meta, labels, params)
    artifacts.write({c: lift[c].to_numpy() for c in lift.columns}, TOPIC_LABELS, LIFT_SCHEMA, to_dict(params))
    recovery = experience.property_recovery(layout, meta["property"].to_numpy(), role, params.seed, encoder.blocks)
    familiarity = fam.threshold_familiarity(role)     # calibrate frames cross-fitted: their paths set thresholds
    nv = params.novelty
    aggregate, aggregate_table = ((nv.window_aggregate, {}) if nv.window_aggregate != "auto"
                                  else report.choose_window_aggregate(familiarity, meta, nv.online_window))
    windows = report.window_report(familiarity, meta, nv.windows, nv.false_alarm, aggregate, nv.online_window,
                                   meta["p_blocked"].to_numpy(np.float64), topics)
    windows["aggregate"] = {"chosen": aggregate, "frames": nv.online_window, "choose_auroc": aggregate_table,
                            "chosen_on": ["calibrate", *report.CHOOSE_WINDOW_SETS] if aggregate_table else []}
    stream = report.stream_threshold(familiarity, meta, nv.online_window, nv.false_alarm, aggregate)
    fam.novelty.window, fam.novelty.window_aggregate, fam.novelty.window_threshold = nv.online_window, aggregate, stream
    fam.novelty.save(NOVELTY)
    _plots(consec, grid, fam, meta, lift, names, expr, params)
    bank_bytes = bank_path.stat().st_size / max(1, int(fit.sum()))
    artifacts.write_metrics("encode_obstacles", {
        **encode_metrics(enc, role, params, bank_bytes, png_bytes),
        **familiarity_metrics(fam, role, params, windows),
        "stability": {key: r4(v) for key, v in summary.items()},
        "property_from_topics": recovery,
        "interpreter": {"named_topics": int(sum(bool(n) for n in names)),
                        "names": {str(i): n for i, n in enumerate(names) if n}},
    })
    seconds = {**enc.seconds, **fam.seconds, "total": time.perf_counter() - start}
    # timings vary run to run: kept out of the metrics so `dvc metrics diff` shows results only
    artifacts.write_json({k: round(v, 1) for k, v in seconds.items()}, TIMINGS)
    log.info("encode_obstacles done in %.0f s", seconds["total"])


def encode_metrics(enc, role: np.ndarray, params: EncodeObstacleParams, bank_bytes: float, png_bytes: float) -> dict:
    """The encoder's part of metrics/encode_obstacles.json: topics, vocabulary, tokens, likelihood, bytes."""
    encoder, fit = enc.encoder, role == "fit"
    k, width = encoder.n_topics, enc.layout.shape[1]
    return {
        "topics": k,
        "documents": params.topics.documents,
        "layout_blocks": encoder.blocks,
        "vocabulary": encoder.front_end.n_vocab_,
        "tokens_per_frame": {s: round(float(enc.token_count[role == s].mean()), 1) for s in np.unique(role)},
        "frames_without_keypoints": int((enc.orb_tokens == 0).sum()),
        "calibrate_log_likelihood_per_token": r4(enc.held_out_log_likelihood),
        "held_out_perplexity": round(float(np.exp(-enc.held_out_log_likelihood)), 1),
        "bank_experiences": int(fit.sum()),
        "bytes_per_experience": round(bank_bytes, 1),
        "topic_bytes_per_experience": 4 * (k + width),
        "compression_png_over_stored": round(png_bytes / bank_bytes, 1),
    }


def familiarity_metrics(fam, role: np.ndarray, params: EncodeObstacleParams, windows: dict) -> dict:
    """The familiarity part: similarity, detection AUROCs (chosen on choose roles, reported apart), the
    chosen model, paired differences, windows, the fault headline."""
    f = fam.frame
    return {
        "similarity": {"kl_threshold": r4(fam.threshold), "eps": params.similarity.eps,
                       "threshold_chosen_on": "calibrate" if params.similarity.kl_threshold == 0 else "params",
                       "median_similar": {s: float(np.median(f["similar_count"][role == s])) for s in np.unique(role)},
                       "historical_accuracy_auroc": fam.historical_auroc},
        "familiarity": {task: _detection_metrics(scores) for task, scores in fam.detection.items() if task != "choose"},
        "familiarity_choose": {task: _detection_metrics(scores) for task, scores in fam.detection["choose"].items()},
        "familiarity_model": {"channels": list(fam.novelty.channels), "rule": fam.novelty.rule,
                              "reference_regions": fam.novelty.n_regions,
                              "regions_objective": _regions_objective(fam.selection_table),
                              "threshold": r4(fam.novelty.threshold),
                              "chosen_on": ["calibrate", "shift", "fault_calibrate"],
                              "unfamiliar_share": {r: r4(1 - f["familiar"].to_numpy()[role == r].mean())
                                                   for r in np.unique(role)}},
        "familiarity_paired": fam.paired,
        "familiarity_window": _round_tree(windows),
        "fault_headline": fam.headline,
    }


def _regions_objective(table: list[dict]) -> dict:
    """The choose-role objective of each candidate count of reference regions' selected channels."""
    return {str(row["regions"]): r4(row["objective"]) for row in table if row.get("selected")}


def _detection_metrics(scores: dict) -> dict:
    return {score: {m: r4(v) if isinstance(v, float) else v for m, v in d.items()
                    if m in ("auroc", "fpr_at_95_tpr", "n_in", "n_out")} for score, d in scores.items()}


def _round_tree(d):
    if isinstance(d, dict):
        return {k: _round_tree(v) for k, v in d.items()}
    return r4(d) if isinstance(d, float) else d


def classifier_head(path) -> tuple[np.ndarray, np.ndarray]:
    """The classifier's last layer (W, b): its logits are W · penultimate + b."""
    fc8 = load_model(path).classifier.fc8
    return fc8.weight.detach().numpy().astype(np.float64), fc8.bias.detach().numpy().astype(np.float64)


def _fixed(matrix: np.ndarray) -> pa.FixedSizeListArray:
    m = np.ascontiguousarray(matrix, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(m.reshape(-1)), m.shape[1])


def _plots(consec, grid, fam, meta, lift, names, expr, params) -> None:
    PLOTS.mkdir(parents=True, exist_ok=True)
    artifacts.write_csv(consec, PLOTS / "consecutive_kl.csv")
    artifacts.write_csv(grid, PLOTS / "property_kl_grid.csv")
    rng = np.random.default_rng(params.seed)
    lengths = consec.groupby("sequence").size()
    whole = lengths.index[lengths == lengths.max()].to_numpy()      # paths with no fault: every step
    seqs = list(rng.choice(whole, min(params.consistency.example_paths, len(whole)), replace=False))
    artifacts.save_figure(figures.consecutive_figure(consec, seqs, "Figure 35: frame-to-frame KL along two healthy paths"),
                          PLOTS / "fig35_consecutive_kl.png")
    artifacts.save_figure(figures.grid_figure(grid, ENVIRONMENT_PROPERTIES,
                                              "Figure 37: mean KL between frames of two properties"),
                          PLOTS / "fig37_property_kl.png")
    role = meta["role"].to_numpy()
    counts = {s: fam.frame["similar_count"].to_numpy()[role == s] for s in ("holdout", "test", "fault_holdout")
              if (role == s).any()}
    artifacts.save_figure(figures.familiarity_figure(counts, "Similar experiences per frame"),
                          PLOTS / "similar_counts.png")
    rows = []
    tasks = {**{t: v for t, v in fam.detection.items() if t != "choose"}, **fam.detection["choose"]}
    for task, scores in tasks.items():
        for score, d in scores.items():
            rows.append({"task": task, "role": "choose" if task in fam.detection["choose"] else "report",
                         "score": score, "auroc": d["auroc"], "fpr_at_95_tpr": d["fpr_at_95_tpr"]})
    artifacts.write_csv(pd.DataFrame(rows), PLOTS / "familiarity_auroc.csv")
    artifacts.write_csv(pd.DataFrame(fam.selection_table), PLOTS / "novelty_channel_selection.csv")
    artifacts.write_csv(fam.ablation, PLOTS / "novelty_ablation.csv")
    artifacts.write_csv(pd.DataFrame(fam.threshold_table), PLOTS / "threshold_choice.csv")
    top = lift.groupby("topic").head(params.interpreter.top_labels)
    artifacts.write_csv(top, PLOTS / "fig39_topic_labels.csv")
    artifacts.write_csv(pd.DataFrame({"topic": range(len(names)), "name": names, "train_mean": expr.mean,
                                      "train_std": expr.std}), PLOTS / "topics.csv")


if __name__ == "__main__":
    main()
