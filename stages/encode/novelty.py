"""The familiarity score: evidence that a frame is new, from several channels, combined.

The topic layout alone cannot tell a new world from the old one (the frozen HDP must explain every
frame with its topics, and a nearest-word code keeps no trace of how far a descriptor was from its
word). Each *channel* here measures one kind of novelty as a score, higher = more novel:

* ``layout_kl``: KL of the frame's topic layout to its k-th most similar stored experience (Eq. 21);
* ``image_stats``: the image-statistics probe (per-cell HSV histograms, brightness, edges), as the
  squared PCA reconstruction error (:class:`stages.encode.ood_scores.ImageStatsProbe`);
* ``image_stats_fine``: the same residual with many more components (``image_stats_fine_components``).
  Few components leave a frame's fine detail in every residual, so a broken camera or a new
  condition stands out but a few new objects drown in it; many components reconstruct the train
  world's detail too, and what is left is the detail it never showed (new objects), at the price of
  the coarse alarms. The two alarm on different things and ``min_p`` keeps both;
* ``photometric``: Mahalanobis distance of the per-cell brightness, contrast and edge density alone
  (a black lens: no contrast and no edges anywhere; a camera at the sky: a bright, flat frame);
* ``word_distance``: how far the frame's ORB descriptors and colour blocks lie from their words
  (mean, max, share beyond the fit frames' ``far_quantile``), as a Mahalanobis distance;
* ``topic_fit``: the frame's per-token log-likelihood under the frozen topic model, and the share of
  its tokens never seen in training, as a Mahalanobis distance;
* ``cnn_mahalanobis``: the classifier's own view, Lee et al.'s score on its penultimate features;
* ``image_stats_local``: the image statistics cell by cell (one PCA per grid cell), the worst cell's
  reconstruction error in units of its fit frames' mean: a new object fills a few cells, and a
  frame-level residual dilutes it;
* ``reconstruction``: a small autoencoder's per-cell reconstruction error (the one PaRCE trains), as
  a Mahalanobis distance of the log errors (two-sided: a black or flat frame reconstructs too well).
* ``colour_rarity``: how rare the frame's rarest colours were in the fit frames: the upper
  ``colour_quantile`` of its pixels' surprisal −log p(colour) over a fine HSV grid. A new object of a
  few hundred pixels is a sliver of every histogram share and of the topic layout, but its colours
  may be ones no fit frame showed (:class:`ColourRarity`).
* ``colour_pairs``: the same rarity over neighbouring pixels' colour pairs on a coarser grid
  (:func:`stages.encode.ood_scores.colour_pair_histograms`): an object's edge against its ground
  makes colour pairs no fit frame had, even where each of its colours alone is common;
* ``colour_texture``: the same rarity over each pixel's local texture (a rotation-invariant uniform
  local binary pattern of its grey level) joint with its colour on that grid
  (:func:`stages.encode.ood_scores.colour_texture_histograms`): a thin pole or a fence's slats draw
  lines and edges of colours where the fit frames had none.

Every channel model is fitted on ``fit`` frames only. Channels are made comparable by their
empirical upper-tail p-value among ``calibrate`` frames (held-out, in-distribution): p = (1 + #cal
frames at least as novel) / (1 + #cal). Before it, a score may be put in its *reference region's*
units (``reference_regions``): k-means of the fit frames' image statistics draws regions, and a
frame's score becomes (s − median) / IQR of the calibrate frames in its region (a Mondrian-style
reference, Vovk et al. 2005). A world that is novel everywhere (snow: white ground, flakes on every
frame) then no longer hides a camera pointed at its ground among its own ordinary frames, which a
pooled reference ranks as novel as the fault; the regions are unsupervised and name no property.
The familiarity is ``log min_c p_c`` (``min_p``: the most alarming channel decides) or
``Σ_c log p_c`` (``fisher``); higher = more familiar. Which channels, which rule and how many regions:
chosen on the choose roles only (calibrate against the validation-shift world and the calibrate
fault episodes), by floating forward selection (forward steps, each followed by dropping what
became redundant), with the objective cross-fitted over folds of calibrate paths
(:func:`stages.encode.experience.crossfit_p_values`).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sklearn.covariance import LedoitWolf
from sklearn.metrics import roc_auc_score
from sklearn.preprocessing import StandardScaler

from stages.encode.ood_scores import (ImageStatsProbe, colour_histograms, colour_pair_histograms,
                                      colour_texture_histograms, image_statistics)

log = logging.getLogger(__name__)

WORD_FEATURES = ("orb_mean", "orb_max", "orb_far", "colour_mean", "colour_max", "colour_far", "keypoints")
TOPIC_FEATURES = ("neg_log_likelihood_per_token", "unseen_share")
PHOTOMETRIC_PER_CELL = 3          # the last columns of each cell's image statistics: V mean, V std, edges
RECONSTRUCTION_FLOOR = 1e-6       # added to a cell's reconstruction error before its log (a perfect cell)
EMBED_COMPONENTS = 50             # leading whitened PCA scores in :meth:`NoveltyModel.embed`: past these the
                                  # components are noise, and whitening would blow them up into the distance
IMAGE_STATS_CHANNELS = ("image_stats", "image_stats_fine")
# the rarity channels (one ColourRarity each): channel -> the NoveltyInputs histogram it reads, and the
# frame_inputs argument that has it computed
HISTOGRAM_CHANNELS = {"colour_rarity": ("colour_hist", "colour_bins"),
                      "colour_pairs": ("colour_pairs", "colour_pair_bins"),
                      "colour_texture": ("colour_texture", "colour_texture")}


def word_features(orb_dist: list[np.ndarray], colour_dist: list[np.ndarray], orb_far: float,
                  colour_far: float) -> np.ndarray:
    """(n, 7) per-frame word-distance features (:data:`WORD_FEATURES`).

    A frame with no keypoints has no ORB distances: its ORB columns are 0 and ``keypoints`` (log(1 + count))
    is 0, so the channel sees "nothing to match" rather than "a perfect match".
    """
    out = np.zeros((len(orb_dist), len(WORD_FEATURES)), np.float64)
    for i, (o, c) in enumerate(zip(orb_dist, colour_dist)):
        if o.size:
            out[i, 0:3] = o.mean(), o.max(), (o > orb_far).mean()
        if c.size:
            out[i, 3:6] = c.mean(), c.max(), (c > colour_far).mean()
        out[i, 6] = np.log1p(o.size)
    return out


def topic_features(layout: np.ndarray, topic_docs: list[np.ndarray], blocks: int, topic_word: np.ndarray,
                   seen: np.ndarray) -> np.ndarray:
    """(n, 2): minus the per-token log-likelihood log Σ_k θ_k φ_kw of each frame's seen tokens under the
    frozen topic model (θ the frame's inferred layout, one mix per block), and its unseen-token share.

    ``topic_docs``: the documents the topic model saw, ``blocks`` per frame in order (cell documents).
    A frame with no seen token gets likelihood 0 and unseen share 1 (all it has is new).
    """
    n, k = len(layout), topic_word.shape[0]
    theta = np.asarray(layout, np.float64).reshape(n * blocks, k)
    if len(topic_docs) != n * blocks:
        raise ValueError(f"topic_features: {len(topic_docs)} documents for {n} frames × {blocks} blocks")
    out = np.zeros((n, 2))
    ll = np.zeros(n)
    count = np.zeros(n)
    total = np.zeros(n)
    for j, d in enumerate(topic_docs):
        i = j // blocks
        total[i] += d.size
        live = d[seen[d]] if d.size else d
        if live.size:
            ll[i] += float(np.log(theta[j] @ topic_word[:, live]).sum())
            count[i] += live.size
    out[:, 0] = np.where(count > 0, -ll / np.maximum(count, 1), 0.0)
    out[:, 1] = np.where(total > 0, 1.0 - count / np.maximum(total, 1), 1.0)
    return out


def photometric_columns(n_cells: int, per_cell: int) -> np.ndarray:
    """Indices of the brightness, contrast and edge columns in :func:`image_statistics`'s layout."""
    return np.concatenate([c * per_cell + np.arange(per_cell - PHOTOMETRIC_PER_CELL, per_cell)
                           for c in range(n_cells)])


class LocalResidual:
    """Per-cell PCA reconstruction error of grid-cell features, the worst cell in units of its own
    fit frames' mean error: novelty that sits in part of a frame."""

    def __init__(self, n_cells: int, n_components: int = 10, seed: int = 0) -> None:
        self.n_cells, self.n_components, self.seed = n_cells, n_components, seed

    def _cells(self, F: np.ndarray) -> list[np.ndarray]:
        F = np.asarray(F, np.float64)
        width = F.shape[1] // self.n_cells
        return [F[:, c * width:(c + 1) * width] for c in range(self.n_cells)]

    def fit(self, F: np.ndarray) -> "LocalResidual":
        from sklearn.decomposition import PCA

        self.pcas_, self.scale_ = [], []
        for cell in self._cells(F):
            k = min(self.n_components, len(cell) - 1, cell.shape[1])
            pca = PCA(n_components=k, random_state=self.seed).fit(cell)
            self.pcas_.append(pca)
            self.scale_.append(max(float(self._error(pca, cell).mean()), 1e-12))
        return self

    @staticmethod
    def _error(pca, cell: np.ndarray) -> np.ndarray:
        return np.square(cell - pca.inverse_transform(pca.transform(cell))).sum(axis=1)

    def score(self, F: np.ndarray) -> np.ndarray:
        errs = [self._error(p, c) / s for p, c, s in zip(self.pcas_, self._cells(F), self.scale_)]
        return np.max(np.stack(errs, axis=1), axis=1)


class ColourRarity:
    """Surprisal of each pixel's fine HSV colour under the fit frames' pixel colours; a frame's score is
    the ``quantile`` of its pixels' surprisal (``numpy.quantile(..., method="inverted_cdf")`` over the
    frame's pixels, computed from its sparse counts): the rarest colours that still cover a few pixels.

    ``alpha``: the pseudo-count of every bin, so a colour no fit frame showed has a finite surprisal.
    """

    def __init__(self, quantile: float = 0.999, alpha: float = 0.01) -> None:
        if not 0.0 < quantile < 1.0:
            raise ValueError(f"colour_quantile must be in (0, 1), got {quantile!r}")
        self.quantile, self.alpha = quantile, alpha

    def fit(self, hist) -> "ColourRarity":
        counts = np.asarray(hist.sum(axis=0), np.float64).ravel() + self.alpha
        self.surprisal_ = -np.log(counts / counts.sum())
        return self

    def score(self, hist) -> np.ndarray:
        hist = hist.tocsr()
        if hist.shape[1] != len(self.surprisal_):
            raise ValueError(f"colour histograms have {hist.shape[1]} bins, the channel was fitted on "
                             f"{len(self.surprisal_)} (another colour_bins?)")
        out = np.zeros(hist.shape[0])
        for i in range(hist.shape[0]):
            lo, hi = hist.indptr[i], hist.indptr[i + 1]
            if lo == hi:
                continue
            s = self.surprisal_[hist.indices[lo:hi]]
            order = np.argsort(s, kind="stable")
            cum = np.cumsum(hist.data[lo:hi][order])
            # inverted CDF: the smallest surprisal whose pixel share reaches the quantile
            out[i] = s[order][min(np.searchsorted(cum, self.quantile * cum[-1], side="left"), len(cum) - 1)]
        return out


class GaussianNovelty:
    """Squared Mahalanobis distance to a single Gaussian (standardised, Ledoit–Wolf shrunk) fitted on
    in-distribution rows: a two-sided novelty score for a few dependent features."""

    def fit(self, X: np.ndarray) -> "GaussianNovelty":
        X = np.asarray(X, np.float64)
        self.scaler_ = StandardScaler().fit(X)
        self.scaler_.scale_[self.scaler_.scale_ < 1e-9] = 1e-9      # a constant column must not divide by 0
        self.cov_ = LedoitWolf().fit(self.scaler_.transform(X))
        return self

    def score(self, X: np.ndarray) -> np.ndarray:
        return self.cov_.mahalanobis(self.scaler_.transform(np.asarray(X, np.float64)))


@dataclass
class NoveltyInputs:
    """What the channels read for a batch of frames, computed by the encoder's one pass."""

    image_stats: np.ndarray        # (n, cells · per-cell) image statistics
    words: np.ndarray              # (n, 7) word_features
    topic_fit: np.ndarray          # (n, 2) topic_features
    kth_kl: np.ndarray             # (n,) layout KL to the k-th most similar stored experience
    cnn_mahalanobis: np.ndarray    # (n,) squared Mahalanobis distance of the CNN features
    reconstruction: np.ndarray | None = None   # (n, cells) the autoencoder's per-cell error (None: no autoencoder)
    colour_hist: object | None = None          # (n, bins) sparse CSR fine-HSV pixel counts (None: not computed)
    colour_pairs: object | None = None         # (n, bins²) sparse CSR neighbouring colour-pair counts (None: not computed)
    colour_texture: object | None = None       # (n, 10·bins) sparse CSR texture × colour counts (None: not computed)

    FIELDS = ("image_stats", "words", "topic_fit", "kth_kl", "cnn_mahalanobis", "reconstruction", "colour_hist",
              "colour_pairs", "colour_texture")

    def __len__(self) -> int:
        return len(self.kth_kl)

    def subset(self, idx) -> "NoveltyInputs":
        return NoveltyInputs(*(None if getattr(self, f) is None else getattr(self, f)[idx] for f in self.FIELDS))


@dataclass
class NoveltyModel:
    """Fitted channel models, the calibrate reference of each channel and the chosen combination."""

    grid: tuple[int, int]
    per_cell: int
    orb_far: float
    colour_far: float
    image_stats_components: int = 50
    image_stats_fine_components: int = 500
    seed: int = 0
    colour_bins: tuple[int, int, int] = (45, 16, 16)
    colour_quantile: float = 0.999
    coarse_colour_bins: tuple[int, int, int] = (18, 4, 4)   # the colour-pair and colour-texture channels' grid
    texture_margin: int = 4
    channels: tuple[str, ...] = ()
    rule: str = "min_p"
    threshold: float = float("-inf")                  # familiar iff familiarity ≥ threshold
    models: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)     # channel -> sorted calibrate scores (standardised by region)
    regions: object | None = None                     # PCA + k-means of the fit frames' image statistics (None: one)
    region_scale: dict = field(default_factory=dict)  # channel -> (median, IQR) per region, of calibrate's scores
    encoder_version: str = ""                         # the experience encoder whose words and topics it reads
    familiarity_reference: np.ndarray = field(default_factory=lambda: np.zeros(0))  # sorted calibrate familiarity
    ingest_reference: np.ndarray = field(default_factory=lambda: np.zeros(0))       # sorted calibrate NN distances
    window: int = 10                                  # a stream's verdict: its last frames' familiarity,
    window_aggregate: str = "mean"                    # ... aggregated so (stages.encode.window.AGGREGATES):
    window_threshold: float = float("-inf")           # ... unfamiliar environment below this
    # the practitioner's deep KNN on the classifier's features (stages.encode.familiarity.KNNFamiliarity,
    # fitted on fit frames by the baselines): not a channel here, a feature the performance predictor may
    # choose; kept with the familiarity model (familiarity.keep_knn) so the service scores new frames
    # with the same fit
    knn: object | None = None

    FORMAT = "caml.novelty_model/1"

    def __setstate__(self, state: dict) -> None:
        # a model saved before reference regions existed: one pooled reference, as it was fitted
        state.setdefault("regions", None)
        state.setdefault("region_scale", {})
        state.setdefault("coarse_colour_bins", (18, 4, 4))
        state.setdefault("texture_margin", 4)
        self.__dict__.update(state)

    def save(self, path) -> "Path":
        """Write the model atomically (joblib: fitted scikit-learn estimators and arrays)."""
        from stages import artifacts

        return artifacts.write_joblib({"format": self.FORMAT, "model": self}, path)

    @classmethod
    def load(cls, path) -> "NoveltyModel":
        """A model written by :meth:`save`; a missing or foreign file raises ArtifactError naming it."""
        import joblib

        from stages import artifacts

        if not Path(path).exists():
            raise artifacts.ArtifactError(f"{path}: novelty model not found (run the encode stage: dvc repro)")
        try:
            obj = joblib.load(path)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure means "not ours"
            raise artifacts.ArtifactError(f"{path}: not a readable novelty model ({type(exc).__name__})") from None
        if not isinstance(obj, dict) or obj.get("format") != cls.FORMAT or not isinstance(obj.get("model"), cls):
            raise artifacts.ArtifactError(f"{path}: not a {cls.FORMAT} file (rerun encode_obstacles)")
        return obj["model"]

    # -- per channel ---------------------------------------------------------------------------
    def fit_channels(self, x: NoveltyInputs, names: tuple[str, ...]) -> "NoveltyModel":
        """Fit each named channel's model on ``x`` (fit frames only: the caller passes those rows)."""
        n_cells = self.grid[0] * self.grid[1]
        for name in names:
            if name in IMAGE_STATS_CHANNELS:
                k = self.image_stats_components if name == "image_stats" else self.image_stats_fine_components
                k = min(k, len(x) - 1, x.image_stats.shape[1])
                self.models[name] = ImageStatsProbe(self.grid[0], self.grid[1], k, self.seed).fit_features(x.image_stats)
            elif name == "photometric":
                cols = photometric_columns(n_cells, self.per_cell)
                self.models[name] = GaussianNovelty().fit(x.image_stats[:, cols])
            elif name == "word_distance":
                self.models[name] = GaussianNovelty().fit(x.words)
            elif name == "topic_fit":
                self.models[name] = GaussianNovelty().fit(x.topic_fit)
            elif name == "image_stats_local":
                self.models[name] = LocalResidual(n_cells, seed=self.seed).fit(x.image_stats)
            elif name == "reconstruction":
                if x.reconstruction is None:
                    raise ValueError("novelty channel 'reconstruction' needs the autoencoder's per-cell errors "
                                     "(encode.obstacles.familiarity.parce_fit_frames > 0)")
                self.models[name] = GaussianNovelty().fit(np.log(x.reconstruction + RECONSTRUCTION_FLOOR))
            elif name in HISTOGRAM_CHANNELS:
                field, argument = HISTOGRAM_CHANNELS[name]
                if getattr(x, field) is None:
                    raise ValueError(f"novelty channel {name!r} needs the frames' {field} histograms "
                                     f"(frame_inputs with {argument})")
                self.models[name] = ColourRarity(self.colour_quantile).fit(getattr(x, field))
            elif name not in ("layout_kl", "cnn_mahalanobis"):
                raise ValueError(f"unknown novelty channel {name!r}")
        return self

    def channel_scores(self, x: NoveltyInputs, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Each channel's novelty score (higher = more novel) of every row of ``x``."""
        n_cells = self.grid[0] * self.grid[1]
        out = {}
        for name in names or tuple(self.reference) or tuple(self.models) + ("layout_kl", "cnn_mahalanobis"):
            if name == "layout_kl":
                out[name] = np.asarray(x.kth_kl, np.float64)
            elif name == "cnn_mahalanobis":
                out[name] = np.asarray(x.cnn_mahalanobis, np.float64)
            elif name in IMAGE_STATS_CHANNELS:
                out[name] = -self.models[name].score_features(x.image_stats)
            elif name == "photometric":
                out[name] = self.models[name].score(x.image_stats[:, photometric_columns(n_cells, self.per_cell)])
            elif name == "word_distance":
                out[name] = self.models[name].score(x.words)
            elif name == "topic_fit":
                out[name] = self.models[name].score(x.topic_fit)
            elif name == "image_stats_local":
                out[name] = self.models[name].score(x.image_stats)
            elif name == "reconstruction":
                out[name] = self.models[name].score(np.log(x.reconstruction + RECONSTRUCTION_FLOOR))
            elif name in HISTOGRAM_CHANNELS:
                out[name] = self.models[name].score(getattr(x, HISTOGRAM_CHANNELS[name][0]))
        return out

    # -- reference regions ---------------------------------------------------------------------
    def fit_regions(self, x: NoveltyInputs, n_regions: int, components: int) -> "NoveltyModel":
        """Draw ``n_regions`` regions of the image statistics with k-means on their leading PCA
        components, fitted on ``x`` (fit frames only); one region (``None``) is the pooled reference."""
        from sklearn.cluster import KMeans
        from sklearn.decomposition import PCA
        from sklearn.pipeline import make_pipeline

        if n_regions > len(x):
            raise ValueError(f"novelty: {n_regions} reference regions need at least as many fit frames, got {len(x)}")
        self.regions = None if n_regions == 1 else make_pipeline(
            PCA(min(components, len(x) - 1, x.image_stats.shape[1]), random_state=self.seed),
            KMeans(n_regions, n_init=4, random_state=self.seed)).fit(np.asarray(x.image_stats, np.float64))
        self.region_scale = {}
        return self

    @property
    def n_regions(self) -> int:
        return 1 if self.regions is None else int(self.regions[-1].n_clusters)

    def region(self, x: NoveltyInputs) -> np.ndarray:
        """Each row's reference region (all 0 with one region)."""
        if self.regions is None:
            return np.zeros(len(x), np.int64)
        return self.regions.predict(np.asarray(x.image_stats, np.float64)).astype(np.int64)

    def standardise(self, scores: dict[str, np.ndarray], region: np.ndarray) -> dict[str, np.ndarray]:
        """Each score in its region's calibrate units, (s − median) / IQR; unchanged with one region."""
        if not self.region_scale:
            return {k: np.asarray(v, np.float64) for k, v in scores.items()}
        out = {}
        for name, s in scores.items():
            med, iqr = self.region_scale[name]
            out[name] = (np.asarray(s, np.float64) - med[region]) / iqr[region]
        return out

    def set_reference(self, scores: dict[str, np.ndarray], region: np.ndarray | None = None,
                      min_region_frames: int = 30) -> None:
        """The calibrate frames' scores per channel (``region``: their regions): each region's median
        and IQR (the pooled ones where a region holds fewer than ``min_region_frames`` frames or no
        spread), then the standardised scores a p-value is counted against."""
        self.region_scale = {}
        if self.regions is not None:
            if region is None:
                raise ValueError("NoveltyModel.set_reference: this model has reference regions; pass the frames' regions")
            region = np.asarray(region)
            for name, s in scores.items():
                s = np.asarray(s, np.float64)
                pooled = _median_iqr(s, 1.0)
                med, iqr = np.full(self.n_regions, pooled[0]), np.full(self.n_regions, pooled[1])
                for r in range(self.n_regions):
                    if (region == r).sum() >= min_region_frames:
                        med[r], iqr[r] = _median_iqr(s[region == r], pooled[1])
                self.region_scale[name] = (med, iqr)
            scores = self.standardise(scores, region)
        self.reference = {k: np.sort(np.asarray(v, np.float64)) for k, v in scores.items()}

    def p_values(self, scores: dict[str, np.ndarray], region: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Upper-tail empirical p-value of each score among the calibrate frames', (1 + #≥) / (1 + n),
        both in their regions' units (``region``: the rows' regions, :meth:`region`)."""
        if self.regions is not None:
            if region is None:
                raise ValueError("NoveltyModel.p_values: this model has reference regions; pass the rows' regions")
            scores = self.standardise(scores, region)
        out = {}
        for name, s in scores.items():
            ref = self.reference[name]
            at_least = len(ref) - np.searchsorted(ref, np.asarray(s, np.float64), side="left")
            out[name] = (1.0 + at_least) / (1.0 + len(ref))
        return out

    def combine(self, p: dict[str, np.ndarray], channels: tuple[str, ...] | None = None,
                rule: str | None = None) -> np.ndarray:
        """Familiarity (higher = more familiar) from the channels' p-values."""
        channels, rule = channels or self.channels, rule or self.rule
        logs = np.stack([np.log(p[c]) for c in channels])
        return logs.min(axis=0) if rule == "min_p" else logs.sum(axis=0)

    def familiarity(self, x: NoveltyInputs, ingested: np.ndarray | None = None) -> np.ndarray:
        """The chosen familiarity of every row of ``x``; with ``ingested`` (the :meth:`embed` rows of
        experiences users added online), a frame also counts as familiar as it is near one of them.

        The rule for ingested experiences: d = the distance of the frame's embedding to its nearest
        ingested one; p = the share of calibrate frames at least as far from their nearest fit frame;
        the frame's familiarity is then at least the calibrate familiarity's p-quantile. A frame as close
        to a user's experience as held-out frames are to the training frames is as familiar as they are.
        """
        fam = self.combine(self.p_values(self.channel_scores(x, self.channels), self.region(x)))
        if ingested is None or len(ingested) == 0 or self.ingest_reference.size == 0:
            return fam
        d = nearest_distance(self.embed(x), ingested)
        ref = self.ingest_reference
        p = (1.0 + len(ref) - np.searchsorted(ref, d, side="left")) / (1.0 + len(ref))
        return np.maximum(fam, np.quantile(self.familiarity_reference, np.clip(p, 0.0, 1.0)))

    def embed(self, x: NoveltyInputs) -> np.ndarray:
        """Each frame as a point where distances mean something: the image statistics' whitened PCA
        scores and the standardised word and topic features (what ingested experiences are stored as)."""
        parts = []
        probe = self.models.get("image_stats")
        if probe is not None:
            pca, k = probe.pca_, min(EMBED_COMPONENTS, probe.pca_.n_components_)
            parts.append(pca.transform(np.asarray(x.image_stats, np.float64))[:, :k] / np.sqrt(pca.explained_variance_[:k]))
        for name, data in (("word_distance", x.words), ("topic_fit", x.topic_fit)):
            if name in self.models:
                parts.append(self.models[name].scaler_.transform(np.asarray(data, np.float64)))
        if not parts:
            raise ValueError("NoveltyModel.embed needs the image_stats, word_distance or topic_fit channel fitted")
        return np.hstack(parts)

    @property
    def embed_width(self) -> int:
        """Values per :meth:`embed` row."""
        width = min(EMBED_COMPONENTS, self.models["image_stats"].pca_.n_components_) if "image_stats" in self.models else 0
        return width + sum(len(self.models[n].scaler_.scale_) for n in ("word_distance", "topic_fit")
                           if n in self.models)

    def set_ingest_reference(self, fit: NoveltyInputs, calibrate: NoveltyInputs, fam_calibrate: np.ndarray) -> None:
        """The calibrate frames' distances to their nearest fit frame, and their familiarity: what a
        frame's distance to ingested experiences is judged against (:meth:`familiarity`)."""
        self.ingest_reference = np.sort(nearest_distance(self.embed(calibrate), self.embed(fit)))
        self.familiarity_reference = np.sort(np.asarray(fam_calibrate, np.float64))


def colour_inputs(settings) -> dict:
    """:func:`frame_inputs`' histogram settings for ``settings.channels`` (a :class:`NoveltyModel`'s chosen
    ones, or the params' candidates; both carry ``colour_bins``, ``coarse_colour_bins`` and
    ``texture_margin``): each histogram only where a channel reads it (:data:`HISTOGRAM_CHANNELS`)."""
    channels, coarse = settings.channels, tuple(settings.coarse_colour_bins)
    return {"colour_bins": tuple(settings.colour_bins) if "colour_rarity" in channels else None,
            "colour_pair_bins": coarse if "colour_pairs" in channels else None,
            "colour_texture": (coarse, int(settings.texture_margin)) if "colour_texture" in channels else None}


def _median_iqr(s: np.ndarray, fallback_iqr: float) -> tuple[float, float]:
    """Median and interquartile range of ``s``; ``fallback_iqr`` where the IQR is 0 (ties)."""
    q1, med, q3 = np.quantile(s, [0.25, 0.5, 0.75])
    return float(med), float(q3 - q1) if q3 - q1 > 1e-12 else float(fallback_iqr)


def nearest_distance(query: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Euclidean distance of each query row to its nearest row of ``points``."""
    from sklearn.neighbors import NearestNeighbors

    nn = NearestNeighbors(n_neighbors=1, algorithm="brute").fit(np.asarray(points, np.float64))
    return nn.kneighbors(np.asarray(query, np.float64))[0][:, 0]


def select_channels(model: NoveltyModel, p_cal: dict, p_out: list[dict], candidates: tuple[str, ...],
                    rules: tuple[str, ...], min_gain: float, select: bool
                    ) -> tuple[tuple[str, ...], str, float, list[dict]]:
    """Floating forward selection of channels (and the rule) on the choose roles: add the channel that
    helps most; after each addition, drop any earlier one whose removal helps; stop when no step
    gains ``min_gain``.

    ``p_cal``: p-values of the calibrate frames per channel; ``p_out``: one dict per out-of-distribution
    choose set (the shift world, the calibrate fault episodes). The objective is the mean AUROC of
    calibrate against each set. Returns the channels, the rule, their objective and the table of
    every step tried.
    """
    def objective(chs, rule):
        fam_in = model.combine(p_cal, chs, rule)
        aurocs = []
        for p in p_out:
            fam_out = model.combine(p, chs, rule)
            y = np.r_[np.ones(len(fam_in)), np.zeros(len(fam_out))]
            aurocs.append(roc_auc_score(y, np.r_[fam_in, fam_out]))
        return float(np.mean(aurocs)), aurocs

    table: list[dict] = []
    best: tuple[float, tuple[str, ...], str] = (-1.0, (), rules[0])
    for rule in rules:
        if not select:
            value, aurocs = objective(candidates, rule)
            table.append({"rule": rule, "channels": "+".join(candidates), "objective": value,
                          **{f"auroc_{i}": a for i, a in enumerate(aurocs)}})
            if value > best[0]:
                best = (value, tuple(candidates), rule)
            continue
        chosen: tuple[str, ...] = ()
        current = -1.0
        while len(chosen) < len(candidates):
            trials = []
            for c in candidates:
                if c in chosen:
                    continue
                value, aurocs = objective(chosen + (c,), rule)
                table.append({"rule": rule, "channels": "+".join(chosen + (c,)), "objective": value,
                              **{f"auroc_{i}": a for i, a in enumerate(aurocs)}})
                trials.append((value, c))
            value, c = max(trials)
            if value < current + min_gain:
                break
            chosen, current = chosen + (c,), value
            # the floating step (Pudil et al. 1994): drop an earlier pick that the later ones made
            # redundant, while dropping it helps (forward selection alone can keep a channel chosen
            # by a hair at step one that every later set is better without)
            while len(chosen) > 2:
                drops = []
                for d in chosen[:-1]:
                    rest = tuple(x for x in chosen if x != d)
                    value, aurocs = objective(rest, rule)
                    table.append({"rule": rule, "channels": "+".join(rest), "objective": value,
                                  **{f"auroc_{i}": a for i, a in enumerate(aurocs)}})
                    drops.append((value, rest))
                value, rest = max(drops)
                if value < current + min_gain:
                    break
                chosen, current = rest, value
        if current > best[0]:
            best = (current, chosen, rule)
    log.info("novelty channels: %s (%s), choose-role AUROC %.4f", "+".join(best[1]), best[2], best[0])
    return best[1], best[2], best[0], table


def far_distances(orb_dist: list[np.ndarray], colour_dist: list[np.ndarray], quantile: float) -> tuple[float, float]:
    """The ``quantile`` of the ORB and of the colour distances to their words over the given (fit) frames."""
    return tuple(float(np.quantile(np.concatenate(list(d) + [np.zeros(1, np.float32)]), quantile))
                 for d in (orb_dist, colour_dist))


def frame_inputs(images: np.ndarray, grid: tuple[int, int], encoder, docs: list[np.ndarray],
                 orb_dist: list[np.ndarray], colour_dist: list[np.ndarray], layout: np.ndarray,
                 far: tuple[float, float], kth_kl: np.ndarray, cnn_mahalanobis: np.ndarray,
                 reconstruction: np.ndarray | None = None,
                 colour_bins: tuple[int, int, int] | None = None,
                 colour_pair_bins: tuple[int, int, int] | None = None,
                 colour_texture: tuple[tuple[int, int, int], int] | None = None) -> NoveltyInputs:
    """Everything the channels read for a batch of frames, from the encoder's one pass over them (the
    stage and the online service both call this).

    ``docs``, ``orb_dist``, ``colour_dist``: :meth:`ImageWords.transform_with_distances` of ``images``;
    ``layout``: their topic layouts as stored (float32 values); ``far``: the fit frames' far distances;
    ``kth_kl``: the layout KL to the k-th most similar stored experience; ``cnn_mahalanobis``: the
    squared Mahalanobis distance of the classifier's penultimate features; ``reconstruction``: the
    autoencoder's per-cell errors (:func:`stages.encode.parce.cell_reconstruction_loss`), if any;
    ``colour_bins``: the fine HSV grid of the colour-rarity channel (None: no colour histograms);
    ``colour_pair_bins``: the HSV grid of the colour-pair channel (None: no pair histograms);
    ``colour_texture``: the colour-texture channel's (HSV grid, LBP margin) (None: no texture histograms).
    """
    topic_docs, _ = encoder.topic_documents(docs)
    topic_fit = topic_features(layout, topic_docs, encoder.blocks, encoder.topics.topic_word_, encoder.topics.seen_)
    return NoveltyInputs(image_statistics(images, rows=grid[0], cols=grid[1]),
                         word_features(orb_dist, colour_dist, *far), topic_fit,
                         np.asarray(kth_kl, np.float64), np.asarray(cnn_mahalanobis, np.float64),
                         None if reconstruction is None else np.asarray(reconstruction, np.float64),
                         None if colour_bins is None else colour_histograms(images, tuple(colour_bins)),
                         None if colour_pair_bins is None else colour_pair_histograms(images, tuple(colour_pair_bins)),
                         None if colour_texture is None else colour_texture_histograms(images, tuple(colour_texture[0]),
                                                                                       colour_texture[1]))
