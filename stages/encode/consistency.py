"""Stability and consistency of the topic representation (Figures 35–37), domain-agnostic.

* Stability: D_KL(P_t ‖ P_{t+1}) between consecutive items of one sequence (frames of a path).
* Consistency: the mean D_KL(P_i ‖ P_j) over sampled pairs of items, for every pair of groups
  (environment properties): small on the diagonal (same property), larger off it.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from stages.encode.similarity import smooth


def pairwise_kl(p: np.ndarray, q: np.ndarray, eps: float, blocks: int = 1) -> np.ndarray:
    """Row-wise D_KL(p_i ‖ q_i) of two aligned (n, K) arrays (layouts of ``blocks``), smoothed by ``eps``."""
    ps, qs = smooth(p, eps, blocks), smooth(q, eps, blocks)
    return np.maximum((ps * (np.log(ps) - np.log(qs))).sum(axis=1), 0.0)


def consecutive_kl(topics: np.ndarray, sequence: np.ndarray, order: np.ndarray, eps: float,
                   blocks: int = 1) -> pd.DataFrame:
    """KL from each item to the next one of its sequence: columns sequence, order, kl."""
    frame = pd.DataFrame({"sequence": sequence, "order": order, "row": np.arange(len(sequence))})
    frame = frame.sort_values(["sequence", "order"], kind="stable")
    nxt = frame.groupby("sequence")["row"].shift(-1)
    pairs = frame[nxt.notna()]
    kl = pairwise_kl(topics[pairs["row"].to_numpy()], topics[nxt.dropna().astype(int).to_numpy()], eps, blocks)
    return pd.DataFrame({"sequence": pairs["sequence"].to_numpy(), "order": pairs["order"].to_numpy(), "kl": kl})


def group_kl_grid(topics: np.ndarray, groups: np.ndarray, names: tuple[str, ...], pairs: int, eps: float,
                  rng: np.random.Generator, exclude: np.ndarray | None = None, blocks: int = 1) -> pd.DataFrame:
    """Mean KL(P_i ‖ P_j), i from group a and j from group b, over ``pairs`` sampled pairs per cell.

    ``exclude`` (n,) ids: a pair with the same id (e.g. one path) is redrawn from other items, so
    the diagonal measures other paths of the same property, not a path against itself.
    Returns a long table: group_a, group_b, mean_kl, pairs.
    """
    groups = np.asarray(groups)
    rows = []
    for a in names:
        ia = np.flatnonzero(groups == a)
        for b in names:
            ib = np.flatnonzero(groups == b)
            if len(ia) == 0 or len(ib) == 0:
                continue
            i = rng.choice(ia, pairs)
            j = rng.choice(ib, pairs)
            keep = i != j
            if exclude is not None:
                keep &= np.asarray(exclude)[i] != np.asarray(exclude)[j]
            if not keep.any():
                continue
            kl = pairwise_kl(topics[i[keep]], topics[j[keep]], eps, blocks)
            rows.append({"group_a": a, "group_b": b, "mean_kl": float(kl.mean()), "pairs": int(keep.sum())})
    return pd.DataFrame(rows, columns=["group_a", "group_b", "mean_kl", "pairs"])


def consistency_summary(grid: pd.DataFrame, consecutive: pd.DataFrame) -> dict[str, float]:
    """Within-group mean KL, across-group mean KL, their ratio, and the consecutive-item ratio."""
    diag = grid["group_a"] == grid["group_b"]
    within = float(grid.loc[diag, "mean_kl"].mean())
    across = float(grid.loc[~diag, "mean_kl"].mean())
    consec = float(consecutive["kl"].mean())
    return {"within_property_kl": within, "across_property_kl": across,
            "within_over_across": within / across if across > 0 else float("nan"),
            "consecutive_kl": consec,
            "consecutive_over_across": consec / across if across > 0 else float("nan")}
