"""The pursuit figures of Chapter 3 (17, 20, 21, 23–25) and the strategy gallery's trajectory images.

Built on the generic :mod:`stages.cluster.figures` (Figures 18 and 19 are its ``elbow`` and
``strategy_outcomes``, the latter given :data:`OUTCOME_COLOURS`); what is here knows the pursuit tables
(strategies, games with their conditions, commitment) and draws games. Each function returns a
matplotlib figure.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from stages import artifacts  # noqa: E402
from stages.cluster import figures  # noqa: E402
from stages.cluster.figures import (POINT_STYLE, embedding_by_strategy, marker_size,  # noqa: E402
                                    scatter_by_outcome, separability_text)
from stages.params import GameParams  # noqa: E402
from stages.schemas import OUTCOME_NAMES  # noqa: E402
from stages.simulate.render import draw_game  # noqa: E402

OUTCOME_COLOURS = dict(zip(OUTCOME_NAMES, ("tab:green", "tab:blue", "tab:orange")))


def umap_by_outcome(strategies: pd.DataFrame, sep_b: Mapping, sep_a: Mapping,
                    sep_i: Mapping | None = None) -> plt.Figure:
    """Figure 17: the behaviour and the action embeddings coloured by outcome, and (when given) the
    embedding of the actor's inputs, the control."""
    panels = [(("x", "y"), f"Behaviours (702 activations)\n{separability_text(sep_b)}"),
              (("action_x", "action_y"), f"Actions only\n{separability_text(sep_a)}")]
    if sep_i is not None:
        panels.insert(0, (("input_x", "input_y"), f"Inputs (the actor's 18 features)\n{separability_text(sep_i)}"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5))
    out = strategies["outcome"].to_numpy()
    for ax, (cols, title) in zip(np.atleast_1d(axes), panels):
        scatter_by_outcome(ax, strategies[list(cols)].to_numpy(), out, title, OUTCOME_COLOURS)
    fig.suptitle("UMAP of inputs, behaviours and actions, by game outcome (Figure 17)")
    return fig


def umap_by_strategy(strategies: pd.DataFrame, summary: pd.DataFrame, centers: np.ndarray) -> plt.Figure:
    """Figure 20: the behaviour embedding coloured by strategy, each labelled at its centroid."""
    return embedding_by_strategy(strategies[["x", "y"]].to_numpy(), strategies["strategy"].to_numpy(), centers,
                                 dict(zip(summary["strategy"], summary["label"])),
                                 title="Strategies in the behaviour embedding (Figure 20)")


def umap_by_condition(strategies: pd.DataFrame, games: pd.DataFrame) -> plt.Figure:
    """Figure 21: the behaviour embedding coloured by initial angle, initial distance and target speed."""
    g = games.set_index("game_id").loc[strategies["game_id"]]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    for ax, (col, cmap, name) in zip(axes, [("initial_angle", "twilight", "initial angle (rad)"),
                                            ("initial_distance", "viridis", "initial distance (m)"),
                                            ("target_speed", "plasma", "target speed (m/s)")]):
        sc = ax.scatter(strategies["x"], strategies["y"], c=g[col].to_numpy(), cmap=cmap, s=marker_size(len(g)),
                        **POINT_STYLE)
        fig.colorbar(sc, ax=ax, shrink=0.8)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Behaviour embedding by condition (Figure 21)")
    return fig


def volatility_curves(commitment: pd.DataFrame, outcome_of: Mapping[int, str], max_curves: int,
                      seed: int) -> plt.Figure:
    """Figure 23: receding-horizon volatility against horizon start, one line per game, by outcome."""
    fig, ax = plt.subplots(figsize=(8, 5))
    rng = np.random.default_rng(seed)
    rows = commitment if len(commitment) <= max_curves else \
        commitment.iloc[np.sort(rng.choice(len(commitment), max_curves, replace=False))]
    seen = set()
    for r in rows.itertuples():
        o = outcome_of[int(r.game_id)]
        ax.plot(r.horizon_starts, r.volatility, color=OUTCOME_COLOURS.get(o, "grey"), lw=0.6, alpha=0.5,
                label=o if o not in seen else None)
        seen.add(o)
    ax.set_xlabel("horizon start t0 (step)")
    ax.set_ylabel("volatility Σ_n H_n(τ) (nats)")
    ax.legend(fontsize=8)
    ax.set_title(f"Receding-horizon volatility, {len(rows)} games (Figure 23)")
    return fig


def _box(ax, groups: Sequence[str], values: Sequence[np.ndarray]) -> None:
    keep = [(g, v) for g, v in zip(groups, values) if len(v)]
    if keep:
        ax.boxplot([v for _, v in keep], tick_labels=[g for g, _ in keep], showfliers=True)


def commitment_by_outcome(frame: pd.DataFrame, mw: Mapping[str, Mapping]) -> plt.Figure:
    """Figure 24: commitment box plots by outcome, with the Mann–Whitney p-values."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    groups = list(OUTCOME_COLOURS)
    _box(ax, groups, [frame.loc[frame["outcome"] == g, "commitment"].to_numpy() for g in groups])
    text = "; ".join(f"{k.replace('_gt_', ' > ')}: p = {v['p_value']:.2g}" for k, v in mw.items()
                     if v["p_value"] is not None)
    ax.set_ylabel("commitment (−max volatility)")
    ax.set_title(f"Commitment by outcome (Figure 24)\n{text}", fontsize=9)
    return fig


def commitment_vs_length(frame: pd.DataFrame) -> plt.Figure:
    """Commitment against game length by outcome: Eq. 13 as the text gives it, and divided by log |τ|
    (the game-length confound: wins are short by construction)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, col, name in ((axes[0], "commitment", "commitment (Eq. 13)"),
                          (axes[1], "normalised_commitment", "length-normalised commitment")):
        for outcome, colour in OUTCOME_COLOURS.items():
            g = frame[frame["outcome"] == outcome]
            ax.scatter(g["steps"], g[col], s=marker_size(len(frame)), color=colour, label=outcome, **POINT_STYLE)
        ax.set_xscale("log")
        ax.set_xlabel("game length (steps, log scale)")
        ax.set_ylabel(name)
    axes[0].legend(fontsize=7, markerscale=3)
    fig.suptitle("Commitment vs game length, by outcome")
    return fig


def commitment_by_strategy(frame: pd.DataFrame, summary: pd.DataFrame) -> plt.Figure:
    """Figure 25: commitment box plots by strategy."""
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(summary) + 2), 4.5))
    label = dict(zip(summary["strategy"], summary["label"]))
    ss = sorted(label)
    _box(ax, [f"{s}\n{label[s]}" for s in ss], [frame.loc[frame["strategy"] == s, "commitment"].to_numpy() for s in ss])
    ax.tick_params(axis="x", labelsize=7)
    ax.set_ylabel("commitment (−max volatility)")
    ax.set_title("Commitment by strategy (Figure 25)")
    return fig


def gallery_image(track: Mapping[str, np.ndarray], game: GameParams, title: str) -> plt.Figure:
    """One game's trajectories for the strategy gallery (Appendix)."""
    fig, ax = plt.subplots(figsize=(4, 4))
    draw_game(ax, track, game, title)
    return fig


def gallery_name(row: Mapping) -> str:
    """``outcome_distance_angle_speed_id.png`` (distance in m, angle in rad, speed in m/s)."""
    return (f"{row['outcome']}_{row['initial_distance']:.0f}_{row['initial_angle']:.2f}_"
            f"{row['target_speed']:.2f}_{int(row['game_id'])}.png")


def write_figures(result, games: pd.DataFrame, params, plots: Path) -> None:
    """The cluster stage's CSV series and Figures 17–25 (plus the commitment-vs-length control) of an
    :class:`~stages.cluster.pursuit.analysis.Introspection`."""
    frame = (result.strategies[["game_id", "strategy", "outcome"]]
             .merge(result.commitment[["game_id", "commitment", "normalised_commitment", "steps"]], on="game_id"))
    s, summary = result.strategies, result.summary
    mw = result.metrics["commitment"]["mann_whitney"]
    sep = result.metrics["separability"]
    artifacts.write_csv(result.elbow, plots / "elbow.csv")
    artifacts.write_csv(summary, plots / "strategies.csv")
    artifacts.write_csv(summary[["strategy", "label", "games", "behind_share", "favourable_share",
                                 "mean_initial_distance", "mean_target_speed"]], plots / "conditions_by_strategy.csv")
    artifacts.write_csv(s.assign(strategy=s["strategy"].astype(str)), plots / "embedding.csv")
    artifacts.write_csv(frame, plots / "commitment.csv")
    artifacts.save_figure(umap_by_outcome(s, sep["behaviours"], sep["actions"], sep.get("inputs")),
                          plots / "fig17_umap_by_outcome.png")
    artifacts.save_figure(figures.elbow(result.elbow, "Elbow analysis (Figure 18)"), plots / "fig18_elbow.png")
    artifacts.save_figure(figures.strategy_outcomes(summary, OUTCOME_NAMES, OUTCOME_COLOURS,
                                                    count_column="games", ylabel="share of games",
                                                    title="Strategy × outcome (Figure 19)"),
                          plots / "fig19_strategy_outcomes.png")
    artifacts.save_figure(umap_by_strategy(s, summary, result.clusterer.cluster_centers_),
                          plots / "fig20_umap_by_strategy.png")
    artifacts.save_figure(umap_by_condition(s, games), plots / "fig21_umap_by_condition.png")
    outcome_of = dict(zip(s["game_id"].astype(int), s["outcome"]))
    artifacts.save_figure(volatility_curves(result.commitment, outcome_of,
                                                            params.max_volatility_curves, params.seed),
                          plots / "fig23_volatility.png")
    artifacts.save_figure(commitment_by_outcome(frame, mw), plots / "fig24_commitment_by_outcome.png")
    artifacts.save_figure(commitment_vs_length(frame), plots / "fig24b_commitment_vs_length.png")
    artifacts.save_figure(commitment_by_strategy(frame, summary),
                          plots / "fig25_commitment_by_strategy.png")
