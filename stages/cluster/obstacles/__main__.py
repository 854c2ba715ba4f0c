"""Stage cluster_obstacles: the obstacle classifier's behaviours → strategies (Chapter 4 §4).

    python -m stages.cluster.obstacles

Reads data/record/obstacle_activations.parquet, data/simulate/obstacle_frames.parquet (labels and
the gallery's images), data/encode/obstacle_memory_bank.parquet and params.yaml cluster.obstacles.
Writes data/cluster/obstacle_strategies.parquet (every frame's embedding and strategy),
data/cluster/obstacle_clusterer.joblib, data/cluster/obstacle_memory_bank.parquet (the memory bank
with its strategy column filled), data/cluster/obstacle_gallery/ (one contact sheet per strategy),
metrics/cluster_obstacles.json and plots/cluster_obstacles/ (Figures 44–48 and CSV series). The
steps are in :mod:`stages.cluster.obstacles.frames`.
"""
from __future__ import annotations

import logging
import time

import pyarrow as pa

from stages import artifacts
from stages.cluster import core
from stages.cluster.obstacles import frames as fr
from stages.params import ClusterObstacleParams, load_params, to_dict

log = logging.getLogger(__name__)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(ClusterObstacleParams, "cluster.obstacles")
    start = time.perf_counter()
    meta, acts, expert = fr.read_inputs()
    split, correct = meta["split"].to_numpy(), meta["correct"].to_numpy()
    fit = split == "fit"
    t = time.perf_counter()
    fs = fr.cluster_frames(acts, split, correct, params)
    cluster_s = time.perf_counter() - t
    named = fr.name_strategies(fs, meta, expert, fit, params.label_min_lift)
    frame = fr.strategies_table(meta, fs, named.names)
    artifacts.write(pa.Table.from_pandas(frame, preserve_index=False), fr.STRATEGIES, fr.STRATEGIES_SCHEMA,
                    {"cluster": to_dict(params)})
    core.save_clusterer(fs.clusterer, fr.CLUSTERER)
    fr.write_bank_with_strategies(frame["frame_id"].to_numpy(), fs.strategy)
    fr.write_figures(frame, fs, named, fit, params.seed)
    t = time.perf_counter()
    picks = core.gallery_picks(frame[fit], params.gallery_per_strategy, params.seed, id_column="frame_id")
    n_sheets = fr.write_gallery(picks, named.names)
    gallery_s = time.perf_counter() - t
    artifacts.write_metrics("cluster_obstacles", fr.cluster_metrics(fs, named, split, correct, params, n_sheets))
    c = fs.clusterer
    timings = {"cluster_s": round(cluster_s, 1), **{k: round(v, 1) for k, v in c.timings_.items()},
               "gallery_s": round(gallery_s, 1), "stage_s": round(time.perf_counter() - start, 1)}
    artifacts.write_json(timings, fr.OUT / "obstacle_timings.json")
    log.info("k = %d (knee %d); %d frames assigned; timings %s", c.n_clusters_, c.knee_, len(frame), timings)


if __name__ == "__main__":
    main()
