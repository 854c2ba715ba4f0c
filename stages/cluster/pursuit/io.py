"""The cluster stage's readers of the record stage's pursuit artifacts: activations a game at a time,
one policy's rows, per-game tracks, actions and the actor's inputs (no domain logic, no figures)."""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from tqdm import tqdm

from stages import artifacts
from stages.cluster.behaviours import Behaviours, assemble
from stages.cluster.pursuit import figures as pursuit_figures
from stages.cluster.commitment import commitments
from stages.cluster.pursuit.analysis import ProbeRows
from stages.params import ClusterPursuitParams, GameParams
from stages.schemas import GAMES_SCHEMA, PURSUIT_ACTIVATIONS_SCHEMA, STEPS_SCHEMA, run_bounds
from stages.simulate.dynamics import max_turn
from stages.simulate.games import OBSERVATION_COLUMNS, observation_from_steps
from stages.train.pursuit_policy import actor_inputs

log = logging.getLogger(__name__)
TRACK_COLUMNS = ["game_id", "step", "pursuer_x", "pursuer_y", "pursuer_vx", "pursuer_vy", "target_vx", "target_vy",
                 "accel", "dphi"]

def iter_activations(path: Path, batch_games: int = 64) -> Iterator[tuple[int, np.ndarray]]:
    """(game_id, steps × 702 float16 matrix) per game, a few row groups (= games) at a time."""
    pf = pq.ParquetFile(path)
    n = pf.num_row_groups
    for lo in tqdm(range(0, n, batch_games), desc="activations", unit="batch", leave=False):
        t = pf.read_row_groups(list(range(lo, min(lo + batch_games, n))), columns=["game_id", "activations"])
        ids = t["game_id"].to_numpy()
        col = t["activations"].combine_chunks()
        values = col.values.to_numpy(zero_copy_only=False).reshape(len(ids), col.type.list_size)
        for a, b in zip(*run_bounds(ids)):
            yield int(ids[a]), values[a:b]


def read_filtered(name: str, schema: artifacts.Schema, policy: str, columns: list[str],
                  game_ids: list[int] | None = None) -> pd.DataFrame:
    """Rows of one policy (and some games) of a multi-policy artifact, its schema checked first."""
    path = artifacts.artifact_path(name)
    artifacts.read_table(path, schema, columns=[])              # schema and version check, no data
    filters = [("policy", "==", policy)] + ([("game_id", "in", game_ids)] if game_ids is not None else [])
    return pq.read_table(path, columns=columns, filters=filters).to_pandas()


def split_tracks(steps: pd.DataFrame) -> dict[int, dict[str, np.ndarray]]:
    """Per game id, its per-step arrays (rows sorted by step, the terminal row last)."""
    steps = steps.sort_values(["game_id", "step"], kind="stable")
    ids = steps["game_id"].to_numpy()
    cols = {c: steps[c].to_numpy() for c in steps.columns if c != "game_id"}
    return {int(ids[a]): {c: v[a:b] for c, v in cols.items()} for a, b in zip(*run_bounds(ids))}


def action_items(tracks: dict[int, dict[str, np.ndarray]], game: GameParams) -> Iterator[tuple[int, np.ndarray]]:
    """(game_id, steps × 2) actions per decision, scaled by their bounds to [−1, 1] like the tanh outputs."""
    max_dphi = max_turn(game)
    for gid, tr in tracks.items():
        ok = ~np.isnan(tr["accel"])                                # drop the terminal row
        yield gid, np.c_[tr["accel"][ok] / game.max_accel, tr["dphi"][ok] / max_dphi]


def input_items(steps: pd.DataFrame, transform: str) -> dict[int, np.ndarray]:
    """Per game id, the actor's inputs at each decision (steps × features): the observations rebuilt
    from the steps table through the actor's fixed transform (terminal rows dropped)."""
    decisions = steps[~steps["accel"].isna()].sort_values(["game_id", "step"], kind="stable")
    feats = actor_inputs(observation_from_steps({c: decisions[c].to_numpy() for c in OBSERVATION_COLUMNS}), transform)
    ids = decisions["game_id"].to_numpy()
    return {int(ids[a]): feats[a:b] for a, b in zip(*run_bounds(ids))}


def probe_rows(items: Iterator[tuple[int, np.ndarray]], inputs: dict[int, np.ndarray], games: list[int],
               kept: dict[int, np.ndarray]) -> Iterator[tuple[int, np.ndarray]]:
    """Pass (game_id, activations) pairs through, keeping those of ``games`` in ``kept`` (probe rows)."""
    wanted = set(games)
    for gid, m in items:
        if gid in wanted:
            if len(m) != len(inputs[gid]):
                raise ValueError(f"game {gid}: {len(m)} activation rows but {len(inputs[gid])} decisions in the "
                                 "steps table")
            kept[gid] = m
        yield gid, m


@dataclass
class Recordings:
    """Everything the cluster stage reads, per game of one policy."""

    games: pd.DataFrame
    behaviours: Behaviours
    actions: Behaviours
    inputs: Behaviours
    tracks: dict
    commitment_ids: np.ndarray
    curves: list
    probe: ProbeRows


def load_recordings(params: ClusterPursuitParams, game: GameParams, transform: str, timings: dict) -> Recordings:
    """Read and assemble the record stage's artifacts for ``params.policy`` (wall times into ``timings``)."""
    games = read_filtered("record/pursuit_games", GAMES_SCHEMA, params.policy, GAMES_SCHEMA.arrow.names)
    if games.empty:
        raise artifacts.ArtifactError(f"data/record/pursuit_games.parquet: no games of policy {params.policy!r}")
    acts_path = artifacts.artifact_path("record/pursuit_activations")
    artifacts.read_table(acts_path, PURSUIT_ACTIVATIONS_SCHEMA, columns=[])
    recorded = (artifacts.read_params(acts_path) or {}).get("record", {}).get("activations_variant")
    if recorded is not None and f"ddpg_{recorded}" != params.policy:
        raise artifacts.ArtifactError(f"{acts_path}: holds the activations of ddpg_{recorded}, but "
                                      f"cluster.pursuit.policy is {params.policy!r}")
    b = params.behaviours
    steps = read_filtered("record/pursuit_steps", STEPS_SCHEMA, params.policy,
                          ["game_id", "step", "accel", *OBSERVATION_COLUMNS])
    inputs_by_game = input_items(steps, transform)
    del steps
    rng = np.random.default_rng(params.seed)
    probe_ids = sorted(rng.choice(games["game_id"].to_numpy(), min(params.inputs.probe_games, len(games)),
                                  replace=False).tolist())
    kept: dict[int, np.ndarray] = {}
    t = time.perf_counter()
    behaviours = assemble(probe_rows(iter_activations(acts_path), inputs_by_game, probe_ids, kept), b.length,
                          b.method, game.max_steps)
    timings["behaviour_assembly_s"] = time.perf_counter() - t
    inputs = assemble(iter(inputs_by_game.items()), b.length, b.method, game.max_steps)
    probe = ProbeRows(np.concatenate([inputs_by_game[g] for g in probe_ids]),
                      np.concatenate([kept[g] for g in probe_ids]).astype(np.float32),
                      np.concatenate([np.full(len(kept[g]), g) for g in probe_ids]))
    c = params.commitment
    t = time.perf_counter()
    com_ids, curves = commitments(iter_activations(acts_path), c.horizon_step, c.signed_channels, c.signed_mode,
                                  c.signed_shift)
    timings["commitment_s"] = time.perf_counter() - t
    tracks = split_tracks(read_filtered("record/pursuit_steps", STEPS_SCHEMA, params.policy, TRACK_COLUMNS))
    actions = assemble(action_items(tracks, game), b.length, b.method, game.max_steps)
    log.info("behaviours %.1f s, commitment %.1f s", timings["behaviour_assembly_s"], timings["commitment_s"])
    return Recordings(games, behaviours, actions, inputs, tracks, com_ids, curves, probe)


def write_gallery(picks: dict[int, list[int]], labels: dict[int, str], games: pd.DataFrame,
                  policy: str, game: GameParams, root: Path) -> int:
    """One folder per strategy of trajectory images (Appendix); built beside ``root``, then swapped in."""
    ids = sorted({i for v in picks.values() for i in v})
    tracks = split_tracks(read_filtered("record/pursuit_steps", STEPS_SCHEMA, policy,
                                        ["game_id", "step", "pursuer_x", "pursuer_y", "target_x", "target_y",
                                         "est_x", "est_y", "cov"], ids)) if ids else {}
    for tr in tracks.values():
        tr["cov"] = np.stack(tr["cov"])
    g = games.set_index("game_id")
    tmp = root.with_name(f".{root.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    count = 0
    for s, gids in picks.items():
        folder = tmp / f"strategy_{s:02d}_{labels[s].replace(' ', '-')}"
        folder.mkdir(parents=True, exist_ok=True)
        for gid in gids:
            row = {"game_id": gid, **g.loc[gid].to_dict()}
            fig = pursuit_figures.gallery_image(tracks[gid], game,
                                                f"strategy {s} ({labels[s]}) · game {gid} · {row['outcome']}")
            artifacts.save_figure(fig, folder / pursuit_figures.gallery_name(row))
            count += 1
    shutil.rmtree(root, ignore_errors=True)
    tmp.rename(root)
    return count
