"""DDPG benchmarks: training and recording speed, and a profile. Prints figures.

    python -m benchmarks.ddpg speed                 # updates/s, env steps/s in training, record games/s
    python -m benchmarks.ddpg profile               # where a short training run spends its time

What a lever buys is measured on the selection set by ``scripts/pursuit_levers.py`` (never on the
test games). Needs ``data/simulate/pursuit_train.parquet`` (``dvc repro simulate_pursuit``).
"""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import pstats
import time

import numpy as np
import torch as th

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.record.activations import recording
from stages.schemas import activation_schema
from stages.simulate.play import play_games
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import DDPGPolicy, make_model, split_validation
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS


def _setup(overrides: dict) -> tuple[TrainPursuitParams, GameParams, dict, dict]:
    game = load_params(GameParams, "simulate.pursuit.game")
    params = dataclasses.replace(load_params(TrainPursuitParams, "train.pursuit"), **overrides)
    scen = {k: np.asarray(v) for k, v in artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    train, val, _ = split_validation(scen, params.eval_games, params.select_games)
    th.set_num_threads(params.torch_threads)
    return params, game, train, val


def speed(args: argparse.Namespace) -> None:
    params, game, train, val = _setup({"learning_starts": 1000})
    model = make_model(params, game, "full", train)
    model.learn(1000)                                   # warm-up only: env steps, no updates
    t0, u0, s0 = time.perf_counter(), model._n_updates, model.num_timesteps
    model.learn(args.steps, reset_num_timesteps=False)
    dt = time.perf_counter() - t0
    print(f"training: {(model._n_updates - u0) / dt:.0f} gradient updates/s, "
          f"{(model.num_timesteps - s0) / dt:.0f} env steps/s ({params.n_envs} envs, batch {params.batch_size})")
    policy = DDPGPolicy("ddpg_full", model, "full")
    for label, observe in (("without", False), ("with", True)):
        t0 = time.perf_counter()
        if observe:
            with recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
                play_games(policy, val, game, record_steps=True, batch_size=1000, observer=rec)
                rec.table(activation_schema("pursuit_activations", ACTIVATION_DIM))
        else:
            play_games(policy, val, game, record_steps=True, batch_size=1000)
        dt = time.perf_counter() - t0
        print(f"recording {len(val['seed'])} games {label} activations: {len(val['seed']) / dt:.0f} games/s")


def profile(args: argparse.Namespace) -> None:
    params, game, train, _ = _setup({"learning_starts": 500})
    model = make_model(params, game, "full", train)
    model.learn(500)
    prof = cProfile.Profile()
    prof.enable()
    model.learn(args.steps, reset_num_timesteps=False)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(25)
    print(out.getvalue())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--steps", type=int, default=4000)
    s.set_defaults(func=speed)
    p = sub.add_parser("profile")
    p.add_argument("--steps", type=int, default=2000)
    p.set_defaults(func=profile)
    args = ap.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
