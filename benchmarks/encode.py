"""Benchmark of the experience encoder at the default params (prints figures; nothing is asserted).

* encode ms per frame, one frame at a time as online: ORB + words (with their distances), HDP
  inference, the novelty inputs and the familiarity score, total;
* similarity ms per query against 1k, 10k and 100k stored experiences (the stage's bank,
  replicated with jitter past its own size), one core;
* bytes per stored experience.

Uses the stage's encoder and bank (data/encode/, run ``dvc repro encode_obstacles`` first).

    python -m benchmarks.encode [--frames 300] [--queries 200]
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from stages.encode import novelty, parce, similarity  # noqa: E402
from stages.encode.bank import topic_matrix  # noqa: E402
from stages.encode.encoder import ExperienceEncoder  # noqa: E402
from stages.encode.obstacles import BANK, ENCODER, FRAMES, NOVELTY  # noqa: E402
from stages import artifacts  # noqa: E402
from stages.params import EncodeObstacleParams, load_params  # noqa: E402
from stages.simulate.camera import decode_png  # noqa: E402


def bench_encode(encoder: ExperienceEncoder, images: list[np.ndarray], model: novelty.NoveltyModel | None) -> None:
    for im in images[:5]:  # warm-up (ORB detector creation, first HDP call)
        encoder.transform([im])
    t_words = t_hdp = t_novelty = t_region = 0.0
    for im in images:
        tic = time.perf_counter()
        docs, orb, colour = encoder.front_end.transform_with_distances([im])
        mid = time.perf_counter()
        layout = encoder.layout(docs)
        end = time.perf_counter()
        if model is not None:
            # the novelty channels' own work (the KL and the CNN features come from the similarity
            # search and the classifier, timed elsewhere): image statistics, word and topic features,
            # channel scores, p-values and the combination
            ae = model.models.get("autoencoder")
            cells = None if ae is None else parce.cell_reconstruction_loss(ae, im[None], *model.grid)
            x = novelty.frame_inputs(im[None], model.grid, encoder, docs, orb, colour, layout,
                                     (model.orb_far, model.colour_far), np.zeros(1), np.zeros(1), cells,
                                     **novelty.colour_inputs(model))
            model.familiarity(x)
        done = time.perf_counter()
        if model is not None:      # the reference region alone, timed again (a part of familiarity above)
            model.region(x)
            t_region += time.perf_counter() - done
        t_words += mid - tic
        t_hdp += end - mid
        t_novelty += done - end
    n = len(images)
    print(f"encode, one frame at a time ({n} frames)")
    print(f"  ORB + words + colour (with distances): {1e3 * t_words / n:7.2f} ms/frame")
    print(f"  HDP inference:                         {1e3 * t_hdp / n:7.2f} ms/frame")
    print(f"  novelty inputs + familiarity:          {1e3 * t_novelty / n:7.2f} ms/frame")
    if model is not None:
        print(f"    of which the reference region:       {1e3 * t_region / n:7.2f} ms/frame "
              f"({model.n_regions} regions)")
    print(f"  total:                                 {1e3 * (t_words + t_hdp + t_novelty) / n:7.2f} ms/frame"
          "   (target ≤ 6 ms)")


def bench_similarity(stored: np.ndarray, queries: np.ndarray, eps: float, threshold: float,
                     correct: np.ndarray, blocks: int, floor: float) -> None:
    rng = np.random.default_rng(0)
    print(f"similarity, one query at a time ({len(queries)} queries, layouts of {blocks} × "
          f"{stored.shape[1] // blocks} topics, one thread, "
          + (f"sparse bank: weights < {floor:g} absent)" if floor else "dense bank)"))
    for size in (1_000, 10_000, 100_000):
        reps = int(np.ceil(size / len(stored)))
        bank_topics = np.concatenate([stored] * reps)[:size]
        if reps > 1:  # replicas get a little jitter so they are not exact copies (renormalised by smooth)
            bank_topics = bank_topics * rng.uniform(0.9, 1.1, bank_topics.shape)
        bank = similarity.Bank.from_topics(bank_topics, eps, blocks=blocks, floor=floor)
        ok = np.resize(correct, size)
        similarity.familiarity(queries[:1], bank, ok, threshold)
        tic = time.perf_counter()
        for q in queries:
            similarity.familiarity(q[None, :], bank, ok, threshold)
        ms = 1e3 * (time.perf_counter() - tic) / len(queries)
        print(f"  {size:>7,} stored: {ms:7.3f} ms/query" + ("   (target ≤ 2 ms)" if size == 100_000 else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args()
    params = load_params(EncodeObstacleParams, "encode.obstacles")
    encoder = ExperienceEncoder.load(ENCODER)
    frames = pq.read_table(artifacts.artifact_path(FRAMES), columns=["png"])
    rng = np.random.default_rng(1)
    idx = rng.choice(frames.num_rows, min(args.frames, frames.num_rows), replace=False)
    images = [decode_png(frames.column("png")[int(i)].as_py()) for i in idx]
    bank_path = artifacts.artifact_path(BANK)
    bank = pq.read_table(bank_path, columns=["layout", "correct"])
    stored = topic_matrix(bank, "layout").astype(np.float64)
    # the threshold the stage chose (its metrics), else the param
    try:
        chosen = json.loads(Path("metrics/encode_obstacles.json").read_text())["similarity"]["kl_threshold"]
    except (OSError, KeyError, ValueError):
        chosen = None
    threshold = chosen or params.similarity.kl_threshold or 1.0
    with threadpool_limits(1):
        model = novelty.NoveltyModel.load(NOVELTY) if NOVELTY.exists() else None
        bench_encode(encoder, images, model)
        queries = stored[rng.choice(len(stored), args.queries, replace=False)]
        for floor in (0.0, params.similarity.sparse_floor):
            bench_similarity(stored, queries, params.similarity.eps, threshold, bank.column("correct").to_numpy(),
                             encoder.blocks, floor)
    size = bank_path.stat().st_size
    print(f"memory bank: {bank.num_rows:,} experiences, {size / bank.num_rows:.0f} bytes each on disk "
          f"(the layout alone: {4 * stored.shape[1]} bytes as float32)")


if __name__ == "__main__":
    main()
