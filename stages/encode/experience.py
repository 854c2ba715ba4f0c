"""Encode the obstacle world's frames into topics, build the memory bank, and measure familiarity.

Pure functions over in-memory frames (decoded images plus their metadata and the classifier's
recording); :mod:`stages.encode.obstacles` is the thin stage around them.

Roles (drawn once by ``record_obstacles``, :mod:`stages.record.roles`): ``fit`` = the train-world
frames the classifier was trained on (the vocabulary, the HDP, the memory bank and every channel
model are fitted on these only); ``calibrate``, ``shift`` and ``fault_calibrate`` choose (thresholds,
channels, the combination rule); ``holdout``, ``test``, ``fault_holdout`` and ``fault_test`` only report.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import roc_auc_score

from stages.encode import baselines, consistency, interpreter, novelty, similarity
from stages.encode import familiarity_report as report
from stages.encode.encoder import ExperienceEncoder
from stages.encode.image_words import ImageWords
from stages.encode.ood_scores import ImageStatsProbe
from stages.encode.topics import TopicModel
from stages.params import ENVIRONMENT_PROPERTIES, EncodeObstacleParams

log = logging.getLogger(__name__)

PROBE_COMPONENTS = 50    # the image-statistics probe of the familiarity issue, the baseline to beat
# Scores compared in the familiarity table; every one is oriented higher = more familiar.
# Properties whose look is mostly colour or brightness: where colour words should help.
COLOUR_PROPERTIES = ("dusk", "night", "lava_ground", "red_objects")


def decode_frames(pngs: list[bytes], frame_ids) -> np.ndarray:
    """(n, H, W, 3) uint8 images; an undecodable frame raises ValueError naming its frame id."""
    from stages.simulate.camera import decode_png

    images = []
    for fid, data in zip(frame_ids, pngs):
        try:
            images.append(decode_png(data))
        except Exception as exc:
            raise ValueError(f"frame {fid}: cannot decode its PNG ({exc})") from None
    if len({im.shape for im in images}) > 1:
        raise ValueError(f"frames have different sizes: {sorted({im.shape for im in images})}")
    return np.stack(images) if images else np.zeros((0, 0, 0, 3), np.uint8)


def make_encoder(params: EncodeObstacleParams) -> ExperienceEncoder:
    """An unfitted encoder from the params."""
    w, t = params.words, params.topics
    front = ImageWords(grid_rows=w.grid_rows, grid_cols=w.grid_cols, n_words=w.n_words,
                       colour_words=w.colour_words, colour_blocks=w.colour_blocks, max_keypoints=w.max_keypoints,
                       patch_size=w.patch_size, fast_threshold=w.fast_threshold, n_levels=w.n_levels,
                       max_fit_descriptors=w.max_fit_descriptors, seed=params.seed)
    topics = TopicModel(library=t.library, gamma=t.gamma, alpha=t.alpha, eta=t.eta, initial_k=t.initial_k,
                        iterations=t.iterations, infer_iterations=t.infer_iterations,
                        min_topic_share=t.min_topic_share, seed=params.seed)
    return ExperienceEncoder(front, topics, documents=t.documents)


@dataclass
class Encoded:
    """The fitted encoder and every frame's document, topic layout and topics."""

    encoder: ExperienceEncoder
    layout: np.ndarray                 # (n, blocks · K): one distribution per grid cell (or per frame)
    topics: np.ndarray                 # (n, K): the frame's distribution, the mean of its layout
    token_count: np.ndarray            # (n,)
    orb_tokens: np.ndarray             # (n,)
    docs: list = field(default_factory=list)          # each frame's token ids
    orb_dist: list = field(default_factory=list)      # each frame's ORB descriptors' distances to their words
    colour_dist: list = field(default_factory=list)   # ... and its colour blocks'
    far: tuple[float, float] = (0.0, 0.0)            # fit frames' far_quantile of ORB / colour distances
    seconds: dict = field(default_factory=dict)
    held_out_log_likelihood: float = float("nan")


def encode_frames(images: np.ndarray, role: np.ndarray, params: EncodeObstacleParams) -> Encoded:
    """Fit the vocabulary and the HDP on ``fit`` frames and encode every frame (with its word distances)."""
    rng = np.random.default_rng(params.seed)
    fit_idx = np.flatnonzero(role == "fit")
    if len(fit_idx) == 0:
        raise ValueError("encode: no 'fit' frames (train-world frames the classifier was trained on)")
    enc = make_encoder(params)
    seconds = {}
    t0 = time.perf_counter()
    vocab_idx = np.sort(rng.choice(fit_idx, min(params.words.fit_frames, len(fit_idx)), replace=False))
    enc.front_end.fit(images[vocab_idx])
    seconds["vocabulary"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    docs, orb_dist, colour_dist = enc.front_end.transform_with_distances(images)
    seconds["tokens"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    topic_idx = np.sort(rng.choice(fit_idx, min(params.topics.max_docs, len(fit_idx)), replace=False))
    enc.fit_topics([docs[i] for i in topic_idx])
    seconds["hdp_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    layout = enc.layout(docs)
    seconds["hdp_infer"] = time.perf_counter() - t0
    cal_idx = np.flatnonzero(role == "calibrate")
    ll = (enc.topics.log_likelihood(enc.topic_documents([docs[i] for i in cal_idx])[0])
          if len(cal_idx) else float("nan"))
    far = novelty.far_distances([orb_dist[i] for i in fit_idx], [colour_dist[i] for i in fit_idx],
                                params.novelty.far_quantile)
    orb = np.array([int((enc.front_end.token_family(d) == 0).sum()) for d in docs], dtype=np.int64)
    log.info("encoded %d frames into %d topics (%s)", len(images), enc.n_topics,
             ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()))
    return Encoded(enc, layout, enc.frame_topics(layout), np.array([len(d) for d in docs], np.int64), orb,
                   docs, orb_dist, colour_dist, far, seconds, ll)


@dataclass
class FamiliarityResult:
    """Per-frame familiarity (ours and the baselines), the chosen threshold and the tables."""

    frame: pd.DataFrame               # frame_id, similar_count, min_kl, ..., the baselines, familiarity
    threshold: float
    threshold_table: list[dict]
    detection: dict                   # task -> score -> {auroc, fpr_at_95_tpr, n_in, n_out}
    headline: dict
    historical_auroc: dict
    seconds: dict
    novelty: "novelty.NoveltyModel | None" = None
    selection_table: list[dict] = field(default_factory=list)
    scores: dict = field(default_factory=dict)        # every score compared, higher = more familiar
    ablation: pd.DataFrame = field(default_factory=pd.DataFrame)   # report.ablation_table
    paired: dict = field(default_factory=dict)        # report.paired_against_baselines
    # the calibrate frames' familiarity cross-fitted (fit_novelty), in frame order: what thresholds read
    calibrate_familiarity: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def threshold_familiarity(self, role: np.ndarray) -> np.ndarray:
        """Every frame's familiarity, calibrate frames' cross-fitted: what a calibrate-set threshold reads."""
        fam = self.frame["familiarity"].to_numpy().copy()
        if self.calibrate_familiarity.size:
            fam[role == "calibrate"] = self.calibrate_familiarity
        return fam


def bank_similarity(layout: np.ndarray, groups: np.ndarray, correct: np.ndarray, fit: np.ndarray, cal: np.ndarray,
                    sp, blocks: int, seconds: dict[str, float]):
    """Eq. 21 against the bank of the ``fit`` frames, for every frame; the KL threshold from params, or
    chosen on the ``cal`` frames (with the table of the candidates). Returns (familiarity, threshold, table)."""
    bank = similarity.Bank.from_topics(layout[fit], sp.eps, groups[fit], blocks, sp.sparse_floor)
    t0 = time.perf_counter()
    table: list[dict] = []
    if sp.kl_threshold > 0:
        threshold = sp.kl_threshold
    else:
        if not cal.any():
            raise ValueError("encode: kl_threshold = 0 asks to choose it on calibrate frames, but there are none")
        threshold, table = similarity.choose_threshold(layout[cal], bank, correct[fit], correct[cal], groups[cal],
                                                      sp.threshold_quantiles, sp.min_coverage)
    seconds["threshold"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fam = similarity.familiarity(layout, bank, correct[fit], threshold, groups, kth=sp.kth)
    seconds["similarity"] = time.perf_counter() - t0
    return fam, threshold, table


def assess_familiarity(layout: np.ndarray, meta: pd.DataFrame, features: np.ndarray,
                       params: EncodeObstacleParams, blocks: int = 1, encoded: Encoded | None = None,
                       images: np.ndarray | None = None, head: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> FamiliarityResult:
    """Similarity to the bank (the ``fit`` frames), the novelty channels, the combined familiarity and
    the baselines, on every frame.

    ``layout``: the frames' topic layouts (n, blocks · K), compared block by block (Eq. 21 summed).
    ``meta`` columns: frame_id, world, path, step, property, role (stages.record.roles), correct,
    p_blocked, blocked, fault, fault_mode. ``features``: the classifier's penultimate activations
    (n, 4096); ``head``: its last layer (W, b), for the logit-based baselines. ``encoded`` and
    ``images``: the encoder's pass and the frames, for the novelty channels (without them only the
    layout KL and the baselines are scored).
    """
    role = meta["role"].to_numpy()
    fit, cal = role == "fit", role == "calibrate"
    groups = _path_groups(meta)
    correct = meta["correct"].to_numpy().astype(float)
    seconds: dict[str, float] = {}
    fam, threshold, table = bank_similarity(layout, groups, correct, fit, cal, params.similarity, blocks, seconds)

    # deep KNN's groups are the path keys themselves: the online service names a recorded frame's path so
    base, fitted = baselines.score_baselines(features, meta["p_blocked"].to_numpy(), meta["blocked"].to_numpy(),
                                             fit, path_keys(meta), head, params, seconds)
    scores = {"similar_count": fam.similar_count.astype(float), "neg_min_kl": -fam.min_kl,
              "neg_kth_kl": -fam.kth_kl, **base}
    model, sel_table, ablation, calibrate_familiarity = None, [], pd.DataFrame(), np.zeros(0)
    familiarity = scores["neg_kth_kl"]
    grid = (params.novelty.grid_rows, params.novelty.grid_cols)
    autoencoder = reconstruction = None
    if images is not None:
        parce_out = baselines.parce_baseline(images, fit, cal, meta["p_blocked"].to_numpy(), params, seconds, grid)
        if parce_out is not None:
            scores["parce"], autoencoder, reconstruction = parce_out
    if encoded is not None and images is not None:
        t0 = time.perf_counter()
        x = novelty.frame_inputs(images, grid, encoded.encoder, encoded.docs, encoded.orb_dist, encoded.colour_dist,
                                 layout, encoded.far, fam.kth_kl, -base["mahalanobis"], reconstruction,
                                 **novelty.colour_inputs(params.novelty))
        model, sel_table, channel_scores, calibrate_familiarity = fit_novelty(x, meta, encoded, params)
        if "cnn_mahalanobis" in model.channels:
            model.models["cnn_mahalanobis"] = fitted["mahalanobis"]   # the online service scores new frames with it
        model.knn = fitted["knn"] if params.familiarity.keep_knn else None   # ... and the deep-KNN feature with this
        if "reconstruction" in model.channels:
            # ... and its per-cell errors with this (without its wall-clock log: identical runs, identical bytes)
            autoencoder.training_log = {k: v for k, v in autoencoder.training_log.items() if k != "seconds"}
            model.models["autoencoder"] = autoencoder
        familiarity = model.familiarity(x)
        scores.update({f"channel_{k}": -v for k, v in channel_scores.items()})
        scores["image_stats_probe"] = probe_scores(x, meta, params)
        ablation = novelty_ablation(model, channel_scores, x, meta)
        seconds["novelty"] = time.perf_counter() - t0
    scores["familiarity"] = familiarity
    fam_threshold = (model.threshold if model is not None
                     else float(np.quantile(familiarity[cal], params.novelty.false_alarm)))
    log.info("familiarity: threshold %.4g; %s", threshold, ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()))

    frame = pd.DataFrame({
        "frame_id": meta["frame_id"].to_numpy(),
        "similar_count": fam.similar_count,
        "min_kl": fam.min_kl,
        "kth_kl": fam.kth_kl,
        "historical_accuracy": fam.historical_accuracy,
        "msp": scores["msp"],
        "knn": scores["knn"],
        "mahalanobis": scores["mahalanobis"],
        "familiarity": familiarity,
        "familiar": familiarity >= fam_threshold,
    })
    detection = report.detection_tasks(scores, meta)
    t0 = time.perf_counter()
    # ours against every practitioner's score (not our own channels, which are parts of it)
    compared = tuple(k for k in scores if k != "familiarity" and not k.startswith("channel_"))
    paired = (report.paired_against_baselines(scores, meta, compared, params.novelty.bootstrap, params.seed)
              if params.novelty.bootstrap else {})
    seconds["paired_bootstrap"] = time.perf_counter() - t0
    return FamiliarityResult(frame, threshold, table, detection, fault_headline(meta, fam.similar_count),
                             historical_auroc(fam.historical_accuracy, correct, role), seconds, model, sel_table,
                             scores, ablation, paired, calibrate_familiarity)


def probe_scores(x: "novelty.NoveltyInputs", meta: pd.DataFrame, params: EncodeObstacleParams) -> np.ndarray:
    """The issue's image-statistics probe, exactly (the baseline to beat): a PCA of
    :data:`PROBE_COMPONENTS` on the channels' fit sample, whatever the channels' own counts; higher =
    more familiar."""
    sample = novelty_fit_rows(meta, params)
    nv = params.novelty
    probe = ImageStatsProbe(nv.grid_rows, nv.grid_cols, min(PROBE_COMPONENTS, len(sample) - 1), params.seed)
    return probe.fit_features(x.image_stats[sample]).score_features(x.image_stats)


def novelty_fit_rows(meta: pd.DataFrame, params: EncodeObstacleParams) -> np.ndarray:
    """The fit frames every novelty channel (and the image-statistics probe) is fitted on: a seeded
    sample of ``max_fit_rows`` of them, in frame order."""
    fit_idx = np.flatnonzero(meta["role"].to_numpy() == "fit")
    rng = np.random.default_rng(params.seed)
    return np.sort(rng.choice(fit_idx, min(params.novelty.max_fit_rows, len(fit_idx)), replace=False))


def fit_novelty(x: "novelty.NoveltyInputs", meta: pd.DataFrame, encoded: Encoded, params: EncodeObstacleParams):
    """Fit the channels on fit frames, take their reference on calibrate, choose the reference regions'
    count, the channels and the rule on the choose roles (calibrate vs each of
    :func:`familiarity_report.choice_sets`), the objective cross-fitted over folds of calibrate paths
    (:func:`crossfit_p_values`)."""
    nv = params.novelty
    role = meta["role"].to_numpy()
    sample = novelty_fit_rows(meta, params)
    model = novelty.NoveltyModel(grid=(nv.grid_rows, nv.grid_cols), per_cell=x.image_stats.shape[1] // (nv.grid_rows * nv.grid_cols),
                                 orb_far=encoded.far[0], colour_far=encoded.far[1],
                                 image_stats_components=nv.image_stats_components,
                                 image_stats_fine_components=nv.image_stats_fine_components, seed=params.seed,
                                 colour_bins=tuple(nv.colour_bins), colour_quantile=nv.colour_quantile,
                                 coarse_colour_bins=tuple(nv.coarse_colour_bins), texture_margin=nv.texture_margin)
    histogram = novelty.HISTOGRAM_CHANNELS
    candidates = tuple(c for c in nv.channels if (c != "reconstruction" or x.reconstruction is not None)
                       and (c not in histogram or getattr(x, histogram[c][0]) is not None))
    model.fit_channels(x.subset(sample), candidates)
    channel_scores = model.channel_scores(x, candidates)
    cal = role == "calibrate"
    if not cal.any():
        raise ValueError("encode: the novelty channels need calibrate frames for their reference; there are none")
    outs = report.choice_sets(meta)
    rules = ("min_p", "fisher") if nv.combine == "auto" else (nv.combine,)
    counts = nv.reference_regions if outs else nv.reference_regions[:1]
    if not outs:
        log.warning("encode: no shift or fault_calibrate frames to choose novelty channels on; combining all, "
                    "with %d reference region(s)", counts[0])
    best, table = None, []
    folds = calibrate_folds(meta, nv.choose_folds, params.seed)
    for n_regions in counts:      # each count's own channel selection; the best objective wins
        model.fit_regions(x.subset(sample), n_regions, nv.region_components)
        region = model.region(x)
        if outs:
            p_cal, p_out = crossfit_p_values(model, channel_scores, region, folds, outs, nv.min_region_frames)
            chosen, rule, value, steps = novelty.select_channels(model, p_cal, p_out, candidates, rules,
                                                                 nv.min_gain, nv.select)
        else:
            chosen, rule, value, steps = candidates, rules[0], 0.0, []
        table += [{"regions": n_regions, **row, "selected": False} for row in steps]
        table.append({"regions": n_regions, "rule": rule, "channels": "+".join(chosen), "objective": value,
                      "selected": True})
        if best is None or value > best[0]:
            best = (value, n_regions, chosen, rule, model.regions, region)
    _, n_regions, model.channels, model.rule, model.regions, region = best
    # every threshold judged on calibrate reads its frames as new frames are read: each fold against
    # the others' reference (against the full one, calibrate frames look more familiar than new ones)
    p_cf, _ = crossfit_p_values(model, {c: channel_scores[c] for c in model.channels}, region, folds, [],
                                nv.min_region_frames)
    fam_cal = model.combine(p_cf)
    model.set_reference({k: v[cal] for k, v in channel_scores.items()}, region[cal], nv.min_region_frames)
    log.info("novelty: %d reference region(s) chosen of %s", n_regions, list(counts))
    model.threshold = float(np.quantile(fam_cal, nv.false_alarm))
    model.set_ingest_reference(x.subset(sample), x.subset(np.flatnonzero(cal)), fam_cal)
    return model, table, channel_scores, fam_cal


def calibrate_folds(meta: pd.DataFrame, n_folds: int, seed: int) -> np.ndarray:
    """Each frame's fold (-1 off calibrate): calibrate paths dealt round-robin in a seeded order; one
    fold of every calibrate frame with ``n_folds`` 0 (the in-sample objective) or too few paths."""
    role = meta["role"].to_numpy()
    keys = path_keys(meta)
    paths = np.unique(keys[role == "calibrate"])
    fold = np.full(len(meta), -1, np.int64)
    if n_folds < 2 or len(paths) < n_folds:
        fold[role == "calibrate"] = 0
        return fold
    order = np.random.default_rng(seed).permutation(paths)
    of = {k: i % n_folds for i, k in enumerate(order)}
    cal = np.flatnonzero(role == "calibrate")
    fold[cal] = [of[k] for k in keys[cal]]
    return fold


def crossfit_p_values(model: "novelty.NoveltyModel", channel_scores: dict, region: np.ndarray, fold: np.ndarray,
                      outs: list[np.ndarray], min_region_frames: int) -> tuple[dict, list[dict]]:
    """The choice's p-values: each calibrate fold against the reference (regions' medians and IQRs,
    sorted scores) of the other folds, and each out set under every such reference (stacked, so each
    reference judges as many out frames as the others); the calibrate p-values in frame order. One
    fold: calibrate against itself. The model is left with the last fold's reference: the caller
    sets the full one."""
    n_folds = int(fold.max()) + 1
    p_cal = {k: np.zeros(len(fold)) for k in channel_scores}
    p_out: list[list[dict]] = [[] for _ in outs]
    for f in range(n_folds):
        ref = (fold >= 0) & (fold != f) if n_folds > 1 else fold >= 0
        held = fold == f
        model.set_reference({k: v[ref] for k, v in channel_scores.items()}, region[ref], min_region_frames)
        p = model.p_values(channel_scores, region)
        for k in p_cal:
            p_cal[k][held] = p[k][held]
        for i, m in enumerate(outs):
            p_out[i].append({k: v[m] for k, v in p.items()})
    stack = lambda parts: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}  # noqa: E731
    return {k: v[fold >= 0] for k, v in p_cal.items()}, [stack(parts) for parts in p_out]


def novelty_ablation(model: "novelty.NoveltyModel", channel_scores: dict, x: "novelty.NoveltyInputs",
                     meta: pd.DataFrame) -> pd.DataFrame:
    """report.ablation_table of the chosen familiarity, its regions' ablation included."""
    return report.ablation_table(model, model.p_values(channel_scores, model.region(x)), meta,
                                 pooled_p=pooled_p_values(model, channel_scores, meta))


def pooled_p_values(model: "novelty.NoveltyModel", channel_scores: dict, meta: pd.DataFrame) -> dict | None:
    """The channels' p-values against one pooled calibrate reference (the regions' ablation), or None
    when the model has one region already."""
    if model.regions is None:
        return None
    cal = meta["role"].to_numpy() == "calibrate"
    pooled = novelty.NoveltyModel(grid=model.grid, per_cell=model.per_cell, orb_far=model.orb_far,
                                  colour_far=model.colour_far)
    pooled.set_reference({k: v[cal] for k, v in channel_scores.items()})
    return pooled.p_values(channel_scores)


def path_keys(meta: pd.DataFrame) -> np.ndarray:
    """Each frame's "world/path", the key the online service is given for a recorded frame."""
    return (meta["world"].astype(str) + "/" + meta["path"].astype(str)).to_numpy()


def _path_groups(meta: pd.DataFrame) -> np.ndarray:
    """One id per (world, path): a train-world frame never counts its own path as experience."""
    return pd.factorize(path_keys(meta))[0].astype(np.int64)


def fault_headline(meta: pd.DataFrame, similar: np.ndarray) -> dict:
    """Similar experiences for the same drive before and after the camera is knocked (text: ~10,000 → ~200)."""
    fault = meta["fault"].to_numpy()
    keys = list(zip(meta["world"], meta["path"]))
    fault_keys = {k for k, f in zip(keys, fault) if f}
    on = np.array([k in fault_keys for k in keys], dtype=bool)
    healthy, broken = np.flatnonzero(on & ~fault), np.flatnonzero(on & fault)
    out = {"fault_paths": len(fault_keys), "healthy_frames": int(len(healthy)), "fault_frames": int(len(broken))}
    if len(healthy):
        out["median_similar_healthy"] = float(np.median(similar[healthy]))
    if len(broken):
        out["median_similar_fault"] = float(np.median(similar[broken]))
        out["fault_frames_with_no_similar"] = round(float((similar[broken] == 0).mean()), 4)
    return out


def historical_auroc(hist: np.ndarray, correct: np.ndarray, role: np.ndarray) -> dict:
    """AUROC of the similar experiences' historical accuracy as a predictor of being right, per report role."""
    out = {}
    for name in ("holdout", "test"):
        m = (role == name) & np.isfinite(hist)
        if m.sum() and 0 < correct[m].mean() < 1:
            out[name] = {"auroc": round(float(roc_auc_score(correct[m], hist[m])), 4),
                         "covered": round(float(m.sum() / max(1, (role == name).sum())), 4)}
    return out


def property_recovery(topics: np.ndarray, prop: np.ndarray, role: np.ndarray, seed: int, blocks: int = 1) -> dict:
    """How well topics tell the environment property: a logistic regression fit on ``fit``, scored on ``holdout``."""
    fit, val = role == "fit", role == "holdout"
    if not fit.any() or not val.any() or len(set(prop[fit])) < 2:
        return {}
    x = np.log(similarity.smooth(topics, 1e-3, blocks))
    clf = LogisticRegression(max_iter=2000, random_state=seed).fit(x[fit], prop[fit])
    pred = clf.predict(x[val])
    out = {"accuracy": round(float((pred == prop[val]).mean()), 4),
           "chance": round(float(pd.Series(prop[val]).value_counts(normalize=True).iloc[0]), 4)}
    for p in ENVIRONMENT_PROPERTIES:
        m = prop[val] == p
        if m.any():
            out[f"recall.{p}"] = round(float((pred[m] == p).mean()), 4)
    colour = np.isin(prop[val], COLOUR_PROPERTIES)
    if colour.any():
        out["recall_colour_properties"] = round(float((pred[colour] == prop[val][colour]).mean()), 4)
    return out


def stability(topics: np.ndarray, meta: pd.DataFrame, params: EncodeObstacleParams, blocks: int = 1):
    """Frame-to-frame KL along healthy train-world paths, and the property × property KL grid."""
    eps = params.similarity.eps
    healthy = (~meta["fault"].to_numpy()) & (meta["world"].to_numpy() == "train")
    groups = _path_groups(meta)
    idx = np.flatnonzero(healthy)
    # train world only, so the path number names the sequence
    consec = consistency.consecutive_kl(topics[idx], meta["path"].to_numpy()[idx], meta["step"].to_numpy()[idx],
                                        eps, blocks)
    rng = np.random.default_rng(params.seed)
    grid = consistency.group_kl_grid(topics[idx], meta["property"].to_numpy()[idx], ENVIRONMENT_PROPERTIES,
                                     params.consistency.pairs_per_cell, eps, rng, exclude=groups[idx],
                                     blocks=blocks)
    return consec, grid, consistency.consistency_summary(grid, consec)


def interpret(topics: np.ndarray, meta: pd.DataFrame, labels: list[list[str]], params: EncodeObstacleParams):
    """Labels (Table 12 and the property, as ``property:<name>``) over-represented where a topic is high."""
    ip = params.interpreter
    train = (meta["world"].to_numpy() == "train") & (~meta["fault"].to_numpy())
    expr = interpreter.TopicExpression.fit(topics[train], ip.n_sigma)
    high = expr.levels(topics[train]) > 0
    labs = [list(labels[i]) + [f"property:{meta['property'].iat[i]}"] for i in np.flatnonzero(train)]
    matrix, names = interpreter.label_matrix(labs)
    lift = interpreter.label_lift(high, matrix, names, ip.min_support)
    return expr, lift, interpreter.topic_names(lift, topics.shape[1], ip.top_labels, ip.min_lift)
