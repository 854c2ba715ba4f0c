"""Familiarity baselines: orientation (higher = familiar), separation on synthetic Gaussians, agreement
with brute-force formulas, group exclusion, detection metrics worked by hand, and input errors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.base import clone
from sklearn.covariance import LedoitWolf
from sklearn.exceptions import NotFittedError

from stages.encode.familiarity import KNNFamiliarity, MahalanobisFamiliarity, _whitener, detection_scores, msp

D = 16


def blobs(rng, n, dims, shift=3.0):
    """n rows of N(shift on ``dims``, I) in D dimensions: distinct clusters differ in direction too,
    which is what KNN's L2 normalisation keeps."""
    mean = np.zeros(D)
    mean[list(dims)] = shift
    return rng.normal(size=(n, D)) + mean


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    train = np.vstack([blobs(rng, 200, range(0, 4)), blobs(rng, 200, range(4, 8))])
    labels = np.repeat([0, 1], 200)
    test_in = np.vstack([blobs(rng, 100, range(0, 4)), blobs(rng, 100, range(4, 8))])
    test_out = blobs(rng, 200, range(8, 12))                 # a shifted cluster
    return train, labels, test_in, test_out


def scorers(train, labels):
    return {"knn": KNNFamiliarity(k=10).fit(train),
            "mahalanobis": MahalanobisFamiliarity().fit(train, labels)}


@pytest.mark.parametrize("name", ["knn", "mahalanobis"])
def test_shifted_cluster_is_detected_and_scores_lower(data, name):
    train, labels, test_in, test_out = data
    est = scorers(train, labels)[name]
    s_in, s_out = est.score_samples(test_in), est.score_samples(test_out)
    assert np.median(s_in) > np.median(s_out)                # orientation: familiar rows score higher
    r = detection_scores(s_in, s_out)
    assert r["auroc"] > 0.99 and r["fpr_at_95_tpr"] < 0.05
    assert (r["n_in"], r["n_out"]) == (200, 200)


@pytest.mark.parametrize("name", ["knn", "mahalanobis"])
def test_identical_distributions_give_chance_auroc(data, name):
    train, labels, test_in, _ = data
    rng = np.random.default_rng(1)
    same = np.vstack([blobs(rng, 100, range(0, 4)), blobs(rng, 100, range(4, 8))])
    est = scorers(train, labels)[name]
    r = detection_scores(est.score_samples(test_in), est.score_samples(same))
    assert abs(r["auroc"] - 0.5) < 0.1                       # SE of AUROC at 200 + 200 is ≈ 0.03


def test_knn_equals_brute_force_kth_distance_on_normalised_rows(data):
    train, _, test_in, _ = data
    Z = train / np.linalg.norm(train, axis=1, keepdims=True)
    Q = test_in / np.linalg.norm(test_in, axis=1, keepdims=True)
    want = np.sort(cdist(Q, Z), axis=1)[:, 6]
    got = KNNFamiliarity(k=7, batch_size=64).fit(train).score_samples(test_in)   # several batches
    np.testing.assert_allclose(-got, want, atol=1e-5)
    assert (got <= 0).all() and (got >= -2).all()
    # Normalisation: the score ignores each row's scale.
    np.testing.assert_allclose(KNNFamiliarity(k=7).fit(train).score_samples(5 * test_in), got, atol=1e-5)


def test_knn_is_exact_in_float64_on_near_duplicates_under_any_thread_count():
    """Frames of one path are near duplicates: their squared distances (~1e-6) drown in a float32 dot
    product's rounding, so the screened rows are measured again in float64. Exact against SciPy on
    the stored float32 rows, and bit-identical under 1 and 2 BLAS threads."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(11)
    centres = np.abs(rng.normal(size=(20, 4096))).astype(np.float32)
    train = np.repeat(centres, 30, axis=0) * (1 + 1e-3 * rng.normal(size=(600, 4096))).astype(np.float32)
    query = centres[:8] * (1 + 1e-3 * rng.normal(size=(8, 4096))).astype(np.float32)
    knn = KNNFamiliarity(k=10, batch_size=3).fit(train)
    Z = knn.reference_.astype(np.float64)
    from sklearn.preprocessing import normalize
    Q = normalize(query).astype(np.float64)                 # the query as the estimator normalises it
    want = np.sort(cdist(Q, Z), axis=1)[:, 9]
    with threadpool_limits(1):
        one = knn.kth_distance(query)
    with threadpool_limits(2):
        two = knn.kth_distance(query)
    np.testing.assert_allclose(one, want, rtol=1e-9)
    np.testing.assert_array_equal(one, two)
    assert (want < 0.05).all()                               # the case this is about: close neighbours


def test_group_exclusion_skips_the_querys_own_group(data):
    train = data[0][:60]
    groups = np.repeat(np.arange(12), 5)                     # 12 "paths" of 5 frames
    knn = KNNFamiliarity(k=1).fit(train, groups=groups)
    copies = train[[0, 7, 33]]
    assert knn.kth_distance(copies) == pytest.approx(0, abs=1e-3)        # finds itself
    excluded = knn.kth_distance(copies, groups=groups[[0, 7, 33]])
    assert (excluded > 0.05).all()
    # Exact: the k-th nearest row of another group, for uneven groups and several batches.
    uneven = np.r_[np.zeros(20), np.ones(3), np.full(37, 2)].astype(int)
    names = np.array(["a", "b", "c"])[uneven]                # any sortable ids
    knn = KNNFamiliarity(k=4, batch_size=25).fit(train, groups=names)
    Z = train / np.linalg.norm(train, axis=1, keepdims=True)
    Dm = cdist(Z, Z)
    Dm[names[:, None] == names[None, :]] = np.inf
    np.testing.assert_allclose(knn.kth_distance(train, groups=names), np.sort(Dm, axis=1)[:, 3], atol=1e-5)
    # A query group the fit never saw excludes nothing.
    np.testing.assert_allclose(knn.kth_distance(train[:5], groups=["zz"] * 5), knn.kth_distance(train[:5]))


def test_mahalanobis_equals_the_ledoit_wolf_formula_and_survives_dead_units(data):
    train, labels, test_in, _ = data
    train = train.copy()
    train[:, -1] = 0.0                                       # a dead ReLU unit: zero variance
    means = np.stack([train[labels == c].mean(0) for c in (0, 1)])
    cov = LedoitWolf(assume_centered=True).fit(train - means[labels]).covariance_
    P = np.linalg.inv(cov)
    d2 = np.stack([np.einsum("ij,jk,ik->i", test_in - m, P, test_in - m) for m in means], axis=1)
    est = MahalanobisFamiliarity(batch_size=50).fit(train, labels)
    np.testing.assert_allclose(est.squared_distances(test_in), d2, rtol=1e-8)
    np.testing.assert_allclose(est.score_samples(test_in), -d2.min(axis=1), rtol=1e-8)
    assert np.isfinite(est.score_samples(test_in)).all() and 0 < est.shrinkage_ <= 1


def test_whitener_cholesky_and_eigh_paths_agree_and_singular_is_floored():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T + 0.1 * np.eye(6)
    for chol in (True, False):
        W = _whitener(cov, cholesky=chol)
        np.testing.assert_allclose(W @ W.T, np.linalg.inv(cov), rtol=1e-8, atol=1e-10)
    B = rng.normal(size=(6, 3))
    singular = B @ B.T                                       # rank 3: Cholesky fails, eigh floors
    assert np.isfinite(_whitener(singular, cholesky=True)).all()


def test_mahalanobis_with_pca_still_separates(data):
    train, labels, test_in, test_out = data
    est = MahalanobisFamiliarity(n_components=12, random_state=0).fit(train, labels)
    assert est.means_.shape == (2, 12) and est.covariance_.shape == (12, 12)
    assert detection_scores(est.score_samples(test_in), est.score_samples(test_out))["auroc"] > 0.99


def test_detection_scores_worked_by_hand():
    s_in = np.arange(1.0, 21.0)                              # 20 in rows scoring 1 … 20
    # Perfectly separated and fully reversed.
    r = detection_scores(s_in, s_in - 100)
    assert (r["auroc"], r["fpr_at_95_tpr"]) == (1.0, 0.0)
    r = detection_scores(s_in, s_in + 100)
    assert (r["auroc"], r["fpr_at_95_tpr"]) == (0.0, 1.0)
    # Keeping 95 % of in (19 of 20) needs t = 2; out rows ≥ 2 are 2.5 and 10.5 → FPR 2/4.
    # AUROC = pairs (in > out) / 80 = (20 + 19 + 18 + 10) / 80.
    r = detection_scores(s_in, [0.5, 1.5, 2.5, 10.5])
    assert r["fpr_at_95_tpr"] == 0.5 and r["threshold_at_95_tpr"] == 2.0
    assert r["auroc"] == pytest.approx(67 / 80)
    assert (r["n_in"], r["n_out"]) == (20, 4)
    # All tied: chance AUROC, and a tied out row is accepted.
    r = detection_scores(np.ones(5), np.ones(3))
    assert (r["auroc"], r["fpr_at_95_tpr"]) == (0.5, 1.0)


@pytest.mark.parametrize("s_in,s_out,match", [
    ([], [1.0], "score_in is empty"), ([1.0], [], "score_out is empty"),
    ([1.0, np.nan], [1.0], "score_in contains 1 NaN"), ([1.0], [np.nan, 2.0], "score_out contains 1 NaN"),
    ([1.0], [np.inf], "score_out contains 1 infinite")])
def test_detection_scores_rejects_bad_sides_by_name(s_in, s_out, match):
    with pytest.raises(ValueError, match=match):
        detection_scores(s_in, s_out)


def test_msp():
    np.testing.assert_allclose(msp([0.0, 0.1, 0.5, 0.8, 1.0]), [1.0, 0.9, 0.5, 0.8, 1.0])
    assert msp(np.full((2, 3), 0.3)).shape == (2, 3)
    for bad in ([1.2], [-0.1], [np.nan]):
        with pytest.raises(ValueError, match="probabilities"):
            msp(bad)


def test_not_fitted_and_bad_inputs(data):
    train, labels, test_in, _ = data
    with pytest.raises(NotFittedError):
        KNNFamiliarity().score_samples(test_in)
    with pytest.raises(NotFittedError):
        MahalanobisFamiliarity().score_samples(test_in)
    with pytest.raises(ValueError, match="k must be"):
        KNNFamiliarity(k=50).fit(train[:10])
    with pytest.raises(ValueError, match="k must be"):
        KNNFamiliarity(k=0).fit(train)
    knn = KNNFamiliarity(k=3).fit(train)
    with pytest.raises(ValueError, match="fit had none"):
        knn.score_samples(test_in[:2], groups=[0, 1])
    with pytest.raises(ValueError, match="features"):
        knn.score_samples(test_in[:, :5])
    with pytest.raises(ValueError, match="inconsistent"):
        KNNFamiliarity(k=3).fit(train, groups=np.zeros(5))
    knn = KNNFamiliarity(k=3).fit(train[:6], groups=[0, 0, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="fewer than k"):
        knn.score_samples(train[:1], groups=[0])
    with pytest.raises(ValueError, match="features"):
        MahalanobisFamiliarity().fit(train, labels).score_samples(test_in[:, :5])
    with pytest.raises(ValueError, match="inconsistent"):
        MahalanobisFamiliarity().fit(train, labels[:10])
    assert clone(KNNFamiliarity(k=7)).get_params()["k"] == 7  # a well-formed scikit-learn estimator
