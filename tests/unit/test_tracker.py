"""Kalman tracking: the hand-vectorised BatchTracker against filterpy, and the shape of R and P."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.consistency import coast, nees, track_consistency
from stages.simulate.tracker import (TRIL, BatchTracker, covariance_from_tril, covariance_tril, initial_track,
                                     make_filter)


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random symmetric positive-definite 2×2 matrices, eigenvalues 10²…300² m², any orientation."""
    angle = rng.uniform(-np.pi, np.pi, n)
    c, s = np.cos(angle), np.sin(angle)
    U = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    lam = rng.uniform(10.0, 300.0, (n, 2)) ** 2
    return U @ (lam[:, :, None] * U.transpose(0, 2, 1))


def _los_variance(P: np.ndarray, bearing: float) -> float:
    u = np.array([np.cos(bearing), np.sin(bearing)])
    return float(u @ P[:2, :2] @ u)


@pytest.mark.parametrize("process_noise", [1.0e-10, 0.3])
def test_batch_tracker_equals_filterpy(process_noise):
    game = GameParams(target_process_noise=process_noise)
    rng = np.random.default_rng(42)
    n, steps = 6, 60
    R0 = _random_spd(rng, n)
    assert np.all(np.linalg.eigvalsh(R0) > 0)
    z0 = rng.uniform(0, 1200, (n, 2))
    x0, P0 = initial_track(z0, R0, game)
    batch = BatchTracker(x0, P0, game)
    filters = [make_filter(x0[i], P0[i], game) for i in range(n)]
    truth = np.concatenate([z0, rng.uniform(-8, 8, (n, 2))], -1)
    for _ in range(steps):
        truth[:, :2] += truth[:, 2:] * game.dt
        R = _random_spd(rng, n)
        z = truth[:, :2] + np.einsum("nij,nj->ni", np.linalg.cholesky(R), rng.standard_normal((n, 2)))
        batch.predict()
        for kf in filters:
            kf.predict()
        np.testing.assert_allclose(batch.x, [kf.x[:, 0] for kf in filters], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.P, [kf.P for kf in filters], rtol=1e-9, atol=1e-9)
        batch.update(z, R)
        for i, kf in enumerate(filters):
            kf.update(z[i], R=R[i])
        np.testing.assert_allclose(batch.x, [kf.x[:, 0] for kf in filters], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.P, [kf.P for kf in filters], rtol=1e-9, atol=1e-9)
    # the filters did work: the estimate is near the truth, and velocity was learnt from zero
    assert np.abs(batch.x[:, :2] - truth[:, :2]).max() < 300.0
    assert np.all(batch.P[:, 2, 2] < game.track_velocity_sigma**2 / 4)


def test_batch_tracker_subsets_equal_filterpy():
    """The simulator predicts/updates only its live games (a slice, or an index array)."""
    game = GameParams(target_process_noise=0.1)
    rng = np.random.default_rng(3)
    n = 5
    x0, P0 = initial_track(rng.uniform(0, 1000, (n, 2)), _random_spd(rng, n), game)
    batch = BatchTracker(x0, P0, game)
    filters = [make_filter(x0[i], P0[i], game) for i in range(n)]
    for step in range(50):
        idx = slice(0, 5 - step // 15) if step % 2 else np.flatnonzero(rng.random(n) < 0.6)
        members = np.arange(n)[idx]
        z = rng.uniform(0, 1000, (len(members), 2))
        R = _random_spd(rng, len(members))
        batch.predict(idx)
        batch.update(z, R, idx)
        for j, i in enumerate(members):
            filters[i].predict()
            filters[i].update(z[j], R=R[j])
        np.testing.assert_allclose(batch.x, [kf.x[:, 0] for kf in filters], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.P, [kf.P for kf in filters], rtol=1e-9, atol=1e-9)


def test_permute_reorders_filters():
    game = GameParams()
    rng = np.random.default_rng(0)
    x0, P0 = initial_track(rng.uniform(0, 100, (4, 2)), _random_spd(rng, 4), game)
    batch = BatchTracker(x0, P0, game)
    batch.permute(np.array([2, 0, 1]), 3)
    np.testing.assert_array_equal(batch.x, x0[[2, 0, 1, 3]])
    np.testing.assert_array_equal(batch.P, P0[[2, 0, 1, 3]])


def test_initial_track_from_first_measurement():
    game = GameParams()
    z = np.array([[100.0, 200.0]])
    R = np.array([[[900.0, 50.0], [50.0, 400.0]]])
    x, P = initial_track(z, R, game)
    np.testing.assert_array_equal(x, [[100.0, 200.0, 0.0, 0.0]])
    np.testing.assert_array_equal(P[0, :2, :2], R[0])
    np.testing.assert_array_equal(np.diag(P[0])[2:], [64.0, 64.0])
    assert np.count_nonzero(P[0, :2, 2:]) == 0


def test_covariance_tril_is_row_by_row_lower_triangle():
    P = np.arange(16, dtype=float).reshape(1, 4, 4)
    np.testing.assert_array_equal(covariance_tril(P)[0], [0, 4, 5, 8, 9, 10, 12, 13, 14, 15])
    assert len(TRIL[0]) == 10


@pytest.mark.parametrize("bearing", [0.0, 0.7, 2.0, -2.5])
def test_measurement_ellipse_follows_the_line_of_sight(bearing):
    game = GameParams()   # σr 50 m, σθ 3°: range noise dominates under ~955 m, bearing noise beyond
    los = np.array([np.cos(bearing), np.sin(bearing)])
    across = np.array([-np.sin(bearing), np.cos(bearing)])
    b = np.full(2, bearing)
    _, R = dyn.convert_measurement(np.array([200.0, 5000.0]), b, np.zeros((2, 2)), game)
    for k, (r, major) in enumerate([(200.0, los), (5000.0, across)]):
        vals, vecs = np.linalg.eigh(R[k])
        assert abs(vecs[:, 1] @ major) == pytest.approx(1.0, abs=1e-9), f"r = {r}"
        # and its variances are σr² along, (r σθ)² across plus the second-order terms, plus the
        # pursuer's own σ² each way
        s_t = np.deg2rad(3.0)
        assert los @ R[k] @ los == pytest.approx(50.0**2 + 10.0**2)
        assert across @ R[k] @ across == pytest.approx((r * s_t) ** 2 + 50.0**2 * (s_t**2 + 10.0**2 / r**2) + 10.0**2)


def test_repeated_updates_shrink_the_covariance_along_the_line_of_sight():
    game = GameParams()
    bearing, rng_m = 0.7, 400.0
    target = rng_m * np.array([np.cos(bearing), np.sin(bearing)])
    rng = np.random.default_rng(5)
    b = np.array([bearing])
    z, R = dyn.convert_measurement(np.array([rng_m]), b, np.zeros((1, 2)), game)
    x0, P0 = initial_track(z, R, game)
    tracker = BatchTracker(x0, P0, game)
    before = _los_variance(tracker.P[0], bearing)
    history = [before]
    for _ in range(30):
        r = np.array([rng_m + 50.0 * rng.standard_normal()])
        z, R = dyn.convert_measurement(r, b + np.deg2rad(3.0) * rng.standard_normal(), np.zeros((1, 2)), game)
        tracker.predict()
        tracker.update(z, R)
        history.append(_los_variance(tracker.P[0], bearing))
    after = history[-1]
    assert after < 0.25 * before
    assert np.all(np.diff(history[5:]) < 0)      # steadily shrinking once the velocity is learnt
    assert np.linalg.norm(tracker.x[0, :2] - target) < 60.0
    assert np.all(np.linalg.eigvalsh(tracker.P[0]) > 0)


# -- consistency (NEES) ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nees_scenarios():
    from stages.params import PursuitScenarioParams
    from stages.simulate.scenarios import make_scenario_sets

    game = _consistent_game()
    return make_scenario_sets(PursuitScenarioParams(seed=11, n_train=2, n_test=4000, game=game))["test"]


def _consistent_game() -> GameParams:
    return GameParams(track_velocity_sigma=8.0 / np.sqrt(6))


def test_nees_is_the_mahalanobis_norm():
    P = np.array([[[4.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 9.0, 0], [0, 0, 0, 1.0]]])
    assert nees(np.array([[2.0, 1.0, 3.0, 0.0]]), P)[0] == pytest.approx(3.0)


def test_track_is_consistent_within_the_chi2_band(nees_scenarios):
    """4,000 games played without looking at the estimate (no selection by its error): the mean NEES
    at every checked step, out to 200 s, lies in the χ²(4M)/M 95 % band."""
    res = track_consistency(coast, nees_scenarios, _consistent_game(), steps=(5, 10, 20, 50, 100, 200))
    assert len(res["steps"]) == 6
    for k, row in res["steps"].items():
        assert row["games"] > 2000
        assert row["inside"], f"step {k}: mean NEES {row['mean_nees']:.3f} outside [{row['band_low']:.3f}, {row['band_high']:.3f}]"


def test_line_of_sight_from_this_steps_self_estimate_biases_the_track(nees_scenarios):
    """R oriented from this step's self-estimate, whose error is also in z: the late NEES leaves the band."""
    game = dataclasses.replace(_consistent_game(), line_of_sight_from="current")
    for row in track_consistency(coast, nees_scenarios, game, steps=(200, 300))["steps"].values():
        assert row["mean_nees"] > row["band_high"], f"{row['mean_nees']:.3f} ≤ {row['band_high']:.3f}"


def test_measured_range_covariance_is_overconfident(nees_scenarios):
    """The earlier form (R at the noisy measured range) drifts above the band: the fix is what passes."""
    game = dataclasses.replace(_consistent_game(), measurement_covariance_at="measured")
    res = track_consistency(coast, nees_scenarios, game, steps=(50, 100))
    assert all(row["mean_nees"] > row["band_high"] for row in res["steps"].values())
    fixed = track_consistency(coast, nees_scenarios, _consistent_game(), steps=(100,))
    assert res["steps"]["100"]["mean_nees"] > fixed["steps"]["100"]["mean_nees"] + 0.3


def test_covariance_from_tril_inverts_covariance_tril():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 4, 4))
    P = A @ np.transpose(A, (0, 2, 1))
    back = covariance_from_tril(covariance_tril(P))
    np.testing.assert_array_equal(back, np.transpose(back, (0, 2, 1)))      # symmetric exactly
    np.testing.assert_array_equal(covariance_tril(back), covariance_tril(P))
    np.testing.assert_allclose(back, P, rtol=0, atol=1e-12)
