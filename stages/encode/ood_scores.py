"""Post-hoc out-of-distribution scores a practitioner would run on a classifier: logit- and feature-based
detectors, and a raw-image statistics probe.

Domain-agnostic and pure: logits, penultimate feature rows (e.g. the obstacle CNN's 4096 post-ReLU units)
or uint8 RGB frames in, one score per row out; no paths, nothing read or written. The classifier's last
layer is ``logits = features @ weight.T + bias`` with ``weight`` (C, d) and ``bias`` (C,), PyTorch's
``nn.Linear`` layout (``fc.weight``, ``fc.bias``).

* :func:`energy`, the free-energy score T·logsumexp(logits / T) (Liu et al. 2020, "Energy-based
  out-of-distribution detection");
* :func:`max_logit`, the maximum logit (Hendrycks et al. 2022, "Scaling out-of-distribution detection
  for real-world settings");
* :class:`ReActEnergy`, energy after clipping activations at a percentile of the fitted ones (Sun et al.
  2021, "ReAct: out-of-distribution detection with rectified activations");
* :func:`ash_s` / :func:`ash_energy`, activation shaping ASH-S then energy (Djurisic et al. 2023,
  "Extremely simple activation shaping for out-of-distribution detection");
* :class:`ViM`, virtual-logit matching (Wang et al. 2022, "ViM: out-of-distribution with virtual-logit
  matching");
* :func:`image_statistics` / :class:`ImageStatsProbe`, a baseline that never looks at the network: colour
  histograms, brightness and edge density per grid cell of the raw frame, scored by PCA reconstruction.

**Orientation, for every score here: higher = more familiar (in-distribution)**, as in
:mod:`stages.encode.familiarity`, so the scores go into ``familiarity.detection_scores`` unchanged.

Invalid input raises ``ValueError`` naming the argument: wrong number of dimensions, mismatched widths,
NaN or infinite values, images that are not uint8 RGB.
"""
from __future__ import annotations

import logging

import cv2
import numpy as np
from scipy import linalg
from scipy.special import logsumexp
from sklearn.base import BaseEstimator
from sklearn.decomposition import PCA
from sklearn.utils.validation import check_is_fitted

log = logging.getLogger(__name__)

HSV_BINS = (8, 4, 4)
"""Histogram bins of OpenCV's H (in [0, 180)), S and V (in [0, 256)) per grid cell."""
CANNY_THRESHOLDS = (50, 150)
"""Canny's hysteresis thresholds (low, high) on the grey cell."""
EDGE_WEIGHT = 4.0
"""Edge-pixel share multiplier: edge shares are a few percent; ×4 puts them on the scale of the other features."""
N_CELL_FEATURES = int(np.prod(HSV_BINS)) + 3
"""Features per cell: 128 histogram shares, V mean / 255, V std / 255, EDGE_WEIGHT × edge share."""


# ---------------------------------------------------------------------------------------------- validation

def _matrix(x, name: str, width: int | None = None, width_name: str = "") -> np.ndarray:
    """``x`` as a finite float64 (n, w) array, else a ValueError naming ``name``."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (rows, columns), got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {a.shape}")
    if width is not None and a.shape[1] != width:
        raise ValueError(f"{name} has {a.shape[1]} columns, but {width_name} has {width}")
    if not np.isfinite(a).all():
        n_nan, n_inf = int(np.isnan(a).sum()), int(np.isinf(a).sum())
        raise ValueError(f"{name} contains {n_nan} NaN and {n_inf} infinite value(s) of {a.size}")
    return a


def _linear_layer(weight, bias) -> tuple[np.ndarray, np.ndarray]:
    """Validated (C, d) weight and (C,) bias of the classifier's last layer."""
    W = _matrix(weight, "weight")
    b = np.asarray(bias, dtype=np.float64)
    if b.shape != (W.shape[0],):
        raise ValueError(f"bias must have shape ({W.shape[0]},) to match weight {W.shape}, got {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"bias contains {int((~np.isfinite(b)).sum())} NaN or infinite value(s)")
    return W, b


def _percentile_param(p, name: str = "percentile") -> float:
    if not (isinstance(p, (int, float, np.integer, np.floating)) and 0 <= p < 100):
        raise ValueError(f"{name} must be a number in [0, 100), got {p!r}")
    return float(p)


def _temperature(t) -> float:
    if not (isinstance(t, (int, float, np.integer, np.floating)) and np.isfinite(t) and t > 0):
        raise ValueError(f"temperature must be a positive finite number, got {t!r}")
    return float(t)


# ------------------------------------------------------------------------------------------ logit scores

def energy(logits, temperature: float = 1.0) -> np.ndarray:
    """Negative free energy T·logsumexp(logits / T) (Liu et al. 2020), higher = more familiar.

    Liu et al.'s energy is E(x) = −T·log Σ_c exp(f_c(x) / T) and in-distribution rows have *lower* E;
    this returns −E. Computed with ``scipy.special.logsumexp``, so large logits do not overflow.

    Parameters
    ----------
    logits : array_like (n, C)
    temperature : float > 0, default 1.0
        T; the paper uses 1 at test time.

    Returns
    -------
    ndarray (n,) of float64
    """
    t = _temperature(temperature)
    z = _matrix(logits, "logits")
    return t * logsumexp(z / t, axis=1)


def max_logit(logits) -> np.ndarray:
    """Maximum logit max_c f_c(x) (Hendrycks et al. 2022, "MaxLogit"), higher = more familiar.

    Parameters
    ----------
    logits : array_like (n, C)

    Returns
    -------
    ndarray (n,) of float64
    """
    return _matrix(logits, "logits").max(axis=1)


def _logits(features: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    return features @ W.T + b


# ---------------------------------------------------------------------------------------------- ReAct

class ReActEnergy(BaseEstimator):
    """ReAct (Sun et al. 2021): energy of the logits recomputed from activations clipped at c.

    Fit: c = the ``percentile``-th percentile of all fitted activations pooled (every unit of every row,
    as the paper: "the p-th percentile of activations estimated on ID data"; ``numpy.percentile``'s
    linear interpolation). Score: :func:`energy` of min(x, c) @ weightᵀ + bias. The paper's default
    p = 90, on post-ReLU penultimate units (mostly zeros here, so c can be small; a fitted c = 0 would
    zero every row and is rejected).

    Parameters
    ----------
    weight : array_like (C, d)
        The last layer's weight (``fc.weight``).
    bias : array_like (C,)
        The last layer's bias.
    percentile : float in [0, 100), default 90
    temperature : float > 0, default 1.0
        The energy's T.

    Attributes
    ----------
    threshold_ : float, c
    n_features_in_ : int
    """

    def __init__(self, weight, bias, percentile: float = 90.0, temperature: float = 1.0):
        self.weight = weight
        self.bias = bias
        self.percentile = percentile
        self.temperature = temperature

    def fit(self, X, y=None):
        """Store c, the percentile of the in-distribution activations ``X`` (n, d)."""
        p = _percentile_param(self.percentile)
        _temperature(self.temperature)
        W, b = _linear_layer(self.weight, self.bias)
        X = _matrix(X, "X", W.shape[1], "weight")
        c = float(np.percentile(X, p))
        if c <= 0:
            raise ValueError(f"the {p:g}th percentile of X is {c!r}: clipping there would zero every "
                             f"activation; raise percentile")
        self.threshold_ = c
        self.n_features_in_ = X.shape[1]
        self.W_, self.b_ = W, b
        log.info("ReAct: clip at %.4g (%gth percentile of %d × %d activations)", c, p, *X.shape)
        return self

    def score_samples(self, X) -> np.ndarray:
        """Energy of the clipped activations' logits, higher = more familiar; X is (n, d)."""
        check_is_fitted(self, "threshold_")
        X = _matrix(X, "X", self.n_features_in_, "the fitted features")
        return energy(_logits(np.minimum(X, self.threshold_), self.W_, self.b_), self.temperature)


# ------------------------------------------------------------------------------------------------ ASH

def ash_s(features, percentile: float = 90.0) -> np.ndarray:
    """ASH-S activation shaping (Djurisic et al. 2023): prune each row to its top values, then sharpen.

    Per row x with d units: keep its k = d − round(d · p / 100) largest values (the official code's k),
    zero the rest, and multiply what is left by exp(s₁ / s₂), s₁ = Σ x before pruning, s₂ after.
    The paper's ImageNet default is p = 90 (OpenOOD's too).

    Undefined case: an all-zero row has s₁ = s₂ = 0; it is returned as zeros (any scale of zeros).
    Ties at the k-th value are broken by ``numpy.argpartition`` (deterministic, arbitrary); only which
    unit survives differs, not s₂.

    Parameters
    ----------
    features : array_like (n, d), non-negative (post-ReLU activations, which the method assumes)
    percentile : float in [0, 100), default 90

    Returns
    -------
    ndarray (n, d) of float64

    Raises
    ------
    ValueError
        If features hold NaN, infinite or negative values (s₁ / s₂ is then unbounded), or percentile
        is outside [0, 100).
    """
    p = _percentile_param(percentile)
    x = _matrix(features, "features")
    if (x < 0).any():
        raise ValueError(f"features must be non-negative (post-ReLU) for ASH; {int((x < 0).sum())} value(s) "
                         f"are negative, e.g. {x[x < 0][0]!r}")
    d = x.shape[1]
    k = d - int(np.round(d * p / 100.0))
    if k < 1:
        raise ValueError(f"percentile {p:g} keeps no unit of the {d} features; lower it")
    s1 = x.sum(axis=1)
    top = np.argpartition(x, d - k, axis=1)[:, d - k:]
    kept = np.take_along_axis(x, top, axis=1)
    s2 = kept.sum(axis=1)
    nonzero = s2 > 0
    scale = np.zeros_like(s2)
    scale[nonzero] = np.exp(s1[nonzero] / s2[nonzero])     # s1 / s2 ≤ d / k for x ≥ 0: no overflow
    out = np.zeros_like(x)
    np.put_along_axis(out, top, kept * scale[:, None], axis=1)
    return out


def ash_energy(features, weight, bias, percentile: float = 90.0, temperature: float = 1.0) -> np.ndarray:
    """ASH-S then energy: :func:`energy` of :func:`ash_s`\\ (features) @ weightᵀ + bias, higher = more familiar.

    Parameters
    ----------
    features : array_like (n, d), non-negative
    weight : array_like (C, d)
    bias : array_like (C,)
    percentile : float in [0, 100), default 90
    temperature : float > 0, default 1.0

    Returns
    -------
    ndarray (n,) of float64
    """
    W, b = _linear_layer(weight, bias)
    x = _matrix(features, "features", W.shape[1], "weight")
    return energy(_logits(ash_s(x, percentile), W, b), temperature)


# ------------------------------------------------------------------------------------------------ ViM

def vim_dimension(n_features: int) -> int:
    """ViM's principal dimension D by the rule of its official code (haoqiwang/vim, ``benchmark.py``).

    D = 1000 for feature width d ≥ 2048, 512 for d ≥ 768, else d // 2.
    """
    if n_features >= 2048:
        return 1000
    if n_features >= 768:
        return 512
    return n_features // 2


class ViM(BaseEstimator):
    """Virtual-logit matching (Wang et al. 2022), oriented so that higher = more familiar.

    Legend: x a feature row, W (C, d) and b the last layer, l = W x + b the logits, u the origin,
    P the principal subspace (D dims), x^{P⊥} the part of x − u outside P, α the matching scale.

    Fit on in-distribution rows:

    1. u = −W⁺ b (Moore–Penrose pseudo-inverse): the point whose logits are all zero, nearest 0.
    2. P = the top-D eigenvectors of the uncentred second-moment matrix of the rows z = x − u,
       (1/n) Σ z zᵀ (the official code's ``EmpiricalCovariance(assume_centered=True)``).
    3. α = Σ_i max_c l_ic / Σ_i ‖z_i^{P⊥}‖ over the fitted rows (the paper's Eq. 5).

    Score: the virtual logit is α‖x^{P⊥}‖, and the paper's OOD score is its softmax probability among
    the C logits and itself, p_v = exp(α‖x^{P⊥}‖) / (Σ_c exp l_c + exp(α‖x^{P⊥}‖)). This returns
    its **negative log-odds**, −log(p_v / (1 − p_v)) = logsumexp(l) − α‖x^{P⊥}‖, the expression the
    official code scores (``energy − vlogit``): a strictly decreasing function of p_v, so rankings,
    AUROC and FPR@95 equal the paper's, and it does not saturate at 0 or 1 the way p_v does in float64.

    Choice of D: ``n_components=None`` takes :func:`vim_dimension` (1000 for the 4096-unit AlexNet
    layer), capped at n_fit − 1: the second-moment matrix of n rows has rank ≤ n, so with D ≥ n every
    fitted row would lie in P, the residuals would be 0 and α undefined.

    Parameters
    ----------
    weight : array_like (C, d)
    bias : array_like (C,)
    n_components : int or None, default None
        D; None for the paper's rule. Must be in [1, d − 1] and below the number of fitted rows.

    Attributes
    ----------
    origin_ : ndarray (d,), u
    components_ : ndarray (D, d), orthonormal rows spanning P
    alpha_ : float
    n_components_ : int, D
    n_features_in_ : int

    Notes
    -----
    The fit forms the d × d matrix and takes its top-D eigenpairs (``scipy.linalg.eigh`` with
    ``subset_by_index``): O(n d² + d³). At d = 4096 with 2,000 rows (D = 1000) the fit took 15 s on two
    shared cores and holds ~0.5 GB (the float64 rows, their shifted copy and the 4096² matrix); scoring
    2,000 rows took 0.6 s.
    """

    def __init__(self, weight, bias, n_components: int | None = None):
        self.weight = weight
        self.bias = bias
        self.n_components = n_components

    def fit(self, X, y=None):
        """Fit u, P and α on in-distribution rows ``X`` (n, d)."""
        W, b = _linear_layer(self.weight, self.bias)
        X = _matrix(X, "X", W.shape[1], "weight")
        n, d = X.shape
        if n < 2:
            raise ValueError(f"X needs at least 2 rows to fit ViM, got {n}")
        if self.n_components is None:
            D = min(vim_dimension(d), n - 1)
            if D < vim_dimension(d):
                log.warning("ViM: D capped at n_fit − 1 = %d (the rule gives %d)", D, vim_dimension(d))
        else:
            D = self.n_components
            if not (isinstance(D, (int, np.integer)) and 1 <= D < min(d, n)):
                raise ValueError(f"n_components must be an int in [1, {min(d, n) - 1}] (below the feature "
                                 f"width {d} and the {n} fitted rows), got {D!r}")
            D = int(D)
        D = max(D, 1)
        u = -linalg.pinv(W) @ b
        Z = X - u
        moment = Z.T @ Z / n
        _, evecs = linalg.eigh(moment, subset_by_index=[d - D, d - 1])
        self.W_, self.b_ = W, b
        self.origin_ = u
        self.components_ = np.ascontiguousarray(evecs[:, ::-1].T)   # largest eigenvalue first
        self.n_components_ = D
        self.n_features_in_ = d
        resid = self._residual_norm(X)
        # Round-off leaves ~1e-16 where the rows lie in P exactly: compare with the rows' own size.
        if not resid.sum() > 1e-9 * np.linalg.norm(Z, axis=1).sum():
            raise ValueError("X lies entirely in the principal subspace (all residual norms are 0): "
                             "lower n_components")
        self.alpha_ = float(_logits(X, W, b).max(axis=1).sum() / resid.sum())
        log.info("ViM: %d rows × %d features, D = %d, alpha = %.4g", n, d, D, self.alpha_)
        return self

    def _residual_norm(self, X: np.ndarray) -> np.ndarray:
        Z = X - self.origin_
        return np.linalg.norm(Z - (Z @ self.components_.T) @ self.components_, axis=1)

    def residual_norm(self, X) -> np.ndarray:
        """‖x^{P⊥}‖, the norm of x − u outside the principal subspace; X is (n, d)."""
        check_is_fitted(self, "alpha_")
        return self._residual_norm(_matrix(X, "X", self.n_features_in_, "the fitted features"))

    def virtual_logit(self, X) -> np.ndarray:
        """α‖x^{P⊥}‖, the virtual (OOD) class's logit."""
        return self.alpha_ * self.residual_norm(X)

    def score_samples(self, X) -> np.ndarray:
        """logsumexp(logits) − α‖x^{P⊥}‖, the virtual class's negative log-odds; higher = more familiar."""
        check_is_fitted(self, "alpha_")
        X = _matrix(X, "X", self.n_features_in_, "the fitted features")
        return logsumexp(_logits(X, self.W_, self.b_), axis=1) - self.alpha_ * self._residual_norm(X)


# ----------------------------------------------------------------------------------- raw-image baseline

def check_images(images, name: str = "images") -> np.ndarray:
    """``images`` as a non-empty (n, H, W, 3) uint8 RGB batch, else a ValueError naming ``name``."""
    a = np.asarray(images)
    if a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"{name} must be an (n, H, W, 3) RGB batch, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 (0–255), got dtype {a.dtype}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} is empty: shape {a.shape}")
    return a


def _grid_bounds(size: int, parts: int) -> list[tuple[int, int]]:
    """Integer cell edges i·size // parts: cells differ by at most one pixel (128 / 3 → 42, 43, 43)."""
    edges = [i * size // parts for i in range(parts + 1)]
    return list(zip(edges[:-1], edges[1:]))


def image_statistics(images, rows: int = 3, cols: int = 3, chunk_size: int = 256) -> np.ndarray:
    """Colour, brightness and edge statistics per cell of a rows × cols grid of each frame.

    Per cell, in this order (``N_CELL_FEATURES`` = 131 values):

    * an 8 × 4 × 4 joint histogram of OpenCV's HSV (``cv2.COLOR_RGB2HSV``: H in [0, 180), S and V in
      [0, 256)), bin = (H·8 // 180, S // 64, V // 64) flattened H-major, as shares of the cell's pixels;
    * the V channel's mean / 255 and standard deviation / 255 (population std);
    * ``EDGE_WEIGHT`` × the share of pixels that ``cv2.Canny(grey, 50, 150)`` marks, run on the cell's
      own grey image (``cv2.COLOR_RGB2GRAY``), so edges at the cell border follow Canny's border rule.

    Cells split the frame at i·H // rows and j·W // cols. Colour conversion is one OpenCV call per chunk
    of frames (pixel-wise, so frames stacked into one tall image convert independently); histograms
    are one ``bincount`` per cell per chunk; Canny is one call per cell per frame.

    Parameters
    ----------
    images : ndarray (n, H, W, 3) of uint8, RGB
    rows, cols : int ≥ 1, default 3
        Grid shape; each cell must be at least 3 × 3 pixels (Canny's aperture).
    chunk_size : int ≥ 1, default 256
        Frames converted at a time (memory ≈ chunk_size × H × W × 20 bytes).

    Returns
    -------
    ndarray (n, rows · cols · 131) of float32, cells row-major.
    """
    imgs = check_images(images)
    for nm, v in (("rows", rows), ("cols", cols), ("chunk_size", chunk_size)):
        if not (isinstance(v, (int, np.integer)) and v >= 1):
            raise ValueError(f"{nm} must be an int ≥ 1, got {v!r}")
    n, H, W, _ = imgs.shape
    if H // rows < 3 or W // cols < 3:
        raise ValueError(f"images of {H} × {W} are too small for a {rows} × {cols} grid (cells < 3 px)")
    rb, cb = _grid_bounds(H, rows), _grid_bounds(W, cols)
    nb_h, nb_s, nb_v = HSV_BINS
    n_bins = nb_h * nb_s * nb_v
    # Lookup tables from channel value to its bin's share of the flat index (H-major).
    h_lut = (np.arange(256) * nb_h // 180).clip(max=nb_h - 1).astype(np.int32) * (nb_s * nb_v)
    s_lut = (np.arange(256) * nb_s // 256).astype(np.int32) * nb_v
    v_lut = (np.arange(256) * nb_v // 256).astype(np.int32)
    lo, hi = CANNY_THRESHOLDS
    out = np.empty((n, rows * cols, N_CELL_FEATURES), dtype=np.float32)
    for start in range(0, n, chunk_size):
        block = np.ascontiguousarray(imgs[start:start + chunk_size])
        m = len(block)
        tall = block.reshape(m * H, W, 3)
        hsv = cv2.cvtColor(tall, cv2.COLOR_RGB2HSV).reshape(m, H, W, 3)
        grey = cv2.cvtColor(tall, cv2.COLOR_RGB2GRAY).reshape(m, H, W)
        code = h_lut[hsv[..., 0]] + s_lut[hsv[..., 1]] + v_lut[hsv[..., 2]]      # (m, H, W) int32
        value = hsv[..., 2]
        frame_offset = (np.arange(m, dtype=np.int64) * n_bins)[:, None]
        for ci, ((r0, r1), (c0, c1)) in enumerate((r, c) for r in rb for c in cb):
            n_px = (r1 - r0) * (c1 - c0)
            cell_codes = code[:, r0:r1, c0:c1].reshape(m, -1) + frame_offset
            hist = np.bincount(cell_codes.ravel(), minlength=m * n_bins).reshape(m, n_bins)
            out[start:start + m, ci, :n_bins] = hist / n_px
            v = value[:, r0:r1, c0:c1].reshape(m, -1).astype(np.float32)
            out[start:start + m, ci, n_bins] = v.mean(axis=1) / 255.0
            out[start:start + m, ci, n_bins + 1] = v.std(axis=1) / 255.0
            cell_grey = grey[:, r0:r1, c0:c1]
            edges = np.fromiter((np.count_nonzero(cv2.Canny(np.ascontiguousarray(g), lo, hi))
                                 for g in cell_grey), dtype=np.float64, count=m)
            out[start:start + m, ci, n_bins + 2] = EDGE_WEIGHT * edges / n_px
    return out.reshape(n, rows * cols * N_CELL_FEATURES)


class ImageStatsProbe(BaseEstimator):
    """A network-free baseline: PCA reconstruction error of :func:`image_statistics` features.

    Fit: PCA with ``n_components`` on the fitted frames' features. Score: −‖f − f̂‖², f̂ the PCA
    reconstruction (mean + projection onto the components), higher = more familiar. Frames whose colour,
    brightness or edge layout the fitted frames never showed reconstruct badly.

    Parameters
    ----------
    rows, cols : int, default 3
        The statistics' grid.
    n_components : int, default 50
        PCA components; at most min(n_fit, rows · cols · 131).
    random_state : int or None
        Seeds PCA's randomised solver when scikit-learn picks it.

    Attributes
    ----------
    pca_ : sklearn.decomposition.PCA
    n_features_in_ : int, the statistics' width
    """

    def __init__(self, rows: int = 3, cols: int = 3, n_components: int = 50, random_state: int | None = None):
        self.rows = rows
        self.cols = cols
        self.n_components = n_components
        self.random_state = random_state

    def transform(self, images) -> np.ndarray:
        """The frames' :func:`image_statistics` (n, rows · cols · 131)."""
        return image_statistics(images, self.rows, self.cols)

    def fit(self, images, y=None):
        """Fit the PCA on in-distribution frames (n, H, W, 3) uint8."""
        return self.fit_features(self.transform(images))

    def fit_features(self, F) -> "ImageStatsProbe":
        """Fit the PCA on in-distribution frames' statistics (already computed: :func:`image_statistics`)."""
        F = _matrix(F, "F")
        k = self.n_components
        if not (isinstance(k, (int, np.integer)) and 1 <= k <= min(F.shape)):
            raise ValueError(f"n_components must be an int in [1, {min(F.shape)}] (fitted frames "
                             f"{F.shape[0]}, features {F.shape[1]}), got {k!r}")
        self.pca_ = PCA(n_components=int(k), random_state=self.random_state).fit(F.astype(np.float64))
        self.n_features_in_ = F.shape[1]
        log.info("image statistics PCA: %d frames, %d components explain %.3f of the variance",
                 F.shape[0], k, float(self.pca_.explained_variance_ratio_.sum()))
        return self

    def reconstruction_error(self, images) -> np.ndarray:
        """‖f − f̂‖², the squared PCA reconstruction error of each frame's statistics."""
        return self.feature_error(self.transform(images))

    def feature_error(self, F) -> np.ndarray:
        """The squared reconstruction error of already computed statistics."""
        check_is_fitted(self, "pca_")
        F = _matrix(F, "F").astype(np.float64)
        if F.shape[1] != self.n_features_in_:
            raise ValueError(f"images give {F.shape[1]} statistics, but the probe was fitted on "
                             f"{self.n_features_in_}")
        # PCA.transform then inverse_transform (whiten off), written out: the same products in the
        # same order as scikit-learn's, without its per-call validation (~40 % of a frame's familiarity
        # online); a unit test holds it equal to the library's
        C, mu = self.pca_.components_, self.pca_.mean_
        z = F @ C.T
        z -= mu.reshape(1, -1) @ C.T
        return np.square(F - (z @ C + mu)).sum(axis=1)

    def score_samples(self, images) -> np.ndarray:
        """−(squared reconstruction error), higher = more familiar."""
        return -self.reconstruction_error(images)

    def score_features(self, F) -> np.ndarray:
        """−(squared reconstruction error) of already computed statistics."""
        return -self.feature_error(F)


def hsv_codes(images, bins: tuple[int, int, int]) -> np.ndarray:
    """(n, H·W) int32: each pixel's bin of a fine joint HSV grid (OpenCV's H in [0, 180), S and V in
    [0, 256)), bin = (H·bh // 180, S·bs // 256, V·bv // 256) flattened H-major."""
    imgs = check_images(images)
    if len(bins) != 3 or not all(isinstance(b, (int, np.integer)) and 1 <= b <= 256 for b in bins):
        raise ValueError(f"bins must be three ints in [1, 256] (H, S, V), got {bins!r}")
    bh, bs, bv = (int(b) for b in bins)
    n, H, W, _ = imgs.shape
    # pixel-wise conversion: the batch stacked into one tall image converts frame by frame unchanged
    hsv = cv2.cvtColor(imgs.reshape(n * H, W, 3), cv2.COLOR_RGB2HSV).reshape(n, H * W, 3).astype(np.int32)
    h = (hsv[..., 0] * bh // 180).clip(max=bh - 1)
    return (h * bs + hsv[..., 1] * bs // 256) * bv + hsv[..., 2] * bv // 256


def colour_histograms(images, bins: tuple[int, int, int], chunk_size: int = 256):
    """(n, bh·bs·bv) scipy.sparse CSR pixel counts of each frame over :func:`hsv_codes`' bins: a frame
    touches a few hundred of the thousands of fine colours, so the counts are stored sparse."""
    imgs = check_images(images)
    return _sparse_counts(imgs, lambda batch: hsv_codes(batch, bins), int(np.prod(bins)), chunk_size)


def colour_pair_histograms(images, bins: tuple[int, int, int], chunk_size: int = 32):
    """(n, B²) scipy.sparse CSR counts of each frame's neighbouring pixel colours, B = bh·bs·bv bins of
    :func:`hsv_codes`: every pixel with its right neighbour (code left·B + right) and with the one
    below it (code top·B + bottom). Second-order colour statistics: an object's edge against its
    ground makes pairs that no fit frame had, even where each colour alone is common."""
    imgs = check_images(images)
    n_bins = int(np.prod(bins))
    _, H, W, _ = imgs.shape

    def pair_codes(batch):
        c = hsv_codes(batch, bins).astype(np.int64).reshape(len(batch), H, W)
        right = c[:, :, :-1] * n_bins + c[:, :, 1:]
        below = c[:, :-1, :] * n_bins + c[:, 1:, :]
        return np.concatenate([right.reshape(len(batch), -1), below.reshape(len(batch), -1)], axis=1)

    return _sparse_counts(imgs, pair_codes, n_bins * n_bins, chunk_size)


# the 8 neighbours of a pixel, clockwise from the upper left: a local binary pattern's bits in order
LBP_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1))
LBP_CODES = 10               # rotation-invariant uniform patterns: 0-8 neighbours set, and the rest


def _uniform_lbp_table() -> np.ndarray:
    """Each 8-bit pattern's rotation-invariant uniform code (Ojala et al. 2002, riu2): the number of set
    neighbours where the circular pattern changes at most twice, else 9."""
    bits = (np.arange(256)[:, None] >> np.arange(8)) & 1
    changes = (bits != np.roll(bits, 1, axis=1)).sum(axis=1)
    return np.where(changes <= 2, bits.sum(axis=1), LBP_CODES - 1)


UNIFORM_LBP = _uniform_lbp_table()


def uniform_lbp(images, margin: int) -> np.ndarray:
    """(n, H-2, W-2) int64 rotation-invariant uniform local binary pattern of every inner pixel's
    grey level: a neighbour's bit is set where it is at least ``margin`` grey levels brighter (a
    margin keeps flat regions' noise from drawing random patterns)."""
    imgs = check_images(images)
    n, H, W, _ = imgs.shape
    grey = cv2.cvtColor(imgs.reshape(n * H, W, 3), cv2.COLOR_RGB2GRAY).reshape(n, H, W).astype(np.int16)
    centre = grey[:, 1:-1, 1:-1] + int(margin)
    code = np.zeros(centre.shape, np.int64)
    for bit, (dy, dx) in enumerate(LBP_NEIGHBOURS):
        code |= (grey[:, 1 + dy:H - 1 + dy, 1 + dx:W - 1 + dx] >= centre).astype(np.int64) << bit
    return UNIFORM_LBP[code]


def colour_texture_histograms(images, bins: tuple[int, int, int], margin: int, chunk_size: int = 256):
    """(n, LBP_CODES·B) scipy.sparse CSR counts of each frame's inner pixels by their local texture
    (:func:`uniform_lbp`) joint with their colour (:func:`hsv_codes`, B bins): a thin pole or a
    fence's slats put an edge or a line of a colour where the fit frames had none."""
    imgs = check_images(images)
    n_bins = int(np.prod(bins))

    def codes(batch):
        colour = hsv_codes(batch, bins).reshape(len(batch), *batch.shape[1:3])[:, 1:-1, 1:-1]
        return (uniform_lbp(batch, margin) * n_bins + colour).reshape(len(batch), -1)

    return _sparse_counts(imgs, codes, LBP_CODES * n_bins, chunk_size)


def _sparse_counts(imgs: np.ndarray, codes_of, n_codes: int, chunk_size: int):
    """CSR counts of each frame's codes (``codes_of(batch)`` → (m, P) ints in [0, n_codes)), a chunk
    of frames at a time."""
    from scipy import sparse

    parts = []
    for start in range(0, len(imgs), chunk_size):
        codes = codes_of(imgs[start:start + chunk_size])
        m = len(codes)
        # one bincount over (frame, code): dense counts, then CSR (canonical: sorted, no duplicates),
        # not COO → CSR, whose index sort cost more than the colour conversion
        flat = (np.arange(m, dtype=np.int64)[:, None] * n_codes + codes).ravel()
        dense = np.bincount(flat, minlength=m * n_codes).reshape(m, n_codes).astype(np.int32)
        parts.append(sparse.csr_matrix(dense))
    return sparse.vstack(parts, format="csr")
