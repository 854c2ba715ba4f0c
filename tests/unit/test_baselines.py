"""Classical guidance baselines on hand-built observations (full, 18: target estimate 0–3,
covariance 4–13, pursuer estimate 14–17)."""
from __future__ import annotations

import numpy as np
import pytest

from stages.params import BaselineParams, GameParams
from stages.simulate.baselines import (BearingFollowing, InterceptPoint, ProportionalNavigation,
                                       RobustIntercept, intercept_time, make_baselines, sigma_points)
from stages.simulate.dynamics import wrap_angle

GAME = GameParams()
OMEGA_DT = np.deg2rad(30.0)


def obs(target, target_vel, pursuer=(0.0, 0.0), pursuer_vel=(2.0, 0.0)) -> np.ndarray:
    """One full observation row (the covariance entries do not matter to the baselines)."""
    o = np.zeros((1, 18))
    o[0, 0:2], o[0, 2:4] = target, target_vel
    o[0, 4:14] = 100.0
    o[0, 14:16], o[0, 16:18] = pursuer, pursuer_vel
    return o


def random_obs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    o = np.zeros((n, 18))
    o[:, 0:2] = rng.uniform(0, 1200, (n, 2))
    o[:, 2:4] = rng.uniform(-8, 8, (n, 2))
    o[:, 14:16] = rng.uniform(0, 1200, (n, 2))
    h, s = rng.uniform(-np.pi, np.pi, n), rng.uniform(0.1, 2.0, n)
    o[:, 16], o[:, 17] = s * np.cos(h), s * np.sin(h)
    return o


def test_make_baselines_names_in_order():
    names = [p.name for p in make_baselines(BaselineParams(), GAME)]
    assert names == ["bearing", "bearing_full_speed", "intercept", "pn", "intercept_radius", "robust_intercept"]
    assert [p.name for p in make_baselines(BaselineParams(policies=("pn", "bearing")), GAME)] == ["pn", "bearing"]
    assert all(p.obs_kind == "full" for p in make_baselines(BaselineParams(), GAME))
    pn = make_baselines(BaselineParams(policies=("pn",), pn_gain=5.0), GAME)[0]
    assert pn.gain == 5.0


def test_bearing_never_accelerates_and_turns_toward_the_target():
    o = random_obs(400)
    a = BearingFollowing("bearing", GAME, full_speed=False).act(o)
    assert a.shape == (400, 2)
    np.testing.assert_array_equal(a[:, 0], 0.0)
    assert np.abs(a[:, 1]).max() <= OMEGA_DT + 1e-12
    rel = o[:, 0:2] - o[:, 14:16]
    off = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - np.arctan2(o[:, 17], o[:, 16]))
    big = np.abs(off) > 1e-6
    np.testing.assert_array_equal(np.sign(a[big, 1]), np.sign(off[big]))
    # the turn is the full offset when it fits in one step, else ω·dt
    small = np.abs(off) <= OMEGA_DT
    np.testing.assert_allclose(a[small, 1], off[small], atol=1e-12)
    np.testing.assert_allclose(np.abs(a[~small, 1]), OMEGA_DT)


def test_bearing_turn_on_a_constructed_case():
    # target 45° to the left, heading east: turn π/6 (clipped); 10° to the right: turn −10°
    pol = BearingFollowing("bearing", GAME, full_speed=False)
    a = pol.act(np.concatenate([obs((100.0, 100.0), (0, 0)),
                                obs((100.0 * np.cos(-0.1745), 100.0 * np.sin(-0.1745)), (0, 0))]))
    np.testing.assert_allclose(a[:, 1], [OMEGA_DT, -0.1745], atol=1e-9)


def test_bearing_full_speed_accelerates():
    a = BearingFollowing("bearing_full_speed", GAME, full_speed=True).act(random_obs(50))
    np.testing.assert_array_equal(a[:, 0], GAME.max_accel)
    b = BearingFollowing("bearing", GAME, full_speed=False).act(random_obs(50))
    np.testing.assert_array_equal(a[:, 1], b[:, 1])


def test_intercept_aims_at_the_intercept_point_of_a_crossing_target():
    # target 100 m north, crossing east at 1 m/s, pursuer at 2 m/s: |(t, 100)| = 2t → t = 100/√3,
    # intercept point (57.7, 100), aim 60° (π/3)
    pol = InterceptPoint("intercept", GAME, full_speed=True)
    o = obs((0.0, 100.0), (1.0, 0.0))
    assert pol.aim(o)[0] == pytest.approx(np.pi / 3)
    a = pol.act(o)
    assert a[0, 0] == GAME.max_accel
    assert a[0, 1] == pytest.approx(OMEGA_DT)                   # 60° off the nose: clipped to 30°
    # already nearly on the aim line: turns the remaining 0.1 rad exactly
    h = np.pi / 3 - 0.1
    a = pol.act(obs((0.0, 100.0), (1.0, 0.0), pursuer_vel=(2 * np.cos(h), 2 * np.sin(h))))
    assert a[0, 1] == pytest.approx(0.1)


def test_intercept_point_is_reachable_in_the_same_time():
    """Over random solvable geometries the aim point is where target and pursuer arrive together."""
    pol = InterceptPoint("intercept", GAME, full_speed=True)
    rng = np.random.default_rng(1)
    o = random_obs(200, seed=2)
    o[:, 2:4] = rng.uniform(-1.4, 1.4, (200, 2))                 # slower than the pursuer: always solvable
    aim = pol.aim(o)
    r, v = o[:, 0:2] - o[:, 14:16], o[:, 2:4]
    # intersect the aim ray with the target's path: the ray point at distance V t equals r + v t
    u = np.stack([np.cos(aim), np.sin(aim)], -1)
    # solve r + v t = V t u for t (least squares in 2-D: exact when the aim is right)
    A = (2.0 * u - v)
    t = (A * r).sum(1) / (A * A).sum(1)
    np.testing.assert_allclose(r + v * t[:, None], 2.0 * t[:, None] * u, atol=1e-6 * np.abs(r).max())
    assert np.all(t > 0)


def test_intercept_without_solution_aims_at_closest_approach():
    # target 100 m north running east at 8 m/s (faster than 2 m/s): no intercept; the closest
    # approach of its path to the pursuer is now, at (0, 100): aim straight north
    pol = InterceptPoint("intercept", GAME, full_speed=True)
    assert pol.aim(obs((0.0, 100.0), (8.0, 0.0)))[0] == pytest.approx(np.pi / 2)
    # coming from the east along y = 400 at 8 m/s, 1000 m off: it passes out of reach (the
    # quadratic has no real root); closest approach at t = 125 s, at (0, 400): aim north again
    assert pol.aim(obs((1000.0, 400.0), (-8.0, 0.0)))[0] == pytest.approx(np.pi / 2)
    # the same on y = 100 is reachable: aim ahead of the target, east of north
    aim = pol.aim(obs((1000.0, 100.0), (-8.0, 0.0)))[0]
    t = (16000.0 - np.sqrt(16000.0**2 - 4 * 60.0 * 1010000.0)) / 120.0      # earlier root
    assert aim == pytest.approx(np.arctan2(100.0, 1000.0 - 8.0 * t))


def test_pn_turn_sign_matches_line_of_sight_rate():
    pol = ProportionalNavigation("pn", GAME, full_speed=True, gain=3.0)
    # target 500 m ahead moving north: LOS rotates counter-clockwise (λ̇ > 0) → turn left (> 0)
    left = pol.act(obs((500.0, 0.0), (0.0, 3.0)))
    right = pol.act(obs((500.0, 0.0), (0.0, -3.0)))
    assert left[0, 1] > 0 > right[0, 1]
    # λ̇ = (r × (v − u)) / |r|² = (500·3 − 0) / 500² ; turn = N λ̇ dt
    assert left[0, 1] == pytest.approx(3.0 * 1500.0 / 500.0**2)
    assert right[0, 1] == pytest.approx(-left[0, 1])
    assert left[0, 0] == GAME.max_accel


def test_pn_sign_over_random_forward_geometries():
    pol = ProportionalNavigation("pn", GAME, full_speed=True, gain=4.0)
    o = random_obs(300, seed=4)
    r, v, u = o[:, 0:2] - o[:, 14:16], o[:, 2:4], o[:, 16:18]
    rel = v - u
    lam_dot = (r[:, 0] * rel[:, 1] - r[:, 1] * rel[:, 0]) / (r * r).sum(1)
    off = wrap_angle(np.arctan2(r[:, 1], r[:, 0]) - np.arctan2(u[:, 1], u[:, 0]))
    fwd = (np.abs(off) < np.pi / 2) & (np.abs(lam_dot) > 1e-6)
    assert fwd.sum() > 50
    a = pol.act(o)
    np.testing.assert_array_equal(np.sign(a[fwd, 1]), np.sign(lam_dot[fwd]))
    assert np.abs(a[:, 1]).max() <= OMEGA_DT + 1e-12


def test_pn_turns_toward_a_target_behind():
    pol = ProportionalNavigation("pn", GAME, full_speed=True)
    a = pol.act(obs((-500.0, 10.0), (0.0, 0.0)))           # behind and slightly left
    assert a[0, 1] == pytest.approx(OMEGA_DT)
    a = pol.act(obs((-500.0, -10.0), (0.0, 0.0)))
    assert a[0, 1] == pytest.approx(-OMEGA_DT)


# -- the radius-aware and the robust intercept ---------------------------------------------------
def test_radius_law_with_no_margin_is_the_intercept_law():
    o = random_obs(2000, seed=3)
    np.testing.assert_allclose(InterceptPoint("r", GAME, True, margin=0.0).aim(o),
                               InterceptPoint("i", GAME, True).aim(o), atol=1e-9)


def test_radius_law_aims_where_the_target_comes_within_reach():
    # a target at (-300, 200) crossing at 4 m/s; the pursuer at the origin, top speed 2: the aim point
    # r + v·t lies at vmax·t + R from the pursuer
    law = InterceptPoint("r", GAME, True, margin=0.9)
    aim = law.aim(obs((-300.0, 200.0), (4.0, 0.0)))[0]
    t = (200.0 / np.tan(aim) + 300.0) / 4.0
    assert np.hypot(-300.0 + 4.0 * t, 200.0) == pytest.approx(2.0 * t + 45.0, rel=1e-6)
    # within reach already: aim at the target itself
    near = obs((30.0, 10.0), (5.0, 5.0))
    assert law.aim(near)[0] == pytest.approx(np.arctan2(10.0, 30.0))
    t_near = intercept_time(np.array([[30.0, 10.0]]), np.array([[5.0, 5.0]]), 2.0, 45.0)
    assert t_near[0] == 0.0


def test_sigma_points_are_filterpys_julier_points():
    from filterpy.kalman import JulierSigmaPoints

    rng = np.random.default_rng(4)
    x = rng.normal(size=(5, 4)) * 100
    A = rng.normal(size=(5, 4, 4))
    P = A @ np.transpose(A, (0, 2, 1)) + 4 * np.eye(4)
    points, weights = sigma_points(x, P, kappa=1.0)
    julier = JulierSigmaPoints(4, kappa=1.0)
    np.testing.assert_allclose(weights, julier.Wm)
    for i in range(5):
        # the same set of points (filterpy orders its +/- columns the same way)
        np.testing.assert_allclose(points[i], julier.sigma_points(x[i], P[i]), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.einsum("k,nkd->nd", weights, points), x)      # the weighted mean is x


def _with_cov(o: np.ndarray, P: np.ndarray) -> np.ndarray:
    o = o.copy()
    o[:, 4:14] = P[np.tril_indices(4)]
    return o


def test_robust_law_without_uncertainty_is_the_radius_aware_law():
    o = random_obs(500, seed=5)
    o[:, 4:14] = 0.0
    np.testing.assert_allclose(RobustIntercept("x", GAME, True).aim(o), InterceptPoint("r", GAME, True, margin=0.9).aim(o))


def test_robust_law_hedges_toward_the_heading_that_covers_more_hypotheses():
    # a target at (300, 200) whose velocity (-2, 3) is uncertain (3 m/s at 1σ each way): no straight run
    # at the mean's intercept point catches any sigma point, another candidate catches some, and the
    # law takes it (the coverage recomputed here, independently of the law's own arithmetic)
    P = np.diag([400.0, 400.0, 9.0, 9.0])
    o = _with_cov(obs((300.0, 200.0), (-2.0, 3.0), pursuer_vel=(2.0, 0.0)), P)
    law = RobustIntercept("x", GAME, True)
    chosen = law.aim(o)[0]
    points, weights = sigma_points(o[:, 0:4], P[None], law.kappa)

    def covered(heading: float) -> float:
        w = points[0, :, 2:] - GAME.pursuer_max_speed * np.array([np.cos(heading), np.sin(heading)])
        r = points[0, :, :2] - o[0, 14:16]
        t = np.maximum(0.0, -(r * w).sum(1) / (w * w).sum(1))
        return float(((np.linalg.norm(r + w * t[:, None], axis=1) <= GAME.capture_radius) * weights).sum())

    mean_aim = InterceptPoint("r", GAME, True, margin=0.9).aim(o)[0]
    assert covered(mean_aim) == 0.0 and covered(chosen) > 0.0
    assert abs(wrap_angle(chosen - mean_aim)) > 0.1
    # where the mean's aim covers as much as any candidate, the law keeps it
    P2 = np.diag([1.0, 1.0, 0.01, 64.0])
    o2 = _with_cov(obs((400.0, 0.0), (0.0, 0.5)), P2)
    assert law.aim(o2)[0] == pytest.approx(InterceptPoint("r", GAME, True, margin=0.9).aim(o2)[0])


def test_sigma_points_survive_a_covariance_rounding_left_indefinite():
    good = np.diag([2500.0, 2500.0, 9.0, 9.0])
    bad = np.diag([2500.0, 2500.0, 9.0, -1e-6])                # a hair below positive semi-definite
    x = np.zeros((2, 4))
    points, weights = sigma_points(x, np.stack([good, bad]), kappa=1.0)
    assert np.isfinite(points).all()
    np.testing.assert_allclose(points[0], sigma_points(x[:1], good[None], 1.0)[0][0])   # the good one untouched
    np.testing.assert_allclose(points[1, :, 3], 0.0, atol=1e-9)                         # no spread where none is
    o = _with_cov(obs((300.0, 200.0), (-2.0, 3.0)), bad)
    assert np.isfinite(RobustIntercept("x", GAME, True).aim(o)).all()
