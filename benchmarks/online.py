"""Benchmark of the online competency assessment at the default params (prints figures; asserts nothing).

* latency per component, one frame at a time on one core: classifier forward, encoder (ORB + words,
  HDP inference), similarity, familiarity (the novelty channels), predictors (strategy + performance probability), SHAP (both),
  statements + analyzer, and the competency assessment's total (everything but the classifier);
  p50 and p99 over ``--frames`` frames against 1k, 10k and 100k stored experiences (the stage's bank,
  subsampled, or replicated with seeded jitter renormalised per block past its own size);
* the real service (``caml serve``) per worker count, ``--max-batch`` (1: one frame at a time; 16:
  the dynamic batcher) and stored experiences (100k, 1 M: ``--synthetic-bank``): closed-loop
  requests/s with p50 / p99 at 1, 8 and 50 clients, and open-loop p50 / p99 at 25, 50 and 75
  Poisson arrivals per second (``--write``: the tables to plots/benchmarks/online_latency.csv and
  online_throughput.csv, so that the service's figures travel with the machine's per-frame speed);
* ``--parity``: the online assessment of every recorded frame against the offline stages' outputs.

The components are the very functions :class:`stages.online.assessor.OnlineAssessor` and
:func:`stages.predict.obstacles.assess.assess_batch` call, in their order. Uses the pipeline's artifacts under
``--root`` (``dvc repro predict_obstacles`` first); waits for them while they are being regenerated.

    python -m benchmarks.online [--frames 300] [--service-seconds 20] [--parity] [--write]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import torch  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from stages import artifacts  # noqa: E402
from stages.encode import similarity  # noqa: E402
from stages.encode.bank import synthetic_layouts  # noqa: E402
from stages.encode.bank import topic_matrix  # noqa: E402
from stages.online.assessor import OnlineAssessor, decode_image  # noqa: E402
from stages.predict.obstacles import assess, features  # noqa: E402
from stages.predict.explain import conditions  # noqa: E402

FRAMES = Path("data/simulate/obstacle_frames.parquet")
ASSESSMENTS = Path("data/predict/obstacle_assessments.parquet")
TOPICS = Path("data/encode/obstacle_topics.parquet")
BANK_SIZES = (1_000, 10_000, 100_000)
COMPONENTS = ("classifier", "orb_words", "hdp", "similarity", "familiarity", "knn", "predictors", "shap",
              "statements")
LABELS = {"classifier": "classifier forward", "orb_words": "encoder: ORB + words", "hdp": "encoder: HDP inference",
          "similarity": "similarity", "familiarity": "familiarity (novelty channels)",
          "knn": "deep KNN of the classifier's features",
          "predictors": "predictors (strategy + performance)",
          "shap": "SHAP (both)", "statements": "statements + analyzer",
          "total": "**competency assessment** (all but the classifier)"}


# -- loading -----------------------------------------------------------------------------------
def load_assessor(root: Path, store: Path, wait_s: float) -> OnlineAssessor:
    """The assessor of ``root``'s artifacts; retried while they are being regenerated."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return OnlineAssessor(root, store)
        except Exception as exc:  # noqa: BLE001 — a half-written artifact can fail in many ways
            if time.monotonic() > deadline:
                raise
            print(f"artifacts not loadable yet ({type(exc).__name__}: {str(exc)[:160]}); retrying in 30 s",
                  file=sys.stderr)
            time.sleep(30)


def sample_frames(root: Path, n: int, size: int, seed: int = 1) -> list[np.ndarray]:
    t = pq.read_table(root / FRAMES, columns=["png"])
    idx = np.sort(np.random.default_rng(seed).choice(t.num_rows, min(n, t.num_rows), replace=False))
    return [decode_image(t.column("png")[int(i)].as_py(), size) for i in idx]


def bank_of_size(base: np.ndarray, correct: np.ndarray, strategy: np.ndarray, size: int, a: OnlineAssessor,
                 seed: int = 0) -> tuple[similarity.Bank, np.ndarray, np.ndarray]:
    """``size`` stored layouts drawn from the stage's bank (:func:`stages.encode.bank.synthetic_layouts`,
    as ``caml serve --synthetic-bank``), and the stored outcomes and strategies."""
    layout, src = synthetic_layouts(base, size, a.encoder.blocks, seed)
    return similarity.Bank.from_topics(layout, a.eps, None, a.encoder.blocks, a.floor), correct[src], strategy[src]


# -- latency -----------------------------------------------------------------------------------
def assess_one(a: OnlineAssessor, image: np.ndarray, bank: similarity.Bank, ok: np.ndarray,
               strat: np.ndarray) -> tuple[dict, str]:
    """One frame through the assessor's steps (those of :meth:`OnlineAssessor._assess` and
    :func:`stages.predict.obstacles.assess.assess_batch`), each timed (seconds); returns the times and the decision."""
    model = a.model
    t = {}
    t0 = time.perf_counter()
    p_blocked, cnn_features = a.classify(image[None])
    t1 = time.perf_counter()
    words = a.encoder.front_end.transform_with_distances([image])
    t2 = time.perf_counter()
    layout = a.encoder.layout(words[0]).astype(np.float32).astype(np.float64)
    topics = a.encoder.frame_topics(layout).astype(np.float32).astype(np.float64)   # as OnlineAssessor.encode
    t3 = time.perf_counter()
    fam = similarity.familiarity(layout, bank, ok, a.threshold, None, strategies=strat,
                                 n_strategies=a.n_strategies, kth=a.kth)
    t4 = time.perf_counter()
    familiarity, _ = a.familiarity(image[None], layout, words, fam.kth_kl, cnn_features)
    novel_ok = bool(familiarity[0] >= a.novelty.threshold)
    t5 = time.perf_counter()
    knn = a.knn_familiarity(cnn_features)
    t5k = time.perf_counter()
    p = p_blocked.astype(np.float64)
    xs = features.build(model.strategy_features, topics, p, n_topics=model.n_topics)
    fam_score = familiarity.astype(np.float32).astype(np.float64)    # as stored offline (float32 Parquet)
    xp = features.build(model.performance_features, topics, p, fam.similar_count, fam.historical_accuracy,
                        model.prior_accuracy, n_topics=model.n_topics, familiarity=fam_score, knn=knn)
    sp = model.strategy.proba(xs)
    s_idx = np.argmax(sp, axis=1)
    strategy = int(np.asarray(model.strategy.classes)[s_idx][0])
    th = model.thresholds
    familiar = bool(assess.familiar_verdict(fam.similar_count, [novel_ok], th.min_similar)[0])
    expected = float(model.performance.calibrated(xp, familiar, fam_score)[0])   # a map by tiers reads the score
    t6 = time.perf_counter()
    shap_s = model.strategy_explainer.values(xs, s_idx)
    shap_p = model.performance_explainer.values(xp)
    t7 = time.perf_counter()
    expr_t = model.topic_stats.levels(topics)
    expr_s, expr_p = (np.hstack([expr_t, np.zeros((1, w - topics.shape[1]), np.int8)]) for w in (xs.shape[1], xp.shape[1]))
    count, hist = int(fam.similar_count[0]), float(fam.historical_accuracy[0])
    decision, reasons = assess.decide(familiar, expected, th)
    d = {"familiar": familiar, "similar_count": count, "historical_accuracy": hist if np.isfinite(hist) else None,
         "expected_accuracy": expected, "suitable": expected >= th.min_expected_accuracy, "strategy": strategy,
         "strategy_label": model.strategy_names[strategy], "strategy_probability": float(sp[0, s_idx[0]]),
         "performance_conditions": tuple(conditions(shap_p[0], xp[0], expr_p[0], model.performance.feature_names,
                                                    model.topic_names, model.top_conditions)),
         "strategy_conditions": tuple(conditions(shap_s[0], xs[0], expr_s[0], model.strategy.feature_names,
                                                 model.topic_names, model.top_conditions)),
         "decision": decision, "reasons": reasons}
    assess.statements(d, th)
    t8 = time.perf_counter()
    for k, (lo, hi) in zip(COMPONENTS, [(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t5, t5k), (t5k, t6),
                                        (t6, t7), (t7, t8)]):
        t[k] = hi - lo
    t["total"] = t8 - t1
    return t, decision


def bench_latency(a: OnlineAssessor, images: list[np.ndarray]) -> dict[int, dict[str, np.ndarray]]:
    """Per bank size, per component: the ms of each frame."""
    base, ok0, st0 = a._base_layout, a._base_correct, a._base_strategy
    out = {}
    for size in BANK_SIZES:
        bank, ok, strat = bank_of_size(base, ok0, st0, size, a)
        for im in images[:5]:   # warm-up: ORB detector, first HDP call, SHAP explainers, caches
            assess_one(a, im, bank, ok, strat)
        rows = [assess_one(a, im, bank, ok, strat)[0] for im in images]
        out[size] = {k: 1e3 * np.array([r[k] for r in rows]) for k in (*COMPONENTS, "total")}
        print(f"  {size:>7,} stored: total p50 {np.median(out[size]['total']):.2f} ms", file=sys.stderr)
    return out


def check_faithful(a: OnlineAssessor, images: list[np.ndarray], n: int = 20) -> int:
    """Frames (of the first ``n``) whose timed decision differs from ``assess_images`` on the stage's bank."""
    bank, ok, strat = bank_of_size(a._base_layout, a._base_correct, a._base_strategy, len(a._base_layout), a)
    return sum(assess_one(a, im, bank, ok, strat)[1] != a.assess_images(im[None])[0]["decision"] for im in images[:n])


def latency_rows(res: dict[int, dict[str, np.ndarray]]) -> pd.DataFrame:
    """The latency table as rows (component, label, stored, p50_ms, p99_ms): what the throughput
    table's machine did per frame, committed beside it."""
    return pd.DataFrame([{"component": k, "label": LABELS[k].replace("**", ""), "stored": s,
                          "p50_ms": round(float(np.percentile(res[s][k], 50)), 3),
                          "p99_ms": round(float(np.percentile(res[s][k], 99)), 3)}
                         for k in (*COMPONENTS, "total") for s in BANK_SIZES])


def latency_table(res: dict[int, dict[str, np.ndarray]], n_frames: int) -> str:
    head = "| component | " + " | ".join(f"{s // 1000}k p50 | {s // 1000}k p99" for s in BANK_SIZES) + " |"
    lines = [f"Latency per frame, ms, one frame at a time, one core ({n_frames} frames):", "", head,
             "|" + "---|" * (1 + 2 * len(BANK_SIZES))]
    for k, g in latency_rows(res).groupby("component", sort=False):
        cells = [f"{v:.3f}" for _, r in g.iterrows() for v in (r["p50_ms"], r["p99_ms"])]
        lines.append(f"| {LABELS[k]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- the service -------------------------------------------------------------------------------
THROUGHPUT_CSV = Path("plots/benchmarks/online_throughput.csv")
LATENCY_CSV = Path("plots/benchmarks/online_latency.csv")


def _post(client, png: bytes) -> bool:
    import httpx

    try:
        return client.post("/assess", files={"image": ("f.png", png, "image/png")}).status_code == 200
    except httpx.HTTPError:
        return False


def _clients(url: str, n: int) -> list:
    """``n`` HTTP clients, made before any clock starts: building one costs tens of ms (httpx loads a
    TLS context even for http), which a benchmark must not count as the server's latency."""
    import httpx

    return [httpx.Client(base_url=url, timeout=120) for _ in range(n)]


def closed_loop(url: str, pngs: list[bytes], clients: int, seconds: float) -> dict:
    """``clients`` threads, each sending its next request when the last is answered."""
    lat, err = [], []
    lock = threading.Lock()
    conns = _clients(url, clients)
    end = time.monotonic() + seconds

    def run(seed: int) -> None:
        rng = np.random.default_rng(seed)
        while time.monotonic() < end:
            tic = time.perf_counter()
            ok = _post(conns[seed], pngs[int(rng.integers(len(pngs)))])
            with lock:
                (lat if ok else err).append(time.perf_counter() - tic)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(clients)]
    tic = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall = time.perf_counter() - tic
    for c in conns:
        c.close()
    return _row(lat, err, wall)


def open_loop(url: str, pngs: list[bytes], rate: float, seconds: float, senders: int = 64) -> dict:
    """Poisson arrivals at ``rate`` requests/s whatever the answers do; latency counted from each
    request's scheduled arrival, so time spent queued behind a slow server counts (no coordinated
    omission)."""
    rng = np.random.default_rng(0)
    arrivals = np.cumsum(rng.exponential(1.0 / rate, int(rate * seconds * 1.5) + 1))
    arrivals = arrivals[arrivals < seconds]
    lat, err = [], []
    lock = threading.Lock()
    nxt = iter(range(len(arrivals)))
    conns = _clients(url, senders)
    ready = threading.Barrier(senders + 1)
    t0 = 0.0

    def run(seed: int) -> None:
        ready.wait()
        while True:
            with lock:
                i = next(nxt, None)
            if i is None:
                return
            due = t0 + arrivals[i]
            time.sleep(max(0.0, due - time.perf_counter()))
            ok = _post(conns[seed], pngs[i % len(pngs)])
            with lock:
                (lat if ok else err).append(time.perf_counter() - due)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(senders)]
    for th in threads:
        th.start()
    # the clock starts once every sender exists and waits: the load generator's own set-up is not
    # charged to the first requests' latency
    t0 = time.perf_counter() + 0.05
    ready.wait()
    for th in threads:
        th.join()
    wall = time.perf_counter() - t0
    for c in conns:
        c.close()
    return _row(lat, err, wall)


def _row(lat: list, err: list, wall: float) -> dict:
    ms = 1e3 * np.asarray(lat) if lat else np.full(1, np.nan)
    return {"requests_per_s": round(len(lat) / wall, 1), "ok": len(lat), "errors": len(err),
            "p50_ms": round(float(np.percentile(ms, 50)), 1), "p99_ms": round(float(np.percentile(ms, 99)), 1)}


def bench_service(root: Path, store: Path, pngs: list[bytes], workers: int, max_batch: int, max_wait_ms: float,
                  bank: int | None, clients: tuple[int, ...], rates: tuple[float, ...], seconds: float) -> list[dict]:
    """One ``caml serve`` (``workers``, ``--max-batch``, ``--max-wait-ms``, ``--synthetic-bank``), then
    each closed-loop client count and each open-loop rate in turn."""
    import httpx

    from tests.integration.test_service import serve   # the real server on a free port, always killed

    extra = ("--max-batch", str(max_batch), "--max-wait-ms", str(max_wait_ms))
    extra += () if bank is None else ("--synthetic-bank", str(bank))
    rows = []
    with serve(root, store, workers, extra, startup_s=900) as (url, proc):
        stored = httpx.get(url + "/health").json()["stored_experiences"]
        closed_loop(url, pngs, max(clients), 5.0)      # warm-up: every worker loaded and past its first requests
        conf = {"workers": workers, "max_batch": max_batch, "max_wait_ms": max_wait_ms, "stored": stored}
        loads = [("closed", n, None, lambda n=n: closed_loop(url, pngs, n, seconds)) for n in clients]
        loads += [("open", None, r, lambda r=r: open_loop(url, pngs, r, seconds)) for r in rates]
        for load, n, r, run in loads:
            before = cpu_seconds(proc.pid)
            row = run()
            row.update(cpu_use(before, cpu_seconds(proc.pid), row))
            rows.append({**conf, "load": load, "clients": n, "rate": r, **row})
            print(f"  {rows[-1]}", file=sys.stderr)
    return rows


def cpu_seconds(server_pid: int) -> tuple[float, float, float]:
    """(CPU seconds of the server's processes, of this process, the wall clock): the load generator runs
    in this process's threads, on the same cores as the server."""
    import psutil

    def used(p) -> float:
        t = p.cpu_times()
        return t.user + t.system

    server = psutil.Process(server_pid)
    total = used(server)
    for child in server.children(recursive=True):
        try:
            total += used(child)
        except psutil.NoSuchProcess:
            pass
    return total, used(psutil.Process()), time.perf_counter()


def cpu_use(before: tuple, after: tuple, row: dict) -> dict:
    """The server's CPU ms per answered request and the cores the load generator used: what the
    requests/s of a shared 2-core machine are made of."""
    (s0, c0, w0), (s1, c1, w1) = before, after
    return {"server_cpu_ms_per_request": round(1e3 * (s1 - s0) / max(row["ok"], 1), 1),
            "client_cores": round((c1 - c0) / (w1 - w0), 2)}


def throughput_table(rows: list[dict]) -> str:
    df = pd.DataFrame(rows)
    df["load"] = np.where(df["load"] == "closed", df["clients"].map(lambda c: f"closed, {c:.0f} clients"),
                          df["rate"].map(lambda r: f"open, {r:.0f}/s"))
    lines = ["| workers | max batch | stored | load | requests/s | p50 ms | p99 ms | errors |", "|---" * 8 + "|"]
    for r in df.itertuples():
        lines.append(f"| {r.workers} | {r.max_batch} | {r.stored:,} | {r.load} | {r.requests_per_s} | "
                     f"{r.p50_ms} | {r.p99_ms} | {r.errors} |")
    return "\n".join(lines)


# -- parity ------------------------------------------------------------------------------------
def parity(a: OnlineAssessor, root: Path, batch: int) -> str:
    meta = pq.read_table(root / FRAMES, columns=["frame_id", "world", "path"]).to_pandas()
    # as offline, a frame of a stored path does not count its own path as experience
    own = (meta["world"].astype(str) + "/" + meta["path"].astype(str)).tolist()
    png = pq.read_table(root / FRAMES, columns=["png"]).column("png")
    online = []
    for lo in range(0, len(meta), batch):
        hi = min(lo + batch, len(meta))
        images = np.stack([decode_image(png[i].as_py(), a.image_size) for i in range(lo, hi)])
        online += a.assess_images(images, meta["frame_id"].iloc[lo:hi].tolist(), own_paths=own[lo:hi])
    on = pd.DataFrame({"frame_id": [o["frame_id"] for o in online], "decision": [o["decision"] for o in online],
                       "strategy": [o["strategy"] for o in online],
                       "expected_accuracy": [o["expected_accuracy"] for o in online],
                       "similar_count": [o["similar_count"] for o in online]})
    off = pq.read_table(root / ASSESSMENTS, columns=["frame_id", "decision", "predicted_strategy", "expected_accuracy",
                                                     "similar_count"]).to_pandas()
    df = on.merge(off, on="frame_id", suffixes=("", "_off"), how="outer", indicator=True)
    both = df["_merge"] == "both"
    d = df[both]
    topics_t = pq.read_table(root / TOPICS, columns=["frame_id", "topics"])
    off_topics = pd.Series(list(topic_matrix(topics_t, "topics")), index=topics_t.column("frame_id").to_numpy())
    on_topics = np.asarray([o["topics"] for o in online], np.float32)
    ref = np.stack(off_topics.reindex([o["frame_id"] for o in online]).to_numpy())
    topic_bad = (on_topics != ref).any(axis=1)
    ea = (d["expected_accuracy"] - d["expected_accuracy_off"]).abs()
    lines = [f"parity, {len(online):,} recorded frames online vs the stages' outputs "
             f"({int((~both).sum())} frames in only one of them):",
             f"  decision mismatches:             {int((d['decision'] != d['decision_off']).sum())}",
             f"  predicted_strategy mismatches:   {int((d['strategy'] != d['predicted_strategy']).sum())}",
             f"  expected_accuracy |Δ| > 1e-6:    {int((ea > 1e-6).sum())} (max |Δ| {ea.max():.2e})",
             f"  topics mismatches (float32):     {int(topic_bad.sum())} (max |Δ| {np.abs(on_topics - ref).max():.2e})",
             f"  similar_count mismatches:        {int((d['similar_count'] != d['similar_count_off']).sum())}"]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--frames", type=int, default=300, help="frames for the latency table (default 300)")
    ap.add_argument("--service-seconds", type=float, default=20.0, help="0: skip the service benchmark")
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 8, 50], help="closed-loop client counts")
    ap.add_argument("--rates", type=float, nargs="+", default=[25.0, 50.0, 75.0], help="open-loop requests/s")
    ap.add_argument("--service-workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--max-batches", type=int, nargs="+", default=[1, 16],
                    help="caml serve --max-batch values (1: one frame at a time, as before batching)")
    ap.add_argument("--max-wait-ms", type=float, default=2.0)
    ap.add_argument("--service-banks", type=int, nargs="+", default=[100_000, 1_000_000],
                    help="stored experiences (caml serve --synthetic-bank; 0: the stage's own bank)")
    ap.add_argument("--write", action="store_true",
                    help=f"write the latency table to {LATENCY_CSV} and the service table to {THROUGHPUT_CSV}")
    ap.add_argument("--parity", action="store_true", help="also assess every recorded frame against the stages' outputs")
    ap.add_argument("--parity-only", action="store_true", help="only the parity check")
    ap.add_argument("--batch", type=int, default=256, help="frames per batch for the parity check")
    ap.add_argument("--wait", type=float, default=900.0, help="seconds to wait for loadable artifacts")
    args = ap.parse_args()
    root = args.root.resolve()
    with tempfile.TemporaryDirectory(prefix="caml-bench-") as tmp:
        torch.set_num_threads(1)
        a = load_assessor(root, Path(tmp) / "store.sqlite", args.wait)
        print(f"artifacts: {root}/data (encoder {a.encoder_version[:12]}, {a.n_stored:,} stored experiences, "
              f"{a.image_size}×{a.image_size} frames, KL threshold {a.threshold:.4g})")
        if args.parity or args.parity_only:
            print(parity(a, root, args.batch))
        if args.parity_only:
            return
        images = sample_frames(root, args.frames, a.image_size)
        with threadpool_limits(1):
            print(f"timed steps vs assess_images, decision mismatches on 20 frames: {check_faithful(a, images)}")
            res = bench_latency(a, images)
        print(latency_table(res, len(images)))
        if args.write:
            artifacts.write_csv(latency_rows(res), LATENCY_CSV)
            print(f"wrote {LATENCY_CSV}")
        if args.service_seconds > 0:
            pngs = pq.read_table(root / FRAMES, columns=["png"]).slice(0, 2000).column("png").to_pylist()
            rows = []
            for bank in args.service_banks:
                for workers in args.service_workers:
                    for max_batch in args.max_batches:
                        rows += bench_service(root, Path(tmp) / f"service-{bank}-{workers}-{max_batch}.sqlite", pngs,
                                              workers, max_batch, args.max_wait_ms, bank or None,
                                              tuple(args.clients), tuple(args.rates), args.service_seconds)
            print(throughput_table(rows))
            if args.write:
                artifacts.write_csv(pd.DataFrame(rows), THROUGHPUT_CSV)
                print(f"wrote {THROUGHPUT_CSV}")


if __name__ == "__main__":
    main()
