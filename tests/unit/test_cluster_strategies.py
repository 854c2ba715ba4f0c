"""Strategies: the elbow rule, the homogeneity measure, the clusterer's fit/predict and determinism."""
from __future__ import annotations

import joblib
import numpy as np
import pytest
from scipy.stats import entropy
from sklearn.datasets import make_blobs
from sklearn.exceptions import NotFittedError

from stages.cluster.behaviours import assemble, pad_pool, resample
from stages.cluster.embedding import separability
from stages.cluster.strategies import StrategyClusterer, choose_k, elbow_candidates, weighted_outcome_entropy


# -- homogeneity ----------------------------------------------------------------------------------
def test_weighted_outcome_entropy_on_hand_made_mixtures():
    pure = weighted_outcome_entropy([0, 0, 1, 1, 2], ["win", "win", "loss", "loss", "win"])
    assert pure == 0.0
    halves = weighted_outcome_entropy([0, 0, 1, 1], ["win", "loss", "win", "loss"])
    assert halves == pytest.approx(np.log(2))
    # cluster 0: 4 wins (pure, weight 4/10); cluster 1: 3 win / 3 timeout (log 2, weight 6/10)
    mixed = weighted_outcome_entropy([0] * 4 + [1] * 6, ["win"] * 4 + ["win"] * 3 + ["timeout"] * 3)
    assert mixed == pytest.approx(0.6 * np.log(2))
    three = weighted_outcome_entropy([5, 5, 5, 7], ["a", "b", "c", "a"])
    assert three == pytest.approx(0.75 * np.log(3))
    assert weighted_outcome_entropy([0, 0, 0, 0, 0, 0], list("aabbbc")) == pytest.approx(entropy([2, 3, 1]))


def test_choose_k_prefers_the_smallest_near_best_candidate():
    ent = {9: 0.50, 10: 0.31, 11: 0.30, 12: 0.30, 13: 0.28}
    assert choose_k([9, 10, 11, 12, 13], ent, tolerance=0.0) == 13
    assert choose_k([9, 10, 11, 12, 13], ent, tolerance=0.03) == 10
    assert choose_k([9, 11], ent, tolerance=0.0) == 11


# -- elbow -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("true_k", [3, 4, 6])
def test_elbow_rule_finds_known_k_on_blobs(true_k):
    angles = 2 * np.pi * np.arange(true_k) / true_k
    centers = 15 * np.c_[np.cos(angles), np.sin(angles)]
    X, _ = make_blobs(n_samples=400, centers=centers, cluster_std=0.6, random_state=true_k)
    model = StrategyClusterer(k_min=2, k_max=12, random_state=0).fit_embedded(X)
    assert model.knee_ == true_k
    assert true_k in model.elbow_candidates_
    assert model.n_clusters_ == true_k                         # no outcomes: the knee
    inertia = model.sweep_["inertia"]
    assert inertia[0] > inertia[true_k - 2] > inertia[-1]


def test_elbow_candidates_range_and_flat_curve():
    ks = list(range(2, 11))
    inertia = [100, 60, 35, 20, 16, 14, 13, 12.5, 12]
    knee, cands, d = elbow_candidates(ks, inertia, tolerance=0.8)
    assert knee == 5 and cands == sorted(cands) and knee in cands and 2 not in cands and 10 not in cands
    assert d.argmax() == ks.index(5)
    knee, cands, _ = elbow_candidates(ks, [5.0] * 9)
    assert cands == ks


def test_homogeneity_picks_among_elbow_candidates():
    # 4 tight blobs, but outcomes split blob 3 in two far halves: k = 4 is the knee, outcomes want more
    X, blob = make_blobs(n_samples=400, centers=[[0, 0], [20, 0], [0, 20], [20, 20]], cluster_std=0.3,
                         random_state=1)
    outcome = np.where(blob == 0, "win", np.where(blob == 1, "timeout_loss", "max_dist_loss")).astype(object)
    m = StrategyClusterer(k_min=2, k_max=10, elbow_tolerance=0.5, random_state=0).fit_embedded(X, outcome)
    ent = dict(zip(m.sweep_["k"], m.sweep_["outcome_entropy"]))
    assert m.n_clusters_ in m.elbow_candidates_
    assert ent[m.n_clusters_] <= min(ent[k] for k in m.elbow_candidates_) + 0.01 + 1e-12
    forced = StrategyClusterer(k_min=2, k_max=6, n_clusters=5, random_state=0).fit_embedded(X, outcome)
    assert forced.n_clusters_ == 5 and forced.sweep_["chosen"] == [k == 5 for k in range(2, 7)]


# -- the estimator ---------------------------------------------------------------------------------
def planted(n_per=30, steps=(20, 40), channels=12, seed=0):
    """Games of three planted behaviours (which channels fire early / late), of varying length."""
    rng = np.random.default_rng(seed)
    items, kinds = [], []
    for kind in range(3):
        for i in range(n_per):
            T = int(rng.integers(*steps))
            t = np.linspace(0, 1, T)[:, None]
            m = 0.05 * rng.random((T, channels))
            m[:, 4 * kind: 4 * kind + 4] += np.sin(np.pi * (t + kind / 3)) ** 2
            items.append((len(items), m))
            kinds.append(kind)
    return items, np.array(kinds)


def test_clusterer_fit_predict_round_trip_and_joblib(tmp_path):
    items, kinds = planted()
    X = assemble(items, length=10).X
    m = StrategyClusterer(pca_components=5, n_neighbors=15, k_min=2, k_max=6, random_state=0)
    assert m.fit(X, kinds) is m
    assert m.labels_.shape == (90,) and m.embedding_.shape == (90, 2)
    assert weighted_outcome_entropy(m.labels_, kinds) < 0.05          # the planted kinds come back
    assert m.cluster_centers_.shape == (m.n_clusters_, 2)
    pred = m.predict(X)
    assert (pred == m.labels_).mean() > 0.95                           # UMAP's out-of-sample transform
    new_items, new_kinds = planted(n_per=5, seed=1)
    new = m.predict(assemble(new_items, length=10).X)
    train_of_kind = {k: np.bincount(m.labels_[kinds == k]).argmax() for k in range(3)}
    assert (new == np.array([train_of_kind[k] for k in new_kinds])).mean() > 0.9
    joblib.dump(m, tmp_path / "clusterer.joblib")
    back = joblib.load(tmp_path / "clusterer.joblib")
    np.testing.assert_array_equal(back.predict(X[:20]), m.predict(X[:20]))
    with pytest.raises(ValueError, match="features"):
        m.predict(X[:, :-1])


def test_clusterer_is_deterministic_with_a_seed():
    items, kinds = planted(n_per=15)
    X = assemble(items, length=8).X
    a = StrategyClusterer(pca_components=4, n_neighbors=10, k_min=2, k_max=5, random_state=3).fit(X, kinds)
    b = StrategyClusterer(pca_components=4, n_neighbors=10, k_min=2, k_max=5, random_state=3).fit(X, kinds)
    np.testing.assert_array_equal(a.embedding_, b.embedding_)
    np.testing.assert_array_equal(a.labels_, b.labels_)
    assert a.sweep_ == b.sweep_


def test_unfitted_clusterer_refuses_to_predict():
    with pytest.raises(NotFittedError):
        StrategyClusterer().predict(np.zeros((3, 4)))


# -- behaviours and separability -------------------------------------------------------------------
def test_resample_and_pad_give_fixed_lengths():
    m = np.arange(10, dtype=float)[:, None] * np.array([[1.0, -1.0]])
    r = resample(m, 4)
    np.testing.assert_allclose(r[:, 0], [0, 3, 6, 9])
    np.testing.assert_allclose(resample(m[:1], 3), np.repeat(m[:1], 3, 0))
    p = pad_pool(m, 4, max_steps=20)                         # bins of 5 steps; the last two are padding
    np.testing.assert_allclose(p[:, 0], [2, 7, 0, 0])
    b = assemble([(7, m), (8, m[:3]), (9, np.ones(2))], length=5)
    assert b.X.shape == (3, 10) and b.ids.tolist() == [7, 8, 9] and b.channels == 2
    with pytest.raises(ValueError, match="item 2: 3 channels"):
        assemble([(1, m), (2, np.ones((4, 3)))], length=5)
    with pytest.raises(ValueError, match="max_steps"):
        assemble([(1, m)], length=5, method="pad", max_steps=5)


def test_separability_of_separated_and_mixed_labels():
    X, y = make_blobs(n_samples=200, centers=[[0, 0], [10, 10]], cluster_std=0.5, random_state=0)
    good = separability(X, y, n_neighbors=5, folds=5, random_state=0)
    assert good["knn_accuracy"] > 0.99 and good["silhouette"] > 0.8 and good["majority_share"] == 0.5
    rng = np.random.default_rng(0)
    bad = separability(X, rng.permutation(y), n_neighbors=5, folds=5, random_state=0)
    assert bad["knn_accuracy"] < 0.7 and abs(bad["silhouette"]) < 0.1
    assert separability(X, np.zeros(200))["knn_accuracy"] is None
