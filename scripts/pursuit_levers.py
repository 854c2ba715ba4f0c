"""Choose the pursuit agent's training defaults on validation: one run per lever, each changing
exactly one train.pursuit value from params.yaml, scored on the selection set (train-stream
scenarios that neither train nor pick the checkpoint). The test games are not touched.

    python scripts/pursuit_levers.py [--executor ray|serial] [--only NAME ...] [--variant full] [--base TEXT] [--out plots/train_pursuit/levers.csv]

The runs are independent jobs: Ray tasks (stages.train.jobs: this machine's cores, or the cluster at
RAY_ADDRESS), or one after another in this process with ``--executor serial``.

Each run is one variant (default: full) with the default budget; prints and writes one row per run: the
selection-set capture rate (what defaults are chosen on), the best validation rate and its step,
and the wall time (noisy: a shared machine). ``--base`` names the defaults the rows were run on
(rows of different bases are kept side by side: compare rows of one base only).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import time

import numpy as np
import pandas as pd

from stages import artifacts
from stages.params import GameParams, ParamsError, TrainPursuitParams, load_params
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import VARIANT_OBS, capture_rate, make_law, split_validation, train_ddpg
from stages.train.jobs import EXECUTORS, run_jobs

# Each lever: name -> the train.pursuit fields it changes from params.yaml (one idea per row).
LEVERS: dict[str, dict] = {
    "default": {},
    "reward_seed": {"reward": "seed", "loss_penalty": 1500.0},       # the text's Eq. 8 with its loss penalty
    "reward_potential": {"reward": "potential"},
    "batch_norm": {"batch_norm": True},
    "td3": {"twin_critics": True, "policy_delay": 2, "target_policy_noise": 0.2},
    "batch_256": {"batch_size": 256},
    "lr_decay": {"learning_rate_final": 1.0e-4},
    "lr_3e-4": {"learning_rate": 3.0e-4},
    # round 2: the single levers that won on the selection set, combined (each row still names all it changes)
    "bn_td3": {"batch_norm": True, "twin_critics": True, "policy_delay": 2, "target_policy_noise": 0.2},
    "bn_td3_potential": {"batch_norm": True, "twin_critics": True, "policy_delay": 2, "target_policy_noise": 0.2,
                         "reward": "potential"},
    "bn_td3_lr_decay": {"batch_norm": True, "twin_critics": True, "policy_delay": 2, "target_policy_noise": 0.2,
                        "learning_rate_final": 1.0e-4},
    # the budget confound of the full vs no_covariance ablation: twice the default steps
    "budget_x2": {"total_timesteps": 240000},
    # round 3 (on the BN default and the filter with the unbiased conversion): the last two levers
    "noise_decay": {"noise_sigma_final_share": 0.25},
    "curriculum": {"curriculum_steps": 60000, "curriculum_start_speed": 2.0},
    # the default with other seeds: how far one run's selection rate moves by chance alone
    "seed_1": {"seed": 1},
    "seed_2": {"seed": 2},
    # the curriculum, the one round-3 lever above the default's seed spread, on the same other seeds
    "curriculum_seed_1": {"curriculum_steps": 60000, "curriculum_start_speed": 2.0, "seed": 1},
    "curriculum_seed_2": {"curriculum_steps": 60000, "curriculum_start_speed": 2.0, "seed": 2},
    # round 4 (on the curriculum default): a longer curriculum
    "curriculum_long": {"curriculum_steps": 90000},
    # the residual variant (--variant residual, issue 23): the intercept law plus a bounded correction.
    # "residual.<key>" changes train.pursuit.residual.<key> (keep_law: validate the law itself at step 0,
    # so keep_best may keep it; the first row's changes call it eval_at_start). Rows of this variant list
    # every setting they ran with, and the law's own rates beside the learned ones: validating the
    # untrained agent (the law) changes nothing in training (no RNG draw, no weight), so one run answers
    # both "keep_best among the learned checkpoints" (select_capture_rate) and "the law counts too"
    # (select_if_law_counts).
    "residual_keep_law": {"residual.keep_law": True},
    # half the budget, the curriculum halved with it (the full variant's validation peaks near 40k)
    "residual_60k": {"total_timesteps": 60000, "curriculum_steps": 30000},
    "residual_60k_bound_0.25": {"total_timesteps": 60000, "curriculum_steps": 30000, "residual.bound": 0.25},
    "residual_60k_bound_1": {"total_timesteps": 60000, "curriculum_steps": 30000, "residual.bound": 1.0},
    "residual_60k_lr_3e-4": {"total_timesteps": 60000, "curriculum_steps": 30000, "learning_rate": 3.0e-4},
    # the critic alone for the first 20k learning steps (Silver et al. 2018's burn-in), with the small bound
    "residual_60k_bound_0.25_burn_in": {"total_timesteps": 60000, "curriculum_steps": 30000,
                                        "residual.bound": 0.25, "residual.critic_burn_in": 20000},
    # the budget lever on the robust law: four times the default steps (the curriculum unchanged), two seeds
    "residual_240k": {"total_timesteps": 240000},
    "residual_240k_seed_1": {"total_timesteps": 240000, "seed": 1},
}


def with_lever(base: TrainPursuitParams, changes: dict) -> TrainPursuitParams:
    """``base`` with the lever's changes; a dotted key reaches into a nested section."""
    flat = {k: v for k, v in changes.items() if "." not in k}
    nested: dict[str, dict] = {}
    for key, value in changes.items():
        if "." in key:
            section, field = key.split(".", 1)
            nested.setdefault(section, {})[field] = value
    return dataclasses.replace(base, **flat, **{k: dataclasses.replace(getattr(base, k), **v)
                                                for k, v in nested.items()})


def check_levers(names: list[str], base: TrainPursuitParams) -> None:
    """Build every named lever's params before any run starts: an invalid one (say, a seed that is also
    one of ``extra_seeds``) is a ParamsError naming the lever, not a failure minutes into a sweep
    that takes the finished runs down with it."""
    for name in names:
        try:
            with_lever(base, LEVERS[name])
        except ParamsError as exc:
            raise ParamsError(f"lever {name!r} ({LEVERS[name]}): {exc}") from None


def run(name: str, game: GameParams, base: TrainPursuitParams, scenarios: dict, variant: str = "full",
        base_label: str = "") -> dict:
    """Train ``variant`` with one lever changed; its scores."""
    params = with_lever(base, LEVERS[name])
    if variant == "residual":   # every residual row says what it ran with (the defaults move as rows are chosen)
        changes = {**dataclasses.asdict(params.residual), "learning_rate": params.learning_rate,
                   "total_timesteps": params.total_timesteps, "curriculum_steps": params.curriculum_steps}
    else:
        changes = LEVERS[name]
    t0 = time.perf_counter()
    _, history = train_ddpg(params, game, variant, scenarios)
    minutes = (time.perf_counter() - t0) / 60
    extra = {}
    if variant == "residual":
        law = make_law(params.residual, game)
        _, val, select = split_validation(scenarios, params.eval_games, params.select_games)
        law_val, law_select = capture_rate(law, val, game), capture_rate(law, select, game)
        learned = [r for r in history.rows if r["step"] > 0]
        best = max(learned, key=lambda r: r["val_capture_rate"])       # first best, as keep_best keeps it
        extra = {"law_val_capture_rate": law_val, "law_select_capture_rate": law_select,
                 "best_learned_val_capture_rate": best["val_capture_rate"], "best_learned_step": best["step"],
                 "select_if_law_counts": law_select if law_val >= best["val_capture_rate"] else
                 history.select_capture_rate}
    return {"lever": name, "variant": variant, "base": base_label, "changes": str(changes),
            "select_capture_rate": history.select_capture_rate,
            "best_val_capture_rate": history.best_capture_rate, "best_step": history.best_step,
            "final_val_capture_rate": history.rows[-1]["val_capture_rate"],
            "steps": history.rows[-1]["step"], "minutes": minutes,
            "curve": " ".join(f"{r['val_capture_rate']:.3f}" for r in history.rows), **extra}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--executor", choices=EXECUTORS, default="ray")
    ap.add_argument("--only", nargs="*", choices=sorted(LEVERS))
    ap.add_argument("--out", default="plots/train_pursuit/levers.csv")
    ap.add_argument("--variant", default="full", choices=sorted(VARIANT_OBS))
    ap.add_argument("--base", default="", help="what the defaults were when these rows ran")
    args = ap.parse_args()
    names = args.only or list(LEVERS)
    # Read once here: every run sees the same params and scenarios, whatever is edited meanwhile.
    game = load_params(GameParams, "simulate.pursuit.game")
    base = load_params(TrainPursuitParams, "train.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    check_levers(names, base)

    def show(_: int, row: dict) -> None:
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items() if k != "curve"}, flush=True)

    rows = run_jobs(run, names, game, base, scenarios, args.variant, args.base, executor=args.executor,
                    threads=base.torch_threads, on_done=show)
    table = pd.DataFrame(rows)
    if os.path.exists(args.out) and args.only:
        old = pd.read_csv(args.out)
        if "variant" not in old:
            old["variant"] = "full"
        old["base"] = old["base"].fillna("") if "base" in old else ""
        same = old["lever"].isin(names) & (old["variant"] == args.variant) & (old["base"] == args.base)
        table = pd.concat([old[~same], table], ignore_index=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    table.to_csv(args.out, index=False)
    print(table.drop(columns="curve").to_string(index=False))


if __name__ == "__main__":
    main()
