"""Play a policy over many scenarios in the batched simulator: a games frame and, if asked, the
per-step columns (plain arrays; the record stage turns them into its steps table).

The steps have one row per decision (the state a policy saw at ``step`` and the action it took)
plus one terminal row per game with the final state and a NaN action and reward.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
import pandas as pd

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.games import ObsKind, PursuitGames

CONDITIONS = ("initial_distance", "initial_angle", "target_speed")


class Policy(Protocol):
    """Anything that plays the pursuit game from a batch of observations."""

    name: str
    obs_kind: ObsKind

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 2) for observations (N, obs_dim)."""
        ...


# Called once per decision with (game ids, steps, observations, actions) of the live games.
StepObserver = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


@dataclass
class Rollout:
    """Result of one policy over a set of scenarios: the games, and per batch the step columns
    (rows sorted by game, then step)."""

    games: pd.DataFrame
    steps: list[dict[str, np.ndarray]] = field(default_factory=list)


def _step_rows(policy: str, game_ids: np.ndarray, snap: dict[str, np.ndarray], actions: np.ndarray,
               rewards: np.ndarray) -> dict[str, np.ndarray]:
    return {"policy": np.full(len(game_ids), policy, dtype=object), "game_id": np.asarray(game_ids),
            **snap, "accel": actions[:, 0], "dphi": actions[:, 1], "reward": rewards}


def _concat_sorted(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.lexsort((cols["step"], cols["game_id"]))
    return {k: v[order] for k, v in cols.items()}


def play_games(policy: Policy, scenarios: dict[str, np.ndarray], game: GameParams, *,
               record_steps: bool = True, batch_size: int = 5000,
               observer: StepObserver | None = None,
               progress: Callable[[int], None] | None = None,
               games_class: type[PursuitGames] = PursuitGames) -> Rollout:
    """Play ``policy`` on every scenario, ``batch_size`` games at a time.

    Returns the games frame and, if ``record_steps``, the step columns of each batch.
    ``observer`` sees every decision (e.g. to record activations). ``games_class``: the batched games
    played (a subclass may observe otherwise, e.g. the true state in scripts/pursuit_information.py).
    """
    n = len(scenarios["seed"])
    game_frames, step_batches = [], []
    for lo in range(0, n, batch_size):
        chunk = {k: np.asarray(v)[lo:lo + batch_size] for k, v in scenarios.items()}
        games = games_class(chunk, game)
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
                parts.append(_step_rows(policy.name, ids[live], snap, act, rewards))
        if record_steps:
            nan = np.full(games.n, np.nan)
            parts.append(_step_rows(policy.name, ids[games.index], games.snapshot(slice(None)),
                                    np.stack([nan, nan], -1), nan))
            step_batches.append(_concat_sorted(parts))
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
    return Rollout(pd.concat(game_frames, ignore_index=True), step_batches)
