"""The generic clustering core: importable without any domain, and its tables on hand-computed examples."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stages import artifacts
from stages.cluster import figures
from stages.cluster.core import (crosstab_counts, gallery_picks, lift_table, make_clusterer, make_embedder,
                                 outcome_shares)
from stages.params import EmbeddingParams, KChoiceParams

ROOT = Path(__file__).resolve().parents[2]


def test_core_imports_no_domain_module():
    # a fresh interpreter: this test process has long since imported the pursuit modules
    code = ("import stages.cluster.core, stages.cluster.strategies, stages.cluster.embedding, "
            "stages.cluster.figures, sys; bad=[m for m in sys.modules if m.startswith(('stages.cluster.pursuit',"
            "'stages.simulate','stages.record','stages.train'))]; assert not bad, bad")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


PURSUIT_MODULES = ("stages.cluster.pursuit", "stages.simulate.pursuit", "stages.simulate.games",
                   "stages.simulate.tracker", "stages.simulate.env", "stages.simulate.play", "stages.record.pursuit",
                   "stages.train.pursuit", "stages.train.ddpg")


def test_obstacle_front_end_reuses_the_core_without_any_pursuit_module():
    code = ("import sys, stages.cluster.obstacles.frames as o, stages.cluster.core as c; "
            "assert o.core is c; "
            f"bad=[m for m in sys.modules if m.startswith({PURSUIT_MODULES!r})]; assert not bad, bad")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_make_clusterer_and_embedder_map_the_params():
    c = make_clusterer(EmbeddingParams(pca_components=7, n_epochs=0), KChoiceParams(k_min=3, k_max=9, force_k=0), 4)
    assert (c.pca_components, c.n_epochs, c.k_min, c.k_max, c.n_clusters, c.random_state) == (7, None, 3, 9, None, 4)
    assert make_clusterer(EmbeddingParams(n_epochs=50), KChoiceParams(force_k=5), 0).n_clusters == 5
    e = make_embedder(EmbeddingParams(pca_components=50, n_epochs=30), 2, n_features=8)
    assert (e.pca_components, e.n_epochs, e.random_state) == (8, 30, 2)
    assert make_embedder(EmbeddingParams(pca_components=50), 0).pca_components == 50


def test_lift_table_by_hand():
    # s0: a a b, s1: b c → n(0,c) = 0 and n(1,a) = 0 stay as rows
    lt = lift_table([0, 0, 0, 1, 1], ["a", "a", "b", "b", "c"])
    assert lt[["strategy", "category"]].values.tolist() == [[0, "a"], [0, "b"], [0, "c"], [1, "a"], [1, "b"], [1, "c"]]
    assert lt["n"].tolist() == [2, 1, 0, 0, 1, 1]
    assert lt["items"].tolist() == [3, 3, 3, 2, 2, 2]
    np.testing.assert_allclose(lt["p_category_given_strategy"], [2 / 3, 1 / 3, 0, 0, 1 / 2, 1 / 2])
    np.testing.assert_allclose(lt["p_category"], [2 / 5, 2 / 5, 1 / 5] * 2)
    np.testing.assert_allclose(lt["lift"], [5 / 3, 5 / 6, 0, 0, 5 / 4, 5 / 2])


def test_lift_table_multi_label_counts_items_not_labels():
    # item 0 has x and y; P(c | s) is the share of the strategy's items with c
    lt = lift_table([0, 0, 1], [["x", "y"], ["x"], ["y"]])
    assert lt["n"].tolist() == [2, 1, 0, 1]
    np.testing.assert_allclose(lt["p_category"], [2 / 3, 2 / 3, 2 / 3, 2 / 3])
    np.testing.assert_allclose(lt["lift"], [1.5, 0.75, 0, 1.5])


def test_crosstab_counts_by_hand():
    ct = crosstab_counts(np.array([1, 0, 0, 0, 1]), ["b", "a", "a", "b", "c"])
    assert ct.index.tolist() == [0, 1] and ct.columns.tolist() == ["a", "b", "c"]
    assert ct.to_numpy().tolist() == [[2, 1, 0], [0, 1, 1]]
    # multi-label: a repeated label counts once per item; a strategy with no labels is a row of zeros
    ml = crosstab_counts([2, 0, 0], [[], ["y", "x"], ["x", "x"]])
    assert ml.index.tolist() == [0, 2] and ml.columns.tolist() == ["x", "y"]
    assert ml.to_numpy().tolist() == [[2, 1], [0, 0]]
    with pytest.raises(ValueError, match="differ in length"):
        crosstab_counts([0, 1], ["a"])


def test_outcome_shares_by_hand():
    out = outcome_shares([1, 0, 1, 1, 0], ["win", "loss", "win", "draw", "win"], ("win", "loss"))
    assert out.columns.tolist() == ["strategy", "items", "share_win", "share_loss"]
    assert out["strategy"].tolist() == [0, 1] and out["items"].tolist() == [2, 3]
    np.testing.assert_allclose(out["share_win"], [0.5, 2 / 3])
    np.testing.assert_allclose(out["share_loss"], [0.5, 0.0])          # the draw counts in items only


def test_gallery_picks_seeded_and_by_id_column():
    frames = pd.DataFrame({"frame_id": np.arange(100, 130), "strategy": np.r_[np.zeros(20, int), np.ones(8, int),
                                                                             np.full(2, 2)]})
    picks = gallery_picks(frames, 5, seed=3, id_column="frame_id")
    assert picks == gallery_picks(frames, 5, seed=3, id_column="frame_id")
    assert [len(v) for v in picks.values()] == [5, 5, 2] and picks[2] == [128, 129]
    for s, ids in picks.items():
        assert ids == sorted(ids) and set(ids) <= set(frames.loc[frames["strategy"] == s, "frame_id"])
    # the pursuit default reads game_id and draws the same
    assert gallery_picks(frames.rename(columns={"frame_id": "game_id"}), 5, seed=3) == picks
    assert gallery_picks(frames, 5, seed=4, id_column="frame_id") != picks
    assert gallery_picks(frames, 0, seed=3, id_column="frame_id") == {0: [], 1: [], 2: []}


def test_generic_figures_render(tmp_path):
    rng = np.random.default_rng(0)
    labels = np.repeat([0, 1, 2], 20)
    xy = rng.normal(size=(60, 2)) + labels[:, None] * 3
    outcome = np.where(rng.random(60) < 0.7, "correct", "incorrect")
    props = rng.choice(["fog", "glare", "clear"], 60)
    expert = [list(rng.choice(["left", "right", "stop"], rng.integers(0, 3), replace=False)) for _ in range(60)]
    summary = outcome_shares(labels, outcome, ("correct", "incorrect"))
    centers = np.array([xy[labels == s].mean(axis=0) for s in range(3)])
    figs = {"outcome": figures.embedding_by_outcome(xy, outcome, "by outcome"),
            "mix": figures.strategy_outcomes(summary, ("correct", "incorrect"), label_column=None),
            "strategy": figures.embedding_by_strategy(xy, labels, centers, {0: "a", 1: "b", 2: "c"}),
            "lift": figures.lift_heatmap(lift_table(labels, props)),
            "counts": figures.count_heatmap(crosstab_counts(labels, expert))}
    for name, fig in figs.items():
        assert artifacts.save_figure(fig, tmp_path / f"{name}.png").stat().st_size > 1000
    ticks = [t.get_text() for t in figs["mix"].axes[0].get_xticklabels()]
    assert ticks == [f"{s}\n(n=20)" for s in range(3)]
    assert figures.separability_text({"knn_accuracy": 0.91234, "silhouette": None}) == "k-NN acc 0.912"
