"""scripts.familiarity_intervals: the path-bootstrap interval of an AUROC and the check against the metrics."""
import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from scripts.familiarity_intervals import auroc_interval, check_against_metrics


def _paths(n_paths: int, frames: int, shift: float, seed: int, prefix: str):
    rng = np.random.default_rng(seed)
    centre = rng.normal(shift, 1.0, n_paths)                 # a path's frames share its world
    scores = np.repeat(centre, frames) + rng.normal(0, 0.3, n_paths * frames)
    return scores, np.repeat([f"{prefix}{i}" for i in range(n_paths)], frames)


def test_the_point_is_sklearns_auroc_and_lies_in_its_interval():
    a, ga = _paths(30, 10, 1.0, 0, "in")
    b, gb = _paths(40, 10, 0.0, 1, "out")
    res = auroc_interval(a, b, ga, gb, n_boot=300)
    assert res["auroc"] == pytest.approx(roc_auc_score(np.r_[np.ones(len(a)), np.zeros(len(b))], np.r_[a, b]))
    assert res["ci_low"] < res["auroc"] < res["ci_high"]
    assert (res["paths_in"], res["paths_out"]) == (30, 40)


def test_correlated_frames_widen_the_interval_against_one_frame_a_path():
    a, ga = _paths(30, 10, 1.0, 0, "in")
    b, gb = _paths(30, 10, 0.0, 1, "out")
    by_path = auroc_interval(a, b, ga, gb, n_boot=300)
    by_frame = auroc_interval(a, b, np.arange(len(a)), np.arange(len(b)), n_boot=300)
    assert by_path["ci_high"] - by_path["ci_low"] > 1.5 * (by_frame["ci_high"] - by_frame["ci_low"])


def test_separated_sides_give_one_and_bad_shapes_fail():
    res = auroc_interval(np.array([2.0, 3.0]), np.array([0.0, 1.0]), np.array(["a", "b"]), np.array(["c", "d"]), 50)
    assert res["auroc"] == res["ci_low"] == res["ci_high"] == 1.0
    with pytest.raises(ValueError, match="groups"):
        auroc_interval(np.array([1.0, 2.0]), np.array([0.0]), np.array(["a"]), np.array(["c"]))
    with pytest.raises(ValueError, match="non-empty"):
        auroc_interval(np.array([]), np.array([0.0]), np.array([]), np.array(["c"]))


def test_a_figure_that_is_not_the_metrics_stops_the_script():
    metrics = {"familiarity": {"test_vs_holdout": {"familiarity": {"auroc": 0.9638}}},
               "familiarity_window": {"n10": {"test_vs_holdout": {"auroc": 0.9848}}}}
    rows = [{"task": "test_vs_holdout", "over": "frame", "frames": None, "auroc": 0.96381},
            {"task": "test_vs_holdout", "over": "window", "frames": 10, "auroc": 0.98481}]
    check_against_metrics(rows, metrics)
    rows[1]["auroc"] = 0.97
    with pytest.raises(SystemExit, match="over 10 frames"):
        check_against_metrics(rows, metrics)
