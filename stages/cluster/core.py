"""The domain-agnostic core of strategy discovery, shared by every front end (pursuit, obstacles).

Builds the clusterer and the embedder from the ``embedding`` / ``k`` params, draws gallery items and
tabulates strategies against outcomes and categories (environment properties, expert labels). Knows
nothing of games, tracks or any domain's params: a front end passes labels, outcomes and categories
as plain arrays. Imports no front end, so importing it pulls in no simulator or policy code.
"""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Iterable, Sequence

import joblib
import numpy as np
import pandas as pd

from stages import artifacts
from stages.cluster.embedding import BehaviourEmbedding
from stages.cluster.strategies import StrategyClusterer
from stages.params import EmbeddingParams, KChoiceParams

# What counts as "several labels" in one item of a multi-label category column (a string is one label).
_MULTI = (list, tuple, set, frozenset, np.ndarray)


def make_clusterer(embedding: EmbeddingParams, k: KChoiceParams, seed: int) -> StrategyClusterer:
    """The unfitted clusterer the params describe (``n_epochs`` / ``force_k`` 0 mean the default / choose)."""
    e = embedding
    return StrategyClusterer(pca_components=e.pca_components, n_neighbors=e.n_neighbors, min_dist=e.min_dist,
                             n_components=e.n_components, n_epochs=e.n_epochs or None, k_min=k.k_min,
                             k_max=k.k_max, elbow_tolerance=k.elbow_tolerance,
                             homogeneity_tolerance=k.homogeneity_tolerance, n_clusters=k.force_k or None,
                             n_init=k.n_init, max_iter=k.max_iter, random_state=seed)


def save_clusterer(clusterer: StrategyClusterer, path: Path) -> Path:
    """The fitted clusterer in joblib (scikit-learn's own format), written atomically, without its
    wall-clock ``timings_``. Identical fits still differ by a few bytes: the numba kernels of UMAP's
    nearest-neighbour index pickle with per-process ids (the determinism test compares the loaded
    clusterers instead)."""
    clean = copy.copy(clusterer)
    clean.__dict__.pop("timings_", None)
    with artifacts.atomic_path(Path(path), suffix=".joblib") as tmp:
        joblib.dump(clean, tmp)
    return Path(path)


def make_embedder(embedding: EmbeddingParams, seed: int, n_features: int | None = None) -> BehaviourEmbedding:
    """The unfitted PCA + UMAP embedder the params describe; ``n_features`` caps the PCA components
    (a low-dimensional input, e.g. actions, cannot have more components than columns)."""
    e = embedding
    pca = e.pca_components if n_features is None else min(e.pca_components, n_features)
    return BehaviourEmbedding(pca, e.n_neighbors, e.min_dist, e.n_components, e.n_epochs or None, seed)


def gallery_picks(strategies: pd.DataFrame, per_strategy: int, seed: int,
                  id_column: str = "game_id") -> dict[int, list[int]]:
    """Up to ``per_strategy`` ids (``id_column``) per strategy, drawn with ``seed`` (each list sorted)."""
    rng = np.random.default_rng(seed)
    picks = {}
    for s, g in strategies.groupby("strategy", sort=True):
        ids = g[id_column].to_numpy()
        n = min(per_strategy, ids.size)
        picks[int(s)] = sorted(int(i) for i in rng.choice(ids, n, replace=False)) if n else []
    return picks


def outcome_shares(labels: Sequence | np.ndarray, outcomes: Sequence | np.ndarray,
                   outcome_names: Iterable[str]) -> pd.DataFrame:
    """Per strategy (sorted): ``strategy``, ``items`` and ``share_<name>``, the fraction of its items
    with that outcome, for each of ``outcome_names`` (outcomes not named count in ``items`` only)."""
    labels, outcomes = np.asarray(labels), np.asarray(outcomes)
    if labels.shape != outcomes.shape:
        raise ValueError(f"labels {labels.shape} and outcomes {outcomes.shape} differ in length")
    by = pd.Series(labels, name="strategy")
    out = by.groupby(by, sort=True).size().rename("items").reset_index()
    for o in outcome_names:
        # the mean of a boolean per group: the same float the pursuit summary always computed
        share = pd.Series(outcomes == o).groupby(by, sort=True).mean()
        out[f"share_{o}"] = share.to_numpy(dtype=np.float64)
    return out


def _label_sets(labels: Sequence | np.ndarray, categories: Sequence) -> tuple[np.ndarray, list[list]]:
    """The labels as an array and each item's categories as a list of distinct labels."""
    labels, cats = np.asarray(labels), list(categories)
    if len(labels) != len(cats):
        raise ValueError(f"labels ({len(labels)}) and categories ({len(cats)}) differ in length")
    # dict.fromkeys: distinct labels per item in their given order, each counted once
    return labels, [list(dict.fromkeys(c)) if isinstance(c, _MULTI) else [c] for c in cats]


def crosstab_counts(labels: Sequence | np.ndarray, categories: Sequence) -> pd.DataFrame:
    """Strategy × category counts: rows the strategies (sorted), columns the categories (sorted).

    ``categories`` holds one label per item, or per item a list of labels (multi-label, e.g. expert
    labels); each distinct label of an item counts once. A strategy whose items have no label is a row
    of zeros.
    """
    labels, sets = _label_sets(labels, categories)
    strategies = np.unique(labels)
    cats = sorted({c for cs in sets for c in cs})
    row = {s: i for i, s in enumerate(strategies)}
    col = {c: j for j, c in enumerate(cats)}
    m = np.zeros((len(strategies), len(cats)), dtype=np.int64)
    for s, cs in zip(labels, sets):
        for c in cs:
            m[row[s], col[c]] += 1
    return pd.DataFrame(m, index=pd.Index(strategies, name="strategy"), columns=pd.Index(cats, name="category"))


def lift_table(labels: Sequence | np.ndarray, categories: Sequence) -> pd.DataFrame:
    """How much more often a category occurs in a strategy than overall, one row per (strategy, category).

    Columns: ``strategy``, ``category``, ``n`` (items of the strategy with the category), ``items``
    (items of the strategy), ``p_category_given_strategy`` = n / items, ``p_category`` (share of all
    items with the category) and ``lift`` = P(c | s) / P(c). Every pair of a strategy and a category
    seen in the data is a row, zero counts included (lift 0), so the table pivots to a full rectangle;
    rows are sorted by strategy, then category. Multi-label categories as in :func:`crosstab_counts`.
    """
    counts = crosstab_counts(labels, categories)
    items = pd.Series(np.asarray(labels)).value_counts().reindex(counts.index).to_numpy(dtype=np.int64)
    n = counts.to_numpy()
    p_cs = n / items[:, None]
    p_c = n.sum(axis=0) / items.sum()
    n_s, n_c = counts.shape
    return pd.DataFrame({
        "strategy": np.repeat(counts.index.to_numpy(), n_c),
        "category": np.tile(counts.columns.to_numpy(dtype=object), n_s),
        "n": n.ravel(),
        "items": np.repeat(items, n_c),
        "p_category_given_strategy": p_cs.ravel(),
        "p_category": np.tile(p_c, n_s),
        "lift": (p_cs / p_c[None, :]).ravel(),            # P(c) > 0: every column is a category seen
    })
