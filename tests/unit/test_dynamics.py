"""Pursuit physics (stages.simulate.dynamics) and game ends, through the pure functions and through
PursuitGames (the batched simulator the env and the record stage both use)."""
from __future__ import annotations

import dataclasses

from dataclasses import replace

import numpy as np
import pytest

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.games import PursuitGames

OMEGA_DT = np.deg2rad(30.0)  # Table 5: 30 °/s at dt = 1 s


def _pursuer(h=0.0, s=1.0, n=1):
    return np.zeros((n, 2)), np.full(n, h), np.full(n, s)


# -- actions and the pursuer ------------------------------------------------------------------
def test_action_bounds_match_table5():
    low, high = dyn.action_bounds(GameParams())
    np.testing.assert_allclose(low, [-4.0, -OMEGA_DT])
    np.testing.assert_allclose(high, [4.0, OMEGA_DT])
    low, high = dyn.action_bounds(GameParams(dt=0.5, turn_rate_deg=20.0, max_accel=3.0))
    np.testing.assert_allclose(high, [3.0, np.deg2rad(10.0)])


@pytest.mark.parametrize("dphi", [1.0, 3.0, -2.0, 100.0])
def test_turn_beyond_rate_is_clipped_to_omega_dt(dphi):
    game = GameParams()
    act = dyn.check_actions(np.array([[0.0, dphi]]), game)
    assert act[0, 1] == pytest.approx(np.sign(dphi) * OMEGA_DT)
    p, h, s = dyn.step_pursuer(*_pursuer(h=0.2), act, game)
    assert dyn.wrap_angle(h[0] - 0.2) == pytest.approx(np.sign(dphi) * OMEGA_DT)


def test_heading_changes_at_most_omega_dt_over_many_random_actions():
    game = GameParams()
    rng = np.random.default_rng(0)
    h = rng.uniform(-np.pi, np.pi, 500)
    actions = rng.uniform(-5, 5, (500, 2))
    p, h2, s2 = dyn.step_pursuer(np.zeros((500, 2)), h, np.ones(500), dyn.check_actions(actions, game), game)
    change = np.abs(dyn.wrap_angle(h2 - h))
    assert change.max() <= OMEGA_DT + 1e-12
    inside = np.abs(actions[:, 1]) <= OMEGA_DT
    np.testing.assert_allclose(change[inside], np.abs(actions[inside, 1]), atol=1e-12)


def test_speed_is_clipped_to_zero_and_vmax():
    game = GameParams()   # vmax 2 m/s
    p0, h0, _ = _pursuer(n=3)
    s0 = np.array([0.5, 1.5, 1.9])
    act = dyn.check_actions(np.array([[-4.0, 0.0], [4.0, 0.0], [0.05, 0.0]]), game)
    p, h, s = dyn.step_pursuer(p0, h0, s0, act, game)
    np.testing.assert_allclose(s, [0.0, 2.0, 1.95])
    # the move uses the new speed along the new heading
    np.testing.assert_allclose(p[:, 0], [0.0, 2.0, 1.95])
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-12)


def test_rotate_then_accelerate_along_new_heading():
    game = GameParams()
    act = np.array([[1.0, 0.3]])
    p, h, s = dyn.step_pursuer(np.array([[10.0, 20.0]]), np.array([0.0]), np.array([1.0]), act, game)
    assert h[0] == pytest.approx(0.3)
    assert s[0] == pytest.approx(2.0)
    np.testing.assert_allclose(p[0], [10.0 + 2.0 * np.cos(0.3), 20.0 + 2.0 * np.sin(0.3)])


def test_acceleration_is_clipped_to_max_accel():
    game = GameParams(pursuer_max_speed=100.0)   # speed limit out of the way: the accel clip shows
    act = dyn.check_actions(np.array([[100.0, 0.0], [-100.0, 0.0]]), game)
    np.testing.assert_allclose(act[:, 0], [4.0, -4.0])
    _, _, s = dyn.step_pursuer(np.zeros((2, 2)), np.zeros(2), np.array([0.0, 50.0]), act, game)
    np.testing.assert_allclose(s, [4.0, 46.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("col", [0, 1])
def test_non_finite_action_raises_naming_the_action(bad, col):
    a = np.array([[1.0, 0.1], [0.0, 0.0]])
    a[0, col] = bad
    with pytest.raises(ValueError, match="action"):
        dyn.check_actions(a, GameParams())


def test_action_of_wrong_width_raises():
    with pytest.raises(ValueError, match="action"):
        dyn.check_actions(np.zeros((4, 3)), GameParams())


def test_games_step_clips_and_rejects_nan(make_scenario):
    game = GameParams()
    games = PursuitGames(make_scenario(game, pursuer_heading=0.5, pursuer_speed=1.0), game)
    games.step(np.array([[50.0, -7.0]]))
    assert games.h[0] == pytest.approx(0.5 - OMEGA_DT)
    assert games.s[0] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="action"):
        games.step(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        games.step(np.zeros((2, 2)))


# -- game ends and rewards --------------------------------------------------------------------
def test_capture_after_one_step_is_a_win_with_bonus_minus_time(make_scenario):
    game = GameParams()
    # target 51 m ahead, standing; the pursuer covers 2 m in the first step → 49 m < ε = 50 m
    s = make_scenario(game, pursuer_speed=2.0, target=(51.0, 0.0))
    games = PursuitGames(s, game)
    r = games.step(np.array([[0.0, 0.0]]))
    assert dyn.OUTCOMES[games.outcome[0]] == "win"
    assert games.d[0] == pytest.approx(49.0, abs=1e-3)
    assert r[0] == pytest.approx(game.capture_bonus - 1.0)
    assert games.returns[0] == pytest.approx(1499.0)
    assert games.n_live == 0 and games.k[0] == 1


def test_capture_bonus_counts_down_with_time(make_scenario):
    game = GameParams()
    # 61 m ahead at 2 m/s: 59 m, 57 m, … → below 50 m after step 6 (49 m)
    games = PursuitGames(make_scenario(game, pursuer_speed=2.0, target=(61.0, 0.0)), game)
    rewards = []
    while games.n_live:
        rewards.append(games.step(np.zeros((1, 2)))[0])
    assert dyn.OUTCOMES[games.outcome[0]] == "win" and games.k[0] == 6
    np.testing.assert_allclose(rewards[:-1], [-59.0, -57.0, -55.0, -53.0, -51.0], atol=1e-3)
    assert rewards[-1] == pytest.approx(1500.0 - 6.0)


def test_separation_beyond_max_is_a_loss(make_scenario):
    game = GameParams()
    # 1195 m apart, both moving apart (8 + 2 m/s): 1205 m > 1200 m after one step
    s = make_scenario(game, pursuer_heading=np.pi, pursuer_speed=2.0, target=(1195.0, 0.0),
                      target_heading=0.0, target_speed=8.0)
    games = PursuitGames(s, game)
    r = games.step(np.zeros((1, 2)))
    assert dyn.OUTCOMES[games.outcome[0]] == "max_dist_loss"
    assert games.d[0] == pytest.approx(1205.0, abs=1e-3)
    assert r[0] == pytest.approx(-game.loss_penalty)


def test_timeout_at_max_steps(make_scenario):
    game = GameParams(max_steps=5)
    games = PursuitGames(make_scenario(game, pursuer_speed=0.0, target=(500.0, 0.0)), game)
    rewards = []
    while games.n_live:
        rewards.append(games.step(np.zeros((1, 2)))[0])
    assert len(rewards) == 5 and games.k[0] == 5
    assert dyn.OUTCOMES[games.outcome[0]] == "timeout_loss"
    np.testing.assert_allclose(rewards, [-500.0] * 4 + [-1500.0], atol=1e-3)
    assert games.returns[0] == pytest.approx(-4 * 500.0 - 1500.0, abs=1e-2)


def test_outcome_priority_capture_over_separation_over_timeout():
    game = GameParams(max_steps=10)
    d = np.array([10.0, 1300.0, 10.0, 500.0, 500.0])
    t = np.array([10.0, 10.0, 3.0, 3.0, 10.0])
    out = dyn.outcome(d, t, game)
    np.testing.assert_array_equal(out, [dyn.WIN, dyn.MAX_DIST_LOSS, dyn.WIN, dyn.RUNNING, dyn.TIMEOUT_LOSS])


def test_closing_reward_is_distance_closed():
    game = GameParams(reward="closing")
    d_prev = np.array([500.0, 300.0, 800.0])
    d = np.array([498.0, 303.5, 790.0])
    out = np.full(3, dyn.RUNNING)
    np.testing.assert_allclose(dyn.reward(d_prev, d, np.ones(3), out, game), d_prev - d)
    seed = dyn.reward(d_prev, d, np.ones(3), out, dataclasses.replace(game, reward="seed"))
    np.testing.assert_allclose(seed, -d)


def test_closing_reward_in_a_game(make_scenario):
    game = GameParams(reward="closing")
    games = PursuitGames(make_scenario(game, pursuer_speed=2.0, target=(400.0, 0.0)), game)
    r = [games.step(np.zeros((1, 2)))[0] for _ in range(3)]
    np.testing.assert_allclose(r, [2.0, 2.0, 2.0], atol=1e-4)


def test_potential_reward_is_exact_shaping_and_telescopes_to_the_start_distance(make_scenario):
    """Φ = −d, Φ(terminal) = 0: the discounted return minus the task reward equals d₀ for any play."""
    gamma = 0.95
    game = GameParams(reward="potential", shaping_gamma=gamma, capture_bonus=1000.0, loss_penalty=300.0,
                      max_steps=40)
    task = dataclasses.replace(game, reward="closing")            # to read the terminal task reward alone
    rng = np.random.default_rng(3)
    for target, speed in [((300.0, 0.0), 0.0), ((60.0, 40.0), 5.0), ((900.0, -200.0), 7.0)]:
        sc = make_scenario(game, pursuer_speed=2.0, target=target, target_speed=speed)
        games = PursuitGames(sc, game)
        d0 = float(games.d[0])
        disc, k, last = 0.0, 0, None
        while games.n_live:
            r = games.step(np.array([[rng.uniform(-4, 4), rng.uniform(-0.5, 0.5)]]))[0]
            disc += gamma**k * r
            k += 1
        t = games.k[0] * game.dt
        last = dyn.reward(np.array([0.0]), games.d[:1], np.array([t]), games.outcome[:1], task)[0]
        assert disc - gamma ** (k - 1) * last == pytest.approx(d0, rel=1e-9, abs=1e-6)


def test_potential_reward_per_step_and_at_the_end():
    game = GameParams(reward="potential", shaping_gamma=0.9)
    d_prev, d = np.array([500.0, 60.0, 1150.0]), np.array([490.0, 40.0, 1210.0])
    out = np.array([dyn.RUNNING, dyn.WIN, dyn.MAX_DIST_LOSS])
    r = dyn.reward(d_prev, d, np.full(3, 7.0), out, game)
    np.testing.assert_allclose(r, [500.0 - 0.9 * 490.0, 60.0 + 1500.0 - 7.0, 1150.0 - 1500.0])


# -- conditions and the capture bound ---------------------------------------------------------
def test_initial_angle_behind_is_zero_and_head_on_is_pi():
    p = np.array([[0.0, 0.0], [0.0, 0.0], [100.0, 100.0], [0.0, 0.0]])
    q = np.array([[100.0, 0.0], [100.0, 0.0], [100.0, 300.0], [0.0, 100.0]])
    heading = np.array([0.0, np.pi, np.pi / 2, 0.0])
    dist, angle = dyn.initial_conditions(p, q, heading)
    np.testing.assert_allclose(dist, [100.0, 100.0, 200.0, 100.0])
    assert angle[0] == pytest.approx(0.0, abs=1e-12)          # pursuer directly behind the target
    assert abs(angle[1]) == pytest.approx(np.pi)               # head-on
    assert angle[2] == pytest.approx(0.0, abs=1e-12)           # behind, target heading north
    assert angle[3] == pytest.approx(np.pi / 2)                # pursuer to the target's right
    assert np.all((angle >= -np.pi) & (angle <= np.pi))


def test_capture_bound_fleeing_target_is_not_capturable():
    game = GameParams()
    bound = dyn.capture_bound(np.zeros((1, 2)), np.array([[1000.0, 0.0]]), np.array([[8.0, 0.0]]), game)
    assert np.isnan(bound[0])


def test_capture_bound_head_on_target_is_capturable_at_expected_time():
    game = GameParams()
    # 1000 m head-on at 8 m/s: 1000 − 8t ≤ 2t + 50 first at t = 95 s
    bound = dyn.capture_bound(np.zeros((1, 2)), np.array([[1000.0, 0.0]]), np.array([[-8.0, 0.0]]), game)
    assert not np.isnan(bound[0])
    assert abs(bound[0] - 95.0) <= game.dt


def test_capture_bound_stationary_target():
    game = GameParams()
    bound = dyn.capture_bound(np.array([[100.0, 100.0]]), np.array([[400.0, 500.0]]), np.zeros((1, 2)), game)
    assert abs(bound[0] - (500.0 - 50.0) / 2.0) <= game.dt


def test_capture_bound_respects_max_steps():
    # stationary at 500 m needs 225 s: not capturable in a 200-step game
    game = GameParams(max_steps=200)
    bound = dyn.capture_bound(np.zeros((1, 2)), np.array([[500.0, 0.0]]), np.zeros((1, 2)), game)
    assert np.isnan(bound[0])


def test_converted_measurement_is_the_polar_point_from_the_pursuer_estimate():
    game = GameParams()
    r, b = np.array([300.0, 1000.0]), np.array([0.4, -2.0])
    est = np.array([[5.0, -5.0], [100.0, 200.0]])
    z, R = dyn.convert_measurement(r, b, est, game)
    scale = np.exp(0.5 * np.deg2rad(3.0) ** 2)            # the unbiased conversion's range factor
    np.testing.assert_allclose(z, est + scale * r[:, None] * np.stack([np.cos(b), np.sin(b)], -1))
    np.testing.assert_allclose(R, R.transpose(0, 2, 1))
    assert np.all(np.linalg.eigvalsh(R) > 0)
    # the earlier form: trace = σr² + (r σθ)² + 2 σ_pursuer²
    z_m, R_m = dyn.convert_measurement(r, b, est, replace(game, measurement_covariance_at="measured"))
    np.testing.assert_allclose(z_m, est + r[:, None] * np.stack([np.cos(b), np.sin(b)], -1))
    np.testing.assert_allclose(np.trace(R_m, axis1=1, axis2=2), 50.0**2 + (r * np.deg2rad(3.0)) ** 2 + 2 * 10.0**2)
    # the default adds the second-order cross-range terms σr²(σθ² + σ_pursuer²/ρ²), ρ = |r| unpredicted
    s_t = np.deg2rad(3.0)
    expected = 50.0**2 + (r * s_t) ** 2 + 50.0**2 * (s_t**2 + 10.0**2 / r**2) + 2 * 10.0**2
    np.testing.assert_allclose(np.trace(R, axis1=1, axis2=2), expected)


def test_converted_measurement_keeps_a_negative_range_and_uses_the_predicted_geometry():
    game = GameParams()
    b = np.array([0.3])
    z, R = dyn.convert_measurement(np.array([-20.0]), b, np.zeros((1, 2)), game,
                                   predicted=np.array([[0.0, 400.0]]))
    scale = np.exp(0.5 * np.deg2rad(3.0) ** 2)
    np.testing.assert_allclose(z[0], -20.0 * scale * np.array([np.cos(0.3), np.sin(0.3)]))   # no clip at 0
    # R is laid along the predicted line of sight (+y) at the predicted range 400 m, not the measured one
    across = (400.0 * np.deg2rad(3.0)) ** 2 + 50.0**2 * (np.deg2rad(3.0) ** 2 + 10.0**2 / 400.0**2) + 10.0**2
    np.testing.assert_allclose(R[0], np.diag([across, 50.0**2 + 10.0**2]), atol=1e-9)
    z_m, _ = dyn.convert_measurement(np.array([-20.0]), b, np.zeros((1, 2)),
                                     replace(game, measurement_covariance_at="measured"))
    np.testing.assert_allclose(z_m[0], 0.0)                                             # the earlier clip


def test_unbiased_conversion_removes_the_bias_along_the_line_of_sight():
    """E[r·(cos b, sin b)] = ρ·exp(−σθ²/2)·(cos β, sin β): the plain conversion falls short along the
    line of sight by ρσθ²/2 (1.4 m at 1 km for σθ = 3°); scaled by exp(σθ²/2) it does not."""
    game = GameParams()
    n, target = 400_000, np.array([0.0, 1000.0])
    noise = np.random.default_rng(0).standard_normal((n, dyn.NOISE_COLUMNS))
    p = np.zeros((n, 2))
    r, b = dyn.measure(p, np.broadcast_to(target, (n, 2)), noise, game)
    predicted = np.broadcast_to(target, (n, 2))
    se = 50.0 / np.sqrt(n)                                  # σr/√n: the mean's standard error along the line of sight
    for unbiased, expected_shortfall in ((True, 0.0), (False, 1000.0 * np.deg2rad(3.0) ** 2 / 2)):
        z, _ = dyn.convert_measurement(r, b, p, replace(game, unbiased_conversion=unbiased), predicted)
        shortfall = target[1] - z[:, 1].mean()
        assert abs(shortfall - expected_shortfall) < 4 * se, (unbiased, shortfall)
    assert 1000.0 * np.deg2rad(3.0) ** 2 / 2 > 10 * se     # the test can tell the two apart
