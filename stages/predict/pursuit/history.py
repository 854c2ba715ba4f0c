"""Play the pursuit agent and keep, per game, what its competency model needs: the history (memory
bank) of the agent's own games and the same records for the games it is assessed on.

A game may start with a *hold* of ``w`` s (the pursuer brakes and waits, tracking the target) before
the DDPG policy takes over: the supervisor's "wait and re-evaluate". Per game the record holds the
outcome, length, distance travelled (the energy), the observation when pursuit starts (the actor's
input features), and for games pursued from t = 0 the prefix features and token documents at each
check time, the fixed-length behaviour (for the strategy) and the commitment.

Pure over in-memory scenarios and a policy; the stage entry (:mod:`stages.predict.pursuit`) reads
and writes files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from stages.cluster.behaviours import resample
from stages.cluster.commitment import volatility_curve
from stages.params import GameParams
from stages.encode.pursuit.tokens import PrefixTokeniser
from stages.record.activations import recording
from stages.schemas import activation_schema, run_bounds
from stages.simulate.games import OBSERVATION_COLUMNS, observation_from_steps
from stages.simulate.play import Policy, play_games
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS, actor_inputs

_ACTS = activation_schema("history_activations", ACTIVATION_DIM)


@dataclass
class Held:
    """``policy`` after a hold of ``wait_steps`` decisions (full braking, no turn). All games of one
    batch start together, so the hold is counted in calls (one call per decision)."""

    policy: Policy
    wait_steps: int
    game: GameParams
    calls: int = 0

    @property
    def name(self) -> str:
        return self.policy.name

    @property
    def obs_kind(self):
        return self.policy.obs_kind

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls <= self.wait_steps:
            return np.tile([-self.game.max_accel, 0.0], (len(obs), 1))
        return self.policy.act(obs)


@dataclass
class PlaySettings:
    """What each played game keeps."""

    check_times: Sequence[int]          # decision steps of the in-game predictions
    behaviour_length: int               # resampled points of the strategy behaviour
    commitment_window: int              # trailing decisions of the in-situ commitment
    horizon_step: int                   # Eq. 13 horizon spacing of the game's commitment (the cluster stage's)
    signed_channels: Sequence[int]
    transform: str                      # the actor's input transform
    tokeniser: PrefixTokeniser | None = None


@dataclass
class Played:
    """Per-game records of one set of plays (one row per game in ``games``; arrays aligned to it)."""

    games: pd.DataFrame
    start_inputs: np.ndarray                     # (n, features) observation when pursuit starts (NaN if none)
    prefix: dict[int, np.ndarray] = field(default_factory=dict)      # t -> (n, 2·features + 2) prefix features
    documents: dict[int, list] = field(default_factory=dict)         # t -> token documents (None if ended)
    behaviours: np.ndarray | None = None                              # (n, length·702) for t0 = 0 plays
    in_situ_commitment: dict[int, np.ndarray] = field(default_factory=dict)


def prefix_features(inputs: np.ndarray, distance_so_far: float, t: int) -> np.ndarray:
    """Raw prefix features at decision t: the inputs now, their mean over decisions 0…t, the distance
    travelled so far and t itself."""
    return np.r_[inputs[t], inputs[: t + 1].mean(axis=0), distance_so_far, float(t)]


def cumulative_distance(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Cumulative distance travelled after each row (rows: the states before each decision, then the end)."""
    return np.r_[0.0, np.cumsum(np.hypot(np.diff(px), np.diff(py)))]


def play_and_record(policy: Policy, scenarios: dict[str, np.ndarray], game: GameParams, wait: int,
                    settings: PlaySettings, batch_size: int = 500, activations: bool = True,
                    progress: Callable[[int], None] | None = None) -> Played:
    """Play every scenario with a hold of ``wait`` decisions, then ``policy``; the per-game records.

    With ``activations`` (t0 = 0 plays only: the actor runs at every decision) the prefix features,
    token documents, behaviours and commitments are kept too.
    """
    if activations and wait:
        raise ValueError("activations are recorded only for games pursued from t = 0 (wait 0)")
    n = len(scenarios["seed"])
    rows, start_inputs = [], []
    prefix = {t: [] for t in settings.check_times}
    docs = {t: [] for t in settings.check_times}
    insitu = {t: [] for t in settings.check_times}
    behaviours = []
    for lo in range(0, n, batch_size):
        chunk = {k: np.asarray(v)[lo:lo + batch_size] for k, v in scenarios.items()}
        held = Held(policy, wait, game)
        if activations:
            with recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
                result = play_games(held, chunk, game, record_steps=True, batch_size=len(chunk["seed"]),
                                    observer=rec)
                acts_table = rec.table(_ACTS)
            acts_ids = acts_table["game_id"].to_numpy()
            flat = acts_table["activations"].combine_chunks().values.to_numpy(zero_copy_only=False)
            acts_all = flat.reshape(len(acts_ids), ACTIVATION_DIM)
            act_runs = dict(zip(acts_ids[run_bounds(acts_ids)[0]].tolist(), zip(*run_bounds(acts_ids))))
        else:
            result = play_games(held, chunk, game, record_steps=True, batch_size=len(chunk["seed"]))
        steps = result.steps[0]
        ids = steps["game_id"]
        games = result.games.set_index("game_id")
        obs_all = observation_from_steps({c: steps[c] for c in OBSERVATION_COLUMNS})
        inputs_all = actor_inputs(obs_all, settings.transform)
        for a, b in zip(*run_bounds(ids)):
            gid = int(ids[a])
            g = games.loc[gid]
            T = int(g["steps"])
            dist = cumulative_distance(steps["pursuer_x"][a:b].astype(np.float64),
                                       steps["pursuer_y"][a:b].astype(np.float64))
            inputs = inputs_all[a:b - 1]                    # the decisions (the last row is the end state)
            started = T > wait
            rows.append({"game_id": gid, "seed": int(g["seed"]), "wait": wait, "outcome": g["outcome"], "steps": T,
                         "distance": float(dist[-1]), "hold_distance": float(dist[min(wait, T)]),
                         "started": started, "initial_distance": float(g["initial_distance"]),
                         "initial_angle": float(g["initial_angle"]), "target_speed": float(g["target_speed"]),
                         "capturable": bool(g["capturable"])})
            start_inputs.append(inputs[wait] if started else np.full(inputs_all.shape[1], np.nan))
            if not activations:
                continue
            ra, rb = act_runs[gid]
            acts = acts_all[ra:rb].astype(np.float32)
            behaviours.append(resample(acts, settings.behaviour_length).ravel())
            curve = volatility_curve(acts, settings.horizon_step, settings.signed_channels)
            rows[-1].update(commitment=curve.commitment, normalised_commitment=curve.normalised_commitment)
            tokens = settings.tokeniser.decision_tokens(inputs, acts) if settings.tokeniser is not None else None
            for t in settings.check_times:
                live = T > t
                prefix[t].append(prefix_features(inputs, dist[t], t) if live else
                                 np.full(2 * inputs.shape[1] + 2, np.nan))
                docs[t].append(settings.tokeniser.prefix_document(tokens, t) if live and tokens is not None else None)
                if live:
                    window = acts[max(0, t + 1 - settings.commitment_window): t + 1]
                    # one horizon, the whole trailing window: a fixed length, so no length confound
                    insitu[t].append(volatility_curve(window, len(window), settings.signed_channels).commitment)
                else:
                    insitu[t].append(np.nan)
        if progress is not None:
            progress(len(chunk["seed"]))
    out = Played(pd.DataFrame(rows), np.asarray(start_inputs, dtype=np.float64))
    if activations:
        out.prefix = {t: np.asarray(v, dtype=np.float64) for t, v in prefix.items()}
        out.documents = docs
        out.behaviours = np.asarray(behaviours, dtype=np.float32)
        out.in_situ_commitment = {t: np.asarray(v, dtype=np.float64) for t, v in insitu.items()}
    return out


def fit_tokeniser(policy: Policy, scenarios: dict[str, np.ndarray], game: GameParams, transform: str,
                  n_bins: int, top_units: int, stride: int) -> PrefixTokeniser:
    """The prefix tokeniser's bins from every decision of ``policy`` over ``scenarios`` (a history sample)."""
    steps = play_games(policy, scenarios, game, record_steps=True, batch_size=len(scenarios["seed"])).steps[0]
    decisions = ~np.isnan(steps["accel"])
    obs = observation_from_steps({c: steps[c][decisions] for c in OBSERVATION_COLUMNS})
    return PrefixTokeniser.fit(actor_inputs(obs, transform), n_bins, ACTIVATION_DIM - 2, top_units, stride)
