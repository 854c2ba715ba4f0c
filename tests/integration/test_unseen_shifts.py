"""scripts/unseen_shifts.py on the tiny pipeline's artifacts: it renders its worlds with the stage's own
renderer, assesses them through the online assessment, and its table holds what it says it holds."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("unseen_shifts", REPO / "scripts" / "unseen_shifts.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_unseen_shift_table_on_the_tiny_run(tiny_obstacle_repo, tmp_path):
    us = _script()
    out = tmp_path / "unseen.csv"
    assert us.main(["--root", str(tiny_obstacle_repo), "--paths", "2", "--adapt-paths", "1", "--out", str(out)]) == 0
    table = pd.read_csv(out).set_index("world")
    params = us.load_params(us.ObstacleWorldParams, "simulate.obstacles", tiny_obstacle_repo / "params.yaml")
    rendered = list(us.worlds(params))
    assert list(table.index) == rendered + ["photographs"]
    assert (table.loc[rendered, "frames"] == 2 * params.steps_per_path).all()
    assert (table.loc[rendered, "paths"] == 2).all()
    assert table.loc["photographs", "frames"] == len(us.photo_crops(params.image_size)) == 30
    # the reference is the stages' own held-out frames
    a = pq.read_table(tiny_obstacle_repo / "data/predict/obstacle_assessments.parquet",
                      columns=["role", "correct"]).to_pandas()
    assert table["holdout_accuracy"].iloc[0] == pytest.approx(a.loc[a["role"] == "holdout", "correct"].mean(), abs=1e-4)
    for col in ("accuracy", "unfamiliar_share", "auroc_familiarity", "auroc_msp", "continue_share"):
        v = table.loc[rendered, col].to_numpy(float)
        assert np.all((v >= 0) & (v <= 1)), (col, v)
    # failure prediction within a world: its errors are the frames the accuracy misses
    errors = table.loc[rendered, "errors"].to_numpy(float)
    np.testing.assert_allclose(errors, np.round(table.loc[rendered, "frames"] * (1 - table.loc[rendered, "accuracy"])))
    both = table.loc[rendered][(errors > 0) & (errors < table.loc[rendered, "frames"])]
    for col in ("failure_auroc_competency", "failure_auroc_msp", "ece_expected_accuracy", "mean_expected_accuracy"):
        v = both[col].to_numpy(float)
        assert np.all((v >= 0) & (v <= 1)), (col, v)
    assert np.isnan(table.loc["photographs", "accuracy"])            # no truth for a photograph
    assert np.isnan(table.loc["photographs", "failure_auroc_competency"])
    # ingesting a world's outcomes: one path of each world ingested, the other one assessed again
    assert (table.loc[rendered, "adapt_ingested_frames"] == params.steps_per_path).all()
    assert (table.loc[rendered, "adapt_other_frames"] == params.steps_per_path).all()
    for col in ("adapt_familiar_before", "adapt_familiar_after", "adapt_continue_before", "adapt_continue_after"):
        v = table.loc[rendered, col].to_numpy(float)
        assert np.all((v >= 0) & (v <= 1)), (col, v)
    # the gate's ablation on the same answers: without it at least as many frames pass
    assert (table.loc[rendered, "adapt_continue_after_no_gate"] >= table.loc[rendered, "adapt_continue_after"]).all()
    assert "adapt_gate_accuracy_gain_ci_low" in table.columns
    assert not out.with_suffix(".csv.tmp").exists()
    with pytest.raises(SystemExit):
        us.main(["--root", str(tiny_obstacle_repo), "--paths", "2", "--adapt-paths", "2", "--out", str(out)])


def test_a_world_variant_changes_only_what_it_names(tiny_obstacle_repo):
    """The control world keeps the train world's factors; a variant changes only its fields."""
    us = _script()
    params = us.load_params(us.ObstacleWorldParams, "simulate.obstacles", tiny_obstacle_repo / "params.yaml")
    assert us.worlds(params)["control_new_train_layout"][1] == {}
    gravel = us.render_world(params, {"ground": "gravel"}, 1)
    control = us.render_world(params, {}, 1)
    assert len(gravel) == len(control) == params.steps_per_path
    # the same seeded paths and properties, other pixels (the ground)
    assert (gravel["property"].to_numpy() == control["property"].to_numpy()).all()
    assert gravel["png"].tolist() != control["png"].tolist()
