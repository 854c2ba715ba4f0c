"""The practitioner's familiarity baselines on the obstacle frames, each fitted on fit frames only.

On the classifier's 4096 penultimate features: MSP, deep KNN, Mahalanobis
(:mod:`stages.encode.familiarity`), and with its last layer (W, b) Energy, MaxLogit, ReAct, ASH-S and
ViM (:mod:`stages.encode.ood_scores`). Every score is oriented higher = more familiar.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from stages.encode import ood_scores, parce
from stages.encode.familiarity import KNNFamiliarity, MahalanobisFamiliarity, msp

log = logging.getLogger(__name__)


def score_baselines(features: np.ndarray, p_blocked: np.ndarray, blocked: np.ndarray, fit: np.ndarray,
                    groups: np.ndarray, head: tuple[np.ndarray, np.ndarray] | None, params,
                    seconds: dict) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every baseline's score of every frame, and the fitted models the online service scores new
    frames with: ``mahalanobis`` (a novelty channel too) and ``knn`` (a performance-predictor
    feature); ``fit`` selects the rows the baselines may fit on (a seeded sample of
    ``params.familiarity.max_fit_rows`` of them); ``groups``: each frame's path (deep KNN skips a
    frame's own path). ``seconds`` collects timings."""
    fp = params.familiarity
    rng = np.random.default_rng(params.seed)
    fit_idx = np.flatnonzero(fit)
    sample = np.sort(rng.choice(fit_idx, min(fp.max_fit_rows, len(fit_idx)), replace=False))
    feats = np.asarray(features, dtype=np.float32)
    out = {"msp": msp(p_blocked)}
    t0 = time.perf_counter()
    knn = KNNFamiliarity(k=min(fp.knn_k, len(sample))).fit(feats[sample], groups=groups[sample])
    out["knn"] = knn.score_samples(feats, groups=groups)
    seconds["knn"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    maha = MahalanobisFamiliarity(n_components=fp.mahalanobis_components or None, random_state=params.seed)
    out["mahalanobis"] = maha.fit(feats[sample], np.asarray(blocked)[sample]).score_samples(feats)
    seconds["mahalanobis"] = time.perf_counter() - t0
    if head is not None:
        t0 = time.perf_counter()
        W, b = head
        logits = feats.astype(np.float64) @ np.asarray(W, np.float64).T + np.asarray(b, np.float64)
        out["energy"] = ood_scores.energy(logits)
        out["max_logit"] = ood_scores.max_logit(logits)
        out["react"] = ood_scores.ReActEnergy(W, b).fit(feats[sample]).score_samples(feats)
        out["ash"] = ood_scores.ash_energy(feats, W, b)
        out["vim"] = ood_scores.ViM(W, b).fit(feats[sample]).score_samples(feats)
        seconds["logit_baselines"] = time.perf_counter() - t0
    return out, {"mahalanobis": maha, "knn": knn}


def parce_baseline(images: np.ndarray, fit: np.ndarray, calibrate: np.ndarray, p_blocked: np.ndarray, params,
                   seconds: dict, grid: tuple[int, int] = (3, 3)):
    """PaRCE (Pohland & Tomlin 2024): P(in-distribution | reconstruction loss) × MSP. The autoencoder
    trains on a seeded sample of fit frames; P(ID) is fitted on the calibrate frames' losses (held out
    from the autoencoder, so their losses are what a new in-distribution frame's would be).

    Returns the score, the autoencoder and every frame's per-cell losses on ``grid`` (the novelty
    channel ``reconstruction`` reads them), or None when PaRCE is off or nothing calibrates.
    """
    fp = params.familiarity
    if not fp.parce_fit_frames or not calibrate.any():
        return None
    rng = np.random.default_rng(params.seed)
    fit_idx = np.flatnonzero(fit)
    sample = np.sort(rng.choice(fit_idx, min(fp.parce_fit_frames, len(fit_idx)), replace=False))
    t0 = time.perf_counter()
    model = parce.train_autoencoder(images[sample], epochs=fp.parce_epochs, max_seconds=fp.parce_max_seconds,
                                    seed=params.seed, num_threads=params.threads)
    losses = parce.reconstruction_loss(model, images, num_threads=params.threads)
    cells = parce.cell_reconstruction_loss(model, images, *grid, num_threads=params.threads)
    score = parce.ParceScore().fit(losses[calibrate]).score(losses, p_blocked)
    seconds["parce"] = time.perf_counter() - t0
    return score, model, cells
