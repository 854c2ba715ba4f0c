"""Choose the pursuit agent's training defaults on validation: one run per lever, each changing
exactly one train.pursuit value from params.yaml, scored on the selection set (train-stream
scenarios that neither train nor pick the checkpoint). The test games are not touched.

    python scripts/pursuit_levers.py [--jobs 2] [--only NAME ...] [--variant full] [--base TEXT] [--out plots/train_pursuit/levers.csv]

Each run is one variant (default: full) with the default budget; prints and writes one row per run: the
selection-set capture rate (what defaults are chosen on), the best validation rate and its step,
and the wall time (noisy: a shared machine). ``--base`` names the defaults the rows were run on
(rows of different bases are kept side by side: compare rows of one base only).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import train_ddpg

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
}


def run(name: str, game: GameParams, base: TrainPursuitParams, scenarios: dict, variant: str = "full",
        base_label: str = "") -> dict:
    """Train ``variant`` with one lever changed; its scores."""
    params = dataclasses.replace(base, **LEVERS[name])
    t0 = time.perf_counter()
    _, history = train_ddpg(params, game, variant, scenarios)
    return {"lever": name, "variant": variant, "base": base_label, "changes": str(LEVERS[name]), "select_capture_rate": history.select_capture_rate,
            "best_val_capture_rate": history.best_capture_rate, "best_step": history.best_step,
            "final_val_capture_rate": history.rows[-1]["val_capture_rate"],
            "steps": history.rows[-1]["step"], "minutes": (time.perf_counter() - t0) / 60,
            "curve": " ".join(f"{r['val_capture_rate']:.3f}" for r in history.rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", nargs="*", choices=sorted(LEVERS))
    ap.add_argument("--out", default="plots/train_pursuit/levers.csv")
    ap.add_argument("--variant", default="full", choices=("full", "no_covariance", "no_uncertainty"))
    ap.add_argument("--base", default="", help="what the defaults were when these rows ran")
    args = ap.parse_args()
    names = args.only or list(LEVERS)
    # Read once here: every run sees the same params and scenarios, whatever is edited meanwhile.
    game = load_params(GameParams, "simulate.pursuit.game")
    base = load_params(TrainPursuitParams, "train.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    n = len(names)
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = []
        for row in pool.map(run, names, [game] * n, [base] * n, [scenarios] * n, [args.variant] * n,
                            [args.base] * n):
            rows.append(row)
            print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items() if k != "curve"},
                  flush=True)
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
