"""Strategies: k-means clusters of embedded behaviours, k chosen by elbow then outcome homogeneity.

Domain-agnostic (Table 10, Figures 18–19): fixed-length behaviours in (one row each), a fitted
:class:`StrategyClusterer` out, whose ``predict`` gives a new behaviour its strategy.

Choosing k
----------
1. **Sweep**: tslearn ``TimeSeriesKMeans`` (Euclidean, as the seed) on the 2-D embedding for every
   k in [k_min, k_max]; the inertia (Eq. 11) per k.
2. **Elbow range** (:func:`elbow_candidates`): normalise k and the inertia to [0, 1]; the distance
   of each point below the chord from the first to the last point measures "diminishing returns"
   (the kneedle construction). The knee is the largest distance; the candidates are every k whose
   distance is ≥ ``elbow_tolerance`` × the knee's (the seed read 9–14 off its plot by eye).
3. **Homogeneity** (:func:`weighted_outcome_entropy`): among the candidates, the outcome entropy
   within each strategy, weighted by the strategy's share of the games,
   H(outcome | strategy) = Σ_s (n_s / n) · H(outcome in s), in nats (0: every strategy has one
   outcome; log 3 at most for three outcomes). It can only fall as k grows, so the choice is the
   *smallest* candidate within ``homogeneity_tolerance`` nats of the lowest, not the largest k.
   Without outcomes the knee is chosen. ``n_clusters`` forces k.
"""
from __future__ import annotations

import logging
import time
import warnings

import numpy as np
from scipy.stats import entropy
from sklearn.base import BaseEstimator, ClusterMixin
from sklearn.utils.validation import check_array, check_is_fitted

from stages.cluster.embedding import BehaviourEmbedding

log = logging.getLogger(__name__)
# tslearn warns at import (here, or when a saved clusterer is unpickled) that h5py is absent:
# only its own model files need it.
warnings.filterwarnings("ignore", message="h5py not installed", category=UserWarning)


def weighted_outcome_entropy(labels, outcomes) -> float:
    """H(outcome | cluster) in nats: each cluster's outcome entropy weighted by its share of the rows."""
    labels, outcomes = np.asarray(labels), np.asarray(outcomes)
    if labels.shape != outcomes.shape or labels.size == 0:
        raise ValueError(f"labels {labels.shape} and outcomes {outcomes.shape} must be equal, non-empty")
    _, o = np.unique(outcomes, return_inverse=True)
    total = 0.0
    for c in np.unique(labels):
        counts = np.bincount(o[labels == c])
        total += counts.sum() / labels.size * float(entropy(counts))
    return total


def elbow_candidates(ks, inertia, tolerance: float = 0.8) -> tuple[int, list[int], np.ndarray]:
    """The knee and the elbow range of an inertia curve (module docstring, step 2).

    Returns (knee k, candidate ks in increasing order, each k's normalised distance below the chord).
    """
    ks = np.asarray(ks, dtype=float)
    y = np.asarray(inertia, dtype=float)
    if ks.size != y.size or ks.size < 3:
        raise ValueError(f"need ≥ 3 (k, inertia) pairs of equal length, got {ks.size} and {y.size}")
    order = np.argsort(ks)
    ks, y = ks[order], y[order]
    x = (ks - ks[0]) / (ks[-1] - ks[0])
    span = y[0] - y[-1]
    if span <= 0:                          # flat or rising: no diminishing returns to find
        d = np.zeros_like(y)
    else:
        yn = (y - y[-1]) / span                # 1 at k_min, 0 at k_max
        d = (1.0 - x) - yn                     # distance below the chord (scaled by 1/√2, irrelevant)
    knee = int(ks[int(np.argmax(d))])
    if d.max() <= 0:
        return knee, [int(k) for k in ks], d
    cands = [int(k) for k, v in zip(ks, d) if v >= tolerance * d.max()]
    return knee, cands, d


def choose_k(candidates, entropies: dict[int, float], tolerance: float = 0.0) -> int:
    """The smallest candidate whose weighted outcome entropy is within ``tolerance`` of the lowest."""
    best = min(entropies[k] for k in candidates)
    return min(k for k in candidates if entropies[k] <= best + tolerance + 1e-12)


def _as_series(E: np.ndarray) -> np.ndarray:
    """tslearn's (n, sz, d) layout: each embedded behaviour is one time point of d dimensions."""
    return np.asarray(E, dtype=np.float64)[:, None, :]


class StrategyClusterer(ClusterMixin, BaseEstimator):
    """Behaviours → PCA + UMAP embedding → TimeSeriesKMeans strategies, with k chosen in ``fit``.

    Parameters
    ----------
    pca_components, n_neighbors, min_dist, n_components, n_epochs
        The :class:`~stages.cluster.embedding.BehaviourEmbedding`.
    k_min, k_max : int
        The k sweep (clipped to n − 1).
    elbow_tolerance, homogeneity_tolerance : float
        The elbow range and the homogeneity choice (module docstring).
    n_clusters : int or None
        Force k (no choice; the sweep still runs for the elbow table).
    n_init, max_iter : int
        TimeSeriesKMeans restarts and iterations.
    random_state : int or None
        Seeds PCA, UMAP and every k-means.

    Attributes
    ----------
    embedder_ : BehaviourEmbedding
    embedding_ : ndarray (n, n_components)
    kmeans_ : tslearn.clustering.TimeSeriesKMeans, fitted with the chosen k
    labels_ : ndarray (n,), the strategy of each training behaviour
    n_clusters_ : int, the chosen k
    cluster_centers_ : ndarray (k, n_components)
    sweep_ : dict of lists: k, inertia, outcome_entropy (None without outcomes), elbow_distance,
        elbow_candidate, chosen
    knee_ : int, elbow_candidates_ : list of int
    timings_ : dict, seconds of the embedding (``umap_s``) and of the k sweep (``k_sweep_s``)
    n_features_in_ : int
    """

    def __init__(self, pca_components: int = 50, n_neighbors: int = 100, min_dist: float = 0.1,
                 n_components: int = 2, n_epochs: int | None = None, k_min: int = 2, k_max: int = 20,
                 elbow_tolerance: float = 0.8, homogeneity_tolerance: float = 0.01,
                 n_clusters: int | None = None, n_init: int = 3, max_iter: int = 100,
                 random_state: int | None = None):
        self.pca_components = pca_components
        self.n_neighbors = n_neighbors
        self.min_dist = min_dist
        self.n_components = n_components
        self.n_epochs = n_epochs
        self.k_min = k_min
        self.k_max = k_max
        self.elbow_tolerance = elbow_tolerance
        self.homogeneity_tolerance = homogeneity_tolerance
        self.n_clusters = n_clusters
        self.n_init = n_init
        self.max_iter = max_iter
        self.random_state = random_state

    def _kmeans(self, k: int):
        from tslearn.clustering import TimeSeriesKMeans

        return TimeSeriesKMeans(n_clusters=k, metric="euclidean", n_init=self.n_init, max_iter=self.max_iter,
                                random_state=self.random_state)

    def fit(self, X, y=None):
        """Embed ``X``, sweep k, choose k (by outcome homogeneity if ``y`` holds outcomes), fit."""
        X = check_array(X, dtype=np.float32)
        self.n_features_in_ = X.shape[1]
        t = time.perf_counter()
        self.embedder_ = BehaviourEmbedding(self.pca_components, self.n_neighbors, self.min_dist,
                                            self.n_components, self.n_epochs, self.random_state).fit(X)
        umap_s = time.perf_counter() - t
        log.info("PCA + UMAP of %d × %d behaviours: %.1f s", *X.shape, umap_s)
        self.embedding_ = self.embedder_.embedding_
        self.fit_embedded(self.embedding_, y)
        self.timings_ = {"umap_s": umap_s, **self.timings_}
        return self

    def fit_embedded(self, E: np.ndarray, y=None):
        """The k sweep and choice on an embedding already in ``embedding_`` (split out for testing)."""
        n = E.shape[0]
        k_hi = min(self.k_max, n - 1)
        k_lo = min(self.k_min, k_hi)
        if self.n_clusters is not None and not 1 <= self.n_clusters < n:
            raise ValueError(f"n_clusters must be in [1, {n - 1}] for {n} behaviours, got {self.n_clusters}")
        ks = list(range(k_lo, k_hi + 1))
        S = _as_series(E)
        t = time.perf_counter()
        models, inertia, ent = {}, [], []
        for k in ks:
            m = self._kmeans(k).fit(S)
            models[k] = m
            inertia.append(float(m.inertia_))
            ent.append(None if y is None else weighted_outcome_entropy(m.labels_, y))
            log.info("k = %2d: inertia %.4g%s", k, inertia[-1], "" if y is None else f", H(outcome|k) {ent[-1]:.3f}")
        if len(ks) >= 3:
            knee, cands, dist = elbow_candidates(ks, inertia, self.elbow_tolerance)
        else:
            knee, cands, dist = ks[0], list(ks), np.zeros(len(ks))
        if self.n_clusters is not None:
            k = int(self.n_clusters)
            if k not in models:
                models[k] = self._kmeans(k).fit(S)
        elif y is None:
            k = knee
        else:
            k = choose_k(cands, dict(zip(ks, ent)), self.homogeneity_tolerance)
        self.timings_ = {"k_sweep_s": time.perf_counter() - t}
        self.knee_, self.elbow_candidates_ = knee, cands
        self.sweep_ = {"k": ks, "inertia": inertia, "outcome_entropy": ent,
                       "elbow_distance": [float(v) for v in dist],
                       "elbow_candidate": [kk in cands for kk in ks], "chosen": [kk == k for kk in ks]}
        self.kmeans_ = models[k]
        self.n_clusters_ = k
        self.labels_ = np.asarray(self.kmeans_.labels_, dtype=np.int64)
        self.cluster_centers_ = np.asarray(self.kmeans_.cluster_centers_)[:, 0, :]
        log.info("elbow knee k = %d, candidates %s; chosen k = %d", knee, cands, k)
        return self

    def transform(self, X) -> np.ndarray:
        """The embedding of new behaviours."""
        check_is_fitted(self, "kmeans_")
        return self.embedder_.transform(X)

    def predict(self, X) -> np.ndarray:
        """The strategy of each new behaviour (embedded, then the nearest centroid)."""
        check_is_fitted(self, "kmeans_")
        return self.predict_embedded(self.transform(X))

    def predict_embedded(self, E) -> np.ndarray:
        """The strategy of points already in the embedding."""
        check_is_fitted(self, "kmeans_")
        E = check_array(E, dtype=np.float64)
        return np.asarray(self.kmeans_.predict(_as_series(E)), dtype=np.int64)
