"""The pursuit agent's introspection (Chapter 3) over in-memory data: strategies, their descriptors and
conditions, commitment statistics and the metrics. Pure: the stage entry (:mod:`stages.cluster.pursuit`)
reads the recordings and writes what this returns. The domain-agnostic pieces (the clusterer, outcome
shares, the gallery draw) are :mod:`stages.cluster.core`'s.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import pandas as pd

from stages.cluster.behaviours import Behaviours
from stages.cluster.commitment import Volatility, compare_groups, length_controlled
from stages.cluster.core import make_clusterer, make_embedder, outcome_shares
from stages.cluster.embedding import separability
from stages.cluster.inputs_vs_behaviours import linear_probe, outcome_gain, strategy_agreement
from stages.cluster.pursuit.descriptors import DESCRIPTORS, suggest_label, trajectory_descriptors
from stages.cluster.strategies import StrategyClusterer, weighted_outcome_entropy
from stages.params import ClusterPursuitParams
from stages.schemas import OUTCOME_NAMES, angle_class

log = logging.getLogger(__name__)
OUTCOMES = OUTCOME_NAMES
MW_PAIRS = (("win", "timeout_loss"), ("win", "max_dist_loss"))
# The actor's hooked layers as column slices of its 702 activations (stages.train.pursuit_policy).
ACTOR_LAYERS = {"hidden1": slice(0, 400), "hidden2": slice(400, 700), "output": slice(700, 702)}


@dataclass
class ProbeRows:
    """Per-decision rows of some games for the linear probe: the actor's inputs, its activations
    and each row's game id."""

    inputs: np.ndarray
    activations: np.ndarray
    groups: np.ndarray


@dataclass
class Introspection:
    """Everything the stage writes, as tables and objects."""

    clusterer: StrategyClusterer
    strategies: pd.DataFrame            # one row per game
    summary: pd.DataFrame               # one row per strategy: outcome mix, label, descriptors, conditions
    elbow: pd.DataFrame                 # one row per k of the sweep
    game_descriptors: pd.DataFrame      # one row per game
    commitment: pd.DataFrame            # one row per game (with the curves)
    metrics: dict
    timings: dict = field(default_factory=dict)


def describe_games(tracks: Mapping[int, Mapping[str, np.ndarray]], games: pd.DataFrame,
                   params: ClusterPursuitParams) -> pd.DataFrame:
    """Per game: the trajectory descriptors and the label its own outcome and shape suggest."""
    rows = []
    for gid, outcome in zip(games["game_id"], games["outcome"]):
        d = trajectory_descriptors(tracks[int(gid)], params.descriptors)
        d["game_label"] = suggest_label(d, float(outcome == "win"), params.descriptors)
        rows.append({"game_id": int(gid), **d})
    return pd.DataFrame(rows)


def summarise_strategies(frame: pd.DataFrame, params: ClusterPursuitParams) -> pd.DataFrame:
    """Per strategy: games, outcome shares, suggested label (rules on the median descriptors and the
    win share), median descriptors, the conditions (behind / favourable starts, mean initial distance,
    mean target speed) and the median commitment. ``frame`` has one row per game."""
    shares = outcome_shares(frame["strategy"], frame["outcome"], OUTCOMES).set_index("strategy")
    rows = []
    for s, g in frame.groupby("strategy", sort=True):
        share = {o: float(shares.at[s, f"share_{o}"]) for o in OUTCOMES}
        med = {c: float(g[c].median()) for c in DESCRIPTORS}
        classes = angle_class(g["initial_angle"].to_numpy())
        rows.append({
            "strategy": int(s), "games": int(len(g)), **{f"share_{o}": v for o, v in share.items()},
            "label": suggest_label(med, share["win"], params.descriptors),
            "top_game_label": g["game_label"].value_counts().idxmax(),
            **med,
            "behind_share": float((classes == "behind").mean()),
            "favourable_share": float((classes == "favourable").mean()),
            "mean_initial_distance": float(g["initial_distance"].mean()),
            "mean_target_speed": float(g["target_speed"].mean()),
            "median_commitment": float(g["commitment"].median()),
        })
    return pd.DataFrame(rows)


def commitment_table(ids: np.ndarray, curves: list[Volatility]) -> pd.DataFrame:
    """One row per game: commitment (Eq. 13) and its length-normalised form, the game's steps, the
    start of the most volatile horizon, and the curve."""
    return pd.DataFrame({
        "game_id": np.asarray(ids, dtype=np.int64),
        "commitment": [c.commitment for c in curves],
        "normalised_commitment": [c.normalised_commitment for c in curves],
        "steps": np.asarray([c.length for c in curves], dtype=np.int32),
        "peak_start": np.asarray([c.peak_start for c in curves], dtype=np.int32),
        "horizon_starts": [c.starts.astype(np.int32) for c in curves],
        "volatility": [c.volatility.astype(np.float64) for c in curves],
    })


def _align(ids: np.ndarray, games: pd.DataFrame, what: str) -> pd.DataFrame:
    g = games.set_index("game_id")
    missing = sorted(set(map(int, ids)) - set(g.index))
    if missing:
        raise ValueError(f"{what}: {len(missing)} game ids not in the games table (first {missing[:5]})")
    return g.loc[np.asarray(ids)].reset_index()


def commitment_metrics(frame: pd.DataFrame, params: ClusterPursuitParams) -> dict:
    """The text's commitment findings (Eq. 13, Mann–Whitney by outcome) and the same with the game
    length controlled: the length-normalised measure, and wins vs losses within length strata and
    at equal log length (a regression), for both measures. ``frame``: one row per game with
    outcome, commitment, normalised_commitment and steps."""
    def medians(col: str) -> dict:
        return {o: (float(frame.loc[frame["outcome"] == o, col].median()) if (frame["outcome"] == o).any() else None)
                for o in OUTCOMES}

    controlled = {}
    for col in ("commitment", "normalised_commitment"):
        controlled[col] = {f"{a}_gt_{b}": length_controlled(frame[col], frame["outcome"], frame["steps"], a, b,
                                                            params.commitment.length_strata)
                           for a, b in MW_PAIRS}
    steps = {o: (float(frame.loc[frame["outcome"] == o, "steps"].median()) if (frame["outcome"] == o).any() else None)
             for o in OUTCOMES}
    return {
        "horizon_step": params.commitment.horizon_step,
        "median_by_outcome": medians("commitment"),
        "mann_whitney": compare_groups(frame["commitment"], frame["outcome"], MW_PAIRS),
        "median_steps_by_outcome": steps,
        "length_normalised": {"median_by_outcome": medians("normalised_commitment"),
                              "mann_whitney": compare_groups(frame["normalised_commitment"], frame["outcome"],
                                                             MW_PAIRS)},
        "length_controlled": controlled,
    }


def inputs_metrics(inputs: Behaviours, behaviours: Behaviours, outcome: np.ndarray, strategy_labels: np.ndarray,
                   k: int, probe: ProbeRows | None, params: ClusterPursuitParams) -> tuple[dict, np.ndarray]:
    """The control of the separability claim: the inputs' embedding and separability, strategies
    clustered on the inputs (same k) against those on the behaviours, the outcome classifier on
    inputs vs inputs + activations, and the linear probe. Returns the metrics and the inputs'
    embedding (rows in ``behaviours.ids`` order)."""
    pos = pd.Index(inputs.ids).get_indexer(behaviours.ids)
    if (pos < 0).any():
        raise ValueError(f"actor inputs missing for {(pos < 0).sum()} games")
    X_in = inputs.X[pos]
    forced = dataclasses.replace(params.k, force_k=int(k))
    on_inputs = make_clusterer(params.embedding, forced, params.seed).fit(X_in, outcome)
    ip = params.inputs
    out = {
        "separability": separability(on_inputs.embedding_, outcome, params.knn_neighbors, params.cv_folds, params.seed),
        "strategy_ari_inputs_vs_behaviours": strategy_agreement(on_inputs.labels_, strategy_labels),
        "outcome_classifier": outcome_gain(X_in, behaviours.X, outcome, params.cv_folds, ip.outcome_components,
                                           params.seed),
        "input_features": int(inputs.channels),
    }
    if probe is not None:
        out["linear_probe"] = linear_probe(probe.inputs, probe.activations, probe.groups, ACTOR_LAYERS,
                                           ip.probe_folds)
    return out, on_inputs.embedding_


def introspect(behaviours: Behaviours, actions: Behaviours, games: pd.DataFrame,
               tracks: Mapping[int, Mapping[str, np.ndarray]], commitment_ids: np.ndarray,
               curves: list[Volatility], params: ClusterPursuitParams, inputs: Behaviours | None = None,
               probe: ProbeRows | None = None) -> Introspection:
    """Strategies, descriptors, conditions, separability and commitment statistics of the games.

    ``games`` is the games table of the one policy (game_id, outcome, conditions); behaviours,
    actions, the actor's ``inputs`` (optional: the control of the separability claim) and curves are
    keyed by game id and may come in any order.
    """
    timings = {}
    games = _align(behaviours.ids, games, "behaviours")
    outcome = games["outcome"].to_numpy()
    act_pos = pd.Index(actions.ids).get_indexer(behaviours.ids)
    if (act_pos < 0).any():
        raise ValueError(f"actions missing for {(act_pos < 0).sum()} games")

    t = time.perf_counter()
    clusterer = make_clusterer(params.embedding, params.k, params.seed).fit(behaviours.X, outcome)
    timings["umap_and_k_sweep_s"] = time.perf_counter() - t
    timings.update(clusterer.timings_)
    t = time.perf_counter()
    act_embedder = make_embedder(params.embedding, params.seed, actions.X.shape[1]).fit(actions.X[act_pos])
    timings["umap_actions_s"] = time.perf_counter() - t
    E, A = clusterer.embedding_, act_embedder.embedding_

    t = time.perf_counter()
    desc = describe_games(tracks, games, params)
    timings["descriptors_s"] = time.perf_counter() - t
    com = commitment_table(commitment_ids, curves)
    frame = games.merge(desc, on="game_id", how="left")
    frame["strategy"] = clusterer.labels_
    frame = frame.merge(com[["game_id", "commitment", "normalised_commitment", "steps"]].rename(
        columns={"steps": "decisions"}), on="game_id", how="left")
    if frame["commitment"].isna().any():
        raise ValueError(f"commitment missing for {int(frame['commitment'].isna().sum())} games")
    summary = summarise_strategies(frame, params)
    label_of = dict(zip(summary["strategy"], summary["label"]))

    control, I = (None, np.full_like(E, np.nan)) if inputs is None else inputs_metrics(
        inputs, behaviours, outcome, clusterer.labels_, clusterer.n_clusters_, probe, params)
    strategies = pd.DataFrame({
        "game_id": games["game_id"].astype(np.int64), "x": E[:, 0], "y": E[:, 1 % E.shape[1]],
        "strategy": clusterer.labels_.astype(np.int32),
        "strategy_label": [label_of[s] for s in clusterer.labels_],
        "action_x": A[:, 0], "action_y": A[:, 1 % A.shape[1]],
        "input_x": I[:, 0], "input_y": I[:, 1 % I.shape[1]], "outcome": outcome,
    })
    elbow = pd.DataFrame(clusterer.sweep_)

    sep_b = separability(E, outcome, params.knn_neighbors, params.cv_folds, params.seed)
    sep_a = separability(A, outcome, params.knn_neighbors, params.cv_folds, params.seed)
    com_metrics = commitment_metrics(pd.DataFrame({
        "outcome": frame["outcome"], "commitment": frame["commitment"],
        "normalised_commitment": frame["normalised_commitment"], "steps": frame["decisions"]}), params)
    metrics = introspection_metrics(outcome, behaviours, clusterer, summary, elbow, sep_b, sep_a, com_metrics,
                                    control, params)
    pure = summary[summary["share_win"] >= 0.95]
    log.info("k = %d; k-NN outcome accuracy: behaviours %s, actions %s; %d strategies with ≥ 95 %% wins",
             clusterer.n_clusters_, sep_b["knn_accuracy"], sep_a["knn_accuracy"], len(pure))
    return Introspection(clusterer, strategies, summary, elbow, desc, com, metrics, timings)


def introspection_metrics(outcome: np.ndarray, behaviours: Behaviours, clusterer, summary: pd.DataFrame,
                          elbow: pd.DataFrame, sep_b: dict, sep_a: dict, com_metrics: dict, control: dict | None,
                          params: ClusterPursuitParams) -> dict:
    """metrics/cluster_pursuit.json's introspection part: outcomes, behaviours, separability (with the
    inputs control when given), k, the strategies and commitment."""
    pure = summary[summary["share_win"] >= 0.95]
    metrics = {
        "games": int(len(outcome)),
        "outcomes": {o: int((outcome == o).sum()) for o in OUTCOMES},
        "behaviour": {"method": params.behaviours.method, "length": behaviours.length,
                      "channels": behaviours.channels, "dims": int(behaviours.X.shape[1])},
        "separability": {"behaviours": sep_b, "actions": sep_a,
                         "knn_gain_behaviours_over_actions": (None if sep_b["knn_accuracy"] is None
                                                             else sep_b["knn_accuracy"] - sep_a["knn_accuracy"])},
        "k": {"chosen": int(clusterer.n_clusters_), "knee": int(clusterer.knee_),
              "elbow_candidates": [int(k) for k in clusterer.elbow_candidates_],
              "forced": bool(params.k.force_k),
              "outcome_entropy": weighted_outcome_entropy(clusterer.labels_, outcome)},
        "elbow": {f"k{k:02d}": {"inertia": i, "outcome_entropy": h}
                  for k, i, h in zip(elbow["k"], elbow["inertia"], elbow["outcome_entropy"])},
        "strategies_win_share_ge_95": int(len(pure)),
        "strategies": {f"s{int(r.strategy):02d}": {
            "label": r.label, "games": int(r.games), "share_win": r.share_win,
            "share_timeout_loss": r.share_timeout_loss, "share_max_dist_loss": r.share_max_dist_loss,
            "behind_share": r.behind_share, "favourable_share": r.favourable_share,
            "mean_initial_distance": r.mean_initial_distance, "mean_target_speed": r.mean_target_speed,
            "median_commitment": r.median_commitment} for r in summary.itertuples()},
        "labels": {lab: int((summary["label"] == lab).sum()) for lab in sorted(set(summary["label"]))},
        "commitment": com_metrics,
    }
    if control is not None:
        sep_i = control.pop("separability")
        metrics["separability"]["inputs"] = sep_i
        metrics["separability"]["knn_gain_behaviours_over_inputs"] = (
            None if sep_b["knn_accuracy"] is None or sep_i["knn_accuracy"] is None
            else sep_b["knn_accuracy"] - sep_i["knn_accuracy"])
        metrics["inputs_vs_behaviours"] = control
    return metrics
