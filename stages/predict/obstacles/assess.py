"""The competency assessment of frames (Chapter 4 §5–7, Figure 65): familiarity, expected accuracy,
strategy, the conditions that drive them, plain-language statements and the information
analyzer's decision.

:func:`assess_batch` (and :func:`assess`, one frame) is pure: the frame's evidence (what the encoder,
the classifier and the memory bank give) and a loaded :class:`CompetencyModel` in, assessments out.
The predict stage and the online service call it unchanged.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from stages import artifacts
from stages.predict.obstacles import features as feat
from stages.encode.interpreter import TopicExpression
from stages.predict.explain import Condition, Explainer, conditions
from stages.predict.models import Predictor, read_versioned_json

MANIFEST_SCHEMA = "caml.competency_model"
MANIFEST_VERSION = 1
CONTINUE = "continue normal operation"
OVERRIDE = "manual override recommended"


@dataclass(frozen=True)
class FrameEvidence:
    """One frame's inputs to the assessment (batch: arrays with one row per frame)."""

    topics: np.ndarray                      # (K,) or (n, K) topic distribution
    p_blocked: np.ndarray | float           # the classifier's p(blocked)
    similar_count: np.ndarray | int         # similar stored experiences (memory bank)
    historical_accuracy: np.ndarray | float | None  # the classifier's accuracy on them (NaN: none)
    encoder_version: str                    # the encoder that produced the topics
    novelty_familiar: np.ndarray | bool | None = None  # the familiarity score's verdict (stages.encode.novelty);
                                                       # None: no verdict, the similar count alone decides
    familiarity: np.ndarray | float | None = None      # the familiarity score itself (a predictor's feature,
                                                       # and the tier of a calibration map by tiers)
    # online only: the similar experiences among those the user ingested (their outcomes), and the
    # classifier's accuracy on them (NaN: none); offline there are none, and the analyzer's gate is off
    ingested_count: np.ndarray | int | None = None
    ingested_accuracy: np.ndarray | float | None = None
    knn: np.ndarray | float | None = None   # the deep-KNN familiarity of the classifier's features (a
                                            # predictor's feature; stages.encode.familiarity.KNNFamiliarity)


@dataclass(frozen=True)
class Thresholds:
    """The analyzer's rule: override when unfamiliar or when the expected accuracy is low, and online
    when the user's ingested outcomes on similar frames say the classifier falls short here
    (:func:`ingested_upper_bound`; ``ingested_min_similar`` 0: never)."""

    min_similar: int
    min_expected_accuracy: float
    ingested_min_similar: int = 0
    ingested_confidence: float = 0.95


def ingested_upper_bound(count, accuracy, confidence: float) -> np.ndarray:
    """The ``confidence`` upper quantile of the classifier's accuracy on ``count`` similar ingested
    experiences of which it was right on ``accuracy`` (Beta(1 + right, 1 + wrong) posterior); NaN
    where there are none."""
    count = np.asarray(count, np.float64)
    right = np.round(np.nan_to_num(np.asarray(accuracy, np.float64)) * count)
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, stats.beta.ppf(confidence, 1 + right, 1 + count - right), np.nan)


@dataclass
class CompetencyModel:
    """Everything :func:`assess_batch` needs, loaded once from the predict stage's outputs."""

    strategy: Predictor
    performance: Predictor
    performance_features: str
    strategy_features: str
    topic_stats: TopicExpression
    topic_names: dict[str, str]              # feature → interpreter name ("topic_03" → "night, dark")
    strategy_names: dict[int, str]
    thresholds: Thresholds
    encoder_version: str
    prior_accuracy: float                    # the bank's accuracy: fills "no similar experience"
    top_conditions: int = 3
    strategy_explainer: Explainer | None = field(default=None, repr=False)
    performance_explainer: Explainer | None = field(default=None, repr=False)

    @property
    def n_topics(self) -> int:
        return len(self.topic_stats.mean)

    def save_manifest(self, path: Path, strategy_file: str, performance_file: str, extra: dict | None = None) -> Path:
        doc = {"schema": MANIFEST_SCHEMA, "version": MANIFEST_VERSION, "strategy_file": strategy_file,
               "performance_file": performance_file, "performance_features": self.performance_features,
               "strategy_features": self.strategy_features,
               "topic_mean": self.topic_stats.mean.tolist(), "topic_std": self.topic_stats.std.tolist(),
               "n_sigma": self.topic_stats.n_sigma, "topic_names": self.topic_names,
               "strategy_names": {str(k): v for k, v in self.strategy_names.items()},
               "thresholds": asdict(self.thresholds), "encoder_version": self.encoder_version,
               "prior_accuracy": self.prior_accuracy, "top_conditions": self.top_conditions,
               **(extra or {})}
        return artifacts.write_json(doc, path)

    @classmethod
    def load(cls, path: Path) -> "CompetencyModel":
        """The model of a manifest written by the predict stage; refuses another schema. An MLP's
        explainer gets the background sample saved beside the manifest."""
        path = Path(path)
        doc = read_versioned_json(path, MANIFEST_SCHEMA, MANIFEST_VERSION, "competency-model manifest")
        strategy = Predictor.load(path.parent / doc["strategy_file"])
        performance = Predictor.load(path.parent / doc["performance_file"])
        stats = TopicExpression(np.asarray(doc["topic_mean"]), np.asarray(doc["topic_std"]), doc["n_sigma"])
        model = cls(strategy, performance, doc["performance_features"], doc["strategy_features"], stats, doc["topic_names"],
                    {int(k): v for k, v in doc["strategy_names"].items()}, Thresholds(**doc["thresholds"]),
                    doc["encoder_version"], doc["prior_accuracy"], doc["top_conditions"])
        background = None
        if doc.get("background_file"):
            background = np.load(path.parent / doc["background_file"], allow_pickle=False)
        model.attach_explainers(background)
        return model

    def attach_explainers(self, background: np.ndarray | None = None) -> None:
        """SHAP explainers of both predictors (an MLP needs a background of its own features)."""
        bg_s = bg_p = None
        if background is not None:     # the performance features; the strategy's are a prefix of them
            bg_p = background[:, :len(self.performance.feature_names)]
            bg_s = background[:, :len(self.strategy.feature_names)]
        self.strategy_explainer = Explainer(self.strategy, bg_s)
        self.performance_explainer = Explainer(self.performance, bg_p)


@dataclass(frozen=True)
class Assessment:
    """The competency assessment of one frame."""

    familiar: bool
    similar_count: int
    historical_accuracy: float | None
    expected_accuracy: float
    suitable: bool
    strategy: int
    strategy_label: str
    strategy_probability: float
    performance_conditions: tuple[Condition, ...]
    strategy_conditions: tuple[Condition, ...]
    decision: str
    reasons: tuple[str, ...]
    statements: tuple[str, ...]
    ingested_similar: int = 0                    # similar experiences among the ingested ones (online)
    ingested_accuracy: float | None = None       # the classifier's accuracy on them
    performance_shap: tuple[float, ...] = ()   # every feature's SHAP value (the performance features' order)
    strategy_shap: tuple[float, ...] = ()      # every topic's SHAP value for the predicted strategy
    # the performance predictor's own score before calibration: what failure prediction is ranked on
    # (the calibrated expected_accuracy is a step function with ties), not a probability to read
    competency_score: float | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        for key in ("performance_conditions", "strategy_conditions"):
            d[key] = [{**asdict(c), "effect": c.effect} for c in getattr(self, key)]
        return d


INGESTED_REASON = "wrong on ingested experiences like it"


def decide(familiar: bool, expected_accuracy: float, th: Thresholds, ingested_count: int = 0,
           ingested_upper: float = float("nan")) -> tuple[str, tuple[str, ...]]:
    """The information analyzer: "manual override recommended" when unfamiliar, when the expected
    accuracy is below the threshold, or when at least ``th.ingested_min_similar`` similar ingested
    experiences put the classifier's accuracy below it (``ingested_upper``, the upper bound of
    :func:`ingested_upper_bound`); every reason that holds is given. Else "continue normal operation"."""
    reasons = []
    if not familiar:
        reasons.append("unfamiliar")
    if expected_accuracy < th.min_expected_accuracy:
        reasons.append("low expected performance")
    if (th.ingested_min_similar and ingested_count >= th.ingested_min_similar
            and ingested_upper < th.min_expected_accuracy):
        reasons.append(INGESTED_REASON)
    return (OVERRIDE if reasons else CONTINUE), tuple(reasons)


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _describe(cs: tuple[Condition, ...], target: str) -> str:
    parts = [f"{c.name} is {c.expression} ({c.effect} {target})" if c.expression != "typical"
             else f"{c.name} ({c.effect} {target})" for c in cs]
    return "; ".join(parts)


def statements(a: dict, th: Thresholds) -> tuple[str, ...]:
    """The plain-language statements of one assessment's fields (templates, no free text)."""
    out = []
    if a["familiar"]:
        hist = (f"; the classifier was right on {_pct(a['historical_accuracy'])} of them"
                if a["historical_accuracy"] is not None else "")
        out.append(f"Familiar: {a['similar_count']} similar past experiences{hist}.")
    else:
        out.append(f"Unfamiliar: {a['similar_count']} similar past experiences "
                   f"(at least {th.min_similar} needed); the machine has not been trained on inputs like this.")
    verdict = "Suitable" if a["suitable"] else "Not suitable"
    rel = "at or above" if a["suitable"] else "below"
    out.append(f"{verdict}: expected accuracy {_pct(a['expected_accuracy'])}, {rel} the "
               f"{_pct(th.min_expected_accuracy)} required.")
    if a.get("ingested_similar"):
        out.append(f"Ingested: {a['ingested_similar']} similar experiences a user ingested; the classifier was "
                   f"right on {_pct(a['ingested_accuracy'])} of them.")
    out.append(f"Strategy: {a['strategy']} \"{a['strategy_label']}\" (probability {a['strategy_probability']:.2f}).")
    if a["performance_conditions"]:
        out.append("Why this expected accuracy: " + _describe(a["performance_conditions"], "expected accuracy") + ".")
    if a["strategy_conditions"]:
        out.append("Why this strategy: " + _describe(a["strategy_conditions"], "this strategy") + ".")
    out.append(f"Decision: {a['decision']}" + (f" ({', '.join(a['reasons'])})." if a["reasons"] else "."))
    return tuple(out)


def familiar_verdict(similar_count, novelty_familiar, min_similar: int) -> np.ndarray:
    """The analyzer's familiarity verdict per frame: at least ``min_similar`` similar stored experiences
    (Eq. 21) and the familiarity score's verdict (stages.encode.novelty). It also picks the frame's
    calibration map where the performance predictor's map is by familiarity."""
    return (np.asarray(similar_count) >= min_similar) & np.asarray(novelty_familiar, bool)


def assess_batch(ev: FrameEvidence, model: CompetencyModel) -> list[Assessment]:
    """Assess every frame of ``ev`` (rows of its arrays) with ``model``."""
    if ev.encoder_version != model.encoder_version:
        raise ValueError(f"topics from encoder {ev.encoder_version!r}; the competency model was fitted on "
                         f"encoder {model.encoder_version!r} (rerun dvc repro)")
    topics = np.atleast_2d(np.asarray(ev.topics, np.float64))
    n = topics.shape[0]
    count = np.asarray(ev.similar_count, np.int64).reshape(-1)
    hist = (np.full(n, np.nan) if ev.historical_accuracy is None
            else np.asarray(ev.historical_accuracy, np.float64).reshape(-1))
    novel_ok = (np.ones(n, bool) if ev.novelty_familiar is None
                else np.asarray(ev.novelty_familiar, bool).reshape(-1))
    if count.shape[0] != n or hist.shape[0] != n or novel_ok.shape[0] != n:
        raise ValueError(f"{n} topic vectors but {count.shape[0]} similar counts, {hist.shape[0]} accuracies and "
                         f"{novel_ok.shape[0]} familiarity verdicts")
    ing_count = (np.zeros(n, np.int64) if ev.ingested_count is None
                 else np.asarray(ev.ingested_count, np.int64).reshape(-1))
    ing_acc = (np.full(n, np.nan) if ev.ingested_accuracy is None
               else np.asarray(ev.ingested_accuracy, np.float64).reshape(-1))
    if ing_count.shape[0] != n or ing_acc.shape[0] != n:
        raise ValueError(f"{n} topic vectors but {ing_count.shape[0]} ingested counts and {ing_acc.shape[0]} "
                         "ingested accuracies")
    xs = feat.build(model.strategy_features, topics, ev.p_blocked, n_topics=model.n_topics)
    xp = feat.build(model.performance_features, topics, ev.p_blocked, count, hist, model.prior_accuracy,
                    n_topics=model.n_topics, familiarity=ev.familiarity, knn=ev.knn)
    sp = model.strategy.proba(xs)
    s_idx = np.argmax(sp, axis=1)
    strategy = np.asarray(model.strategy.classes)[s_idx]
    unknown = sorted(set(int(s) for s in strategy) - set(model.strategy_names))
    if unknown:
        raise ValueError(f"strategy ids {unknown} are unknown to the memory bank's strategies "
                         f"{sorted(model.strategy_names)}")
    th = model.thresholds
    familiar = familiar_verdict(count, novel_ok, th.min_similar)
    ing_upper = ingested_upper_bound(ing_count, ing_acc, th.ingested_confidence)
    fam_score = None if ev.familiarity is None else np.asarray(ev.familiarity, np.float64).reshape(-1)
    raw = model.performance.proba(xp)[:, 1]
    expected = model.performance.calibration(raw, familiar, fam_score)   # = .calibrated(xp, …), one pass
    if model.strategy_explainer is None or model.performance_explainer is None:
        model.attach_explainers()
    shap_s = model.strategy_explainer.values(xs, s_idx)
    shap_p = model.performance_explainer.values(xp)
    expr_t = model.topic_stats.levels(topics)   # high / low for topics; the other features "typical"
    expr_s, expr_p = (np.hstack([expr_t, np.zeros((n, w - topics.shape[1]), np.int8)])
                      for w in (xs.shape[1], xp.shape[1]))
    out = []
    for i in range(n):
        decision, reasons = decide(bool(familiar[i]), float(expected[i]), th, int(ing_count[i]), float(ing_upper[i]))
        a = {"familiar": bool(familiar[i]), "similar_count": int(count[i]),
             "historical_accuracy": None if not np.isfinite(hist[i]) else float(hist[i]),
             "expected_accuracy": float(expected[i]), "suitable": bool(expected[i] >= th.min_expected_accuracy),
             "strategy": int(strategy[i]), "strategy_label": model.strategy_names[int(strategy[i])],
             "strategy_probability": float(sp[i, s_idx[i]]),
             "performance_conditions": tuple(conditions(shap_p[i], xp[i], expr_p[i], model.performance.feature_names,
                                                        model.topic_names, model.top_conditions)),
             "strategy_conditions": tuple(conditions(shap_s[i], xs[i], expr_s[i], model.strategy.feature_names,
                                                     model.topic_names, model.top_conditions)),
             "decision": decision, "reasons": reasons, "ingested_similar": int(ing_count[i]),
             "ingested_accuracy": None if not ing_count[i] else float(ing_acc[i])}
        out.append(Assessment(**a, statements=statements(a, th), performance_shap=tuple(map(float, shap_p[i])),
                              strategy_shap=tuple(map(float, shap_s[i])), competency_score=float(raw[i])))
    return out


def assess(ev: FrameEvidence, model: CompetencyModel) -> Assessment:
    """The assessment of one frame."""
    if np.atleast_2d(np.asarray(ev.topics)).shape[0] != 1:
        raise ValueError("assess takes one frame; use assess_batch for several")
    return assess_batch(ev, model)[0]
