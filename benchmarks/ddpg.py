"""DDPG benchmarks: training speed, recording speed, and what each lever buys. Prints figures.

    python -m benchmarks.ddpg speed                 # updates/s, env steps/s in training, record games/s
    python -m benchmarks.ddpg levers --steps 40000 '{"batch_norm": true}' '{"batch_norm": false}'
    python -m benchmarks.ddpg profile               # where a short training run spends its time

``levers`` trains each configuration (JSON overrides of train.pursuit in params.yaml) on the same
train scenarios for the same env steps, prints validation captures as training goes, and the
test-set captures of its best-validation checkpoint (as the train stage keeps).
Needs ``data/simulate/pursuit_train.parquet`` (``dvc repro simulate_pursuit``).
"""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import json
import pstats
import time

import numpy as np
import torch as th

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.record.activations import activation_schema, recording
from stages.simulate.play import play_games
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import DDPGPolicy, make_model, split_validation
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS


def _setup(overrides: dict) -> tuple[TrainPursuitParams, GameParams, dict, dict]:
    game = load_params(GameParams, "simulate.pursuit.game")
    params = dataclasses.replace(load_params(TrainPursuitParams, "train.pursuit"), **overrides)
    scen = {k: np.asarray(v) for k, v in artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    train, val = split_validation(scen, params.eval_games)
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


def levers(args: argparse.Namespace) -> None:
    configs = [json.loads(c) for c in args.configs] or [{}]
    for overrides in configs:
        params, game, train, val = _setup({**overrides, "total_timesteps": args.steps})
        model = make_model(params, game, "full", train)
        policy = DDPGPolicy("x", model, "full")
        t0, curve, best = time.perf_counter(), [], (-1, None)
        while model.num_timesteps < args.steps:
            model.learn(args.every, reset_num_timesteps=model.num_timesteps == 0)
            wins = int((play_games(policy, val, game, record_steps=False).games["outcome"] == "win").sum())
            curve.append(f"{model.num_timesteps // 1000}k:{wins}")
            if wins > best[0]:
                best = (wins, {k: v.clone() for k, v in model.policy.state_dict().items()})
        model.policy.load_state_dict(best[1])
        test = {k: np.asarray(v) for k, v in artifacts.read("simulate/pursuit_test", SCENARIO_SCHEMA).to_pydict().items()}
        test_wins = int((play_games(policy, test, game, record_steps=False).games["outcome"] == "win").sum())
        print(f"{json.dumps(overrides)}: captures of {len(val['seed'])} validation games  " + " ".join(curve)
              + f"; best-validation checkpoint captures {test_wins} of {len(test['seed'])} test games"
              + f"  ({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)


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
    lv = sub.add_parser("levers")
    lv.add_argument("configs", nargs="*")
    lv.add_argument("--steps", type=int, default=40000)
    lv.add_argument("--every", type=int, default=8000)
    lv.set_defaults(func=levers)
    p = sub.add_parser("profile")
    p.add_argument("--steps", type=int, default=2000)
    p.set_defaults(func=profile)
    args = ap.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
