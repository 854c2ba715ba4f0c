"""predict_pursuit's games: the agent's history (train-stream scenarios after the validation and
selection sets, pursued from t = 0 with activations, and held first for each wait) and the test games
at every wait, with the replay check against record_pursuit."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages import artifacts
from stages.params import GameParams, PredictPursuitParams, TrainPursuitParams
from stages.predict.pursuit.history import Played, PlaySettings, play_and_record
from stages.schemas import GAMES_SCHEMA
from stages.simulate.games import PursuitGames
from stages.simulate.scenarios import SCENARIO_SCHEMA

CONDITIONS = ["initial_distance", "initial_angle", "target_speed"]


def read_scenarios(name: str) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in artifacts.read(name, SCENARIO_SCHEMA).to_pydict().items()}


def take(sc: dict, lo: int, hi: int) -> dict:
    """Scenarios ``lo`` … ``hi`` − 1 of a scenario table."""
    return {k: v[lo:hi] for k, v in sc.items()}


def history_scenarios(train_sc: dict, train_p: TrainPursuitParams, history_games: int) -> dict:
    """The agent's own past games: train-stream scenarios after those that chose its checkpoint."""
    lo = train_p.eval_games + train_p.select_games
    return take(train_sc, lo, lo + min(history_games, len(train_sc["seed"]) - lo))


@dataclass
class Plays:
    """History and test plays: ``hist0`` / ``test0`` pursued from t = 0 (with activations), ``hist_w``
    / ``test_w`` by wait (``test_w[0]`` is ``test0``)."""

    hist0: Played
    hist_w: dict[int, Played]
    test0: Played
    test_w: dict[int, Played]
    waits: list[int]


def play_all(policy, history_sc: dict, test_sc: dict, game: GameParams, settings: PlaySettings,
             params: PredictPursuitParams) -> Plays:
    """A ``zero_wait_share`` of the history pursued at once, the rest split evenly over the other waits;
    every test game at every wait."""
    waits = list(range(0, params.max_wait + 1, params.reevaluate_every))
    n_hist = len(history_sc["seed"])
    n0 = int(round(n_hist * params.zero_wait_share)) if len(waits) > 1 else n_hist
    per_wait = (n_hist - n0) // max(len(waits) - 1, 1)
    hist0 = play_and_record(policy, take(history_sc, 0, n0), game, 0, settings, params.batch_size)
    hist_w = {w: play_and_record(policy, take(history_sc, n0 + i * per_wait, n0 + (i + 1) * per_wait), game, w,
                                 settings, params.batch_size, activations=False)
              for i, w in enumerate(waits[1:])}
    test0 = play_and_record(policy, test_sc, game, 0, settings, params.batch_size)
    test_w = {0: test0, **{w: play_and_record(policy, test_sc, game, w, settings, params.batch_size,
                                              activations=False) for w in waits[1:]}}
    return Plays(hist0, hist_w, test0, test_w, waits)


def check_replay(test0: Played) -> None:
    """The test games replayed here must end as the record stage recorded them (same policy, same seeds)."""
    recorded = artifacts.read("record/pursuit_games", GAMES_SCHEMA).to_pandas()
    recorded = recorded[recorded["policy"] == "ddpg_full"].set_index("game_id")["outcome"]
    replay = test0.games.set_index("game_id")["outcome"]
    mismatch = int((recorded.reindex(replay.index) != replay).sum())
    if mismatch:
        raise artifacts.ArtifactError(f"data/record/pursuit_games.parquet: {mismatch} ddpg_full test games end "
                                      "differently when replayed here (a stale record stage?)")


def wins(played: Played) -> np.ndarray:
    return (played.games["outcome"] == "win").to_numpy()


def observe_full(scenarios: dict, game: GameParams) -> np.ndarray:
    return PursuitGames(scenarios, game).observe("full")
