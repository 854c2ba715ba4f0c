"""The predictors' inputs, built the same way offline (the stage) and online (the service).

Strategy predictor: the frame's topic distribution. Performance predictor: topics + the
classifier's p(blocked) (the text); the similarity variant adds the memory bank's answer —
log(1 + similar count), the historical accuracy among the similar experiences (the bank's
overall accuracy where nothing is similar) and whether anything was similar; the familiarity
variant adds the familiarity score (stages.encode.novelty: log of the smallest channel p-value,
≤ 0, higher = more familiar), what the classifier has not seen; the deep-KNN variant adds the
practitioner's familiarity in the classifier's own feature space (stages.encode.familiarity.KNNFamiliarity:
minus the distance of the frame's normalised penultimate features to the k-th nearest fit frame's,
in [−2, 0]), where the frames it learned from lie.
"""
from __future__ import annotations

import numpy as np

FEATURE_SETS = ("topics", "topics_p_blocked", "topics_p_blocked_similarity", "topics_p_blocked_familiarity",
                "topics_p_blocked_knn")
# a single score appended to topics + p(blocked): the set's name → the feature's name
SCORE_FEATURES = {"topics_p_blocked_familiarity": "familiarity", "topics_p_blocked_knn": "knn"}
SIMILARITY_FEATURES = ["log1p_similar_count", "historical_accuracy", "has_similar"]


def topic_names(n_topics: int) -> list[str]:
    return [f"topic_{k:02d}" for k in range(n_topics)]


def feature_names(feature_set: str, n_topics: int) -> list[str]:
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"feature set must be one of {', '.join(FEATURE_SETS)}, got {feature_set!r}")
    names = topic_names(n_topics)
    if feature_set != "topics":
        names.append("p_blocked")
    if feature_set == "topics_p_blocked_similarity":
        names += SIMILARITY_FEATURES
    if feature_set in SCORE_FEATURES:
        names.append(SCORE_FEATURES[feature_set])
    return names


def build(feature_set: str, topics: np.ndarray, p_blocked=None, similar_count=None, historical_accuracy=None,
          prior_accuracy: float | None = None, n_topics: int | None = None, familiarity=None,
          knn=None) -> np.ndarray:
    """The (n, features) matrix of ``feature_set``; ``n_topics`` (if given) must match the topics' width.

    ``prior_accuracy`` fills the historical accuracy of frames with no similar experience.
    """
    topics = np.atleast_2d(np.asarray(topics, dtype=np.float64))
    if n_topics is not None and topics.shape[1] != n_topics:
        raise ValueError(f"topic vector of length {topics.shape[1]}: the predictors were fitted on "
                         f"{n_topics} topics (another encoder version?)")
    if not np.isfinite(topics).all():
        raise ValueError("topic vector has NaN or infinite weights")
    cols = [topics]
    if feature_set != "topics" and feature_set in FEATURE_SETS:
        if p_blocked is None:
            raise ValueError(f"feature set {feature_set!r} needs p_blocked")
        p = np.asarray(p_blocked, dtype=np.float64).reshape(-1, 1)
        if p.shape[0] != topics.shape[0] or not ((p >= 0) & (p <= 1)).all():
            raise ValueError(f"p_blocked must be {topics.shape[0]} probabilities in [0, 1]")
        cols.append(p)
    if feature_set == "topics_p_blocked_similarity":
        if similar_count is None or prior_accuracy is None:
            raise ValueError("the similarity features need similar_count and prior_accuracy")
        count = np.asarray(similar_count, dtype=np.float64).reshape(-1)
        hist = (np.full(count.shape, np.nan) if historical_accuracy is None
                else np.asarray(historical_accuracy, dtype=np.float64).reshape(-1))
        if count.shape[0] != topics.shape[0] or hist.shape != count.shape or (count < 0).any():
            raise ValueError(f"similar_count / historical_accuracy must be {topics.shape[0]} values, counts ≥ 0")
        has = (count > 0) & np.isfinite(hist)
        cols += [np.log1p(count)[:, None], np.where(has, hist, prior_accuracy)[:, None], has[:, None].astype(float)]
    elif feature_set in SCORE_FEATURES:
        name = SCORE_FEATURES[feature_set]
        score = {"familiarity": familiarity, "knn": knn}[name]
        if score is None:
            raise ValueError(f"feature set {feature_set!r} needs the {name} score")
        f = np.asarray(score, dtype=np.float64).reshape(-1, 1)
        if f.shape[0] != topics.shape[0] or not np.isfinite(f).all():
            raise ValueError(f"{name} must be {topics.shape[0]} finite scores, got {f.shape[0]}")
        cols.append(f)
    elif feature_set not in FEATURE_SETS:
        raise ValueError(f"feature set must be one of {', '.join(FEATURE_SETS)}, got {feature_set!r}")
    return np.hstack(cols)
