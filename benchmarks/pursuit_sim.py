"""Benchmark: batched pursuit simulator game-steps/s (no policy), baselines over the test games,
and the gymnasium env's cost per step. Prints figures; asserts nothing.

    python -m benchmarks.pursuit_sim [--games 5000]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from stages.params import BaselineParams, PursuitScenarioParams
from stages.simulate.play import play_games
from stages.simulate.baselines import make_baselines
from stages.simulate.env import PursuitEnv
from stages.simulate.games import PursuitGames
from stages.simulate.scenarios import make_scenario_sets


def batched_steps_per_second(scen: dict, params: PursuitScenarioParams) -> tuple[float, float, int]:
    """Game-steps/s with a fixed action (no policy): stepping alone, and with the reset included."""
    t0 = time.perf_counter()
    games = PursuitGames(scen, params.game)
    t1 = time.perf_counter()
    actions = np.tile([params.game.max_accel, 0.05], (games.n, 1))
    steps = 0
    while games.n_live:
        steps += games.n_live
        games.step(actions[: games.n_live])
    t2 = time.perf_counter()
    return steps / (t2 - t1), steps / (t2 - t0), steps


def env_step_cost(params: PursuitScenarioParams, n_steps: int = 3000) -> float:
    """Seconds per env.step (filterpy tracker, float32 observation)."""
    env = PursuitEnv(scenario_params=params)
    env.reset(seed=0)
    env.action_space.seed(0)
    done, t0 = False, time.perf_counter()
    for _ in range(n_steps):
        _, _, done, _, _ = env.step(env.action_space.sample())
        if done:
            env.reset()
    return (time.perf_counter() - t0) / n_steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--games", type=int, default=5000)
    args = ap.parse_args()
    params = PursuitScenarioParams(n_train=1, n_test=args.games)
    scen = make_scenario_sets(params)["test"]
    rate, rate_with_reset, steps = batched_steps_per_second(scen, params)
    print(f"batched simulator, {args.games} games, no policy: {steps} game-steps, "
          f"{rate:,.0f} game-steps/s stepping ({rate_with_reset:,.0f}/s with reset and noise draw)")
    t0 = time.perf_counter()
    for policy in make_baselines(BaselineParams(), params.game):
        t = time.perf_counter()
        result = play_games(policy, scen, params.game, record_steps=False)
        print(f"  {policy.name:>20}: {int((result.games['outcome'] == 'win').sum()):5d} captures, "
              f"{time.perf_counter() - t:5.2f} s")
    print(f"all baselines over {args.games} games: {time.perf_counter() - t0:.1f} s")
    per_step = env_step_cost(params)
    print(f"gymnasium env: {per_step * 1e6:.0f} µs per step ({1 / per_step:,.0f} steps/s); "
          f"batched/env speed ratio {rate * per_step:,.0f}×")


if __name__ == "__main__":
    main()
