"""Benchmark of the memory bank's similarity search from 100k to 10 M stored experiences (prints
figures; writes plots/benchmarks/similarity_scale.csv; nothing is asserted).

* answers: every recorded frame (``--topics``: the topic layouts, with the stage's own-path
  exclusion) against the stage's bank (``--bank``) and against it replicated with jitter to 100k:
  the compact path (what :func:`similarity.familiarity` now runs) vs the dense one
  (:func:`similarity.familiarity_dense`, today's): similar counts identical?, the largest |ΔKL| of
  the min and k-th KL, historical accuracy and strategy counts identical?
* latency, one query at a time on one thread, at each ``--sizes`` (100k: the bank replicated as
  benchmarks/encode.py does; 1 M and 10 M: rows drawn from the bank with the same ±10 % jitter):
  dense (today's) vs compact vs the index form (compact with tile totals, as a stage would build
  it), the ratios measured in the same run; build seconds and bytes;
* at 1 M and past it, FAISS (``--faiss``: flat, ivf, ivf_sq8) for the 50 nearest: build seconds,
  bytes, ms per query, recall@50 against the exact 50 nearest, and its range-search similar count
  against the exact one.

    python -m benchmarks.similarity_scale [--sizes 100000 1000000] [--queries 200] [--faiss ivf_sq8]
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import resource
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from scipy import sparse  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from stages import artifacts  # noqa: E402
from stages.encode import bank_index, similarity  # noqa: E402
from stages.encode.bank import topic_matrix  # noqa: E402

BANK = Path("data/cluster/obstacle_memory_bank.parquet")     # the one the online service reads
TOPICS = Path("data/encode/obstacle_topics.parquet")
OUT = Path("plots/benchmarks/similarity_scale.csv")
K_NEAREST = 50


def peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def replicated_bank(stored: np.ndarray, size: int, eps: float, blocks: int, floor: float,
                    groups: np.ndarray) -> tuple[similarity.Bank, np.ndarray]:
    """benchmarks/encode.py's bank: the stored layouts repeated to ``size``, replicas jittered."""
    rng = np.random.default_rng(0)
    reps = int(np.ceil(size / len(stored)))
    topics = np.concatenate([stored] * reps)[:size]
    if reps > 1:
        topics = topics * rng.uniform(0.9, 1.1, topics.shape)
    rows = np.arange(size) % len(stored)
    return similarity.Bank.from_topics(topics, eps, groups[rows], blocks, floor), rows


def drawn_bank(stored: np.ndarray, size: int, eps: float, blocks: int, floor: float,
               chunk: int = 1_000_000) -> tuple[similarity.Bank, np.ndarray]:
    """The same jittered replicas, built sparse a chunk at a time (a dense 10 M × K would not fit):
    only weights that ×1.1 can lift to the floor are drawn; the rest stay absent, as before."""
    rng = np.random.default_rng(0)
    per_block = stored.shape[1] // blocks
    cand = sparse.csr_matrix(np.where(stored >= floor / 1.1, stored, 0.0))
    counts_all = np.diff(cand.indptr)
    parts, log_z = [], []
    for lo in range(0, size, chunk):
        hi = min(size, lo + chunk)
        base = np.arange(lo, hi) % len(stored)
        counts = counts_all[base]
        total = int(counts.sum())
        first = np.repeat(cand.indptr[base] - (np.cumsum(counts) - counts), counts)
        entry = first + np.arange(total)
        q = cand.data[entry] * rng.uniform(0.9, 1.1, total)
        row = np.repeat(np.arange(hi - lo), counts)
        keep = q >= floor
        q, row, col = q[keep], row[keep], cand.indices[entry][keep]
        indptr = np.r_[0, np.cumsum(np.bincount(row, minlength=hi - lo))]
        parts.append(sparse.csr_matrix((np.log1p(q / eps), col, indptr), shape=(hi - lo, stored.shape[1])))
        z = np.bincount(row * blocks + col // per_block, weights=q, minlength=(hi - lo) * blocks)
        log_z.append(np.log(z.reshape(hi - lo, blocks) + per_block * eps).sum(axis=1))
    s = sparse.vstack(parts, format="csr")
    del parts
    bank = similarity.Bank(s, np.concatenate(log_z), np.full(size, -1, np.int64), eps, blocks)
    return bank, np.arange(size) % len(stored)


def compare(got: similarity.Familiarity, want: similarity.Familiarity) -> dict:
    out = {"counts_identical": bool(np.array_equal(got.similar_count, want.similar_count)),
           "max_abs_kl_diff": float(max(np.max(np.abs(got.min_kl - want.min_kl), initial=0.0),
                                        np.max(np.abs(got.kth_kl - want.kth_kl), initial=0.0))),
           "accuracy_identical": bool(np.allclose(got.historical_accuracy, want.historical_accuracy,
                                                  rtol=0, atol=1e-12, equal_nan=True))}
    if want.strategy_counts is not None:
        out["strategies_identical"] = bool(np.array_equal(got.strategy_counts, want.strategy_counts))
    return out


def timed(fn, queries: np.ndarray) -> tuple[np.ndarray, list]:
    """ms per query, one at a time, and the answers."""
    ms, answers = [], []
    for q in queries:
        tic = time.perf_counter()
        answers.append(fn(q[None, :]))
        ms.append(1e3 * (time.perf_counter() - tic))
    return np.asarray(ms), answers


def stack(answers: list) -> similarity.Familiarity:
    f = similarity.Familiarity
    strat = None if answers[0].strategy_counts is None else np.vstack([a.strategy_counts for a in answers])
    return f(*(np.concatenate([getattr(a, k) for a in answers]) for k in
               ("similar_count", "min_kl", "kth_kl", "historical_accuracy")), strat)


def check_answers(layouts, qgroups, stored, groups, correct, strategies, n_strategies, sim, rows: list) -> None:
    """Every recorded frame against the stage's bank and the 100k replica: compact vs dense."""
    eps, blocks, floor, threshold, kth = sim["eps"], sim["blocks"], sim["sparse_floor"], sim["kl_threshold"], sim["kth"]
    print(f"answers on the {len(layouts):,} recorded frames (own path excluded, k = {kth}, "
          f"threshold {threshold:.4f}), compact vs dense:")
    for size in (len(stored), 100_000):
        bank, base = replicated_bank(stored, size, eps, blocks, floor, groups)
        ok, st = correct[base], strategies[base]
        tic = time.perf_counter()
        want = similarity.familiarity_dense(layouts, bank, ok, threshold, qgroups, st, n_strategies, kth, block=128)
        t_dense = time.perf_counter() - tic
        tic = time.perf_counter()
        compact = bank_index.CompactBank.from_bank(bank)
        t_build = time.perf_counter() - tic
        tic = time.perf_counter()
        got = compact.familiarity(layouts, ok, threshold, qgroups, st, n_strategies, kth)
        t_compact = time.perf_counter() - tic
        c = compare(got, want)
        print(f"  {size:>9,} stored: counts identical {c['counts_identical']}, max |ΔKL| {c['max_abs_kl_diff']:.2e}, "
              f"accuracy identical {c['accuracy_identical']}, strategies identical {c['strategies_identical']}; "
              f"all frames {t_dense:.1f} s dense, {t_compact:.1f} s compact (+{t_build:.1f} s build)")
        rows.append({"size": size, "method": "answers_all_frames", "queries": len(layouts), "build_s": round(t_build, 2),
                     "ms_mean": round(1e3 * t_compact / len(layouts), 4),
                     "speedup_vs_dense": round(t_dense / t_compact, 2), **c})


def bench_size(size, stored, groups, correct, queries, sim, args, rows: list) -> None:
    eps, blocks, floor, threshold = sim["eps"], sim["blocks"], sim["sparse_floor"], sim["kl_threshold"]
    k = K_NEAREST
    tic = time.perf_counter()
    if size <= 100_000:
        bank, base = replicated_bank(stored, size, eps, blocks, floor, np.full(len(stored), -1, np.int64))
    else:
        bank, base = drawn_bank(stored, size, eps, blocks, floor)
    t_gen = time.perf_counter() - tic
    ok = correct[base]
    exact_bytes = bank.s.data.nbytes + bank.s.indices.nbytes + bank.s.indptr.nbytes + bank.log_z.nbytes
    print(f"{size:,} stored ({bank.s.nnz / size:.1f} kept weights a row; made in {t_gen:.0f} s; "
          f"dense CSR {exact_bytes / 2**20:,.0f} MiB):")
    n_exact = min(len(queries), args.exact_queries if size > 100_000 else len(queries))
    exact_q = queries[:n_exact]
    dense_ms, dense_ans = timed(lambda q: similarity.familiarity_dense(q, bank, ok, threshold, kth=k), exact_q)
    dense = stack(dense_ans)
    print(f"  dense (today's):        {np.median(dense_ms):8.3f} ms/query p50, {dense_ms.mean():8.3f} mean "
          f"({n_exact} queries)")
    rows.append({"size": size, "method": "dense_today", "queries": n_exact, "bytes": exact_bytes,
                 "ms_p50": round(float(np.median(dense_ms)), 4), "ms_mean": round(float(dense_ms.mean()), 4),
                 "speedup_vs_dense": 1.0})
    truth = None
    if size > 100_000 and args.faiss:
        truth = np.vstack([np.argsort(similarity.kl_to_bank(q[None], bank)[0], kind="stable")[:k] for q in exact_q])
    tic = time.perf_counter()
    index = bank_index.CompactBank.from_bank(bank, correct=ok)
    t_build = time.perf_counter() - tic
    # the same structure without the tile totals (what similarity.familiarity builds), sharing its arrays
    compact = dataclasses.replace(index, correct=None, tile_csum=np.zeros(0), _local=threading.local())
    for name, cb, corr in (("compact", compact, ok), ("index", index, None)):
        cb.familiarity(queries[:1], corr, threshold, kth=k)          # first call: the kernels' JIT cache
        ms, ans = timed(lambda q: cb.familiarity(q, corr, threshold, kth=k), queries)
        c = compare(stack(ans[:n_exact]), dense)
        label = "compact (familiarity)" if name == "compact" else "index (+ tile totals)"
        print(f"  {label + ':':<24}{np.median(ms):8.3f} ms/query p50, {ms.mean():8.3f} mean; "
              f"×{dense_ms.mean() / ms[:n_exact].mean():.1f} vs dense; build {t_build:.1f} s, "
              f"{cb.nbytes / 2**20:,.0f} MiB (+ exact rows {exact_bytes / 2**20:,.0f} MiB); counts identical "
              f"{c['counts_identical']}, max |ΔKL| {c['max_abs_kl_diff']:.1e}")
        rows.append({"size": size, "method": name, "queries": len(queries), "build_s": round(t_build, 2),
                     "bytes": cb.nbytes, "ms_p50": round(float(np.median(ms)), 4), "ms_mean": round(float(ms.mean()), 4),
                     "speedup_vs_dense": round(dense_ms.mean() / ms[:n_exact].mean(), 2), **c})
    del compact
    if truth is not None:
        import faiss
        exact_count = dense.similar_count
        for kind in args.faiss:
            if kind == "flat" and size > args.flat_max:
                continue
            faiss.omp_set_num_threads(args.build_threads)
            tic = time.perf_counter()
            knn = bank_index.FaissKnn.build(index.exact, kind, nlist=args.nlist)
            t_build = time.perf_counter() - tic
            faiss.omp_set_num_threads(1)
            for nprobe in (args.nprobe if kind != "flat" else [0]):
                knn.nearest(exact_q[:1], index.exact, k, nprobe=nprobe)
                ms, found = timed(lambda q: knn.nearest(q, index.exact, k, candidates=args.candidates,
                                                        nprobe=nprobe), exact_q)
                found_rows = np.vstack([index.order[np.maximum(f[0], 0)] for f in found])
                recall = float(np.mean([len(set(f) & set(t)) / k for f, t in zip(found_rows, truth)]))
                kth_err = float(np.max(np.abs(np.vstack([f[1] for f in found])[:, k - 1] - dense.kth_kl)))
                tic = time.perf_counter()
                cnt = knn.count(exact_q, index.exact, threshold, nprobe=nprobe)
                ms_count = 1e3 * (time.perf_counter() - tic) / n_exact
                rel = np.abs(cnt - exact_count) / np.maximum(exact_count, 1)
                label = f"faiss {kind}" + (f" nprobe {nprobe}" if kind != "flat" else "")
                print(f"  {label + ':':<24}{np.median(ms):8.3f} ms/query p50 (50 nearest, {args.candidates} reranked), "
                      f"recall@50 {recall:.4f}, k-th KL off by ≤ {kth_err:.1e}; build {t_build:.0f} s, "
                      f"{knn.nbytes / 2**20:,.0f} MiB; range-search count {ms_count:.1f} ms/query, "
                      f"|error| ≤ {100 * rel.max():.1f} % (median {100 * np.median(rel):.2f} %)")
                rows.append({"size": size, "method": label.replace(" ", "_"), "queries": n_exact,
                             "build_s": round(t_build, 1), "bytes": knn.nbytes, "ms_p50": round(float(np.median(ms)), 3),
                             "ms_mean": round(float(ms.mean()), 3),
                             "speedup_vs_dense": round(dense_ms.mean() / ms.mean(), 2),
                             "recall_at_50": round(recall, 4), "count_max_rel_err": round(float(rel.max()), 4),
                             "count_ms": round(ms_count, 2)})
            del knn
    print(f"  peak memory so far {peak_gib():.1f} GiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bank", type=Path, default=BANK)
    ap.add_argument("--topics", type=Path, default=TOPICS)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--queries", type=int, default=200, help="frames timed one at a time per size")
    ap.add_argument("--exact-queries", type=int, default=20, help="past 100k: frames also run densely (slow)")
    ap.add_argument("--answers", action=argparse.BooleanOptionalAction, default=True,
                    help="check every recorded frame at the stage's bank size and at 100k")
    ap.add_argument("--faiss", nargs="*", default=["ivf_sq8"], choices=["flat", "ivf", "ivf_sq8"])
    ap.add_argument("--flat-max", type=int, default=1_000_000, help="largest bank for the flat FAISS index")
    ap.add_argument("--nlist", type=int, default=1024)
    ap.add_argument("--nprobe", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--candidates", type=int, default=200)
    ap.add_argument("--build-threads", type=int, default=1)
    args = ap.parse_args()
    for path in (args.bank, args.topics):
        if not path.exists():
            raise SystemExit(f"{path} is missing: run `dvc repro` (or `dvc pull`) first, or pass --bank/--topics")
    sim = artifacts.read_params(args.bank)["similarity"]
    bank_t = pq.read_table(args.bank, columns=["world", "path", "layout", "correct", "strategy"])
    topics_t = pq.read_table(args.topics, columns=["world", "path", "layout"])
    stored = topic_matrix(bank_t, "layout").astype(np.float64)
    layouts = topic_matrix(topics_t, "layout").astype(np.float64)
    # one group per (world, path), as the stage excludes a frame's own path
    keys = pd.concat([bank_t.select(["world", "path"]).to_pandas(), topics_t.select(["world", "path"]).to_pandas()])
    codes = pd.factorize(keys["world"].astype(str) + "/" + keys["path"].astype(str))[0].astype(np.int64)
    groups, qgroups = codes[:len(stored)], codes[len(stored):]
    correct = bank_t.column("correct").to_numpy().astype(np.float64)
    strategy = bank_t.column("strategy").to_numpy(zero_copy_only=False).astype(float)
    strategies = np.nan_to_num(strategy, nan=-1).astype(np.int64)
    n_strategies = int(strategies.max()) + 1
    rows: list[dict] = []
    with threadpool_limits(1):
        if args.answers:
            check_answers(layouts, qgroups, stored, groups, correct, strategies, n_strategies, sim, rows)
        rng = np.random.default_rng(1)
        queries = layouts[rng.choice(len(layouts), min(args.queries, len(layouts)), replace=False)]
        print(f"one query at a time, one thread ({len(queries)} recorded frames; k = {K_NEAREST}; "
              f"layouts of {sim['blocks']} × {stored.shape[1] // sim['blocks']} topics)")
        for size in args.sizes:
            bench_size(size, stored, groups, correct, queries, sim, args, rows)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fields = ["size", "method", "queries", "build_s", "bytes", "ms_p50", "ms_mean", "speedup_vs_dense",
              "counts_identical", "max_abs_kl_diff", "accuracy_identical", "strategies_identical", "recall_at_50", "count_max_rel_err",
              "count_ms"]
    old = []
    if OUT.exists():   # keep the rows of earlier runs this one did not measure again
        new = {(r["size"], r["method"]) for r in rows}
        with OUT.open() as f:
            old = [r for r in csv.DictReader(f) if (int(r["size"]), r["method"]) not in new]
    with OUT.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(sorted(old + rows, key=lambda r: int(r["size"])))
    print(f"table: {OUT}")


if __name__ == "__main__":
    main()
