"""Element Interpreter: which labels go with which topic (Figure 39), domain-agnostic.

A topic is *high* in an item when its weight is more than ``n_sigma`` standard deviations above its
mean over the reference (train-world) items, *low* when as far below (the text's ±2σ rule). Per
topic, a label is over-represented where the topic is high when its lift
P(label | topic high) / P(label) is large; support is the number of items that are high and carry
the label. The next stages name conditions with this table.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class TopicExpression:
    """Mean and standard deviation of each topic over the reference items; the ±n σ rule."""

    mean: np.ndarray
    std: np.ndarray
    n_sigma: float

    @classmethod
    def fit(cls, topics: np.ndarray, n_sigma: float) -> "TopicExpression":
        topics = np.asarray(topics, dtype=np.float64)
        if len(topics) < 2:
            raise ValueError("topic expression needs at least two reference items to estimate σ")
        return cls(topics.mean(axis=0), topics.std(axis=0), n_sigma)

    def levels(self, topics: np.ndarray) -> np.ndarray:
        """+1 (high), −1 (low) or 0 per item and topic."""
        z = np.asarray(topics, dtype=np.float64) - self.mean
        band = self.n_sigma * self.std
        return (z > band).astype(np.int8) - (z < -band).astype(np.int8)


def label_matrix(labels: list[list[str]], names: tuple[str, ...] | None = None) -> tuple[np.ndarray, tuple[str, ...]]:
    """(n, L) bool matrix of which item carries which label, and the label names (sorted)."""
    names = tuple(sorted({lab for labs in labels for lab in labs})) if names is None else names
    index = {n: i for i, n in enumerate(names)}
    out = np.zeros((len(labels), len(names)), bool)
    for r, labs in enumerate(labels):
        for lab in labs:
            if lab in index:
                out[r, index[lab]] = True
    return out, names


def label_lift(high: np.ndarray, labels: np.ndarray, names: tuple[str, ...], min_support: int) -> pd.DataFrame:
    """Lift and support of every (topic, label) with support ≥ ``min_support``, best lift first per topic.

    ``high`` (n, K) bool: topic high in item; ``labels`` (n, L) bool.
    """
    high = np.asarray(high, bool)
    labels = np.asarray(labels, bool)
    base = labels.mean(axis=0)
    support = high.T.astype(np.int64) @ labels.astype(np.int64)          # (K, L)
    n_high = high.sum(axis=0)                                            # (K,)
    rows = []
    for k in range(high.shape[1]):
        if n_high[k] == 0:
            continue
        for j, name in enumerate(names):
            if support[k, j] < min_support or base[j] == 0:
                continue
            share = support[k, j] / n_high[k]
            rows.append({"topic": k, "label": name, "support": int(support[k, j]), "topic_high": int(n_high[k]),
                         "p_label_given_high": float(share), "p_label": float(base[j]),
                         "lift": float(share / base[j])})
    table = pd.DataFrame(rows, columns=["topic", "label", "support", "topic_high", "p_label_given_high",
                                        "p_label", "lift"])
    return table.sort_values(["topic", "lift"], ascending=[True, False], kind="stable").reset_index(drop=True)


def topic_names(lift: pd.DataFrame, n_topics: int, top: int, min_lift: float) -> list[str]:
    """A readable name per topic: its ``top`` labels with lift ≥ ``min_lift`` ('' when none)."""
    names = []
    for k in range(n_topics):
        sub = lift[(lift["topic"] == k) & (lift["lift"] >= min_lift)].head(top)
        names.append(", ".join(sub["label"]))
    return names
