"""The pursuit front end of the experience encoder: a game prefix as a bag of discrete tokens, for
the same generic HDP topic model the obstacle world uses (:class:`stages.encode.topics.TopicModel`).

This is the text's claim that only the encoder's front end changes between applications: the
obstacle world's words are ORB/colour visual words of an image; here a decision's words are

* one token per actor input feature: which of ``n_bins`` quantile bins (fitted on history) its
  value falls in — ``feature * n_bins + bin``;
* ``top_units`` tokens naming the most active hidden units of the actor at that decision —
  ``n_features * n_bins + unit`` — the network's own state.

A prefix document holds the tokens of decisions 0, s, 2s, … ≤ t (``stride`` s). Nothing here
plays games or reads files.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PrefixTokeniser:
    """Quantile bins of each input feature (fitted on history decisions) and the token layout."""

    edges: np.ndarray          # (n_features, n_bins - 1) inner bin edges
    n_units: int               # hidden units that can be named (the first n_units activation channels)
    top_units: int
    stride: int

    @classmethod
    def fit(cls, inputs: np.ndarray, n_bins: int, n_units: int, top_units: int, stride: int) -> "PrefixTokeniser":
        """Bins from the pooled decisions ``inputs`` (n, n_features): equal-count quantiles per feature."""
        X = np.asarray(inputs, dtype=np.float64)
        if X.ndim != 2 or len(X) < n_bins:
            raise ValueError(f"need ≥ {n_bins} decisions of shape (n, features) to fit the bins, got {X.shape}")
        qs = np.linspace(0, 1, n_bins + 1)[1:-1]
        return cls(np.quantile(X, qs, axis=0).T.copy(), int(n_units), int(top_units), int(stride))

    @property
    def n_features(self) -> int:
        return self.edges.shape[0]

    @property
    def n_bins(self) -> int:
        return self.edges.shape[1] + 1

    @property
    def n_vocab(self) -> int:
        return self.n_features * self.n_bins + self.n_units

    def decision_tokens(self, inputs: np.ndarray, activations: np.ndarray) -> np.ndarray:
        """(steps, n_features + top_units) token ids of each decision of one game."""
        X = np.asarray(inputs, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"inputs of shape {X.shape}: the tokeniser was fitted on {self.n_features} features")
        bins = np.stack([np.searchsorted(self.edges[f], X[:, f], side="right") for f in range(self.n_features)], 1)
        feature_tokens = np.arange(self.n_features) * self.n_bins + bins
        A = np.asarray(activations, dtype=np.float32)[:, : self.n_units]
        if len(A) != len(X):
            raise ValueError(f"{len(A)} activation rows for {len(X)} decisions")
        top = np.argsort(-A, axis=1, kind="stable")[:, : self.top_units]
        return np.concatenate([feature_tokens, self.n_features * self.n_bins + top], axis=1).astype(np.int64)

    def prefix_document(self, tokens: np.ndarray, t: int) -> np.ndarray:
        """The document of decisions 0, stride, 2·stride, … ≤ t (tokens from :meth:`decision_tokens`)."""
        rows = np.arange(0, min(t, len(tokens) - 1) + 1, self.stride)
        return tokens[rows].ravel()

    def to_dict(self) -> dict:
        return {"edges": self.edges.tolist(), "n_units": self.n_units, "top_units": self.top_units,
                "stride": self.stride}

    @classmethod
    def from_dict(cls, d: dict) -> "PrefixTokeniser":
        return cls(np.asarray(d["edges"], dtype=np.float64), int(d["n_units"]), int(d["top_units"]), int(d["stride"]))
