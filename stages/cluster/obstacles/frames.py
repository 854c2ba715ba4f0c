"""The obstacle classifier's behaviours → strategies (Chapter 4 §4): the steps of cluster_obstacles.

The obstacle front end of the generic clusterer: one item = one frame, its behaviour the 4096
post-ReLU penultimate activations, its outcome the classifier's performance (correct / incorrect).
The clusterer (PCA → UMAP → k-means, k by elbow + outcome homogeneity) is fitted on a seeded sample
of the fit split and assigns every frame (held-out, test world, faults) by its out-of-sample
transform — the strategy the online system must predict.

Reads data/record/obstacle_activations.parquet, data/simulate/obstacle_frames.parquet (labels and
the gallery's images), data/encode/obstacle_memory_bank.parquet and params.yaml cluster.obstacles.
Writes data/cluster/obstacle_strategies.parquet (every frame's embedding and strategy),
data/cluster/obstacle_clusterer.joblib, data/cluster/obstacle_memory_bank.parquet (the memory bank
with its strategy column filled), data/cluster/obstacle_gallery/ (one contact sheet per strategy),
metrics/cluster_obstacles.json and plots/cluster_obstacles/ (Figures 45–48 and CSV series).
"""
from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from stages import artifacts
from stages.cluster import core, figures
from stages.cluster.embedding import separability
from stages.cluster.strategies import StrategyClusterer, weighted_outcome_entropy
from stages.encode.bank import bank_schema
from stages.params import ClusterObstacleParams
from stages.record.recording import read_obstacle_recording
from stages.simulate.camera import decode_png
from stages.simulate.frames import FRAMES_SCHEMA

log = logging.getLogger(__name__)
OUT = artifacts.DATA_DIR / "cluster"
PLOTS = artifacts.PLOTS_DIR / "cluster_obstacles"
CLUSTERER = OUT / "obstacle_clusterer.joblib"
GALLERY = OUT / "obstacle_gallery"
FRAMES = "simulate/obstacle_frames"
BANK_IN = "encode/obstacle_memory_bank"
BANK_OUT = "cluster/obstacle_memory_bank"
STRATEGIES = "cluster/obstacle_strategies"
OUTCOMES = ("correct", "incorrect")
SPLITS = ("fit", "val", "test", "fault")
STRATEGIES_SCHEMA = artifacts.Schema("obstacle_strategies", 1, pa.schema([
    pa.field("frame_id", pa.int64(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("world", pa.string(), nullable=False),
    pa.field("property", pa.string(), nullable=False),
    pa.field("fitted", pa.bool_(), nullable=False),          # in the sample the clusterer was fitted on
    pa.field("x", pa.float32(), nullable=False),
    pa.field("y", pa.float32(), nullable=False),
    pa.field("strategy", pa.int32(), nullable=False),
    pa.field("strategy_label", pa.string(), nullable=False),
    pa.field("correct", pa.bool_(), nullable=False),
]))


@dataclass
class FrameStrategies:
    """The fitted clusterer and every frame's embedding and strategy."""

    clusterer: StrategyClusterer
    fitted: np.ndarray        # (n,) bool: rows of the fit sample
    embedding: np.ndarray     # (n, n_components)
    strategy: np.ndarray      # (n,) int


def fit_sample(split: np.ndarray, rows: int, seed: int) -> np.ndarray:
    """A seeded, sorted sample of at most ``rows`` fit-split rows (the clusterer's training items)."""
    fit = np.flatnonzero(np.asarray(split) == "fit")
    if fit.size == 0:
        raise ValueError("cluster_obstacles: the recording has no fit-split frames")
    if fit.size <= rows:
        return fit
    return np.sort(np.random.default_rng(seed).choice(fit, rows, replace=False))


def cluster_frames(acts: np.ndarray, split: np.ndarray, correct: np.ndarray,
                   params: ClusterObstacleParams) -> FrameStrategies:
    """Fit the generic clusterer on a fit-split sample (outcome = correct / incorrect), assign every frame."""
    idx = fit_sample(split, params.fit_rows, params.seed)
    outcome = np.where(np.asarray(correct, bool), "correct", "incorrect")
    clusterer = core.make_clusterer(params.embedding, params.k, params.seed).fit(acts[idx], outcome[idx])
    fitted = np.zeros(len(acts), bool)
    fitted[idx] = True
    emb = np.zeros((len(acts), clusterer.embedding_.shape[1]), np.float32)
    emb[idx] = clusterer.embedding_
    rest = np.flatnonzero(~fitted)
    if rest.size:
        emb[rest] = clusterer.transform(acts[rest])
    strategy = np.empty(len(acts), np.int64)
    strategy[idx] = clusterer.labels_
    if rest.size:
        strategy[rest] = clusterer.predict_embedded(emb[rest])
    return FrameStrategies(clusterer, fitted, emb, strategy)


def strategy_names(lift_props: pd.DataFrame, lift_labels: pd.DataFrame, accuracy: dict[int, float],
                   min_lift: float) -> dict[int, str]:
    """A short name per strategy: its most over-represented property and expert label (lift ≥
    ``min_lift`` and carried by at least a tenth of the strategy's frames, so a rare category cannot
    name it; ties broken by count), else "mixed"."""
    names = {}
    for s in sorted(accuracy):
        parts = []
        for table in (lift_props, lift_labels):
            t = table[(table["strategy"] == s) & (table["lift"] >= min_lift)
                      & (table["p_category_given_strategy"] >= 0.1)]
            if len(t):
                parts.append(str(t.sort_values(["lift", "n"], ascending=False).iloc[0]["category"]))
        names[s] = " · ".join(parts) if parts else "mixed"
    return names


def fill_bank_strategies(bank: pa.Table, frame_ids: np.ndarray, strategy: np.ndarray) -> pa.Table:
    """The memory bank with its strategy column set from the frames' strategies (by frame id)."""
    pos = pd.Index(frame_ids).get_indexer(bank.column("frame_id").to_numpy())
    if (pos < 0).any():
        raise artifacts.ArtifactError(f"{artifacts.artifact_path(BANK_IN)}: {(pos < 0).sum()} stored frames are "
                                      "not in the recording (rerun encode_obstacles)")
    i = bank.schema.get_field_index("strategy")
    return bank.set_column(i, bank.schema.field(i), pa.array(strategy[pos].astype(np.int32), pa.int32()))


def contact_sheet(images: list[np.ndarray], title: str, cols: int = 4):
    """A grid of frames (a strategy's gallery page)."""
    import matplotlib.pyplot as plt

    rows = max(1, -(-len(images) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2 * cols, 2 * rows + 0.4), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img in zip(axes.ravel(), images):
        ax.imshow(img)
    fig.suptitle(title, fontsize=9)
    return fig


def write_gallery(picks: dict[int, list[int]], names: dict[int, str], root: Path = GALLERY) -> int:
    """One contact-sheet PNG per strategy; built beside ``root``, then swapped in (no half gallery)."""
    ids = sorted({i for v in picks.values() for i in v})
    table = artifacts.read(FRAMES, FRAMES_SCHEMA, columns=["frame_id", "png"]) if ids else None
    png = {}
    if table is not None:
        keep = table.filter(pc.is_in(table.column("frame_id"), pa.array(ids, pa.int64())))
        png = dict(zip(keep.column("frame_id").to_pylist(), keep.column("png").to_pylist()))
    tmp = root.with_name(f".{root.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for s, fids in picks.items():
        slug = names[s].replace(" · ", "_").replace(" ", "-")
        fig = contact_sheet([decode_png(png[f]) for f in fids], f"strategy {s}: {names[s]}")
        artifacts.save_figure(fig, tmp / f"strategy_{s:02d}_{slug}.png")
    shutil.rmtree(root, ignore_errors=True)
    tmp.rename(root)
    return len(picks)


def r4(x) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), 4)


@dataclass
class StrategyNames:
    """What each strategy gathers on the fit split: its properties (Figure 47) and expert labels (Figure
    48) by lift, its accuracy, and the name made of them."""

    names: dict[int, str]
    lift_props: pd.DataFrame
    label_counts: pd.DataFrame
    accuracy: dict[int, float]


def read_inputs() -> tuple[pd.DataFrame, np.ndarray, list]:
    """The recording (metadata, activations) and each frame's expert labels, checked by frame id."""
    meta, acts = read_obstacle_recording()
    labels = artifacts.read(FRAMES, FRAMES_SCHEMA, columns=["frame_id", "labels"])
    if not np.array_equal(labels.column("frame_id").to_numpy(), meta["frame_id"].to_numpy()):
        raise artifacts.ArtifactError(f"{artifacts.artifact_path(FRAMES)}: frame ids do not match the recording "
                                      "(rerun record_obstacles)")
    return meta, acts, labels.column("labels").to_pylist()


def name_strategies(fs: FrameStrategies, meta: pd.DataFrame, expert: list, fit: np.ndarray,
                    min_lift: float) -> StrategyNames:
    """Name every strategy from the ``fit`` frames only (``mixed`` where nothing stands out)."""
    s, correct = fs.strategy, meta["correct"].to_numpy()
    lift_props = core.lift_table(s[fit], meta["property"].to_numpy()[fit])
    fit_labels = [x for x, f in zip(expert, fit) if f]
    lift_labels = core.lift_table(s[fit], fit_labels)
    acc = {int(k): float(correct[fit & (s == k)].mean()) for k in np.unique(s[fit])}
    names = strategy_names(lift_props, lift_labels, acc, min_lift)
    for k in range(fs.clusterer.n_clusters_):
        names.setdefault(k, "mixed")
    return StrategyNames(names, lift_props, core.crosstab_counts(s[fit], fit_labels), acc)


def strategies_table(meta: pd.DataFrame, fs: FrameStrategies, names: dict[int, str]) -> pd.DataFrame:
    """Every frame's embedding and strategy (the rows of data/cluster/obstacle_strategies.parquet)."""
    s = fs.strategy
    return pd.DataFrame({"frame_id": meta["frame_id"].astype(np.int64), "split": meta["split"].to_numpy(),
                         "world": meta["world"], "property": meta["property"], "fitted": fs.fitted,
                         "x": fs.embedding[:, 0], "y": fs.embedding[:, 1 % fs.embedding.shape[1]],
                         "strategy": s.astype(np.int32), "strategy_label": [names[int(k)] for k in s],
                         "correct": meta["correct"].to_numpy().astype(bool)})


def write_bank_with_strategies(frame_ids: np.ndarray, strategy: np.ndarray) -> None:
    """The encoder's memory bank with its strategy column filled, under the bank's own run params."""
    bank_path = artifacts.artifact_path(BANK_IN)
    sch = pq.read_schema(bank_path)
    bschema = bank_schema(sch.field("topics").type.list_size, sch.field("layout").type.list_size)
    bank = artifacts.read(BANK_IN, bschema)
    artifacts.write(fill_bank_strategies(bank, frame_ids, strategy), BANK_OUT, bschema,
                    artifacts.read_params(bank_path))


def write_figures(frame: pd.DataFrame, fs: FrameStrategies, named: StrategyNames, fit: np.ndarray,
                  seed: int) -> None:
    """Figures 44–48 and their CSV series, from the ``fit`` frames (the embedding sample: all frames)."""
    c, s, names = fs.clusterer, fs.strategy, named.names
    outcome = np.where(frame["correct"].to_numpy(), "correct", "incorrect")
    elbow = pd.DataFrame(c.sweep_)
    summary = core.outcome_shares(s[fit], outcome[fit], OUTCOMES).assign(
        label=lambda d: [names[int(k)] for k in d["strategy"]])
    artifacts.write_csv(elbow, PLOTS / "elbow.csv")
    artifacts.write_csv(summary, PLOTS / "strategies.csv")
    artifacts.write_csv(named.lift_props, PLOTS / "strategy_property_lift.csv")
    artifacts.write_csv(named.label_counts.reset_index(), PLOTS / "strategy_label_counts.csv")
    sample = frame.sample(n=min(len(frame), 4000), random_state=seed).sort_index()
    artifacts.write_csv(sample.assign(strategy=sample["strategy"].astype(str))[["frame_id", "split", "x", "y",
                                                                                "strategy", "correct"]],
                        PLOTS / "embedding.csv")
    artifacts.save_figure(figures.elbow(elbow), PLOTS / "fig44_elbow.png")
    artifacts.save_figure(figures.embedding_by_strategy(fs.embedding[fit], s[fit], c.cluster_centers_, names),
                          PLOTS / "fig45_embedding_by_strategy.png")
    artifacts.save_figure(figures.embedding_by_outcome(fs.embedding[fit], outcome[fit],
                                                       "fit frames by performance"),
                          PLOTS / "fig46_embedding_by_performance.png")
    artifacts.save_figure(figures.lift_heatmap(named.lift_props), PLOTS / "fig47_strategy_property_lift.png")
    artifacts.save_figure(figures.count_heatmap(named.label_counts), PLOTS / "fig48_strategy_label_counts.png")


def cluster_metrics(fs: FrameStrategies, named: StrategyNames, split: np.ndarray, correct: np.ndarray,
                    params: ClusterObstacleParams, n_sheets: int) -> dict:
    """metrics/cluster_obstacles.json: k and how it was chosen, the embedding's separability of
    correct vs incorrect (on the fitted sample), the strategies per split and each strategy's accuracy."""
    c, s, names = fs.clusterer, fs.strategy, named.names
    fit = split == "fit"
    outcome = np.where(correct, "correct", "incorrect")
    sep = separability(fs.embedding[fs.fitted], outcome[fs.fitted], params.knn_neighbors, params.cv_folds,
                       params.seed)
    per_split = {}
    for name in SPLITS:
        m = split == name
        if m.any():
            per_split[name] = {"frames": int(m.sum()),
                               "strategies_used": int(len(np.unique(s[m]))),
                               "largest_strategy_share": r4(np.bincount(s[m]).max() / m.sum())}
    return {
        "frames": int(len(s)), "fit_sample": int(fs.fitted.sum()),
        "k": {"chosen": int(c.n_clusters_), "knee": int(c.knee_),
              "elbow_candidates": [int(k) for k in c.elbow_candidates_], "forced": bool(params.k.force_k),
              "outcome_entropy": r4(weighted_outcome_entropy(c.labels_, outcome[fs.fitted]))},
        "separability_correct": {k: r4(v) for k, v in sep.items()},
        "splits": per_split,
        "strategies": {f"s{k:02d}": {
            "label": names[k], "fit_frames": int((fit & (s == k)).sum()), "fit_accuracy": r4(named.accuracy.get(k)),
            "val_accuracy": r4(correct[(split == "val") & (s == k)].mean()) if ((split == "val") & (s == k)).any() else None,
            "test_share": r4(((split == "test") & (s == k)).sum() / max(1, (split == "test").sum())),
        } for k in range(c.n_clusters_)},
        "gallery_sheets": n_sheets,
    }
