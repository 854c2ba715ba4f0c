"""Benchmark of the cluster stage's heavy steps on synthetic recordings of the real size.

N games of 100–500 steps (mean ≈ 300) × 702 sparse ReLU-like activations (the last 2 tanh-like, in
[−1, 1]) with planted kinds, fed through the same functions the stage calls: behaviour assembly,
commitment, PCA + UMAP and the k sweep (the clusterer), the actions' UMAP. Prints the seconds of each.

    nice -n 10 .venv/bin/python -m benchmarks.cluster --games 5000 [--parquet]

``--parquet`` first writes the synthetic activations as the record stage does (one row group per
game, float16) to a temp file and streams them back with the stage's reader, so reading counts too.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from stages import artifacts
from stages.cluster.behaviours import assemble
from stages.cluster.commitment import commitments
from stages.cluster.core import make_clusterer, make_embedder
from stages.params import ClusterPursuitParams

DIM = 702
KINDS = 8


def synthetic_games(n: int, seed: int = 0):
    """(game_id, steps × 702 float16) pairs with KINDS planted activation patterns."""
    rng = np.random.default_rng(seed)
    bases = rng.random((KINDS, DIM)) < 0.05                        # which channels each kind uses
    lengths = rng.integers(100, 501, n)
    kinds = rng.integers(0, KINDS, n)
    for gid in range(n):
        T, k = int(lengths[gid]), int(kinds[gid])
        r = np.random.default_rng((seed, gid))
        t = np.linspace(0, 1, T, dtype=np.float32)[:, None]
        m = np.zeros((T, DIM), np.float32)
        on = np.flatnonzero(bases[k])
        m[:, on] = np.maximum(np.sin(np.pi * (t * (1 + k % 3) + on / DIM)) + 0.3 * r.standard_normal((T, on.size),
                                                                                                     np.float32), 0)
        m[:, -2:] = np.tanh(r.standard_normal((T, 2), np.float32) + (k - KINDS / 2) / KINDS)
        yield gid, m.astype(np.float16)


def synthetic_actions(n: int, seed: int = 0):
    rng = np.random.default_rng(seed + 1)
    for gid in range(n):
        T = int(rng.integers(100, 501))
        yield gid, np.tanh(rng.standard_normal((T, 2)))


def write_parquet(n: int, path: Path) -> None:
    from stages.schemas import PURSUIT_ACTIVATIONS_SCHEMA

    with artifacts.table_writer(path, PURSUIT_ACTIVATIONS_SCHEMA) as w:
        for gid, m in synthetic_games(n):
            flat = pa.array(m.ravel(), type=pa.float16())
            w.write_table(pa.table({"game_id": np.full(len(m), gid, np.int64), "step": np.arange(len(m), dtype=np.int32),
                                    "activations": pa.FixedSizeListArray.from_arrays(flat, DIM)},
                                   schema=PURSUIT_ACTIVATIONS_SCHEMA.arrow))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--games", type=int, default=5000)
    ap.add_argument("--parquet", action="store_true", help="stream the activations from a Parquet file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    p = ClusterPursuitParams()
    n = args.games
    outcomes = np.random.default_rng(3).choice(["win", "timeout_loss", "max_dist_loss"], n, p=[0.5, 0.3, 0.2])
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.parquet:
            from stages.cluster.pursuit.io import iter_activations

            path = Path(tmp) / "acts.parquet"
            t = time.perf_counter()
            write_parquet(n, path)
            times["write synthetic parquet (not in the stage)"] = time.perf_counter() - t
            source = lambda: iter_activations(path)  # noqa: E731
        else:
            source = lambda: synthetic_games(n)  # noqa: E731
            t = time.perf_counter()
            for _ in synthetic_games(n):
                pass
            times["generate synthetic games (included below)"] = time.perf_counter() - t
        t = time.perf_counter()
        b = assemble(source(), p.behaviours.length, p.behaviours.method, 500)
        times["behaviour assembly"] = time.perf_counter() - t
        t = time.perf_counter()
        c = p.commitment
        commitments(source(), c.horizon_step, c.signed_channels, c.signed_mode, c.signed_shift)
        times["commitment"] = time.perf_counter() - t
    clusterer = make_clusterer(p.embedding, p.k, p.seed).fit(b.X, outcomes)
    times["PCA + UMAP (behaviours)"] = clusterer.timings_["umap_s"]
    times[f"k sweep ({p.k.k_min}..{p.k.k_max})"] = clusterer.timings_["k_sweep_s"]
    acts = assemble(synthetic_actions(n), p.behaviours.length, p.behaviours.method, 500)
    t = time.perf_counter()
    make_embedder(p.embedding, p.seed).fit(acts.X)
    times["UMAP (actions)"] = time.perf_counter() - t
    print(f"cluster benchmark: {n} synthetic games × ~300 steps × {DIM}, behaviours {b.X.shape}, "
          f"k = {clusterer.n_clusters_}")
    for k, v in times.items():
        print(f"  {k:45s} {v:8.1f} s")
    print(f"  {'total (stage steps)':45s} {sum(v for k, v in times.items() if 'synthetic' not in k):8.1f} s")


if __name__ == "__main__":
    main()
