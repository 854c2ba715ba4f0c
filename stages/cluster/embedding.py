"""Behaviours → a low-dimensional embedding (PCA then UMAP), and how well it separates labels.

Domain-agnostic: rows in (one fixed-length behaviour each, :mod:`stages.cluster.behaviours`), an
(n × n_components) embedding out. PCA first because UMAP's nearest-neighbour search on 5,000 ×
17,550-d vectors is the slow part; 50 PCA components keep the neighbourhoods (the activations are
sparse and low-rank) at a fraction of the cost.
"""
from __future__ import annotations

import logging

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.decomposition import PCA
from sklearn.metrics import silhouette_score
from sklearn.model_selection import StratifiedKFold, cross_val_score
from sklearn.neighbors import KNeighborsClassifier
from sklearn.utils.validation import check_array, check_is_fitted

log = logging.getLogger(__name__)


class BehaviourEmbedding(TransformerMixin, BaseEstimator):
    """PCA (optional) then UMAP, as one scikit-learn transformer.

    Parameters
    ----------
    pca_components : int
        PCA components before UMAP; 0 skips PCA. Clipped to the data's rank bound min(n, d).
    n_neighbors, min_dist, n_components, n_epochs
        UMAP's parameters (``n_epochs=None``: UMAP's default). ``n_neighbors`` is clipped to n − 1
        (with a warning) so tiny data sets still embed.
    random_state : int or None
        Seeds PCA and UMAP (a seeded UMAP runs single-threaded and is reproducible). UMAP runs its
        classic layout (``compatibility_layout=True``, umap-learn 0.5's pipeline, which the seed used).

    Attributes
    ----------
    pca_ : PCA or None
    umap_ : umap.UMAP
    embedding_ : ndarray (n, n_components), the training rows' embedding.
    n_neighbors_ : int, the n_neighbors actually used.
    n_features_in_ : int
    """

    def __init__(self, pca_components: int = 50, n_neighbors: int = 100, min_dist: float = 0.1,
                 n_components: int = 2, n_epochs: int | None = None, random_state: int | None = None):
        self.pca_components = pca_components
        self.n_neighbors = n_neighbors
        self.min_dist = min_dist
        self.n_components = n_components
        self.n_epochs = n_epochs
        self.random_state = random_state

    def fit(self, X, y=None):
        import umap  # heavy import (numba); only when fitting

        X = check_array(X, dtype=np.float32)
        n, d = X.shape
        if n < 3:
            raise ValueError(f"need at least 3 behaviours to embed, got {n}")
        self.n_features_in_ = d
        Z = X
        self.pca_ = None
        if self.pca_components:
            n_pca = min(self.pca_components, n, d)
            self.pca_ = PCA(n_components=n_pca, svd_solver="randomized" if n_pca < min(n, d) else "full",
                            random_state=self.random_state).fit(X)
            Z = self.pca_.transform(X).astype(np.float32)
            log.info("PCA %d → %d components: %.1f %% of the variance", d, n_pca,
                     100 * float(self.pca_.explained_variance_ratio_.sum()))
        self.n_neighbors_ = min(self.n_neighbors, n - 1)
        if self.n_neighbors_ < self.n_neighbors:
            log.warning("UMAP n_neighbors %d ≥ %d behaviours: using %d", self.n_neighbors, n, self.n_neighbors_)
        self.umap_ = umap.UMAP(n_neighbors=self.n_neighbors_, min_dist=self.min_dist,
                               n_components=self.n_components, n_epochs=self.n_epochs,
                               compatibility_layout=True,     # UMAP's documented (0.5) layout
                               n_jobs=1 if self.random_state is not None else -1,
                               random_state=self.random_state,
                               transform_seed=42 if self.random_state is None else self.random_state)
        self.embedding_ = self.umap_.fit_transform(Z).astype(np.float32)
        return self

    def _reduce(self, X) -> np.ndarray:
        X = check_array(X, dtype=np.float32)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, the embedding was fitted on {self.n_features_in_}")
        return X if self.pca_ is None else self.pca_.transform(X).astype(np.float32)

    def transform(self, X) -> np.ndarray:
        """Embed new behaviours (UMAP's out-of-sample transform)."""
        check_is_fitted(self, "umap_")
        return self.umap_.transform(self._reduce(X)).astype(np.float32)


def separability(embedding: np.ndarray, labels, n_neighbors: int = 15, folds: int = 5,
                 random_state: int | None = 0) -> dict[str, float | None]:
    """How well an embedding separates ``labels``.

    Returns cross-validated k-NN accuracy (stratified folds, shuffled with ``random_state``), the
    majority-class share it should beat, and the silhouette score by label (Euclidean; −1 … 1).
    A score that cannot be computed (one label, too few rows) is None.
    """
    E = np.asarray(embedding, dtype=np.float64)
    y = np.asarray(labels)
    _, counts = np.unique(y, return_counts=True)
    out: dict[str, float | None] = {"majority_share": float(counts.max() / len(y)), "knn_accuracy": None,
                                    "silhouette": None}
    if len(counts) < 2:
        return out
    n_folds = int(min(folds, counts.max()))
    if n_folds >= 2:
        cv = StratifiedKFold(n_splits=n_folds, shuffle=True, random_state=random_state)
        k = max(1, min(n_neighbors, len(y) - len(y) // n_folds - 1))
        import warnings

        with warnings.catch_warnings():              # a rare outcome may have fewer games than folds
            warnings.simplefilter("ignore", UserWarning)
            scores = cross_val_score(KNeighborsClassifier(n_neighbors=k), E, y, cv=cv)
        out["knn_accuracy"] = float(scores.mean())
    if len(counts) < len(y):
        out["silhouette"] = float(silhouette_score(E, y))
    return out
