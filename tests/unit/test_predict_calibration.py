"""The calibration map per familiarity verdict (:class:`stages.predict.models.Calibration` with
``unfamiliar``) or per familiarity tier (``tier_maps`` too) and its choice by path cross-validation
(:mod:`stages.predict.calibration`), on a constructed shift: familiar frames are right with probability
= score, unfamiliar ones 0.35 less (and, with ``tier_drop``, familiar ones under the median familiarity
score that much less)."""
import dataclasses
import json

import numpy as np
import pytest
from sklearn.isotonic import IsotonicRegression
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import GroupKFold

from stages.predict import calibration, risk
from stages.predict.models import MIN_GROUP_ROWS, Calibration, Predictor, header_path, make_model
from stages.params import MLPParams, TreeModelParams

SHIFT = 0.35


def world(n: int, seed: int, verdict_tells: bool = True, tier_drop: float = 0.0) -> dict:
    """Scores, outcomes, verdicts, familiarity scores (uniform), two roles (calibrate: mostly familiar;
    shift: mostly not) and 20-frame paths. ``verdict_tells``: the verdict marks the frames whose
    accuracy is lower; else it is noise. ``tier_drop``: how much less often a familiar frame whose
    familiarity score is under 0.5 is right."""
    rng = np.random.default_rng(seed)
    score = rng.uniform(0.4, 1.0, n)
    role = np.where(np.arange(n) < n // 2, "calibrate", "shift")
    shifted = np.where(role == "calibrate", rng.uniform(size=n) < 0.05, rng.uniform(size=n) < 0.7)
    familiarity = rng.uniform(size=n)
    familiar = ~shifted if verdict_tells else rng.uniform(size=n) < 0.6
    drop = SHIFT * shifted + tier_drop * (familiar & (familiarity < 0.5))
    correct = rng.uniform(size=n) < np.clip(score - drop, 0, 1)
    return {"score": score, "correct": correct, "familiar": familiar, "familiarity": familiarity, "role": role,
            "groups": np.arange(n) // 20}


def test_by_familiarity_is_one_map_per_verdict_as_the_library_fits_it():
    d = world(4000, 0)
    cal = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"])
    assert cal.by_familiarity and not cal.unfamiliar.by_familiarity
    grid = np.linspace(0.3, 1.0, 57)
    for flag, m in ((True, d["familiar"]), (False, ~d["familiar"])):
        iso = IsotonicRegression(out_of_bounds="clip", y_min=0.0, y_max=1.0).fit(d["score"][m], d["correct"][m])
        np.testing.assert_allclose(cal(grid, np.full(len(grid), flag)), iso.predict(grid), atol=1e-12)
    # one verdict per row: rows pick their own map
    mixed = np.arange(len(grid)) % 2 == 0
    np.testing.assert_array_equal(cal(grid, mixed), np.where(mixed, cal(grid, True), cal(grid, False)))
    # the maps learned the shift: at score 0.8 the unfamiliar frames' accuracy is ~0.35 lower
    assert cal([0.8], [True])[0] - cal([0.8], [False])[0] == pytest.approx(SHIFT, abs=0.1)


def test_sigmoid_by_familiarity_matches_logistic_regression_per_verdict():
    d = world(3000, 1)
    cal = Calibration.fit("sigmoid", d["score"], d["correct"], d["familiar"])
    for sub, m in ((cal, d["familiar"]), (cal.unfamiliar, ~d["familiar"])):
        lr = LogisticRegression(C=1e6).fit(d["score"][m][:, None], d["correct"][m].astype(int))
        assert (sub.a, sub.b) == pytest.approx((lr.coef_[0, 0], lr.intercept_[0]), rel=1e-6)


def test_a_map_by_familiarity_refuses_to_guess_the_verdict():
    d = world(400, 2)
    cal = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"])
    with pytest.raises(ValueError, match="by familiarity: pass each frame's familiarity verdict"):
        cal([0.5, 0.9])
    pooled = Calibration.fit("isotonic", d["score"], d["correct"])
    np.testing.assert_array_equal(pooled([0.5, 0.9], [True, False]), pooled([0.5, 0.9]))   # ignored
    with pytest.raises(ValueError, match="3 familiarity verdicts for 400 scores"):
        Calibration.fit("isotonic", d["score"], d["correct"], np.ones(3, bool))


def test_a_verdict_with_too_few_rows_gets_the_pooled_map():
    d = world(400, 3)
    few = np.zeros(400, bool)
    few[:MIN_GROUP_ROWS - 1] = True                 # familiar: too few rows for a map of their own
    cal = Calibration.fit("isotonic", d["score"], d["correct"], few)
    pooled = Calibration.fit("isotonic", d["score"], d["correct"])
    assert dataclasses.replace(cal, unfamiliar=None) == pooled
    assert cal.unfamiliar == Calibration.fit("isotonic", d["score"][~few], d["correct"][~few])


def test_the_map_survives_the_predictors_json_header(tmp_path):
    d = world(600, 4)
    X = np.c_[d["score"], d["score"] ** 2]
    model = make_model("hgb", TreeModelParams(max_iter=20), MLPParams(), 0).fit(X, d["correct"])
    cal = Calibration.fit("isotonic", model.predict_proba(X)[:, 1], d["correct"], d["familiar"])
    pred = Predictor("hgb", model, ["s", "s2"], [False, True], cal)
    loaded = Predictor.load(pred.save(tmp_path / "perf.joblib"))
    assert loaded.calibration == cal and isinstance(loaded.calibration.unfamiliar, Calibration)
    np.testing.assert_array_equal(loaded.calibrated(X, d["familiar"]), pred.calibrated(X, d["familiar"]))
    assert not np.array_equal(pred.calibrated(X, True), pred.calibrated(X, False))
    # a pooled map's header keeps the format it always had: the same keys, no "unfamiliar"
    pooled = Predictor("hgb", model, ["s", "s2"], [False, True], Calibration.fit("isotonic", d["score"], d["correct"]))
    header = json.loads(header_path(pooled.save(tmp_path / "pooled.joblib")).read_text())
    assert sorted(header["calibration"]) == ["a", "b", "knots_x", "knots_y", "method"]
    assert Predictor.load(tmp_path / "pooled.joblib").calibration == pooled.calibration


def test_cross_validated_ece_is_the_out_of_fold_ece_per_role():
    d = world(1200, 5)
    got = calibration.cross_validated_ece("familiarity", "isotonic", d["score"], d["correct"], d["familiar"],
                                          d["familiarity"], d["role"], d["groups"], 4)
    pred = np.empty(1200)
    for tr, te in GroupKFold(n_splits=4).split(d["score"], groups=d["groups"]):
        for flag in (True, False):
            a, b = tr[d["familiar"][tr] == flag], te[d["familiar"][te] == flag]
            iso = IsotonicRegression(out_of_bounds="clip", y_min=0.0, y_max=1.0).fit(d["score"][a], d["correct"][a])
            pred[b] = iso.predict(d["score"][b])
    for r in ("calibrate", "shift"):
        m = d["role"] == r
        assert got[r] == pytest.approx(risk.expected_calibration_error(d["correct"][m], pred[m]), abs=1e-12)
    assert got["mean"] == pytest.approx((got["calibrate"] + got["shift"]) / 2)
    for bad in ("by_world", "familiarity_tiers", "familiarity_tiers_1", "familiarity_tiers_x"):
        with pytest.raises(ValueError, match="calibration_by must be one of pooled, familiarity, familiarity_tiers"):
            calibration.cross_validated_ece(bad, "isotonic", d["score"], d["correct"], d["familiar"],
                                            d["familiarity"], d["role"], d["groups"], 4)


def test_choose_takes_the_verdict_where_it_tells_the_worlds_apart_and_it_buys_nothing_where_it_is_noise():
    d = world(4000, 6)
    chosen, record = calibration.choose_calibration("isotonic", d["score"], d["correct"], d["familiar"],
                                                    d["familiarity"], d["role"], d["groups"], 5,
                                                    calibration.rule_names((2,)), "path_cv")
    assert chosen == "familiarity"                     # the tiers split on noise: they cost, not buy
    assert record["familiarity_tiers_2"]["mean"] > record["familiarity"]["mean"]
    assert record["familiarity"]["mean"] < record["pooled"]["mean"] - 0.03
    assert record["accuracy"]["shift"]["unfamiliar"] < record["accuracy"]["shift"]["familiar"] - 0.2
    noise = world(4000, 6, verdict_tells=False)
    _, record = calibration.choose_calibration("isotonic", noise["score"], noise["correct"], noise["familiar"],
                                               noise["familiarity"], noise["role"], noise["groups"], 5)
    assert abs(record["familiarity"]["mean"] - record["pooled"]["mean"]) < 0.005, record


def test_choose_keeps_the_pooled_map_on_a_tie():
    d = world(1000, 8)
    everyone = np.ones(1000, bool)       # one verdict for all: the per-verdict map is the pooled one,
    same = np.zeros(1000)                # one score for all: no frame is under the median, no low tier
    isotonic_rules = ("pooled", "familiarity", "familiarity_tiers_2")   # the logistic map is another map
    for criterion in ("transfer", "path_cv"):
        chosen, record = calibration.choose_calibration("isotonic", d["score"], d["correct"], everyone, same,
                                                        d["role"], d["groups"], 5, isotonic_rules, criterion)
        assert record["familiarity"]["mean"] == record["familiarity_tiers_2"]["mean"] == record["pooled"]["mean"]
        assert chosen == "pooled"


def test_choose_keeps_the_pooled_map_when_there_are_too_few_paths():
    d = world(40, 7)
    assert calibration.choose_calibration("isotonic", d["score"], d["correct"], d["familiar"], d["familiarity"],
                                          d["role"], np.zeros(40, int), 5) == ("pooled", {})


def test_the_stage_fits_and_chooses_its_calibration_on_the_calibration_roles_only():
    """``fit_performance`` with every holdout and test frame's outcome and verdict scrambled: the same
    maps, the same rule and the same cross-validated record (no report frame is read by them)."""
    from stages.params import PerformancePredictorParams
    from stages.predict.obstacles.performance_predictor import fit_performance

    rng = np.random.default_rng(9)
    n = 2400
    role = np.array(["fit"] * 1200 + ["calibrate"] * 300 + ["shift"] * 300 + ["holdout"] * 300 + ["test"] * 300)
    groups = np.arange(n) // 20
    familiar = np.where(np.isin(role, ("shift", "test")), rng.uniform(size=n) < 0.3, rng.uniform(size=n) < 0.95)
    familiarity = rng.normal(size=n)
    x = rng.normal(size=(n, 3))
    correct = rng.uniform(size=n) < 1 / (1 + np.exp(-(1.5 + x[:, 0] - 1.2 * ~familiar)))
    x_sets = {f: np.c_[x, familiar] for f in ("topics", "topics_p_blocked", "topics_p_blocked_familiarity",
                                              "topics_p_blocked_similarity")}
    pp = PerformancePredictorParams(model="hgb", tree=TreeModelParams(max_iter=20), features="topics_p_blocked",
                                    source="fit", calibration_by="auto")
    calib = np.isin(role, pp.calibration_roles)

    def run(correct, familiar, familiarity):
        return fit_performance(x_sets, correct, role == "fit", np.isin(role, pp.unseen_roles),
                               np.isin(role, pp.choose_roles), calib, groups, familiar, familiarity, role, pp, 0,
                               None)

    report = np.isin(role, ("holdout", "test"))
    a = run(correct, familiar, familiarity)
    b = run(np.where(report, rng.uniform(size=n) < 0.5, correct), np.where(report, ~familiar, familiar),
            np.where(report, rng.normal(size=n) * 10, familiarity))
    assert a.calibration_by == b.calibration_by and a.calibration_cv == b.calibration_cv
    assert set(a.calibration_cv["accuracy"]) == {"calibrate", "shift"}
    assert all(a.predictors[k].calibration == b.predictors[k].calibration for k in a.predictors)


def test_tiers_split_each_verdicts_frames_by_their_score_each_as_the_library_fits_it():
    d = world(4000, 10, tier_drop=0.25)
    cal = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"], d["familiarity"], tiers=2)
    assert cal.by_tiers and cal.unfamiliar.by_tiers
    grid = np.linspace(0.3, 1.0, 57)
    for side, verdict in ((cal, d["familiar"]), (cal.unfamiliar, ~d["familiar"])):
        assert side.tier_cuts == pytest.approx([np.median(d["familiarity"][verdict])])
        for probe in (0.05, 0.95):
            tier = verdict & ((d["familiarity"] >= side.tier_cuts[0]) == (probe >= side.tier_cuts[0]))
            iso = IsotonicRegression(out_of_bounds="clip", y_min=0.0, y_max=1.0).fit(d["score"][tier],
                                                                                      d["correct"][tier])
            flag = side is cal
            np.testing.assert_allclose(cal(grid, np.full(len(grid), flag), np.full(len(grid), probe)),
                                       iso.predict(grid), atol=1e-12)
    # the low familiar tier learned its drop: a frame that only just passes the verdict is mapped lower
    assert cal([0.8], [True], [0.9])[0] - cal([0.8], [True], [0.1])[0] == pytest.approx(0.25, abs=0.1)
    # three tiers: cuts at the thirds, a frame at a cut goes to the tier above
    three = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"], d["familiarity"], tiers=3)
    assert three.tier_cuts == pytest.approx(np.quantile(d["familiarity"][d["familiar"]], [1 / 3, 2 / 3]).tolist())
    at_cut = three(grid, np.ones(len(grid), bool), np.full(len(grid), three.tier_cuts[0]))
    np.testing.assert_array_equal(at_cut, three.tier_maps[1]._map(grid))
    with pytest.raises(ValueError, match="by familiarity tiers: pass each frame's familiarity score"):
        cal([0.5], [True])
    with pytest.raises(ValueError, match="needs a finite familiarity score"):
        Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"], np.full(4000, np.nan), tiers=2)


def test_a_tier_with_too_few_rows_keeps_its_verdicts_map():
    d = world(400, 12)
    same = np.zeros(400)                  # one score for all: every frame at the cut, the lower tier empty
    cal = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"], same, tiers=2)
    verdict = Calibration.fit("isotonic", d["score"], d["correct"], d["familiar"])
    np.testing.assert_array_equal(cal(d["score"], d["familiar"], same), verdict(d["score"], d["familiar"]))
    assert cal.tier_maps[0] == dataclasses.replace(verdict, unfamiliar=None)


def test_choose_takes_the_tiers_where_the_score_tells_the_familiar_frames_apart(tmp_path):
    d = world(4000, 11, tier_drop=0.25)
    chosen, record = calibration.choose_calibration("isotonic", d["score"], d["correct"], d["familiar"],
                                                    d["familiarity"], d["role"], d["groups"], 5,
                                                    calibration.rule_names((2, 3)), "path_cv")
    assert set(record) == {"pooled", "familiarity", "familiarity_tiers_2", "familiarity_tiers_3",
                           "familiarity_logistic", "accuracy", "criterion"}
    assert chosen == "familiarity_tiers_2"               # the drop is at the median: two tiers see it
    assert record["familiarity_tiers_2"]["mean"] < record["familiarity"]["mean"] < record["pooled"]["mean"]
    # the tiers survive the predictor's JSON header
    X = np.c_[d["score"], d["score"] ** 2]
    model = make_model("hgb", TreeModelParams(max_iter=20), MLPParams(), 0).fit(X, d["correct"])
    cal = calibration.fit_rule("familiarity_tiers_3", "isotonic", model.predict_proba(X)[:, 1], d["correct"],
                               d["familiar"], d["familiarity"])
    pred = Predictor("hgb", model, ["s", "s2"], [False, True], cal)
    loaded = Predictor.load(pred.save(tmp_path / "perf.joblib"))
    assert loaded.calibration == cal and all(isinstance(m, Calibration) for m in loaded.calibration.tier_maps)
    assert len(loaded.calibration.unfamiliar.tier_maps) == 3
    np.testing.assert_array_equal(loaded.calibrated(X, d["familiar"], d["familiarity"]),
                                  pred.calibrated(X, d["familiar"], d["familiarity"]))
    # a map by verdict keeps its header format: no tier keys
    verdict = Predictor("hgb", model, ["s", "s2"], [False, True],
                        calibration.fit_rule("familiarity", "isotonic", d["score"], d["correct"], d["familiar"],
                                             d["familiarity"]))
    header = json.loads(header_path(verdict.save(tmp_path / "verdict.joblib")).read_text())
    assert sorted(header["calibration"]) == ["a", "b", "knots_x", "knots_y", "method", "unfamiliar"]


def familiarity_world(n: int, seed: int) -> dict:
    """Accuracy falls with the familiarity score f, as logit(P(right)) = logit(score) + 1.5·f; the train
    world (calibrate) spans f in [0, 1], the shift world [−1.5, 0], so a map fitted on one role must
    carry to familiarity scores it never saw."""
    rng = np.random.default_rng(seed)
    score = rng.uniform(0.5, 0.99, n)
    role = np.where(np.arange(n) < n // 2, "calibrate", "shift")
    familiarity = np.where(role == "calibrate", rng.uniform(0, 1, n), rng.uniform(-1.5, 0, n))
    p = 1 / (1 + np.exp(-(np.log(score / (1 - score)) + 1.5 * familiarity)))
    return {"score": score, "correct": rng.uniform(size=n) < p, "familiar": familiarity > 0,
            "familiarity": familiarity, "role": role, "groups": np.arange(n) // 20}


def test_the_logistic_map_is_the_librarys_logistic_regression_of_logit_score_and_familiarity(tmp_path):
    d = familiarity_world(3000, 13)
    cal = calibration.fit_rule("familiarity_logistic", "isotonic", d["score"], d["correct"], d["familiar"],
                               d["familiarity"])
    ls = np.log(d["score"] / (1 - d["score"]))
    X = np.c_[ls, d["familiarity"], ls * d["familiarity"]]
    lr = LogisticRegression(C=1e6, max_iter=5000).fit(X, d["correct"].astype(int))
    np.testing.assert_allclose(cal(d["score"], d["familiar"], d["familiarity"]), lr.predict_proba(X)[:, 1],
                               atol=1e-9)
    assert cal.coef[:2] == pytest.approx([1.0, 1.5], abs=0.3)          # the world's own law, recovered
    # the verdict plays no part; the familiarity score does
    np.testing.assert_array_equal(cal(d["score"], ~d["familiar"], d["familiarity"]),
                                  cal(d["score"], d["familiar"], d["familiarity"]))
    with pytest.raises(ValueError, match="by familiarity score: pass each frame's familiarity score"):
        cal([0.5], [True])
    with pytest.raises(ValueError, match="needs right and wrong rows"):
        Calibration.fit_familiarity_logistic(d["score"][:50], np.ones(50, bool), d["familiarity"][:50])
    # the one-thing ablation: the familiarity score removed, logistic in logit(score) alone
    alone = Calibration.fit_familiarity_logistic(d["score"], d["correct"], None)
    lr1 = LogisticRegression(C=1e6, max_iter=5000).fit(ls[:, None], d["correct"].astype(int))
    np.testing.assert_allclose(alone(d["score"]), lr1.predict_proba(ls[:, None])[:, 1], atol=1e-9)
    # the map survives the predictor's JSON header; other maps' headers carry no coef key
    model = make_model("hgb", TreeModelParams(max_iter=10), MLPParams(), 0).fit(d["score"][:, None], d["correct"])
    loaded = Predictor.load(Predictor("hgb", model, ["s"], [False, True], cal).save(tmp_path / "perf.joblib"))
    assert loaded.calibration == cal
    assert "coef" not in Calibration.fit("isotonic", d["score"], d["correct"]).to_dict()


def test_transfer_chooses_the_map_that_carries_to_an_unseen_familiarity_range_path_cv_need_not():
    d = familiarity_world(6000, 14)
    args = ("isotonic", d["score"], d["correct"], d["familiar"], d["familiarity"], d["role"], d["groups"], 5,
            calibration.rule_names((2, 3)))
    chosen, record = calibration.choose_calibration(*args, criterion="transfer")
    assert record["criterion"] == "transfer" and chosen == "familiarity_logistic"
    for rule in ("pooled", "familiarity", "familiarity_tiers_2", "familiarity_tiers_3"):
        # isotonic maps hold their edge value past the familiarity range they were fitted on
        assert record[rule]["transfer"]["mean"] > record["familiarity_logistic"]["transfer"]["mean"] + 0.02, record
    # each role under the map of the other alone, by hand
    for held in ("calibrate", "shift"):
        h, t = d["role"] == held, d["role"] != held
        cal = Calibration.fit_familiarity_logistic(d["score"][t], d["correct"][t], d["familiarity"][t])
        ece = risk.expected_calibration_error(d["correct"][h], cal(d["score"][h], None, d["familiarity"][h]))
        assert record["familiarity_logistic"]["transfer"][held] == pytest.approx(ece, abs=1e-4)
    # path CV records the same figures, transfer's too; only the criterion that chooses differs
    _, cv = calibration.choose_calibration(*args, criterion="path_cv")
    assert cv["criterion"] == "path_cv"
    assert {r: cv[r] for r in cv if r != "criterion"} == {r: record[r] for r in record if r != "criterion"}
    with pytest.raises(ValueError, match="calibration_choice must be one of transfer, path_cv, got 'both'"):
        calibration.choose_calibration(*args, criterion="both")
    # one role: nothing to transfer to, path CV
    one = d["role"] == "calibrate"
    _, rec = calibration.choose_calibration("isotonic", *(d[k][one] for k in ("score", "correct", "familiar",
                                                                              "familiarity", "role", "groups")), 5)
    assert rec["criterion"] == "path_cv"
