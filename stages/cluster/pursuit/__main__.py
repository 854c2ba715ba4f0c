"""Stage cluster_pursuit: the pursuit agent's behaviours → strategies, descriptors and commitment.

Reads data/record/pursuit_activations.parquet (702 actor activations per decision, one row group per
game), data/record/pursuit_games.parquet and data/record/pursuit_steps.parquet (of the policy in
``cluster.pursuit.policy``) and params.yaml (cluster.pursuit, simulate.pursuit.game). Writes
data/cluster/pursuit_strategies.parquet, data/cluster/pursuit_commitment.parquet,
data/cluster/pursuit_clusterer.joblib (the fitted :class:`~stages.cluster.strategies.StrategyClusterer`,
joblib being scikit-learn's own persistence format), data/cluster/pursuit_gallery/ (one folder per
strategy), data/cluster/pursuit_timings.json (wall-clock seconds, kept out of the metrics),
metrics/cluster_pursuit.json and plots/cluster_pursuit/ (CSV series and Figures 17–21, 23–25).
"""
from __future__ import annotations

import logging
import time

import pyarrow as pa

from stages import artifacts
from stages.cluster import core
from stages.cluster.pursuit import figures as pursuit_figures
from stages.cluster.pursuit import io as pursuit_io
from stages.cluster.core import gallery_picks
from stages.cluster.pursuit.analysis import introspect
from stages.cluster.pursuit.io import load_recordings
from stages.params import ClusterPursuitParams, GameParams, TrainPursuitParams, load_params, to_dict
from stages.schemas import COMMITMENT_SCHEMA, STRATEGIES_SCHEMA

log = logging.getLogger(__name__)
OUT = artifacts.DATA_DIR / "cluster"
PLOTS = artifacts.PLOTS_DIR / "cluster_pursuit"
GALLERY = OUT / "pursuit_gallery"
CLUSTERER = OUT / "pursuit_clusterer.joblib"
TIMINGS = OUT / "pursuit_timings.json"


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(ClusterPursuitParams, "cluster.pursuit")
    game = load_params(GameParams, "simulate.pursuit.game")
    meta = {"cluster": to_dict(params), "game": to_dict(game)}
    timings = {}

    transform = load_params(TrainPursuitParams, "train.pursuit").obs_transform
    rec = load_recordings(params, game, transform, timings)
    games = rec.games
    t = time.perf_counter()
    result = introspect(rec.behaviours, rec.actions, games, rec.tracks, rec.commitment_ids, rec.curves, params,
                        rec.inputs, rec.probe)
    timings["introspect_s"] = time.perf_counter() - t
    # wall-clock figures go to their own file, not the metrics: a metrics diff shows only results
    timings = {k: round(v, 2) for k, v in {**result.timings, **timings}.items()}

    artifacts.write(pa.Table.from_pandas(result.strategies, preserve_index=False), "cluster/pursuit_strategies",
                    STRATEGIES_SCHEMA, meta)
    artifacts.write(pa.Table.from_pandas(result.commitment, preserve_index=False).select(COMMITMENT_SCHEMA.arrow.names),
                    "cluster/pursuit_commitment", COMMITMENT_SCHEMA, meta)
    core.save_clusterer(result.clusterer, CLUSTERER)

    pursuit_figures.write_figures(result, games, params, PLOTS)

    t = time.perf_counter()
    summary = result.summary
    picks = gallery_picks(result.strategies, params.gallery_per_strategy, params.seed)
    n_images = pursuit_io.write_gallery(picks, dict(zip(summary["strategy"], summary["label"])), games,
                                        params.policy, game, GALLERY)
    timings["gallery_s"] = round(time.perf_counter() - t, 2)
    result.metrics["gallery_images"] = n_images
    artifacts.write_metrics("cluster_pursuit", result.metrics)
    artifacts.write_json(timings, TIMINGS)
    log.info("k = %d; %d gallery images; timings %s", result.clusterer.n_clusters_, n_images, timings)


if __name__ == "__main__":
    main()
