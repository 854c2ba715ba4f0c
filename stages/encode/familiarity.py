"""Familiarity baselines: the out-of-distribution scores a competency system's own score is compared to.

Domain-agnostic and pure: feature rows in (a network's penultimate activations, e.g. the obstacle CNN's
4096 post-ReLU units), one familiarity score per row out; no paths, nothing read or written. The
baselines are the standard post-hoc detectors of OpenOOD's benchmark:

* :func:`msp`, maximum softmax probability (Hendrycks & Gimpel 2017), from a binary classifier's p(1);
* :class:`KNNFamiliarity`, deep nearest neighbours (Sun et al. 2022, "Out-of-distribution detection
  with deep nearest neighbors");
* :class:`MahalanobisFamiliarity`, the class-conditional Gaussian score (Lee et al. 2018, "A simple
  unified framework for detecting out-of-distribution samples and adversarial attacks") without input
  preprocessing or the feature ensemble;
* :func:`detection_scores`, AUROC and FPR at 95 % TPR of a score separating in- from out-of-distribution.

**Orientation, for every score here: higher = more familiar (in-distribution).** Distances are therefore
negated. This is scikit-learn's ``score_samples`` convention for novelty detectors (``IsolationForest``,
``LocalOutlierFactor``: "the lower, the more abnormal") and OpenOOD's, so the scores go into
:func:`detection_scores` with in-distribution as the positive class and nothing flipped.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy import linalg
from sklearn.base import BaseEstimator
from sklearn.covariance import LedoitWolf
from sklearn.decomposition import PCA
from sklearn.metrics import roc_auc_score, roc_curve
from sklearn.preprocessing import normalize
from sklearn.utils.validation import check_array, check_consistent_length, check_is_fitted, column_or_1d

log = logging.getLogger(__name__)

TPR_LEVEL = 0.95
"""The in-distribution acceptance rate at which :func:`detection_scores` reads the false-positive rate."""


def msp(p_positive: np.ndarray) -> np.ndarray:
    """Maximum softmax probability of a binary classifier: max(p, 1 − p).

    Parameters
    ----------
    p_positive : array_like of float in [0, 1], any shape
        The classifier's probability of class 1 (softmax output 1).

    Returns
    -------
    ndarray of float64, same shape, in [0.5, 1]
        1 for a confident prediction either way (familiar), 0.5 for a coin toss.

    Raises
    ------
    ValueError
        If any value is NaN or outside [0, 1] (logits passed by mistake, say).
    """
    p = np.asarray(p_positive, dtype=np.float64)
    bad = ~((p >= 0) & (p <= 1))                            # NaN fails both comparisons
    if bad.any():
        raise ValueError(f"p_positive must be probabilities in [0, 1]; {int(bad.sum())} value(s) are not, "
                         f"e.g. {p[bad].flat[0]!r}")
    return np.maximum(p, 1.0 - p)


def _group_codes(fitted: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer codes of the fitted and query group ids in one vocabulary, and each fitted group's size.

    A query group absent from the fitted set gets code −1 (no fitted row shares it: nothing excluded).
    """
    uniq, fit_codes, counts = np.unique(fitted, return_inverse=True, return_counts=True)
    pos = np.clip(np.searchsorted(uniq, query), 0, len(uniq) - 1)
    q_codes = np.where(uniq[pos] == query, pos, -1)
    return fit_codes, q_codes, counts


SCREEN_EXTRA = 32     # screened rows measured exactly beyond k (KNNFamiliarity)


class KNNFamiliarity(BaseEstimator):
    """Deep nearest-neighbour familiarity (Sun et al. 2022): − distance to the k-th nearest training row.

    Rows are L2-normalised (the paper's key step: feature norms vary with the input and would otherwise
    dominate the distance), so distances lie in [0, 2]; the score is −‖z − z₍ₖ₎‖₂ with z = x / ‖x‖ and
    z₍ₖ₎ the k-th nearest fitted row. It lies in [−2, 0]; 0 means k fitted rows coincide with the query.
    An all-zero row (a layer that never fires) has no direction: ``sklearn.preprocessing.normalize``
    leaves it at zero, at distance 1 from every unit row, and it is scored so rather than rejected.

    Choice of k: the default 50 is the paper's value for CIFAR-10 (50,000 training rows) and OpenOOD's
    default, the untuned baseline a practitioner would run. The paper picked k on validation data and
    found the best k grows with the training set (ImageNet: k = 1000 on all 1.28 M rows, k = 10 on a
    1 % sample); by that ratio ~10,000 rows would suggest k ≈ 10, so sweep k when it matters. The
    k-th distance (not the mean of k) is the paper's statistic.

    Group exclusion: rows scored that come from the fitted set's own source (held-out frames of a
    training path, or the fitted rows themselves) would find themselves or their near-duplicate
    neighbours. Fit with ``groups`` and score with ``groups``: fitted rows whose group equals the
    query's are skipped, and the score is the distance to the k-th nearest row of *another* group.
    The search asks for k + m neighbours, m the size of the largest fitted group among the batch's
    query groups; at most m of them can be skipped, so k remain and the answer is exact.

    The search is written here for the online service's latency: scikit-learn's brute-force search
    upcasts the float32 rows to float64 chunk by chunk, ~6× this one's time for a lone query against
    6,000 × 4096 rows on one core (``python -m benchmarks.knn_search``, which also prints the answers'
    largest difference). A float32 matrix product screens the fitted rows (squared distances ‖z‖² + ‖q‖² − 2 z·q); the ``k + SCREEN_EXTRA``
    nearest are then measured exactly, Σ (z − q)² in float64, and the k-th of those is the answer. A
    row is misplaced only if the product's rounding (~1e-6 on unit rows, typically) moved it past
    SCREEN_EXTRA others; the answer is then computed the same way whatever the BLAS thread count
    (a near tie can flip a float32 ranking, not a float64 difference). Tested against SciPy's exact
    distances.

    Parameters
    ----------
    k : int, default 50
        Which neighbour's distance is the score (1 = the nearest).
    batch_size : int, default 1024
        Query rows per screening product (batch_size × n_fitted × 12 bytes).

    Attributes
    ----------
    reference_ : ndarray (n_fitted, d) of float32
        The L2-normalised fitted rows.
    reference_sq_ : ndarray (n_fitted,) of float64
        Their squared norms.
    groups_ : ndarray (n_fitted,) or None
        The fitted rows' group ids, if given.
    n_samples_fit_ : int
    n_features_in_ : int
    """

    def __init__(self, k: int = 50, batch_size: int = 1024):
        self.k = k
        self.batch_size = batch_size

    def fit(self, X, y=None, groups=None):
        """Store the L2-normalised in-distribution rows.

        Parameters
        ----------
        X : array_like (n, d)
            In-distribution (training) features. Stored as float32: 10,000 × 4096 rows take 160 MB.

        y : ignored
        groups : array_like (n,) or None
            A group id per row (any sortable type), for exclusion when scoring.
        """
        X = check_array(X, dtype=np.float32)
        n = X.shape[0]
        if not (isinstance(self.k, (int, np.integer)) and 1 <= self.k <= n):
            raise ValueError(f"k must be an int in [1, {n}] (the number of fitted rows), got {self.k!r}")
        if not (isinstance(self.batch_size, (int, np.integer)) and self.batch_size >= 1):
            raise ValueError(f"batch_size must be an int ≥ 1, got {self.batch_size!r}")
        if groups is not None:
            groups = column_or_1d(groups)
            check_consistent_length(X, groups)
        self.groups_ = groups
        self.reference_ = np.ascontiguousarray(normalize(X), dtype=np.float32)
        # their squared norms (1, or 0 for a zero row), once: a pass over every row costs more than the search
        self.reference_sq_ = np.einsum("ij,ij->i", self.reference_, self.reference_, dtype=np.float64)
        self.n_samples_fit_ = n
        self.n_features_in_ = X.shape[1]
        return self

    def kth_distance(self, X, groups=None) -> np.ndarray:
        """Distance of each row to its k-th nearest fitted row (of another group, with ``groups``).

        Parameters
        ----------
        X : array_like (n, d)
        groups : array_like (n,) or None
            The query rows' group ids; fitted rows of the same group are skipped. Needs ``fit`` to
            have had ``groups``. Without it nothing is skipped (new data, e.g. test worlds).

        Returns
        -------
        ndarray (n,) of float64 in [0, 2]

        Raises
        ------
        ValueError
            If groups are given here but were not fitted, or a query's group leaves fewer than k
            fitted rows of other groups.
        """
        check_is_fitted(self, "reference_")
        X = check_array(X, dtype=np.float32)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} was fitted with "
                             f"{self.n_features_in_}")
        Z = normalize(X)
        k, n_fit = int(self.k), self.n_samples_fit_
        if groups is None:
            fit_codes = q_codes = counts = None
        else:
            if self.groups_ is None:
                raise ValueError("groups given to score, but fit had none: pass groups= to fit as well")
            groups = column_or_1d(groups)
            check_consistent_length(X, groups)
            fit_codes, q_codes, counts = _group_codes(self.groups_, groups)
            own = np.where(q_codes >= 0, counts[np.maximum(q_codes, 0)], 0)
            short = n_fit - own < k
            if short.any():
                i = int(np.argmax(short))
                raise ValueError(f"query group {groups[i]!r} holds {own[i]} of the {n_fit} fitted rows, "
                                 f"leaving fewer than k = {k} rows of other groups")
        ref, ref_sq = self.reference_, self.reference_sq_
        out = np.empty(len(Z), dtype=np.float64)
        for start in range(0, len(Z), self.batch_size):
            stop = min(start + self.batch_size, len(Z))
            q = Z[start:stop]
            d2 = (ref_sq[None, :] + np.einsum("ij,ij->i", q, q, dtype=np.float64)[:, None]) - 2.0 * (q @ ref.T)
            if q_codes is not None:
                d2[fit_codes[None, :] == q_codes[start:stop, None]] = np.inf   # code −1 matches no fitted row
            m = min(k + SCREEN_EXTRA, n_fit)
            near = np.argpartition(d2, m - 1, axis=1)[:, :m]
            q64 = q.astype(np.float64)
            diff = np.empty((m, ref.shape[1]), np.float64)        # reused: a fresh array per query costs more
            for i in range(len(q)):
                rows = near[i][np.isfinite(d2[i, near[i]])]       # an excluded row is never a neighbour
                np.subtract(ref[rows], q64[i], out=diff[:len(rows)])
                exact = np.einsum("ij,ij->i", diff[:len(rows)], diff[:len(rows)])
                out[start + i] = np.sqrt(np.partition(exact, k - 1)[k - 1])
        return out

    def score_samples(self, X, groups=None) -> np.ndarray:
        """Familiarity −(k-th neighbour distance), higher = more familiar; see :meth:`kth_distance`."""
        return -self.kth_distance(X, groups)


def _whitener(cov: np.ndarray, cholesky: bool = True) -> np.ndarray:
    """W with W Wᵀ = cov⁻¹, so (x − μ)ᵀ cov⁻¹ (x − μ) = ‖(x − μ) W‖².

    Cholesky (cov = L Lᵀ, W = L⁻ᵀ) when cov is known positive definite: Ledoit–Wolf with shrinkage
    s > 0 has every eigenvalue ≥ s · trace(cov) / d. At d = 4096 the factor and its inverse take a few
    seconds where the eigendecomposition takes over half a minute (two shared cores). Otherwise, or if Cholesky fails numerically, the
    eigendecomposition with eigenvalues floored at 1e-12 × the largest.
    """
    if cholesky:
        try:
            L = linalg.cholesky(cov, lower=True)
            return linalg.solve_triangular(L, np.eye(len(cov)), lower=True).T
        except linalg.LinAlgError:
            log.warning("covariance not numerically positive definite; whitening by eigendecomposition")
    evals, evecs = linalg.eigh(cov)
    floor = 1e-12 * max(float(evals.max()), np.finfo(np.float64).tiny)
    return evecs / np.sqrt(np.maximum(evals, floor))


class MahalanobisFamiliarity(BaseEstimator):
    """Class-conditional Gaussian familiarity with a tied covariance (Lee et al. 2018).

    Fit: class means μ_c and one shared covariance Σ of the class-centred rows x − μ_{y(x)}.
    Score: M(x) = −min_c (x − μ_c)ᵀ Σ⁻¹ (x − μ_c), Lee et al.'s confidence score (their Eq. 2, as
    OpenOOD's MDS computes it): the negative *squared* Mahalanobis distance to the closest class. The
    square root would not change any ranking, so AUROC and FPR@95 are the same either way.

    Covariance handling: with 4096-d features and a few thousand rows the sample covariance is
    singular (rank ≤ n − classes, and dead ReLU units add exact zero-variance directions). Σ is
    therefore the Ledoit–Wolf shrinkage estimate (``sklearn.covariance.LedoitWolf``), a convex mix
    of the sample covariance and a scaled identity with the mixing weight set analytically: it is
    positive definite, needs no tuning, and keeps every direction. A PCA projection would also make Σ
    invertible, but it drops the low-variance directions, and those are where the Mahalanobis score
    finds most out-of-distribution rows (Kamoi & Kobayashi 2020, "Why is the Mahalanobis distance
    effective for anomaly detection?"). ``n_components`` still offers PCA first, for speed or to match
    a PCA-based comparison. Only if Ledoit–Wolf's shrinkage comes out 0 (many more rows than
    features) is Σ possibly singular; then eigenvalues are floored at 1e-12 × the largest: a query
    moving along a direction the training data never varied in scores as very unfamiliar, which is
    the intended reading.

    Parameters
    ----------
    n_components : int or None, default None
        PCA components fitted on the training rows before the Gaussian; None uses the features as they are.
    batch_size : int, default 1024
        Query rows whitened at a time (batch_size × d float64).
    random_state : int or None
        Seeds PCA's randomised solver (when scikit-learn picks it); unused without PCA.

    Attributes
    ----------
    pca_ : PCA or None
    classes_ : ndarray (n_classes,)
    means_ : ndarray (n_classes, d') class means, d' = n_components or d
    covariance_ : ndarray (d', d') the shrunk tied covariance
    shrinkage_ : float, Ledoit–Wolf's mixing weight in [0, 1]
    whitener_ : ndarray (d', d') W with W Wᵀ = Σ⁻¹, so the squared distance is ‖(x − μ_c) W‖²
    n_features_in_ : int

    Notes
    -----
    Memory grows with d², time with d³: at d = 4096 Σ and W take 134 MB each (float64), and the fit
    takes ~10 s on two cores for 2,000 rows (Ledoit–Wolf's covariance, then a Cholesky factor);
    fitting also holds a float64 copy of the rows.
    """

    def __init__(self, n_components: int | None = None, batch_size: int = 1024,
                 random_state: int | None = None):
        self.n_components = n_components
        self.batch_size = batch_size
        self.random_state = random_state

    def fit(self, X, y):
        """Fit the class means and the shrunk tied covariance.

        Parameters
        ----------
        X : array_like (n, d)
            In-distribution (training) features.
        y : array_like (n,)
            Their class labels (the training labels, as in Lee et al.).
        """
        X = check_array(X, dtype=np.float64)
        y = column_or_1d(y)
        check_consistent_length(X, y)
        if X.shape[0] < 2:
            raise ValueError(f"need at least 2 rows to fit a covariance, got {X.shape[0]}")
        if not (isinstance(self.batch_size, (int, np.integer)) and self.batch_size >= 1):
            raise ValueError(f"batch_size must be an int ≥ 1, got {self.batch_size!r}")
        self.n_features_in_ = X.shape[1]
        if self.n_components is None:
            self.pca_ = None
        else:
            self.pca_ = PCA(n_components=self.n_components, random_state=self.random_state).fit(X)
            X = self.pca_.transform(X)
        self.classes_, yi = np.unique(y, return_inverse=True)
        self.means_ = np.stack([X[yi == c].mean(axis=0) for c in range(len(self.classes_))])
        # Tied covariance = covariance of the class-centred rows (1/n, as Lee et al.); assume_centered
        # stops LedoitWolf from subtracting a global mean the residuals already lack.
        lw = LedoitWolf(assume_centered=True, store_precision=False).fit(X - self.means_[yi])
        self.covariance_ = lw.covariance_
        self.shrinkage_ = float(lw.shrinkage_)
        self.whitener_ = _whitener(self.covariance_, cholesky=self.shrinkage_ > 0)
        log.info("Mahalanobis: %d rows × %d features, %d classes, Ledoit–Wolf shrinkage %.3g",
                 X.shape[0], X.shape[1], len(self.classes_), self.shrinkage_)
        return self

    def squared_distances(self, X) -> np.ndarray:
        """(n, n_classes) squared Mahalanobis distances (x − μ_c)ᵀ Σ⁻¹ (x − μ_c), columns as ``classes_``."""
        check_is_fitted(self, "whitener_")
        X = check_array(X, dtype=np.float64)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} was fitted with "
                             f"{self.n_features_in_}")
        out = np.empty((len(X), len(self.classes_)), dtype=np.float64)
        for start in range(0, len(X), self.batch_size):
            Xb = X[start:start + self.batch_size]
            if self.pca_ is not None:
                Xb = self.pca_.transform(Xb)
            for c, mu in enumerate(self.means_):
                # Whiten the difference rather than expand ‖a − b‖² = ‖a‖² − 2ab + ‖b‖²: no cancellation.
                out[start:start + len(Xb), c] = np.square((Xb - mu) @ self.whitener_).sum(axis=1)
        return out

    def score_samples(self, X) -> np.ndarray:
        """Familiarity −min_c squared Mahalanobis distance, higher = more familiar."""
        return -self.squared_distances(X).min(axis=1)


def _check_side(scores, name: str) -> np.ndarray:
    s = np.asarray(scores, dtype=np.float64).ravel()
    if s.size == 0:
        raise ValueError(f"{name} is empty: need at least one score on each side")
    if np.isnan(s).any():
        raise ValueError(f"{name} contains {int(np.isnan(s).sum())} NaN score(s) of {s.size}")
    if np.isinf(s).any():
        raise ValueError(f"{name} contains {int(np.isinf(s).sum())} infinite score(s) of {s.size}")
    return s


def detection_scores(score_in, score_out) -> dict:
    """How well a familiarity score (higher = more familiar) separates in- from out-of-distribution rows.

    Parameters
    ----------
    score_in, score_out : array_like of float
        Scores of in-distribution rows (the positive class) and of out-of-distribution rows.

    Returns
    -------
    dict
        ``auroc``: ``roc_auc_score`` with in-distribution as the positive class, i.e. the probability
        that a random in row scores above a random out row (ties count ½). 1 = perfect, 0.5 = chance,
        0 = perfectly reversed.

        ``fpr_at_95_tpr``: the share of OUT rows accepted as in at the threshold that keeps 95 % of IN
        rows. Precisely, with "accepted" meaning score ≥ t, t is the largest threshold at which at least
        95 % of the in rows are accepted (the first point of ``roc_curve`` with TPR ≥ 0.95), and the
        value is the fraction of out rows with score ≥ t. Rows tied at t are all accepted, so ties
        count against the score. 0 = perfect, 1 = every out row accepted.

        ``threshold_at_95_tpr``: that t. ``n_in``, ``n_out``: the counts.

    Raises
    ------
    ValueError
        If either side is empty or holds NaN or infinite scores; the message names the side.
    """
    s_in = _check_side(score_in, "score_in")
    s_out = _check_side(score_out, "score_out")
    y = np.r_[np.ones(s_in.size, dtype=int), np.zeros(s_out.size, dtype=int)]
    s = np.r_[s_in, s_out]
    # drop_intermediate=False: a collinear point dropped on a tied diagonal stretch of the curve
    # could be the first to reach 95 % TPR and would then be read at a later, higher FPR.
    fpr, tpr, thr = roc_curve(y, s, drop_intermediate=False)
    # tpr ends at 1, so a first point ≥ 0.95 exists; tps / n_in is correctly rounded, so 19/20 == 0.95.
    i = int(np.argmax(tpr >= TPR_LEVEL))
    return {"auroc": float(roc_auc_score(y, s)), "fpr_at_95_tpr": float(fpr[i]),
            "threshold_at_95_tpr": float(thr[i]), "n_in": int(s_in.size), "n_out": int(s_out.size)}
