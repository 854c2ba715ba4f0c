"""Post-hoc OOD scores (energy, MaxLogit, ReAct, ASH-S, ViM, image statistics) and the PaRCE-style
competency: each checked against its paper's formula on a hand-built case computed independently here
(closed forms, direct loops), orientation (higher = familiar), and input errors naming the input."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from sklearn.base import clone

from stages.encode.ood_scores import (N_CELL_FEATURES, ImageStatsProbe, ReActEnergy, ViM, ash_energy, ash_s,
                                      energy, image_statistics, max_logit, vim_dimension)
from stages.encode.parce import ParceScore, reconstruction_loss, train_autoencoder


def lse(row) -> float:
    """log Σ exp by a direct loop, shifted by the max."""
    m = max(row)
    return m + math.log(sum(math.exp(v - m) for v in row))


def logits_loop(x, W, b) -> list[float]:
    return [sum(W[c][j] * x[j] for j in range(len(x))) + b[c] for c in range(len(b))]


# ------------------------------------------------------------------------------------ energy, MaxLogit

def test_energy_matches_closed_form():
    logits = np.array([[0.0, math.log(3.0)], [1000.0, 1000.0], [-2.0, 5.0]])
    got = energy(logits)
    assert got[0] == pytest.approx(math.log(4.0))                # log(1 + 3)
    assert got[1] == pytest.approx(1000.0 + math.log(2.0))       # no overflow
    assert got[2] == pytest.approx(math.log(math.exp(-2) + math.exp(5)))
    # T · log Σ exp(l / T) at T = 2: 2 log(1 + √3)
    assert energy(logits, temperature=2.0)[0] == pytest.approx(2 * math.log(1 + math.sqrt(3)))


def test_max_logit_and_orientation():
    logits = np.array([[8.0, -8.0], [0.1, 0.0], [-3.0, 2.5]])
    np.testing.assert_array_equal(max_logit(logits), [8.0, 0.1, 2.5])
    e = energy(logits)
    assert e[0] > e[1] and max_logit(logits)[0] > max_logit(logits)[1]   # confident row is more familiar


@pytest.mark.parametrize("bad, match", [(np.zeros(3), "logits must be a 2-D"),
                                        (np.array([[0.0, np.nan]]), "logits contains 1 NaN"),
                                        (np.array([[0.0, np.inf]]), "logits contains 0 NaN and 1 infinite")])
def test_logit_scores_reject_bad_logits(bad, match):
    with pytest.raises(ValueError, match=match):
        energy(bad)
    with pytest.raises(ValueError, match=match):
        max_logit(bad)


def test_energy_rejects_bad_temperature():
    with pytest.raises(ValueError, match="temperature"):
        energy(np.zeros((1, 2)), temperature=0.0)


# ------------------------------------------------------------------------------------------------ ReAct

W5 = [[1.0, -0.5, 0.2, 0.0, 0.3], [-1.0, 0.5, 0.0, 0.4, -0.1]]
B2 = [0.25, -0.75]


def test_react_threshold_and_score_match_the_formula():
    fit = np.arange(1.0, 11.0).reshape(2, 5)                    # pooled 1..10
    est = ReActEnergy(np.array(W5), np.array(B2), percentile=90).fit(fit)
    # numpy's linear percentile: position 0.9 · 9 = 8.1 between 9 and 10 → 9.1
    assert est.threshold_ == pytest.approx(9.1)
    x = [0.0, 5.0, 20.0, 9.1, 100.0]
    clipped = [min(v, 9.1) for v in x]
    expected = lse(logits_loop(clipped, W5, B2))
    assert est.score_samples(np.array([x]))[0] == pytest.approx(expected)
    # temperature enters as T · lse(l / T)
    est2 = ReActEnergy(np.array(W5), np.array(B2), temperature=2.0).fit(fit)
    assert est2.score_samples(np.array([x]))[0] == pytest.approx(
        2 * lse([v / 2 for v in logits_loop(clipped, W5, B2)]))
    assert clone(est).get_params()["percentile"] == 90


def test_react_orientation():
    rng = np.random.default_rng(0)
    W = np.zeros((2, 8))
    W[0, 0], W[1, 1] = 2.0, 2.0
    fit = np.abs(rng.normal(size=(100, 8)))
    fit[:50, 0] += 4.0                                           # class 0 fires unit 0, class 1 unit 1
    fit[50:, 1] += 4.0
    est = ReActEnergy(W, np.zeros(2)).fit(fit)
    s_in = est.score_samples(fit)
    s_out = est.score_samples(np.zeros((1, 8)))                  # nothing fires: logits = bias
    assert s_out[0] < s_in.min()


def test_react_rejects_bad_input():
    W, b = np.array(W5), np.array(B2)
    with pytest.raises(ValueError, match="X has 4 columns, but weight has 5"):
        ReActEnergy(W, b).fit(np.ones((3, 4)))
    with pytest.raises(ValueError, match="X contains 1 NaN"):
        ReActEnergy(W, b).fit(np.array([[1.0, 2.0, np.nan, 0.0, 1.0]]))
    with pytest.raises(ValueError, match="bias must have shape"):
        ReActEnergy(W, np.zeros(3)).fit(np.ones((3, 5)))
    with pytest.raises(ValueError, match="percentile"):
        ReActEnergy(W, b, percentile=100).fit(np.ones((3, 5)))
    with pytest.raises(ValueError, match="would zero every activation"):
        ReActEnergy(W, b).fit(np.zeros((3, 5)))
    est = ReActEnergy(W, b).fit(np.ones((3, 5)))
    with pytest.raises(ValueError, match="X has 2 columns"):
        est.score_samples(np.ones((1, 2)))


# -------------------------------------------------------------------------------------------------- ASH

def test_ash_s_matches_the_official_rule():
    x = np.array([[1.0, 2.0, 3.0, 4.0, 0, 0, 0, 0, 0, 0], [0.0] * 10])
    # d = 10, p = 80: k = 10 − round(8) = 2 kept, s1 = 10, s2 = 7, scale e^(10/7)
    expected = np.zeros((2, 10))
    expected[0, 2], expected[0, 3] = 3 * math.exp(10 / 7), 4 * math.exp(10 / 7)
    got = ash_s(x, percentile=80)
    np.testing.assert_allclose(got, expected)                    # the all-zero row stays zero
    W = np.arange(20.0).reshape(2, 10) / 10.0
    b = np.array([0.5, -0.5])
    want = [lse(logits_loop(list(r), W.tolist(), b.tolist())) for r in expected]
    np.testing.assert_allclose(ash_energy(x, W, b, percentile=80), want)


def test_ash_rejects_bad_input():
    with pytest.raises(ValueError, match="features must be non-negative"):
        ash_s(np.array([[1.0, -0.1]]))
    with pytest.raises(ValueError, match="features contains 1 NaN"):
        ash_s(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="features has 3 columns, but weight has 2"):
        ash_energy(np.ones((1, 3)), np.ones((2, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="keeps no unit"):
        ash_s(np.ones((1, 10)), percentile=99.9)


# -------------------------------------------------------------------------------------------------- ViM

W6 = np.array([[1.0, 0.0, 0.5, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, -1.0]])
B6 = np.array([1.0, -2.0])


def vim_case():
    """Fit rows z = x − u on the axes with second moments 18, 8, 2 (×1/6): P = span(e1, e2) for D = 2."""
    u, *_ = np.linalg.lstsq(W6, -B6, rcond=None)                # minimum-norm solution of W u = −b
    Z = np.zeros((6, 6))
    Z[0, 0], Z[1, 0], Z[2, 1], Z[3, 1], Z[4, 2], Z[5, 2] = 3, -3, 2, -2, 1, -1
    return u, Z, Z + u


def test_vim_matches_the_paper_on_a_constructed_case():
    u, Z, X = vim_case()
    est = ViM(W6, B6, n_components=2).fit(X)
    np.testing.assert_allclose(est.origin_, u, atol=1e-12)
    np.testing.assert_allclose(W6 @ est.origin_, -B6, atol=1e-12)
    resid = [math.sqrt(sum(v * v for v in z[2:])) for z in Z]   # outside span(e1, e2)
    np.testing.assert_allclose(est.residual_norm(X), resid, atol=1e-12)
    max_logits = [max(logits_loop(list(x), W6.tolist(), B6.tolist())) for x in X]
    alpha = sum(max_logits) / sum(resid)                         # Eq. 5: Σ max logit / Σ ‖x^P⊥‖
    assert est.alpha_ == pytest.approx(alpha)
    q = u + np.array([1.0, 1.0, 0.0, 2.0, 0.0, 0.0])             # residual norm 2
    lq = logits_loop(list(q), W6.tolist(), B6.tolist())
    vlogit = alpha * 2.0
    assert est.virtual_logit(q[None])[0] == pytest.approx(vlogit)
    p_virtual = math.exp(vlogit) / (sum(math.exp(v) for v in lq) + math.exp(vlogit))
    got = est.score_samples(q[None])[0]
    assert got == pytest.approx(lse(lq) - vlogit)
    assert got == pytest.approx(-math.log(p_virtual / (1 - p_virtual)))   # negative log-odds of the virtual class


def test_vim_default_dimension_rule_and_cap():
    assert (vim_dimension(4096), vim_dimension(2048), vim_dimension(1024), vim_dimension(768),
            vim_dimension(100)) == (1000, 1000, 512, 512, 50)
    u, Z, X = vim_case()
    extra = np.zeros((2, 6))
    extra[:, 3] = 0.5, -0.5                                      # a fourth axis, so 3 dims leave a residual
    assert ViM(W6, B6).fit(np.vstack([X, extra + u])).n_components_ == 3   # d // 2 = 3 < n − 1 = 7
    assert ViM(W6, B6).fit(X[[0, 2, 4]]).n_components_ == 2      # capped at n − 1


def test_vim_orientation():
    rng = np.random.default_rng(0)
    d = 20
    W, b = rng.normal(size=(2, d)), rng.normal(size=2)
    basis = np.linalg.qr(rng.normal(size=(d, 3)))[0]
    fit = rng.normal(size=(300, 3)) * 3 @ basis.T + 0.05 * rng.normal(size=(300, d))
    est = ViM(W, b, n_components=3).fit(fit)
    test_in = rng.normal(size=(50, 3)) * 3 @ basis.T + 0.05 * rng.normal(size=(50, d))
    test_out = test_in + 2.0 * rng.normal(size=(50, d))          # large off-subspace part
    assert np.median(est.score_samples(test_in)) > np.median(est.score_samples(test_out))
    assert est.residual_norm(test_out).min() > est.residual_norm(test_in).max()


def test_vim_rejects_bad_input():
    _, _, X = vim_case()
    with pytest.raises(ValueError, match="n_components must be an int in"):
        ViM(W6, B6, n_components=6).fit(X)
    with pytest.raises(ValueError, match="X has 5 columns, but weight has 6"):
        ViM(W6, B6).fit(X[:, :5])
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(ValueError, match="X contains 1 NaN"):
        ViM(W6, B6).fit(Xn)
    with pytest.raises(ValueError, match="weight must be a 2-D"):
        ViM(np.ones(6), B6).fit(X)
    with pytest.raises(ValueError, match="all residual norms are 0"):
        ViM(W6, B6, n_components=2).fit(X[:4])                   # rows only on e1, e2
    est = ViM(W6, B6, n_components=2).fit(X)
    with pytest.raises(ValueError, match="X contains 1 NaN"):
        est.score_samples(Xn)


# ------------------------------------------------------------------------------------- image statistics

def expected_statistics(frame: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The features by direct per-cell computation: each cell converted alone, histogramdd binning."""
    H, W, _ = frame.shape
    out = []
    for r in range(rows):
        for c in range(cols):
            cell = np.ascontiguousarray(frame[r * H // rows:(r + 1) * H // rows, c * W // cols:(c + 1) * W // cols])
            hsv = cv2.cvtColor(cell, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(float)
            hist, _ = np.histogramdd(hsv, bins=[np.linspace(0, 180, 9), np.linspace(0, 256, 5),
                                                np.linspace(0, 256, 5)])
            v = hsv[:, 2]
            edges = cv2.Canny(cv2.cvtColor(cell, cv2.COLOR_RGB2GRAY), 50, 150)
            out.append(np.r_[hist.ravel() / len(hsv), v.mean() / 255, v.std() / 255,
                             4 * np.count_nonzero(edges) / len(hsv)])
    return np.concatenate(out)


def test_image_statistics_match_a_direct_computation():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(3, 24, 38, 3), dtype=np.uint8)
    frames[1] = 40                                                   # a flat grey frame
    frames[2, :, :19] = (0, 0, 0)
    frames[2, :, 19:] = (255, 255, 255)                              # a step edge
    got = image_statistics(frames, rows=2, cols=3, chunk_size=2)     # chunks of 2 + 1 frames
    assert got.dtype == np.float32 and got.shape == (3, 6 * N_CELL_FEATURES)
    for i, frame in enumerate(frames):
        np.testing.assert_allclose(got[i], expected_statistics(frame, 2, 3), atol=1e-6)
    cells = got.reshape(3, 6, N_CELL_FEATURES)
    np.testing.assert_allclose(cells[:, :, :128].sum(axis=2), 1.0, atol=1e-6)   # shares
    assert (cells[1, :, -1] == 0).all()                                # flat: no edges
    assert cells[2, 1, -1] > 0                                         # the middle column holds the step


def test_image_statistics_of_a_pure_colour():
    red = np.zeros((1, 30, 30, 3), dtype=np.uint8)
    red[..., 0] = 255                                                # OpenCV HSV (0, 255, 255)
    cells = image_statistics(red).reshape(9, N_CELL_FEATURES)
    expected = np.zeros(N_CELL_FEATURES)
    expected[0 * 16 + 3 * 4 + 3] = 1.0                               # H bin 0, S bin 3, V bin 3
    expected[128] = 1.0                                              # V mean / 255; std 0; no edges
    np.testing.assert_allclose(cells, np.tile(expected, (9, 1)), atol=1e-7)


RGB_SHAPE = r"images must be an \(n, H, W, 3\)"


@pytest.mark.parametrize("bad, match", [(np.zeros((2, 16, 16, 3)), "images must be uint8"),
                                        (np.zeros((2, 16, 16), dtype=np.uint8), RGB_SHAPE),
                                        (np.zeros((2, 16, 16, 4), dtype=np.uint8), RGB_SHAPE),
                                        (np.zeros((1, 6, 16, 3), dtype=np.uint8), "too small")])
def test_image_statistics_reject_bad_images(bad, match):
    with pytest.raises(ValueError, match=match):
        image_statistics(bad)


def smooth_frames(rng, n, size=32):
    """Blue-green gradients with mild noise: the in-distribution frames of the image tests."""
    yy, xx = np.mgrid[0:size, 0:size] / size
    base = np.stack([0.1 + 0 * xx, 0.3 + 0.4 * yy, 0.4 + 0.4 * xx], axis=-1)
    gains = rng.uniform(0.6, 1.0, size=(n, 1, 1, 1))
    f = base[None] * gains + rng.normal(0, 0.02, size=(n, size, size, 3))
    return np.clip(f * 255, 0, 255).astype(np.uint8)


def test_image_stats_probe_formula_and_orientation():
    rng = np.random.default_rng(0)
    fit = smooth_frames(rng, 60)
    probe = ImageStatsProbe(n_components=5, random_state=0).fit(fit)
    held_in = smooth_frames(rng, 20)
    noise = rng.integers(0, 256, size=(20, 32, 32, 3), dtype=np.uint8)
    s_in, s_out = probe.score_samples(held_in), probe.score_samples(noise)
    assert s_out.max() < s_in.min()
    f = image_statistics(held_in).astype(np.float64)
    V, mu = probe.pca_.components_, probe.pca_.mean_
    recon = mu + (f - mu) @ V.T @ V
    np.testing.assert_allclose(s_in, -np.square(f - recon).sum(axis=1), rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="n_components must be an int in"):
        ImageStatsProbe(n_components=61).fit(fit)


# -------------------------------------------------------------------------------------------------- PaRCE

# Tiny batches run fastest on one thread (two OpenMP threads on a shared core wait at every op).
ONE = {"num_threads": 1}


@pytest.fixture(scope="module")
def autoencoder_case():
    rng = np.random.default_rng(1)
    fit, held_in = smooth_frames(rng, 64, size=16), smooth_frames(rng, 16, size=16)
    noise = rng.integers(0, 256, size=(16, 16, 16, 3), dtype=np.uint8)
    model = train_autoencoder(fit, epochs=12, batch_size=16, learning_rate=3e-3, downsample=1, seed=0,
                              **ONE)
    return model, fit, held_in, noise


def test_autoencoder_learns_the_fitted_frames(autoencoder_case):
    model, _, held_in, noise = autoencoder_case
    log = model.training_log
    assert log["epochs_completed"] == 12 and not log["hit_time_limit"]
    assert log["epoch_losses"][-1] < log["epoch_losses"][0]
    l_in = reconstruction_loss(model, held_in, batch_size=5, **ONE)
    l_out = reconstruction_loss(model, noise, **ONE)
    assert l_in.shape == (16,) and ((l_in >= 0) & (l_in <= 1)).all()
    assert l_in.max() < l_out.min()


def test_autoencoder_training_is_seeded_and_leaves_the_global_rng():
    frames = smooth_frames(np.random.default_rng(2), 8, size=16)
    state, threads = torch.get_rng_state(), torch.get_num_threads()
    a = train_autoencoder(frames, epochs=2, batch_size=4, downsample=1, seed=3, **ONE)
    b = train_autoencoder(frames, epochs=2, batch_size=4, downsample=1, seed=3, **ONE)
    c = train_autoencoder(frames, epochs=2, batch_size=4, downsample=1, seed=4, **ONE)
    assert torch.equal(state, torch.get_rng_state()) and torch.get_num_threads() == threads
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_autoencoder_time_limit_and_bad_input():
    frames = smooth_frames(np.random.default_rng(2), 8, size=16)
    m = train_autoencoder(frames, epochs=50, batch_size=4, downsample=1, max_seconds=1e-9, **ONE)
    assert m.training_log["hit_time_limit"] and m.training_log["batches"] == 1
    with pytest.raises(ValueError, match="images of 30 × 30 do not fit"):
        train_autoencoder(np.zeros((2, 30, 30, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="images must be uint8"):
        reconstruction_loss(m, frames.astype(np.float32))
    with pytest.raises(ValueError, match="epochs must be an int"):
        train_autoencoder(frames, epochs=0, downsample=1)


def test_parce_gaussian_p_id_is_the_survival_function_and_decreasing():
    losses_fit = np.array([0.010, 0.012, 0.008, 0.011, 0.009])
    mu = sum(losses_fit) / 5
    sigma = math.sqrt(sum((v - mu) ** 2 for v in losses_fit) / 4)
    est = ParceScore().fit(losses_fit)
    grid = np.linspace(0.0, 0.03, 61)
    p = est.p_in_distribution(grid)
    assert (np.diff(p) < 0).all() and ((p >= 0) & (p <= 1)).all()
    for ell, got in zip(grid, p):
        assert got == pytest.approx(0.5 * math.erfc((ell - mu) / (sigma * math.sqrt(2))), abs=1e-12)
    assert est.p_in_distribution(np.array([mu]))[0] == pytest.approx(0.5)


def test_parce_empirical_p_id_is_the_conformal_p_value():
    est = ParceScore(method="empirical").fit([1.0, 2.0, 3.0, 4.0])
    # (1 + #{fitted ≥ ℓ}) / (n + 1)
    np.testing.assert_allclose(est.p_in_distribution([0.0, 2.0, 2.5, 4.0, 10.0]),
                               [5 / 5, 4 / 5, 3 / 5, 2 / 5, 1 / 5])
    p = est.p_in_distribution(np.linspace(0, 5, 51))
    assert (np.diff(p) <= 0).all()


def test_parce_competency_is_p_id_times_msp():
    est = ParceScore().fit([0.010, 0.012, 0.008, 0.011, 0.009])
    losses = np.array([0.005, 0.010, 0.020])
    p_pos = np.array([0.9, 0.2, 0.5])
    want = est.p_in_distribution(losses) * np.array([0.9, 0.8, 0.5])   # max(p, 1 − p) by hand
    np.testing.assert_allclose(est.score(losses, p_pos), want)
    s = est.score(losses, np.array([0.9, 0.9, 0.9]))
    assert s[0] > s[1] > s[2]                                        # higher loss, lower competency


def test_parce_score_rejects_bad_input():
    with pytest.raises(ValueError, match="losses_fit contains 1 NaN"):
        ParceScore().fit([0.1, np.nan])
    with pytest.raises(ValueError, match="losses_fit are all equal"):
        ParceScore().fit([0.1, 0.1])
    with pytest.raises(ValueError, match="method must be"):
        ParceScore(method="beta").fit([0.1, 0.2])
    est = ParceScore().fit([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="losses must be a non-empty 1-D"):
        est.p_in_distribution(np.ones((2, 2)))
    with pytest.raises(ValueError, match="p_positive has shape"):
        est.score([0.1, 0.2], [0.5])
    with pytest.raises(ValueError, match="p_positive must be probabilities"):
        est.score([0.1], [1.5])


def test_image_stats_probe_error_equals_scikit_learns_pca_round_trip():
    """feature_error writes PCA.transform + inverse_transform out (no per-call validation): it must
    give the library's answer, one frame or many."""
    rng = np.random.default_rng(3)
    fit = rng.random((300, 40))
    probe = ImageStatsProbe(n_components=7, random_state=0).fit_features(fit)
    F = rng.random((25, 40)) * 2.0
    want = np.square(F - probe.pca_.inverse_transform(probe.pca_.transform(F))).sum(axis=1)
    # the same products in the same order: bitwise the library's answer, so the stage's outputs stand
    np.testing.assert_array_equal(probe.feature_error(F), want)
    np.testing.assert_array_equal(probe.feature_error(F[:1]), want[:1])
