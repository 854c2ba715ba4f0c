"""Play a policy over many scenarios in the batched simulator; tidy games and steps tables.

The steps table has one row per decision (the state a policy saw at ``step`` and the action it
took) plus one terminal row per game with the final state and a NaN action and reward.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pandas as pd
import pyarrow as pa

from stages.artifacts import Schema
from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.baselines import Policy
from stages.simulate.games import PursuitGames

CONDITIONS = ("initial_distance", "initial_angle", "target_speed")

GAMES_SCHEMA = Schema("pursuit_games", 1, pa.schema([
    ("policy", pa.string()),
    ("game_id", pa.int64()),
    ("seed", pa.int64()),
    ("outcome", pa.string()),
    ("steps", pa.int32()),
    ("return", pa.float64()),
    ("initial_distance", pa.float64()),
    ("initial_angle", pa.float64()),
    ("target_speed", pa.float64()),
    ("capturable", pa.bool_()),
]))

_F32_STEP_COLUMNS = (
    "pursuer_x", "pursuer_y", "pursuer_vx", "pursuer_vy",
    "target_x", "target_y", "target_vx", "target_vy",
    "range_meas", "bearing_meas",
    "est_x", "est_y", "est_vx", "est_vy",
    "pursuer_est_x", "pursuer_est_y", "pursuer_est_vx", "pursuer_est_vy",
    "accel", "dphi", "reward", "distance",
)
STEPS_SCHEMA = Schema("pursuit_steps", 1, pa.schema(
    [("policy", pa.string()), ("game_id", pa.int64()), ("step", pa.int32())]
    + [(c, pa.float32()) for c in _F32_STEP_COLUMNS[:14]]
    + [("cov", pa.list_(pa.float32(), 10))]
    + [(c, pa.float32()) for c in _F32_STEP_COLUMNS[14:]]
))

# Called once per decision with (game ids, steps, observations, actions) of the live games.
StepObserver = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


@dataclass
class Rollout:
    """Result of one policy over a set of scenarios."""

    games: pd.DataFrame
    steps: list[pa.Table] = field(default_factory=list)


def _steps_table(policy: str, game_ids: np.ndarray, snap: dict[str, np.ndarray], actions: np.ndarray,
                 rewards: np.ndarray) -> pa.Table:
    cols = {"policy": np.full(len(game_ids), policy, dtype=object), "game_id": game_ids,
            "step": snap["step"].astype(np.int32)}
    extra = {"accel": actions[:, 0], "dphi": actions[:, 1], "reward": rewards}
    for c in STEPS_SCHEMA.arrow.names[3:]:
        if c == "cov":
            flat = pa.array(snap["cov"].astype(np.float32).ravel())
            cols[c] = pa.FixedSizeListArray.from_arrays(flat, 10)
        else:
            cols[c] = (extra[c] if c in extra else snap[c]).astype(np.float32)
    return pa.table(cols, schema=STEPS_SCHEMA.arrow)


def play_games(policy: Policy, scenarios: dict[str, np.ndarray], game: GameParams, *,
               record_steps: bool = True, batch_size: int = 5000,
               observer: StepObserver | None = None,
               progress: Callable[[int], None] | None = None) -> Rollout:
    """Play ``policy`` on every scenario, ``batch_size`` games at a time.

    Returns the games table and, if ``record_steps``, the steps tables (one per batch, rows
    sorted by game then step). ``observer`` sees every decision (e.g. to record activations).
    """
    n = len(scenarios["seed"])
    game_frames, step_tables = [], []
    for lo in range(0, n, batch_size):
        chunk = {k: np.asarray(v)[lo:lo + batch_size] for k, v in scenarios.items()}
        games = PursuitGames(chunk, game)
        ids = np.asarray(chunk["game_id"])
        parts = []
        while games.n_live:
            live = games.live_index
            obs = games.observe(policy.obs_kind)
            act = dyn.check_actions(policy.act(obs), game)
            if observer is not None:
                observer(ids[live], games.k[games.live].copy(), obs, act)
            snap = games.snapshot(games.live) if record_steps else None
            rewards = games.step(act)
            if record_steps:
                parts.append(_steps_table(policy.name, ids[live], snap, act, rewards))
        if record_steps:
            nan = np.full(games.n, np.nan)
            parts.append(_steps_table(policy.name, ids[games.index], games.snapshot(slice(None)),
                                      np.stack([nan, nan], -1), nan))
            table = pa.concat_tables(parts)
            order = np.lexsort((table["step"].to_numpy(), table["game_id"].to_numpy()))
            step_tables.append(table.take(order))
        outcome = games.in_scenario_order(games.outcome)
        game_frames.append(pd.DataFrame({
            "policy": policy.name, "game_id": ids, "seed": chunk["seed"],
            "outcome": np.asarray(dyn.OUTCOMES, dtype=object)[outcome],
            "steps": games.in_scenario_order(games.k).astype(np.int32),
            "return": games.in_scenario_order(games.returns),
            **{c: chunk[c] for c in CONDITIONS}, "capturable": chunk["capturable"],
        }))
        if progress is not None:
            progress(len(ids))
    return Rollout(pd.concat(game_frames, ignore_index=True), step_tables)
