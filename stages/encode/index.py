"""Stage encode_index: the memory bank's compact exact index, a derived and rebuildable artifact.

    python -m stages.encode.index

Reads data/cluster/obstacle_memory_bank.parquet (the bank the online service searches, strategies
filled in) and the similarity settings in its metadata; writes data/encode/obstacle_bank_index.npz
(:func:`stages.encode.bank_index.save`: arrays only, no pickles) and metrics/encode_index.json.
The Parquet stays the source of truth: nothing but this stage writes the index, and experiences
ingested online are searched beside it as a delta (:func:`stages.encode.bank_index.familiarity_with_delta`)
until the next run folds them in.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from stages import artifacts
from stages.encode import bank_index, similarity
from stages.encode.bank import path_groups, topic_matrix

log = logging.getLogger(__name__)

BANK = "cluster/obstacle_memory_bank"
INDEX = artifacts.DATA_DIR / "encode" / "obstacle_bank_index.npz"


def build_index(layout: np.ndarray, groups: np.ndarray, correct: np.ndarray, strategies: np.ndarray,
                sim: dict) -> bank_index.CompactBank:
    """The compact index of a bank's rows (``sim``: the bank metadata's eps, blocks and sparse_floor)."""
    bank = similarity.Bank.from_topics(np.asarray(layout, np.float64), float(sim["eps"]), groups,
                                       int(sim["blocks"]), float(sim["sparse_floor"]))
    strategies = np.asarray(strategies, np.int64)
    return bank_index.CompactBank.from_bank(bank, correct=np.asarray(correct, np.float64), strategies=strategies,
                                            n_strategies=int(strategies.max()) + 1 if len(strategies) else 0)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import pyarrow.parquet as pq

    path = artifacts.artifact_path(BANK)
    sim = (artifacts.read_params(path) or {}).get("similarity")
    if not sim:
        raise artifacts.ArtifactError(f"{path}: no similarity settings in its metadata (rerun dvc repro)")
    table = pq.read_table(path, columns=["world", "path", "layout", "correct", "strategy"])
    strategy = table.column("strategy").to_numpy(zero_copy_only=False)
    if np.isnan(strategy.astype(float)).any():
        raise artifacts.ArtifactError(f"{path}: stored experiences without a strategy (rerun cluster_obstacles)")
    groups, _ = path_groups(table.column("world").to_pylist(), table.column("path").to_pylist())
    tic = time.perf_counter()
    index = build_index(topic_matrix(table, "layout"), groups, table.column("correct").to_numpy(), strategy, sim)
    seconds = time.perf_counter() - tic
    bank_index.save(index, INDEX)
    artifacts.write_metrics("encode_index", {"rows": len(index), "index_bytes": int(index.nbytes)})
    artifacts.write_json({"build_s": round(seconds, 2)},          # wall clock: not a metric
                         artifacts.DATA_DIR / "encode" / "index_timings.json")
    log.info("index of %d experiences: %.1f MiB in %.1f s", len(index), index.nbytes / 2**20, seconds)


if __name__ == "__main__":
    main()
