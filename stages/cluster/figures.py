"""Domain-agnostic figures of strategy discovery: the elbow, embeddings by outcome and by strategy,
each strategy's outcome mix, and strategy × category heatmaps (lift of a property, counts of a label).

Each function takes in-memory arrays or tables (those of :mod:`stages.cluster.core` and the
clusterer's) and returns a matplotlib figure; the stage saves them. Outcome colours are the caller's
(``colours``: outcome → colour, in legend order); without them each outcome gets a colour of the cycle.
The pursuit figures are :mod:`stages.cluster.pursuit.figures`.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

POINT_STYLE = dict(alpha=0.6, linewidths=0)


def marker_size(n: int) -> float:
    """Marker area that stays visible for 60 points and does not blot 5,000."""
    return float(np.clip(20000 / max(n, 1), 3, 30))


def outcome_colours(outcomes: Sequence, colours: Mapping[str, str] | None = None) -> dict[str, str]:
    """Outcome → colour: ``colours``' outcomes first, in their order, then any others (sorted) in grey,
    or, without ``colours``, the colour cycle over the sorted outcomes."""
    seen = sorted(set(np.asarray(outcomes).tolist()))
    if colours is None:
        return {o: f"C{i % 10}" for i, o in enumerate(seen)}
    return {**colours, **{o: "grey" for o in seen if o not in colours}}


def separability_text(sep: Mapping) -> str:
    """One line of :func:`~stages.cluster.embedding.separability`'s k-NN accuracy and silhouette."""
    knn, sil = sep.get("knn_accuracy"), sep.get("silhouette")
    return (f"k-NN acc {knn:.3f}" if knn is not None else "k-NN acc n/a") + \
        (f", silhouette {sil:.2f}" if sil is not None else "")


def scatter_by_outcome(ax: plt.Axes, xy: np.ndarray, outcome: np.ndarray, title: str,
                       colours: Mapping[str, str] | None = None) -> None:
    """Draw a 2-D embedding on ``ax``, one colour (and legend entry with its count) per outcome."""
    outcome = np.asarray(outcome)
    for o, c in outcome_colours(outcome, colours).items():
        m = outcome == o
        if m.any():
            ax.scatter(xy[m, 0], xy[m, 1], color=c, label=f"{o} ({int(m.sum())})", s=marker_size(len(xy)),
                       **POINT_STYLE)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=7, markerscale=3, loc="best")


def embedding_by_outcome(xy: np.ndarray, outcome: np.ndarray, title: str,
                         colours: Mapping[str, str] | None = None) -> plt.Figure:
    """A 2-D embedding coloured by outcome (one panel)."""
    fig, ax = plt.subplots(figsize=(6, 5))
    scatter_by_outcome(ax, xy, outcome, title, colours)
    return fig


def elbow(table: pd.DataFrame, title: str = "Elbow analysis") -> plt.Figure:
    """Inertia over k (the clusterer's ``sweep_``), the elbow candidates shaded, the chosen k marked;
    outcome entropy on the right."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(table["k"], table["inertia"], "o-", color="k", label="inertia")
    cands = table.loc[table["elbow_candidate"], "k"]
    if len(cands):
        ax.axvspan(cands.min() - 0.5, cands.max() + 0.5, color="tab:blue", alpha=0.15, label="elbow candidates")
    chosen = table.loc[table["chosen"], "k"]
    for k in chosen:
        ax.axvline(k, color="tab:red", ls="--", label=f"chosen k = {k}")
    ax.set_xlabel("k (strategies)")
    ax.set_ylabel("inertia (Eq. 11)")
    if table["outcome_entropy"].notna().any():
        ax2 = ax.twinx()
        ax2.plot(table["k"], table["outcome_entropy"], "s:", color="tab:purple", ms=4)
        ax2.set_ylabel("H(outcome | strategy) (nats)", color="tab:purple")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return fig


def strategy_outcomes(summary: pd.DataFrame, outcome_names: Sequence[str],
                      colours: Mapping[str, str] | None = None, count_column: str = "items",
                      label_column: str | None = "label", ylabel: str = "share of items",
                      title: str = "Strategy × outcome") -> plt.Figure:
    """Each strategy's outcome mix as stacked bars (``share_<name>`` columns, as
    :func:`~stages.cluster.core.outcome_shares` writes), ticked with its label (if ``label_column``)
    and count."""
    colour = outcome_colours(list(outcome_names), colours)
    fig, ax = plt.subplots(figsize=(max(6, 0.7 * len(summary) + 2), 4.5))
    x = np.arange(len(summary))
    bottom = np.zeros(len(summary))
    for o in outcome_names:
        v = summary[f"share_{o}"].to_numpy()
        ax.bar(x, v, bottom=bottom, color=colour[o], label=o)
        bottom += v
    labels = summary[label_column] if label_column else [None] * len(summary)
    ax.set_xticks(x, [f"{s}\n{lab}\n(n={n})" if lab is not None else f"{s}\n(n={n})"
                      for s, lab, n in zip(summary["strategy"], labels, summary[count_column])], fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title)
    return fig


def embedding_by_strategy(xy: np.ndarray, labels: np.ndarray, centers: np.ndarray,
                          label_names: Mapping[int, str] | None = None,
                          title: str = "Strategies in the embedding") -> plt.Figure:
    """A 2-D embedding coloured by strategy, each strategy named at its centroid (``centers``, indexed by
    strategy) as ``s`` or ``s: label_names[s]``."""
    labels = np.asarray(labels)
    strategies = np.unique(labels)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    cmap = plt.get_cmap("tab20")
    for s in strategies:
        m = labels == s
        ax.scatter(xy[m, 0], xy[m, 1], color=cmap(s % 20), s=marker_size(len(xy)), **POINT_STYLE)
    named = set(strategies.tolist())
    for s, (cx, cy) in enumerate(centers[:, :2]):
        if s in named:
            text = f"{s}: {label_names[s]}" if label_names is not None else f"{s}"
            ax.annotate(text, (cx, cy), fontsize=8, ha="center", weight="bold",
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.7))
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title)
    return fig


def _heatmap(matrix: pd.DataFrame, values: np.ndarray, text: np.ndarray, cmap: str, title: str,
             colour_label: str, **norm) -> plt.Figure:
    """Strategies down, categories across, ``values`` as colour and ``text`` written in each cell."""
    n_s, n_c = matrix.shape
    fig, ax = plt.subplots(figsize=(max(5, 0.8 * n_c + 3), max(3.5, 0.4 * n_s + 1.5)))
    im = ax.imshow(values, cmap=cmap, aspect="auto", **norm)
    fig.colorbar(im, ax=ax, shrink=0.8, label=colour_label)
    ax.set_xticks(np.arange(n_c), [str(c) for c in matrix.columns], rotation=45, ha="right", fontsize=8)
    ax.set_yticks(np.arange(n_s), [str(s) for s in matrix.index], fontsize=8)
    ax.set_xlabel(str(matrix.columns.name or "category"))
    ax.set_ylabel(str(matrix.index.name or "strategy"))
    if n_s * n_c <= 400:                                   # beyond that the numbers are unreadable
        for i in range(n_s):
            for j in range(n_c):
                ax.text(j, i, text[i, j], ha="center", va="center", fontsize=7)
    ax.set_title(title)
    return fig


def lift_heatmap(lift_table: pd.DataFrame, title: str = "Strategy × property lift") -> plt.Figure:
    """:func:`~stages.cluster.core.lift_table` as a strategy × category grid: colour log2(lift) (white
    = as often as overall), each cell's lift and count written."""
    lift = lift_table.pivot(index="strategy", columns="category", values="lift")
    n = lift_table.pivot(index="strategy", columns="category", values="n").reindex_like(lift)
    # a zero count has lift 0, log2 −inf: clip to the colour range's end
    log_lift = np.clip(np.log2(np.maximum(lift.to_numpy(dtype=float), 2.0 ** -3)), -3, 3)
    text = np.array([[f"{v:.2f}\n({int(k)})" for v, k in zip(rv, rk)]
                     for rv, rk in zip(lift.to_numpy(), n.to_numpy())])
    return _heatmap(lift, log_lift, text, "RdBu_r", title, "log2 lift = log2 P(c | s) / P(c)", vmin=-3, vmax=3)


def count_heatmap(crosstab: pd.DataFrame, title: str = "Strategy × label counts") -> plt.Figure:
    """:func:`~stages.cluster.core.crosstab_counts` as a grid: colour each cell's share of its strategy's
    labels (rows comparable across strategy sizes), its count written."""
    counts = crosstab.to_numpy()
    totals = counts.sum(axis=1, keepdims=True)
    share = np.divide(counts, totals, out=np.zeros(counts.shape, dtype=float), where=totals > 0)
    return _heatmap(crosstab, share, counts.astype(str), "Blues", title, "share of the strategy's labels",
                    vmin=0, vmax=1)
