"""Trust Score (Jiang, Kim, Guan & Gupta, NeurIPS 2018, "To trust or not to trust a classifier").

How far a row is from the nearest *other* class, relative to how far it is from the class the classifier
predicted: high when the prediction agrees with the nearby training data, low when another class is
closer. Higher = more trustworthy, the orientation :mod:`stages.predict.risk` expects of a confidence.

Features are used as given, in Euclidean distance: **scaling is the caller's business** (standardise,
or use a network's penultimate activations as the paper does), since the right scale depends on the
features and a silent rescaling here would hide that choice.
"""
from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.neighbors import NearestNeighbors
from sklearn.utils.validation import check_array, check_consistent_length, check_is_fitted, column_or_1d


class TrustScore(BaseEstimator):
    """Trust Score: d(x, nearest other class) / (d(x, predicted class) + min_dist).

    Fit keeps each class's training rows, one nearest-neighbour index per class. With ``alpha`` > 0 each
    class is first reduced to its α-high-density set (the paper's Algorithm 1): the rows whose radius
    r_k, the distance to the k-th nearest row of the same class *counting the row itself* (the paper's
    r_k(x) = inf{r : |B(x, r) ∩ X_c| ≥ k}, as in the authors' code), is at most the (1 − α) percentile
    of the class's radii (linear interpolation). About an α share of each class, its sparsest outliers,
    is dropped; ties at the cut are kept, and at least one row always remains.

    Score: with d_c(x) the distance from x to the nearest kept row of class c,
    score(x, ŷ) = min_{c ≠ ŷ} d_c(x) / (d_ŷ(x) + min_dist). This is the paper's definition; the
    authors' reference code reads the *second* nearest row of each class instead (it skips a training
    row's own match), which differs whenever a query coincides with none.

    Parameters
    ----------
    k : int, default 10
        Neighbour rank of the density radius; only used when alpha > 0. The paper's default.
    alpha : float in [0, 1), default 0.0
        Share of each class filtered out as low density. 0 keeps every row.
    min_dist : float > 0, default 1e-12
        Added to the denominator so a query on a training row of the predicted class is finite.

    Attributes
    ----------
    classes_ : ndarray (n_classes,) the sorted labels seen in fit (at least two)
    nn_ : list of NearestNeighbors, one per class, over its kept rows
    n_kept_ : ndarray (n_classes,) of int, rows kept per class
    n_features_in_ : int
    """

    def __init__(self, k: int = 10, alpha: float = 0.0, min_dist: float = 1e-12):
        self.k = k
        self.alpha = alpha
        self.min_dist = min_dist

    def _check_params(self) -> None:
        if not (isinstance(self.k, (int, np.integer)) and self.k >= 1):
            raise ValueError(f"k must be an int ≥ 1, got {self.k!r}")
        if not (isinstance(self.alpha, (int, float, np.integer, np.floating)) and 0 <= self.alpha < 1):
            raise ValueError(f"alpha must be a number in [0, 1), got {self.alpha!r}")
        if not (isinstance(self.min_dist, (int, float, np.integer, np.floating)) and self.min_dist > 0):
            raise ValueError(f"min_dist must be a number > 0, got {self.min_dist!r}")

    def _high_density(self, rows: np.ndarray, label) -> np.ndarray:
        """The class's rows whose k-th neighbour radius (self included) is within the (1 − α) percentile."""
        if len(rows) < self.k:
            raise ValueError(f"class {label!r} has {len(rows)} training rows, fewer than k = {self.k}: "
                             f"its density radius is undefined (lower k, or use alpha = 0)")
        radii = NearestNeighbors().fit(rows).kneighbors(rows, n_neighbors=self.k)[0][:, -1]
        return rows[radii <= np.percentile(radii, 100.0 * (1.0 - self.alpha))]

    def fit(self, X, y):
        """Index each class's training rows (after density filtering if alpha > 0).

        Parameters
        ----------
        X : array_like (n, d), the training features, scaled as the caller wants distances measured
        y : array_like (n,), their labels (the training labels, not the classifier's predictions)
        """
        self._check_params()
        X = check_array(X, dtype=np.float64, input_name="X")
        y = column_or_1d(y)
        check_consistent_length(X, y)
        self.classes_, yi = np.unique(y, return_inverse=True)
        if len(self.classes_) < 2:
            raise ValueError(f"need training rows of at least 2 classes, got only {self.classes_.tolist()}")
        kept = [X[yi == i] for i in range(len(self.classes_))]
        if self.alpha > 0:
            kept = [self._high_density(rows, label) for rows, label in zip(kept, self.classes_.tolist())]
        self.nn_ = [NearestNeighbors(n_neighbors=1).fit(rows) for rows in kept]
        self.n_kept_ = np.array([len(rows) for rows in kept])
        self.n_features_in_ = X.shape[1]
        return self

    def class_distances(self, X) -> np.ndarray:
        """(n, n_classes) distance from each row to the nearest kept row of each class, columns as ``classes_``."""
        check_is_fitted(self, "nn_")
        X = check_array(X, dtype=np.float64, input_name="X")
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} was fitted with "
                             f"{self.n_features_in_}")
        return np.column_stack([nn.kneighbors(X, n_neighbors=1)[0][:, 0] for nn in self.nn_])

    def score(self, X, y_pred) -> np.ndarray:
        """Trust Score of each row's predicted label, ≥ 0, higher = more trustworthy.

        Parameters
        ----------
        X : array_like (n, d), same features and scaling as in fit
        y_pred : array_like (n,), the classifier's predicted labels, each one of ``classes_``

        Returns
        -------
        ndarray (n,) of float64

        Raises
        ------
        ValueError
            For a feature count other than fit's, a length mismatch, or a predicted label not seen in fit.
        """
        check_is_fitted(self, "nn_")
        y_pred = column_or_1d(y_pred)
        check_consistent_length(X, y_pred)
        pos = np.clip(np.searchsorted(self.classes_, y_pred), 0, len(self.classes_) - 1)
        unseen = self.classes_[pos] != y_pred
        if unseen.any():
            raise ValueError(f"y_pred holds label(s) not seen in fit: {np.unique(y_pred[unseen]).tolist()} "
                             f"(fitted classes: {self.classes_.tolist()})")
        d = self.class_distances(X)
        rows = np.arange(len(d))
        d_pred = d[rows, pos]
        d[rows, pos] = np.inf                               # the nearest class other than the predicted one
        return d.min(axis=1) / (d_pred + self.min_dist)
