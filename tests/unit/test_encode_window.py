"""The window: first N frames per path, running means, KS, and frames until detection."""
import numpy as np
import pandas as pd
import pytest
from scipy import stats

from stages.encode import window


def test_first_frames_take_each_paths_earliest_steps_in_step_order():
    score = np.array([5.0, 1.0, 3.0, 10.0, 20.0])
    path = np.array(["a", "a", "a", "b", "b"])
    step = np.array([2, 0, 1, 1, 0])
    w = window.first_frames(score, path, step, 2)
    assert w.loc["a", "mean"] == 2.0 and w.loc["a", "frames"] == 2          # steps 0 and 1
    assert w.loc["b", "mean"] == 15.0
    short = window.first_frames(score, path, step, 10)                      # a partial window: all there is
    assert short.loc["a", "frames"] == 3 and short.loc["a", "mean"] == 3.0
    with pytest.raises(ValueError, match="≥ 1"):
        window.first_frames(score, path, step, 0)
    with pytest.raises(ValueError, match="NaN"):
        window.first_frames(np.r_[score[:-1], np.nan], path, step, 2)


def test_ks_log_p_matches_scipy_and_orders_a_shifted_window_lower():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=500)
    same, low = rng.normal(size=10), rng.normal(-2, 1, size=10)
    expect = np.log(stats.ks_2samp(low, ref, alternative="greater", method="asymp").pvalue)
    assert window.ks_log_p(low, ref) == pytest.approx(expect)
    assert window.ks_log_p(low, ref) < window.ks_log_p(same, ref)


def test_running_mean_and_detection_delay():
    # two in-paths that never dip below -1, one out-path that drops at its 3rd frame
    score = np.array([0, 0, 0, 0, -0.5, 0, 0, 0, 0, 0, -9, -9], float)
    path = np.repeat(["in1", "in2", "out"], 4)
    step = np.tile(np.arange(4), 3)
    run = window.running_scores(score, path, step, 2)
    out = run[run["path"] == "out"]
    assert out["window_score"].tolist() == [0, 0, -4.5, -9]
    assert out["partial"].tolist() == [True, False, False, False]
    d = window.detection_delay(run[run["path"] != "out"], out, 0.0, run[run["path"] != "out"])
    # τ = the lowest in-path running mean (-0.5, in2's partial first window): the out path is first
    # below it at its 3rd frame
    assert d["threshold"] == pytest.approx(-0.5) and d["median_frames_to_detection"] == 3.0
    assert d["detected_share"] == 1.0 and d["false_alarm_share_check"] == 0.0
    never = window.detection_delay(run[run["path"] != "out"], run[run["path"] == "in1"], 0.0)
    assert never["median_frames_to_detection"] is None and never["detected_share"] == 0.0


def test_stream_window_is_the_running_mean_one_frame_at_a_time():
    rng = np.random.default_rng(3)
    score = rng.normal(size=30)
    run = window.running_scores(score, np.zeros(30, int), np.arange(30), 7)
    stream = window.StreamWindow(7, threshold=-0.2)
    verdicts = [stream.update(s) for s in score]
    np.testing.assert_allclose([v["mean_familiarity"] for v in verdicts], run["window_score"])
    np.testing.assert_allclose([v["score"] for v in verdicts], run["window_score"])
    assert [v["partial"] for v in verdicts] == run["partial"].tolist()
    assert all((v["verdict"] == "familiar environment") == (v["score"] >= -0.2) for v in verdicts)
    with pytest.raises(ValueError, match="finite"):
        stream.update(float("nan"))



def test_a_stream_resumed_from_its_history_gives_the_verdicts_of_the_whole_stream():
    """A stateless client (the UI) sends its stream's earlier familiarities with each frame: the window
    made from that history answers as the window that saw every frame, for both aggregates."""
    rng = np.random.default_rng(8)
    ref, score = rng.normal(size=200), rng.normal(-0.5, 1.0, size=25)
    for name in ("mean", "ks"):
        whole = window.StreamWindow(6, -2.0, name, ref)
        expect = [whole.update(s) for s in score]
        resumed = [window.StreamWindow(6, -2.0, name, ref, history=score[:i]).update(s) for i, s in enumerate(score)]
        assert resumed == expect
    assert window.StreamWindow(1, 0.0, history=[1.0, 2.0]).update(0.5)["frames"] == 1
    with pytest.raises(ValueError, match="must be a number"):
        window.StreamWindow(6, 0.0, history=[0.1, "x"])
    with pytest.raises(ValueError, match="finite"):
        window.StreamWindow(6, 0.0, history=[float("inf")])

def test_running_ks_is_the_ks_of_each_steps_last_frames_and_the_stream_gives_the_same():
    rng = np.random.default_rng(5)
    ref = rng.normal(size=300)
    score = np.r_[rng.normal(size=12), rng.normal(-1.5, 1, size=12)]
    path, step = np.repeat(["a", "b"], 12), np.tile(np.arange(12), 2)
    run = window.running_scores(score, path, step, 4, "ks", ref)
    b = run[run["path"] == "b"]["window_score"].to_numpy()
    expect = [window.ks_log_p(score[12:][max(0, i - 3): i + 1], ref) for i in range(12)]
    np.testing.assert_allclose(b, expect)
    stream = window.StreamWindow(4, threshold=-3.0, name="ks", reference=ref)
    np.testing.assert_allclose([stream.update(s)["score"] for s in score[12:]], expect)
    assert run[run["path"] == "a"]["window_score"].min() > b.min()          # the shifted path scores lower
    with pytest.raises(ValueError, match="needs the reference"):
        window.StreamWindow(4, 0.0, name="ks")
    with pytest.raises(ValueError, match="unknown window aggregate"):
        window.StreamWindow(4, 0.0, name="median")


def test_a_path_among_the_references_is_tested_without_its_own_frames():
    rng = np.random.default_rng(1)
    ref_path = np.repeat(["p", "q", "r"], 20)
    ref = rng.normal(size=60)
    ref[:20] -= 3.0                                     # path p: an odd in-distribution path
    w = window.window_scores(ref, ref_path, np.tile(np.arange(20), 3), 5, ref, ref_path)
    first5 = ref[:5]
    assert w.loc["p", "ks"] == pytest.approx(window.ks_log_p(first5, ref[20:]))
    # against a reference that holds p itself, p would look more familiar than it is
    assert window.ks_log_p(first5, ref) > w.loc["p", "ks"]
    run = window.running_scores(ref, ref_path, np.tile(np.arange(20), 3), 5, "ks", ref, ref_path)
    assert run.loc[run["path"] == "p", "window_score"].iloc[4] == pytest.approx(w.loc["p", "ks"])


def test_choose_aggregate_takes_the_one_that_separates_the_sets_best():
    w_in = pd.DataFrame({"mean": [0.0, 0.1, 0.2, 0.3], "ks": [0.0, 0.1, 0.2, 0.3]})
    mixed = pd.DataFrame({"mean": [0.15, 0.25, -1.0], "ks": [-1.0, -2.0, -3.0]})   # ks separates it, mean not
    best, table = window.choose_aggregate(w_in, [mixed])
    assert best == "ks" and table["ks"] == 1.0 and table["mean"] < 1.0
    tie = pd.DataFrame({"mean": [-1.0], "ks": [-1.0]})
    assert window.choose_aggregate(w_in, [tie])[0] == "mean"                         # a tie: the first
    with pytest.raises(ValueError, match="no out-of-distribution"):
        window.choose_aggregate(w_in, [])


def test_first_rows_are_each_paths_earliest_rows_by_step():
    path = np.array(["b", "a", "b", "a", "a", "b"])
    step = np.array([2, 1, 0, 0, 2, 1])
    rows = window.first_rows(path, step, 2)
    assert list(rows.index) == ["a", "b"]
    np.testing.assert_array_equal(rows["a"], [3, 1])
    np.testing.assert_array_equal(rows["b"], [2, 5])
    with pytest.raises(ValueError, match="≥ 1"):
        window.first_rows(path, step, 0)
    with pytest.raises(ValueError, match="differ"):
        window.first_rows(path, step[:3], 2)


def test_ks_softmax_is_scipys_two_sided_test():
    rng = np.random.default_rng(0)
    ref, same, shifted = rng.uniform(size=500), rng.uniform(size=10), rng.uniform(0.8, 1.0, size=10)
    expected = stats.ks_2samp(shifted, ref, alternative="two-sided", method="asymp").pvalue
    assert window.ks_log_p(shifted, ref, "two-sided") == pytest.approx(np.log(expected))
    # either side of the reference is a change: a window squeezed low is as far out as one squeezed high
    assert window.ks_log_p(1 - shifted, ref, "two-sided") < window.ks_log_p(same, ref, "two-sided") - 3
    assert window.ks_log_p(shifted, ref, "two-sided") < window.ks_log_p(same, ref, "two-sided") - 3


def _mmd2_by_definition(x, y, gamma):
    k = lambda a, b: np.exp(-gamma * np.sum((a - b) ** 2))  # noqa: E731
    xx = np.mean([k(x[i], x[j]) for i in range(len(x)) for j in range(len(x)) if i != j]) if len(x) > 1 else 1.0
    yy = np.mean([k(y[i], y[j]) for i in range(len(y)) for j in range(len(y)) if i != j])
    xy = np.mean([k(a, b) for a in x for b in y])
    return xx + yy - 2 * xy


def test_mmd2_is_gretton_et_als_unbiased_estimate():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(6, 3)), rng.normal(size=(40, 3))
    gamma = window.rbf_gamma(y)
    d2 = [np.sum((a - b) ** 2) for i, a in enumerate(y) for b in y[i + 1:]]
    assert gamma == pytest.approx(1 / np.median(d2))
    assert window.mmd2(x, y, gamma) == pytest.approx(_mmd2_by_definition(x, y, gamma))
    assert window.mmd2(x[:1], y, gamma) == pytest.approx(_mmd2_by_definition(x[:1], y, gamma))
    assert window.mmd2(x, y, gamma, window.kernel_within(y, gamma)) == pytest.approx(window.mmd2(x, y, gamma))
    # a window drawn far from the reference is further than one drawn from it
    assert window.mmd2(x + 3.0, y, gamma) > window.mmd2(x, y, gamma) + 0.5
    with pytest.raises(ValueError, match="all equal"):
        window.rbf_gamma(np.ones((5, 2)))
