"""Element Interpreter (labels → topics), stability/consistency, and the memory bank's version check."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from stages import artifacts
from stages.encode import bank as bank_mod
from stages.encode import consistency, interpreter


def test_high_low_follow_the_two_sigma_rule():
    ref = np.array([[0.5, 0.5], [0.4, 0.6], [0.6, 0.4], [0.5, 0.5]])
    expr = interpreter.TopicExpression.fit(ref, n_sigma=2.0)
    sd = ref.std(axis=0)
    q = np.array([[0.5 + 2.1 * sd[0], 0.5], [0.5 - 2.1 * sd[0], 0.5], [0.5 + 1.9 * sd[0], 0.5]])
    assert expr.levels(q)[:, 0].tolist() == [1, -1, 0]


def test_label_lift_finds_the_planted_association():
    rng = np.random.default_rng(0)
    n = 2000
    lava = rng.random(n) < 0.1
    high = np.zeros((n, 3), bool)
    high[:, 0] = lava & (rng.random(n) < 0.9)       # topic 0 is high on lava frames
    high[:, 1] = rng.random(n) < 0.1                # topic 1: unrelated
    labels, names = interpreter.label_matrix([["lava"] if v else ["grass"] for v in lava])
    lift = interpreter.label_lift(high, labels, names, min_support=10)
    top0 = lift[lift["topic"] == 0].iloc[0]
    assert top0["label"] == "lava" and top0["lift"] > 8
    assert top0["support"] == int((high[:, 0] & lava).sum())
    assert lift.loc[lift["topic"] == 1, "lift"].between(0.5, 1.6).all()
    assert interpreter.topic_names(lift, 3, top=2, min_lift=1.5) == ["lava", "", ""]


def test_consecutive_kl_pairs_neighbours_within_a_sequence_only():
    topics = np.array([[0.9, 0.1], [0.9, 0.1], [0.1, 0.9], [0.5, 0.5]])
    out = consistency.consecutive_kl(topics, np.array([7, 7, 8, 8]), np.array([0, 1, 0, 1]), 1e-3)
    assert out["sequence"].tolist() == [7, 8]
    assert out["kl"].iloc[0] == pytest.approx(0.0, abs=1e-12) and out["kl"].iloc[1] > 0.1


def test_group_grid_is_small_within_and_large_across_planted_groups():
    rng = np.random.default_rng(1)
    a = rng.dirichlet([50, 5, 5], 100)
    b = rng.dirichlet([5, 5, 50], 100)
    topics = np.concatenate([a, b])
    groups = np.array(["a"] * 100 + ["b"] * 100)
    grid = consistency.group_kl_grid(topics, groups, ("a", "b"), 200, 1e-3, np.random.default_rng(0))
    summary = consistency.consistency_summary(grid, pd.DataFrame({"kl": [0.01]}))
    assert summary["within_over_across"] < 0.1
    assert set(zip(grid["group_a"], grid["group_b"])) == {("a", "a"), ("a", "b"), ("b", "a"), ("b", "b")}


def _bank(tmp_path, version="v1", k=3):
    n = 4
    cols = {"frame_id": np.arange(n), "world": ["train"] * n, "path": [0, 0, 1, 1], "step": [0, 1, 0, 1],
            "property": ["day"] * n, "split": ["fit"] * n,
            "topics": pa.FixedSizeListArray.from_arrays(pa.array(np.full(n * k, 1 / k, np.float32)), k),
            "layout": pa.FixedSizeListArray.from_arrays(pa.array(np.full(2 * n * k, 1 / k, np.float32)), 2 * k),
            "blocked": [True, False] * 2, "p_blocked": np.full(n, 0.5, np.float32), "correct": [True] * n,
            "strategy": pa.nulls(n, pa.int32()), "labels": [["clear"]] * n}
    return artifacts.write_table(cols, tmp_path / "bank.parquet", bank_mod.bank_schema(k, 2 * k),
                                 bank_mod.bank_metadata(version, {}))


def test_bank_reads_back_with_its_encoder_and_duckdb_can_query_it(tmp_path):
    path = _bank(tmp_path)
    table = bank_mod.read_bank(path, "v1", 3, 6)
    assert table.num_rows == 4 and table.column("strategy").null_count == 4
    assert bank_mod.topic_matrix(table).shape == (4, 3)
    duckdb = pytest.importorskip("duckdb")
    got = duckdb.sql(f"SELECT property, avg(correct::INT) AS acc FROM '{path}' GROUP BY property").fetchall()
    assert got == [("day", 1.0)]


def test_bank_of_another_encoder_or_topic_count_is_refused(tmp_path):
    path = _bank(tmp_path, version="other")
    with pytest.raises(bank_mod.BankVersionError, match="written by encoder 'other'"):
        bank_mod.read_bank(path, "v1", 3, 6)
    path = _bank(tmp_path, version="v1", k=3)
    with pytest.raises(artifacts.ArtifactError, match="columns do not match"):
        bank_mod.read_bank(path, "v1", 5, 10)


def test_an_undecodable_frame_is_named():
    from stages.encode.experience import decode_frames
    from stages.simulate.camera import encode_png

    good = encode_png(np.zeros((8, 8, 3), np.uint8))
    assert decode_frames([good, good], [3, 4]).shape == (2, 8, 8, 3)
    with pytest.raises(ValueError, match="frame 17: cannot decode"):
        decode_frames([good, b"not a png"], [16, 17])
