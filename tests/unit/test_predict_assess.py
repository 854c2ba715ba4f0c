"""The competency assessment: the analyzer's decision, the statements, assess_batch / assess on a tiny
competency model of real fitted tree predictors, the manifest round trip, and SHAP additivity."""
import dataclasses
import json

import numpy as np
import pytest
import shap
import torch
from threadpoolctl import threadpool_limits

from stages.artifacts import ArtifactError
from stages.encode.interpreter import TopicExpression
from stages.params import MLPParams, TreeModelParams
from stages.predict.obstacles import features as feat
from stages.predict.obstacles.assess import (CONTINUE, MANIFEST_SCHEMA, OVERRIDE, CompetencyModel, FrameEvidence, Thresholds,
                                   INGESTED_REASON, assess, assess_batch, decide, ingested_upper_bound,
                                   statements)
from stages.predict.explain import Condition, Explainer, conditions
from stages.predict.models import Calibration, Predictor, make_model

K = 4
ENCODER = "enc-v1"
TH = Thresholds(min_similar=2, min_expected_accuracy=0.7)
PERF_FEATURES = "topics_p_blocked_similarity"
STRATEGY_IDS = np.array([2, 5, 7, 9])                 # strategy of the frame's largest topic
STRATEGY_NAMES = {2: "flank", 5: "chase", 7: "wait", 9: "cut off"}
TOPIC_NAMES = {"topic_00": "night, dark", "topic_01": "rain", "topic_02": "open road", "topic_03": "crowd"}


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Single-threaded torch and OpenMP, so the tree fits don't fight torch's idle pool on 2 cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        yield
    torch.set_num_threads(before)


def synthetic(n: int, seed: int) -> dict:
    """Dirichlet topics; the strategy is the largest topic's; the classifier is right when topic 0 is
    small and p(blocked) is decisive (far from 1/2), with 10 % of the labels flipped."""
    rng = np.random.default_rng(seed)
    topics = rng.dirichlet(np.ones(K), size=n)
    p = rng.uniform(size=n)
    correct = (topics[:, 0] < 0.35) & (np.abs(p - 0.5) > 0.15)
    correct ^= rng.uniform(size=n) < 0.1
    count = rng.integers(0, 6, size=n)
    acc = rng.uniform(0.3, 1.0, size=n)
    return {"topics": topics, "p": p, "correct": correct.astype(int), "count": count, "acc": acc,
            "hist": np.where(count > 0, acc, np.nan), "strategy": STRATEGY_IDS[np.argmax(topics, axis=1)]}


def perf_matrix(d: dict, prior: float) -> np.ndarray:
    return feat.build(PERF_FEATURES, d["topics"], d["p"], d["count"], d["hist"], prior, n_topics=K)


@pytest.fixture(scope="module")
def train():
    return synthetic(600, 0)


@pytest.fixture(scope="module")
def model(train) -> CompetencyModel:
    tree = TreeModelParams(max_iter=40)
    s = make_model("hgb", tree, MLPParams(), 0).fit(train["topics"], train["strategy"])
    strategy = Predictor("hgb", s, feat.topic_names(K), [int(c) for c in s.classes_], info={"encoder": ENCODER})
    prior = float(train["correct"].mean())
    fit, cal = slice(0, 450), slice(450, None)
    xp = perf_matrix(train, prior)
    m = make_model("hgb", tree, MLPParams(), 0).fit(xp[fit], train["correct"][fit])
    calibration = Calibration.fit("isotonic", m.predict_proba(xp[cal])[:, 1], train["correct"][cal])
    performance = Predictor("hgb", m, feat.feature_names(PERF_FEATURES, K), [0, 1], calibration)
    return CompetencyModel(strategy, performance, PERF_FEATURES, "topics", TopicExpression.fit(train["topics"], 2.0),
                           TOPIC_NAMES, STRATEGY_NAMES, TH, ENCODER, prior)


@pytest.fixture(scope="module")
def frames() -> dict:
    """40 new frames; similar counts cycle 0…5 (so some unfamiliar); frame 0 is deep in topic 0."""
    d = synthetic(40, 1)
    d["topics"][0] = [0.97, 0.01, 0.01, 0.01]
    d["count"] = np.arange(40) % 6
    d["hist"] = np.where(d["count"] > 0, d["acc"], np.nan)
    return d


def evidence(d: dict, rows=slice(None), encoder=ENCODER) -> FrameEvidence:
    return FrameEvidence(d["topics"][rows], d["p"][rows], d["count"][rows], d["hist"][rows], encoder)


@pytest.fixture(scope="module")
def batch(model, frames):
    return assess_batch(evidence(frames), model)


# ------------------------------------------------------------------------------------ analyzer
@pytest.mark.parametrize("familiar, expected, decision, reasons", [
    (True, 0.80, CONTINUE, ()),
    (True, 0.70, CONTINUE, ()),                                   # at the threshold is enough
    (True, 0.69, OVERRIDE, ("low expected performance",)),
    (False, 0.80, OVERRIDE, ("unfamiliar",)),
    (False, 0.10, OVERRIDE, ("unfamiliar", "low expected performance")),
])
def test_decide(familiar, expected, decision, reasons):
    assert decide(familiar, expected, TH) == (decision, reasons)


def test_ingested_outcomes_override_only_when_they_say_the_classifier_falls_short():
    th = Thresholds(min_similar=2, min_expected_accuracy=0.9, ingested_min_similar=5, ingested_confidence=0.95)
    # the bound is scipy's Beta posterior quantile; none ingested: NaN
    up = ingested_upper_bound([20, 4, 0, 200], [0.7, 0.0, np.nan, 0.95], 0.95)
    from scipy import stats
    np.testing.assert_allclose(up[[0, 1, 3]], [stats.beta.ppf(0.95, 15, 7), stats.beta.ppf(0.95, 1, 5),
                                               stats.beta.ppf(0.95, 191, 11)])
    assert np.isnan(up[2])
    assert decide(True, 0.95, th, 20, up[0]) == (OVERRIDE, (INGESTED_REASON,))     # 14 of 20 right: < 0.9
    assert decide(True, 0.95, th, 4, up[1]) == (CONTINUE, ())                       # too few to say
    assert decide(True, 0.95, th, 200, up[3]) == (CONTINUE, ())                     # 95 % right: not short
    assert decide(True, 0.95, th) == (CONTINUE, ())                                 # offline: none ingested
    off = dataclasses.replace(th, ingested_min_similar=0)
    assert decide(True, 0.95, off, 20, up[0]) == (CONTINUE, ())                     # the gate switched off
    assert decide(False, 0.5, th, 20, up[0]) == (OVERRIDE, ("unfamiliar", "low expected performance",
                                                            INGESTED_REASON))


def test_assess_batch_reads_the_ingested_evidence(model, frames):
    th = dataclasses.replace(model.thresholds, ingested_min_similar=5)
    m = dataclasses.replace(model, thresholds=th)
    n = len(frames["p"])
    count, acc = np.where(np.arange(n) % 2 == 0, 30, 0), np.where(np.arange(n) % 2 == 0, 0.5, np.nan)
    ev = dataclasses.replace(evidence(frames), ingested_count=count, ingested_accuracy=acc)
    got, plain = assess_batch(ev, m), assess_batch(evidence(frames), m)
    for i, (a, b) in enumerate(zip(got, plain)):
        assert a.expected_accuracy == b.expected_accuracy              # the gate changes the decision only
        assert (INGESTED_REASON in a.reasons) == (i % 2 == 0) and INGESTED_REASON not in b.reasons
        assert a.ingested_similar == count[i] and b.ingested_similar == 0
        assert any(st.startswith("Ingested: 30 similar") for st in a.statements) == (i % 2 == 0)
    with pytest.raises(ValueError, match="ingested"):
        assess_batch(dataclasses.replace(ev, ingested_count=count[:3]), m)


def fields(**over) -> dict:
    a = {"familiar": True, "similar_count": 4, "historical_accuracy": 0.8, "expected_accuracy": 0.834,
         "suitable": True, "strategy": 5, "strategy_label": "chase", "strategy_probability": 0.618,
         "performance_conditions": (Condition("topic_00", "night, dark", "high", 0.9, -0.4),
                                    Condition("p_blocked", "p_blocked", "typical", 0.1, 0.2)),
         "strategy_conditions": (Condition("topic_01", "rain", "low", 0.0, 0.3),),
         "decision": CONTINUE, "reasons": ()}
    return {**a, **over}


def test_statements_familiar_and_suitable():
    assert statements(fields(), TH) == (
        "Familiar: 4 similar past experiences; the classifier was right on 80.0 % of them.",
        "Suitable: expected accuracy 83.4 %, at or above the 70.0 % required.",
        'Strategy: 5 "chase" (probability 0.62).',
        "Why this expected accuracy: night, dark is high (lowers expected accuracy); "
        "p_blocked (raises expected accuracy).",
        "Why this strategy: rain is low (raises this strategy).",
        "Decision: continue normal operation.")


def test_statements_unfamiliar_and_not_suitable():
    out = statements(fields(familiar=False, similar_count=1, historical_accuracy=None, expected_accuracy=0.55,
                            suitable=False, performance_conditions=(), strategy_conditions=(),
                            decision=OVERRIDE, reasons=("unfamiliar",)), TH)
    assert out == (
        "Unfamiliar: 1 similar past experiences (at least 2 needed); "
        "the machine has not been trained on inputs like this.",
        "Not suitable: expected accuracy 55.0 %, below the 70.0 % required.",
        'Strategy: 5 "chase" (probability 0.62).',
        "Decision: manual override recommended (unfamiliar).")
    both = statements(fields(decision=OVERRIDE, reasons=("unfamiliar", "low expected performance")), TH)
    assert both[-1] == "Decision: manual override recommended (unfamiliar, low expected performance)."
    assert statements(fields(historical_accuracy=None), TH)[0] == "Familiar: 4 similar past experiences."


def test_conditions_top_by_abs_shap_ties_in_feature_order_zeros_dropped():
    shap_row = np.array([0.1, -0.5, 0.0, 0.3, -0.3])
    names = ["f0", "f1", "f2", "f3", "f4"]
    out = conditions(shap_row, np.arange(5.0), np.array([0, 1, 0, -1, 0]), names, {"f1": "one"}, top=3)
    assert [(c.feature, c.name, c.expression, c.value, c.shap) for c in out] == [
        ("f1", "one", "high", 1.0, -0.5), ("f3", "f3", "low", 3.0, 0.3), ("f4", "f4", "typical", 4.0, -0.3)]
    assert [c.effect for c in out] == ["lowers", "raises", "lowers"]
    assert [c.feature for c in conditions(shap_row, np.zeros(5), np.zeros(5), names, {}, top=5)] == [
        "f1", "f3", "f4", "f0"]                                   # f2's zero is no condition


# ---------------------------------------------------------------------------------- assessment
def test_assess_batch_agrees_with_the_predictors_and_thresholds(model, frames, batch):
    xs = feat.build("topics", frames["topics"])
    xp = perf_matrix(frames, model.prior_accuracy)
    expected = model.performance.calibrated(xp)
    raw = model.performance.proba(xp)[:, 1]
    sp = model.strategy.proba(xs)
    assert len(batch) == 40
    assert len(set(raw)) > len(set(expected))     # the raw score keeps what the calibration's steps tie
    for i, a in enumerate(batch):
        assert a.competency_score == raw[i]       # what failure prediction ranks on, before calibration
        assert a.similar_count == frames["count"][i]
        assert a.familiar == (frames["count"][i] >= 2)
        assert a.expected_accuracy == expected[i]
        assert a.suitable == (expected[i] >= 0.7)
        assert a.strategy == model.strategy.classes[int(np.argmax(sp[i]))]
        assert a.strategy_label == STRATEGY_NAMES[a.strategy]
        assert a.strategy_probability == sp[i].max()
        assert a.historical_accuracy == (None if frames["count"][i] == 0 else frames["hist"][i])
        assert a.statements[-1].startswith(f"Decision: {a.decision}")
        assert a.statements[0].startswith("Familiar" if a.familiar else "Unfamiliar")
    # The sample exercises every branch of the analyzer.
    assert {a.decision for a in batch} == {CONTINUE, OVERRIDE}
    assert {a.reasons for a in batch} == {(), ("unfamiliar",), ("low expected performance",),
                                          ("unfamiliar", "low expected performance")}
    # The model has learnt the rule: frames with a big topic 0 are expected to go wrong. Frame 0 has
    # no similar experience either, so both reasons hold, in the analyzer's order.
    assert batch[0].expected_accuracy < 0.5 and batch[0].strategy == 2
    assert (batch[0].decision, batch[0].reasons) == (OVERRIDE, ("unfamiliar", "low expected performance"))
    for i in range(0, 40, 6):                                   # 0 similar experiences: never passed
        assert batch[i].decision == OVERRIDE and batch[i].reasons[0] == "unfamiliar"


def test_conditions_are_the_top_abs_shap_features(model, frames, batch):
    xs = feat.build("topics", frames["topics"])
    xp = perf_matrix(frames, model.prior_accuracy)
    shap_p = Explainer(model.performance).values(xp)
    s_idx = np.argmax(model.strategy.proba(xs), axis=1)
    shap_s = Explainer(model.strategy).values(xs, s_idx)
    names_p = model.performance.feature_names
    for i, a in enumerate(batch):
        np.testing.assert_allclose(a.performance_shap, shap_p[i], atol=1e-12)
        np.testing.assert_allclose(a.strategy_shap, shap_s[i], atol=1e-12)
        top = [names_p[j] for j in np.argsort(-np.abs(shap_p[i]), kind="stable")[:3]]
        assert [c.feature for c in a.performance_conditions] == top
        mags = [abs(c.shap) for c in a.performance_conditions]
        assert mags == sorted(mags, reverse=True) and len(a.strategy_conditions) == 3
        for c in a.performance_conditions:
            j = names_p.index(c.feature)
            assert c.value == xp[i, j] and c.shap == shap_p[i, j]
            assert c.name == TOPIC_NAMES.get(c.feature, c.feature)
            if j >= K:
                assert c.expression == "typical"                # only topics are high / low


def test_a_topic_far_above_its_mean_is_high(model, batch):
    assert model.topic_stats.mean[0] + 2 * model.topic_stats.std[0] < 0.97
    a = batch[0]                                                # topic 0 at 0.97, the others at 0.01
    top = {c.feature: c for c in a.strategy_conditions + a.performance_conditions}
    assert top["topic_00"].expression == "high" and top["topic_00"].name == "night, dark"
    assert all(c.expression == "typical" for c in top.values() if c.feature != "topic_00")
    assert any("night, dark is high" in s for s in a.statements)


def test_assess_one_frame_equals_the_batch_row(model, frames, batch):
    for i in (0, 7):
        one = FrameEvidence(frames["topics"][i], float(frames["p"][i]), int(frames["count"][i]),
                            float(frames["hist"][i]), ENCODER)
        assert assess(one, model) == batch[i]                  # alone, as in a batch of 40
    with pytest.raises(ValueError, match="one frame"):
        assess(evidence(frames, slice(0, 2)), model)


def test_wrong_encoder_version_names_both(model, frames):
    with pytest.raises(ValueError, match="'enc-v0'.*'enc-v1'"):
        assess_batch(evidence(frames, encoder="enc-v0"), model)


def test_wrong_topic_length(model, frames):
    ev = FrameEvidence(np.full((3, K + 1), 0.2), frames["p"][:3], frames["count"][:3], frames["hist"][:3], ENCODER)
    with pytest.raises(ValueError, match=f"length {K + 1}.*fitted on {K} topics"):
        assess_batch(ev, model)


def test_mismatched_evidence_lengths(model, frames):
    ev = FrameEvidence(frames["topics"][:3], frames["p"][:3], frames["count"][:2], frames["hist"][:3], ENCODER)
    with pytest.raises(ValueError, match="3 topic vectors but 2 similar counts"):
        assess_batch(ev, model)


def test_unknown_strategy_is_named(model, frames, batch):
    assert batch[0].strategy == 2
    partial = dataclasses.replace(model, strategy_names={k: v for k, v in STRATEGY_NAMES.items() if k != 2})
    with pytest.raises(ValueError, match=r"strategy ids \[2\] are unknown.*\[5, 7, 9\]"):
        assess_batch(evidence(frames), partial)


def test_manifest_round_trip(model, frames, batch, tmp_path):
    model.strategy.save(tmp_path / "strategy.joblib")
    model.performance.save(tmp_path / "performance.joblib")
    path = model.save_manifest(tmp_path / "competency.json", "strategy.joblib", "performance.joblib",
                               extra={"note": "test"})
    doc = json.loads(path.read_text())
    assert doc["schema"] == MANIFEST_SCHEMA and doc["note"] == "test"
    loaded = CompetencyModel.load(path)
    assert loaded.strategy_names == STRATEGY_NAMES                     # int keys again
    assert loaded.topic_names == TOPIC_NAMES and loaded.thresholds == TH
    assert (loaded.encoder_version, loaded.prior_accuracy, loaded.performance_features, loaded.top_conditions) == (
        ENCODER, model.prior_accuracy, PERF_FEATURES, 3)
    np.testing.assert_array_equal(loaded.topic_stats.std, model.topic_stats.std)
    assert loaded.strategy_explainer is not None and loaded.performance_explainer is not None
    assert assess_batch(evidence(frames), loaded) == batch


@pytest.mark.parametrize("field, value", [("schema", "caml.competency_predictor"), ("version", 2)])
def test_manifest_of_another_schema_is_refused(model, tmp_path, field, value):
    path = model.save_manifest(tmp_path / "competency.json", "s.joblib", "p.joblib")
    doc = json.loads(path.read_text())
    doc[field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match=r"competency.json: expected caml.competency_model v1"):
        CompetencyModel.load(path)
    with pytest.raises(ArtifactError, match="nothing.json.*not found"):
        CompetencyModel.load(tmp_path / "nothing.json")


# ------------------------------------------------------------------------------------------ SHAP
def test_tree_shap_sums_to_the_log_odds(model, frames):
    xp = perf_matrix(frames, model.prior_accuracy)
    values = Explainer(model.performance).values(xp)
    base = shap.TreeExplainer(model.performance.model).expected_value
    assert values.shape == (40, len(model.performance.feature_names)) and np.ndim(base) in (0, 1)
    margin = model.performance.model.decision_function(xp)
    np.testing.assert_allclose(values.sum(axis=1) + np.ravel(base)[-1], margin, rtol=0, atol=1e-6)
    assert np.abs(values).max() > 0.1                                   # not trivially zero


def test_multiclass_tree_shap_explains_the_class_asked(model, frames):
    xs = feat.build("topics", frames["topics"])
    ex = Explainer(model.strategy)
    base = np.asarray(shap.TreeExplainer(model.strategy.model).expected_value)
    margin = model.strategy.model.decision_function(xs)                # (n, 4) raw class scores
    for j in range(4):
        np.testing.assert_allclose(ex.values(xs, j).sum(axis=1) + base[j], margin[:, j], rtol=0, atol=1e-6)
    rows = np.arange(40) % 4
    np.testing.assert_array_equal(ex.values(xs, rows)[5], ex.values(xs, 1)[5])
    np.testing.assert_array_equal(ex.values(xs), ex.values(xs, np.argmax(margin, axis=1)))   # default: predicted
    with pytest.raises(ValueError, match="out of range 0…3"):
        ex.values(xs, 4)


def test_mlp_explainer_needs_a_background_and_is_additive(model, train, frames):
    xp_train = perf_matrix(train, model.prior_accuracy)
    mlp = make_model("mlp", TreeModelParams(), MLPParams(hidden=(8,), epochs=3, dropout=0.0), 0)
    pred = Predictor("mlp", mlp.fit(xp_train, train["correct"]), model.performance.feature_names, [0, 1])
    with pytest.raises(ValueError, match="needs a background"):
        Explainer(pred)
    xp = perf_matrix(frames, model.prior_accuracy)[:5]
    bg = xp_train[:50]
    a = Explainer(pred, bg).values(xp)
    b = Explainer(pred, bg).values(xp)
    assert a.shape == (5, len(pred.feature_names))                      # one column: class 1's log-odds
    np.testing.assert_array_equal(a, b)                                 # DeepLIFT: no sampling
    assert np.abs(a).max() > 0
    # additive: each row's values sum to its log-odds minus the background's mean log-odds
    import torch
    with torch.no_grad():
        z = pred.model.module_(torch.as_tensor(np.vstack([xp, bg]), dtype=torch.float32)).numpy()
    log_odds = z[:, 1] - z[:, 0]
    np.testing.assert_allclose(a.sum(axis=1), log_odds[:5] - log_odds[5:].mean(), atol=1e-4)


def test_the_familiarity_verdict_makes_a_frame_with_similar_experiences_unfamiliar(model, frames):
    ev = evidence(frames)
    n = len(frames["count"])
    base = assess_batch(ev, model)
    i = next(j for j, a in enumerate(base) if a.familiar)        # a frame the similar count calls familiar
    verdict = np.ones(n, bool)
    verdict[i] = False
    flagged = assess_batch(dataclasses.replace(ev, novelty_familiar=verdict), model)
    assert not flagged[i].familiar and "unfamiliar" in flagged[i].reasons and flagged[i].decision == OVERRIDE
    # the others are untouched, and "no verdict" (None) is the similar count alone
    others = [j for j in range(n) if j != i]
    assert [flagged[j].to_dict() for j in others] == [base[j].to_dict() for j in others]
    with pytest.raises(ValueError, match="familiarity verdicts"):
        assess_batch(dataclasses.replace(ev, novelty_familiar=verdict[:-1]), model)


def test_a_calibration_by_familiarity_maps_each_frame_with_its_own_verdict(model, train, frames):
    """The analyzer's verdict (similar count and the familiarity score) picks the calibration map: the
    familiar frames get the familiar map, the others the unfamiliar one (here a map 0.3 lower)."""
    xp_train = perf_matrix(train, model.prior_accuracy)[450:]
    raw = model.performance.proba(xp_train)[:, 1]
    fam = Calibration.fit("isotonic", raw, train["correct"][450:])
    by_fam = dataclasses.replace(fam, unfamiliar=dataclasses.replace(
        fam, knots_y=list(np.clip(np.asarray(fam.knots_y) - 0.3, 0, 1))))
    shifted = dataclasses.replace(model, performance=dataclasses.replace(model.performance, calibration=by_fam))
    verdict = np.arange(40) % 3 != 0
    got = assess_batch(dataclasses.replace(evidence(frames), novelty_familiar=verdict), shifted)
    familiar = (frames["count"] >= TH.min_similar) & verdict
    xp = perf_matrix(frames, model.prior_accuracy)
    want = np.where(familiar, model.performance.calibrated(xp), by_fam.unfamiliar(model.performance.proba(xp)[:, 1]))
    assert [a.familiar for a in got] == familiar.tolist() and 0 < familiar.sum() < 40
    np.testing.assert_array_equal([a.expected_accuracy for a in got], want)


def test_a_predictor_on_deep_knn_reads_each_frames_score_from_the_evidence(model, train, frames):
    """The deep-KNN feature set: assess_batch builds the same matrix the stage fitted on, from the
    evidence's ``knn``, and refuses evidence without it."""
    knn_set = "topics_p_blocked_knn"
    rng = np.random.default_rng(5)
    knn_train = -np.abs(rng.normal(0.02, 0.01, len(train["p"])))
    xp = feat.build(knn_set, train["topics"], train["p"], n_topics=K, knn=knn_train)
    m = make_model("hgb", TreeModelParams(max_iter=20), MLPParams(), 0).fit(xp, train["correct"])
    perf = Predictor("hgb", m, feat.feature_names(knn_set, K), [0, 1], Calibration())
    # its own explainer, not the fixture's (attached by earlier tests for the other feature set)
    with_knn = dataclasses.replace(model, performance=perf, performance_features=knn_set, performance_explainer=None)
    knn = -np.abs(rng.normal(0.02, 0.01, 40))
    got = assess_batch(dataclasses.replace(evidence(frames), knn=knn), with_knn)
    want = perf.calibrated(feat.build(knn_set, frames["topics"], frames["p"], n_topics=K, knn=knn))
    np.testing.assert_array_equal([a.expected_accuracy for a in got], want)
    with pytest.raises(ValueError, match="needs the knn score"):
        assess_batch(evidence(frames), with_knn)
