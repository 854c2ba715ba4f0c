"""Ray's speed-up over serial for train_pursuit's jobs, on this machine (prints figures; asserts nothing).

The same ``--jobs`` trainings (the default params' ``full`` variant on seeds 3, 4, …, each cut to
``--steps`` env steps) run once in series and once as Ray tasks on ``CAML_RAY_CPUS`` (default: all
cores), through :func:`stages.train.jobs.run_jobs`, the function the stage calls. The wall times and
their ratio are printed, with each job's own minutes (contention shows as longer jobs under Ray).

    python -m benchmarks.train_parallel [--jobs 2] [--steps 10000]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import TrainJob, train_job
from stages.train.jobs import run_jobs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10_000, help="env steps per training")
    args = ap.parse_args()
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(TrainPursuitParams, "train.pursuit")
    params = dataclasses.replace(params, total_timesteps=args.steps, eval_every=args.steps,
                                 learning_starts=min(params.learning_starts, args.steps // 2))
    scenarios = {k: np.asarray(v) for k, v in artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    jobs = [TrainJob("full", params.seed + i, i == 0) for i in range(args.jobs)]
    walls = {}
    for executor in ("serial", "ray"):
        t = time.perf_counter()
        results = run_jobs(train_job, jobs, params, game, scenarios, executor=executor, threads=params.torch_threads)
        walls[executor] = time.perf_counter() - t
        per_job = [r.log.rows[-1]["wall_min"] for r in results]
        print(f"{executor:>6}: {walls[executor] / 60:.2f} min wall for {len(jobs)} jobs of {args.steps} steps "
              f"(each job {', '.join(f'{m:.2f}' for m in per_job)} min)")
    print(f"Ray speed-up over serial: {walls['serial'] / walls['ray']:.2f}x")


if __name__ == "__main__":
    main()
