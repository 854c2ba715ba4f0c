"""Stage train_pursuit: SB3 DDPG on the train scenarios, one model per (variant, seed), the jobs run
in parallel as Ray tasks (stages.train.jobs: local cores by default, a cluster by RAY_ADDRESS).

    python -m stages.train.pursuit [--variants full no_covariance ...] [--executor ray|serial]

Every variant trains on ``train.pursuit.seed``: its model is the named agent that the later stages
read. The variants of ``train.pursuit.seed_variants`` also train on each of ``extra_seeds``, for the
over-seeds table of record_pursuit. One stage holds all the jobs, so Ray packs them onto the cores
together (a stage per variant would leave cores idle at each variant's last round), and all of them
depend on the one train.pursuit section anyway.

Reads data/simulate/pursuit_train.parquet and params.yaml (simulate.pursuit.game, train.pursuit);
writes, per variant, data/train/pursuit_<variant>.zip (SB3 format, written atomically),
metrics/train_pursuit_<variant>.json, the dvclive curves under plots/train_pursuit/<variant>/, its
validation log (captures against steps) as validation.csv there and every seed's as seeds.csv; the
extra seeds' models as data/train/pursuit_seeds/<variant>_seed<seed>.zip; the wall times (per job,
and at each validation) in data/train/pursuit_timings.json, never in a committed file. The files are the same whichever executor ran the jobs.
"""
from __future__ import annotations

import argparse
import functools
import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd
from dvclive import Live
from tqdm import tqdm

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import VARIANT_OBS, JobResult, train_job, training_jobs
from stages.train.jobs import EXECUTORS, run_jobs

log = logging.getLogger(__name__)
TRAIN = artifacts.DATA_DIR / "train"
SEEDS_DIR = TRAIN / "pursuit_seeds"
PLOTS = artifacts.PLOTS_DIR / "train_pursuit"


def seed_model_path(variant: str, seed: int) -> Path:
    """Where an extra seed's model lives (the named seed's is data/train/pursuit_<variant>.zip)."""
    return SEEDS_DIR / f"{variant}_seed{seed}.zip"


def write_model(model_zip: bytes, path: Path) -> None:
    """An SB3 zip, written atomically (a killed stage leaves the old file or none, never half of one)."""
    with artifacts.atomic_path(path, suffix=".zip") as tmp:
        tmp.write_bytes(model_zip)


def results_only(rows: list[dict]) -> pd.DataFrame:
    """A validation log without its wall-clock column: committed files change only when results do
    (the wall times go to data/train/pursuit_timings.json)."""
    return pd.DataFrame(rows).drop(columns="wall_min")


def write_named(result: JobResult, seeds: list[JobResult], params: TrainPursuitParams) -> None:
    """The named agent's model, curves, validation log and metrics (with every seed's selection rate)."""
    variant, rows = result.job.variant, result.log.rows
    live_dir = PLOTS / variant
    with Live(dir=str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None) as live:
        for row in rows:
            live.step = row["step"]
            for key in ("val_capture_rate", "train_return"):
                live.log_metric(key, row[key], plot=True)
    write_model(result.model_zip, TRAIN / f"pursuit_{variant}.zip")
    artifacts.write_csv(results_only(rows), live_dir / "validation.csv")
    artifacts.write_csv(pd.concat([results_only(r.log.rows).assign(seed=r.job.seed) for r in seeds],
                                  ignore_index=True), live_dir / "seeds.csv")
    last = rows[-1]
    select = {str(r.job.seed): r.log.select_capture_rate for r in seeds}
    artifacts.write_metrics(f"train_pursuit_{variant}", {
        "steps": last["step"], "updates": last["updates"],
        "best_val_capture_rate": result.log.best_capture_rate, "best_step": result.log.best_step,
        "final_val_capture_rate": last["val_capture_rate"], "val_games": params.eval_games,
        "select_capture_rate": result.log.select_capture_rate, "select_games": params.select_games,
        "seeds": {"select_capture_rate": select,
                  "best_step": {str(r.job.seed): r.log.best_step for r in seeds},
                  "select_capture_rate_mean": float(np.mean(list(select.values())))},
    })


def job_done(bar: tqdm, _i: int, result: JobResult) -> None:
    """A finished job: the progress bar and one log line."""
    bar.update(1)
    log.info("%s seed %d: selection capture rate %.3f (best validation %.3f at step %d, %.1f min)",
             result.job.variant, result.job.seed, result.log.select_capture_rate,
             result.log.best_capture_rate, result.log.best_step, result.log.rows[-1]["wall_min"])


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variants", nargs="+", choices=sorted(VARIANT_OBS), default=list(VARIANT_OBS))
    ap.add_argument("--executor", choices=EXECUTORS, default="ray",
                    help="ray: parallel Ray tasks (local, or the cluster at RAY_ADDRESS); serial: one by one here")
    args = ap.parse_args()
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(TrainPursuitParams, "train.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    jobs = training_jobs(params, tuple(args.variants))
    t0 = time.perf_counter()
    with tqdm(total=len(jobs), desc="train_pursuit jobs", unit="job") as bar:
        results = run_jobs(train_job, jobs, params, game, scenarios, executor=args.executor,
                           threads=params.torch_threads, on_done=functools.partial(job_done, bar))
    wall = (time.perf_counter() - t0) / 60
    # Gathered only now, in job order: the same files whichever executor ran the jobs and in which order.
    keep = {seed_model_path(r.job.variant, r.job.seed) for r in results if not r.job.named}
    SEEDS_DIR.mkdir(parents=True, exist_ok=True)
    for stale in set(SEEDS_DIR.glob("*.zip")) - keep:     # models of seeds no longer asked for
        stale.unlink()
    for r in results:
        if not r.job.named:
            write_model(r.model_zip, seed_model_path(r.job.variant, r.job.seed))
    for r in results:
        if r.job.named:
            write_named(r, [s for s in results if s.job.variant == r.job.variant], params)
    minutes = {f"{r.job.variant}_seed{r.job.seed}": r.log.rows[-1]["wall_min"] for r in results}
    curves = {f"{r.job.variant}_seed{r.job.seed}": [[row["step"], row["wall_min"]] for row in r.log.rows]
              for r in results}
    artifacts.write_json({"executor": args.executor, "jobs": len(jobs), "stage_minutes": wall,
                          "job_minutes_sum": float(sum(minutes.values())), "job_minutes": minutes,
                          "validation_wall_min": curves},
                         TRAIN / "pursuit_timings.json")                  # wall clock: not a metric
    log.info("%d trainings in %.1f min (%.1f job-minutes, %s)", len(jobs), wall, sum(minutes.values()),
             args.executor)


if __name__ == "__main__":
    main()
