"""The familiarity report: which frames each task compares; no report task reads a choose role."""
import numpy as np
import pandas as pd
import pytest

from stages.encode import familiarity_report as report
from stages.record.roles import CHOOSE_ROLES, REPORT_ROLES


def _meta():
    rows = []
    for role, world, prop, fault, mode in [("holdout", "train", "day", False, "none"), ("holdout", "train", "snow", False, "none"),
                                           ("calibrate", "train", "day", False, "none"),
                                           ("test", "test", "day", False, "none"), ("test", "test", "snow", False, "none"),
                                           ("shift", "shift", "day", False, "none"),
                                           ("fault_calibrate", "train", "day", True, "black"),
                                           ("fault_holdout", "train", "day", True, "black"),
                                           ("fault_holdout", "train", "day", False, "none"),
                                           ("fault_holdout", "train", "day", True, "smeared"),
                                           ("fault_test", "test", "day", True, "sky")]:
        for step in range(3):
            rows.append({"role": role, "world": world, "path": len(rows) // 3, "step": step, "property": prop,
                         "fault": fault, "fault_mode": mode})
    return pd.DataFrame(rows)


def test_report_tasks_read_report_roles_only_and_choose_tasks_choose_roles_only():
    meta = _meta()
    rep, choose = report.task_masks(meta)
    role = meta["role"].to_numpy()
    for name, (i, o) in rep.items():
        assert set(role[i | o]) <= set(REPORT_ROLES), name
    for name, (i, o) in choose.items():
        assert set(role[i | o]) <= set(CHOOSE_ROLES), name
    assert {"test_vs_holdout", "fault_vs_holdout", "fault_black_vs_holdout", "fault_smeared_vs_holdout",
            "fault_sky_vs_test", "test_own_ground_vs_holdout", "test_snow_vs_holdout_snow"} <= set(rep)
    i, o = rep["fault_vs_holdout"]
    assert meta["fault"][o].all()                           # the broken frames, not the episode's healthy ones


def test_detection_and_window_report_on_a_score_that_separates_worlds():
    meta = _meta()
    fam = np.where(meta["role"].isin(["holdout", "calibrate"]), 0.0, -5.0) + np.linspace(0, 0.1, len(meta))
    det = report.detection_tasks({"familiarity": fam}, meta)
    assert det["test_vs_holdout"]["familiarity"]["auroc"] == 1.0
    assert det["choose"]["shift_vs_calibrate"]["familiarity"]["auroc"] == 1.0
    w = report.window_report(fam, meta, (1, 3), 0.05)
    assert w["n3"]["test_vs_holdout"]["auroc"] == 1.0 and w["n3"]["test_vs_holdout"]["paths_out"] == 2
    assert w["detection"]["test"]["median_frames_to_detection"] == 1.0
    assert report.stream_threshold(fam, meta, 3, 0.05) <= fam[meta["role"] == "calibrate"].min() + 1e-12
    # one calibrate path: no other calibrate path to KS-test it against
    assert report.choose_window_aggregate(fam, meta, 3) == ("mean", {})
    with pytest.raises(ValueError, match="at least 2 calibrate paths"):
        report.window_report(fam, meta, (3,), 0.05, "ks")


def test_the_window_aggregate_is_chosen_on_the_choose_roles_only_and_heads_the_report():
    meta = pd.concat([_meta()] * 4, ignore_index=True)
    meta["path"] = np.arange(len(meta)) // 3                           # 4 paths per role
    rng = np.random.default_rng(2)
    role = meta["role"].to_numpy()
    fam = np.where(np.isin(role, ["holdout", "calibrate"]), 0.0, -1.0) + rng.normal(0, 0.8, len(meta))
    best, table = report.choose_window_aggregate(fam, meta, 3)
    assert best in ("mean", "ks") and set(table) == {"mean", "ks"}
    scrambled = fam.copy()
    rep = np.isin(role, list(REPORT_ROLES))
    scrambled[rep] = rng.permutation(scrambled[rep]) * 5 - 3           # any report frame, any score
    assert report.choose_window_aggregate(scrambled, meta, 3) == (best, table)
    # the stream's threshold is set on calibrate paths alone, whichever aggregate
    for agg in ("mean", "ks"):
        assert report.stream_threshold(scrambled, meta, 3, 0.05, agg) == report.stream_threshold(fam, meta, 3, 0.05, agg)
    for agg in ("mean", "ks"):
        w = report.window_report(fam, meta, (3,), 0.05, agg)
        assert w["n3"]["test_vs_holdout"]["auroc"] == w["n3"]["test_vs_holdout"][agg]
        assert w["detection"]["aggregate"] == agg
        assert np.isfinite(report.stream_threshold(fam, meta, 3, 0.05, agg))


def test_ablation_removes_exactly_one_chosen_channel_at_a_time():
    from stages.encode.novelty import NoveltyModel

    meta = _meta()
    n = len(meta)
    out = ~meta["role"].isin(["holdout", "calibrate"]).to_numpy()
    p = {"a": np.where(out, 0.01, 0.5), "b": np.full(n, 0.5), "c": np.linspace(0.1, 1, n)}
    m = NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1, channels=("a", "b"), rule="min_p")
    t = report.ablation_table(m, p, meta).set_index("variant")
    assert list(t.index) == ["chosen", "without_a", "without_b", "only_a", "only_b", "only_c"]
    assert t.loc["without_a", "channels"] == "b" and t.loc["without_b", "channels"] == "a"
    assert t.loc["chosen", "test_vs_holdout"] == 1.0 and t.loc["without_a", "test_vs_holdout"] == 0.5
    # the regions' ablation: the same channels, read from the pooled reference's p-values alone
    pooled = {**p, "a": np.full(n, 0.5)}
    t = report.ablation_table(m, p, meta, pooled_p=pooled).set_index("variant")
    assert list(t.index)[:4] == ["chosen", "without_a", "without_b", "without_regions"]
    assert t.loc["without_regions", "channels"] == "a+b" and t.loc["without_regions", "test_vs_holdout"] == 0.5


def test_paired_against_baselines_resamples_paths_of_the_report_tasks():
    meta = _meta()
    rng = np.random.default_rng(0)
    inside = meta["role"].isin(["holdout", "calibrate"]).to_numpy()
    fam = np.where(inside, 0.0, -5.0) + rng.random(len(meta))          # separates the worlds
    scores = {"familiarity": fam, "msp": rng.random(len(meta)), "same": fam.copy(), "channel_x": fam}
    out = report.paired_against_baselines(scores, meta, ("msp", "same", "missing"), n_boot=50, seed=0)
    assert set(out) == {"test_vs_holdout", "fault_vs_holdout", "test_own_ground_vs_holdout"}
    d = out["test_vs_holdout"]["msp"]
    assert d["groups"] == 4 and d["mean"] > 0                          # 2 holdout + 2 test paths
    assert out["test_vs_holdout"]["same"] == {**out["test_vs_holdout"]["same"], "mean": 0.0, "ci_low": 0.0,
                                              "ci_high": 0.0}
    assert "missing" not in out["test_vs_holdout"]


def test_window_baselines_test_windows_against_calibrate_by_softmax_and_topics():
    meta = pd.concat([_meta()] * 4, ignore_index=True)
    meta["path"] = np.arange(len(meta)) // 3                           # 4 paths per role
    rng = np.random.default_rng(3)
    inside = meta["role"].isin(["holdout", "calibrate"]).to_numpy()
    p_blocked = np.where(inside, rng.uniform(0.2, 0.8, len(meta)), rng.uniform(0.95, 1.0, len(meta)))
    topics = rng.dirichlet(np.ones(4), len(meta))
    topics[~inside] = rng.dirichlet([20.0, 1, 1, 1], (~inside).sum())   # one topic takes over outside
    out = report.window_baselines(meta, p_blocked, topics, (1, 3))
    assert set(out) == {"n1", "n3"}
    assert out["n3"]["test_vs_holdout"]["ks_softmax"] == 1.0 and out["n3"]["test_vs_holdout"]["mmd_topics"] == 1.0
    # the report carries them beside the familiarity's own aggregates
    fam = np.where(inside, 0.0, -5.0)
    w = report.window_report(fam, meta, (3,), 0.05, p_blocked=p_blocked, topics=topics)
    assert set(report.WINDOW_BASELINES) <= set(w["n3"]["fault_vs_holdout"])
    assert "ks_softmax" not in report.window_report(fam, meta, (3,), 0.05)["n3"]["test_vs_holdout"]
    # only the calibrate frames are the reference: changing a choose role's frames changes nothing
    moved = topics.copy()
    moved[meta["role"].isin(["shift", "fault_calibrate"]).to_numpy()] = 0.25
    assert report.window_baselines(meta, p_blocked, moved, (1, 3)) == out
