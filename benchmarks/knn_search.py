"""The deep-KNN search (:class:`stages.encode.familiarity.KNNFamiliarity`) against scikit-learn's
brute-force search, in one run on one core: ms per query, lone and in batches, and the largest
difference of the two answers.

The fitted rows are the recorded activations of a seeded sample of fit frames, as the encode stage's
baselines take them (``encode.obstacles.familiarity.max_fit_rows``, ``knn_k``); the queries are
other recorded frames. Without a recording (a fresh clone), rows drawn like ReLU activations.

    python -m benchmarks.knn_search [--queries 200]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from sklearn.neighbors import NearestNeighbors
from sklearn.preprocessing import normalize
from threadpoolctl import threadpool_limits

from stages import artifacts
from stages.encode.familiarity import KNNFamiliarity
from stages.params import EncodeObstacleParams, load_params


def rows(n_fit: int, n_query: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
    """(fitted rows, query rows, where they came from)."""
    from stages.encode.obstacles import ACTIVATIONS
    from stages.record.recording import read_obstacle_recording

    rng = np.random.default_rng(seed)
    if artifacts.artifact_path(ACTIVATIONS).exists():
        meta, acts = read_obstacle_recording(ACTIVATIONS)
        fit = np.flatnonzero(meta["role"].to_numpy() == "fit")
        other = np.flatnonzero(meta["role"].to_numpy() != "fit")
        return (np.asarray(acts[np.sort(rng.choice(fit, min(n_fit, len(fit)), replace=False))], np.float32),
                np.asarray(acts[rng.choice(other, n_query, replace=False)], np.float32), "recorded activations")
    draw = lambda n: np.maximum(rng.normal(size=(n, 4096)), 0).astype(np.float32)   # noqa: E731
    return draw(n_fit), draw(n_query), "synthetic ReLU rows"


def ms_per_query(search, queries: np.ndarray, batch: int) -> float:
    search(queries[:batch])                      # warm-up
    t0 = time.perf_counter()
    for lo in range(0, len(queries), batch):
        search(queries[lo:lo + batch])
    return 1e3 * (time.perf_counter() - t0) / len(queries)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args()
    fp = load_params(EncodeObstacleParams, "encode.obstacles").familiarity
    fitted, queries, source = rows(fp.max_fit_rows, args.queries)
    k = min(fp.knn_k, len(fitted))
    ours = KNNFamiliarity(k=k).fit(fitted)
    library = NearestNeighbors(algorithm="brute", metric="euclidean").fit(normalize(fitted))
    theirs = lambda q: library.kneighbors(normalize(q), n_neighbors=k)[0][:, k - 1]   # noqa: E731
    with threadpool_limits(1):
        diff = float(np.max(np.abs(ours.kth_distance(queries) - theirs(queries))))
        print(f"{len(fitted):,} fitted rows × {fitted.shape[1]} ({source}), k = {k}, one core; "
              f"max |ours − scikit-learn| = {diff:.1e}")
        print("| batch | KNNFamiliarity ms/query | scikit-learn ms/query | ratio |\n|---|---|---|---|")
        for batch in (1, 16):
            a, b = ms_per_query(ours.kth_distance, queries, batch), ms_per_query(theirs, queries, batch)
            print(f"| {batch} | {a:.2f} | {b:.2f} | {b / a:.1f}× |")


if __name__ == "__main__":
    main()
