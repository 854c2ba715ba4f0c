"""The gymnasium env (filterpy tracker) and the batched simulator (BatchTracker): the env's
contract, and that both play the very same games."""
from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from stages.params import GameParams, ParamsError, PursuitScenarioParams
from stages.simulate import dynamics as dyn
from stages.simulate.env import ENV_ID, PursuitEnv
from stages.simulate.games import SCENARIO_STATE, PursuitGames
from stages.simulate.scenarios import make_scenario_sets

CONDITIONS = ("initial_distance", "initial_angle", "target_speed")


def _scenario(scenarios: dict, i: int) -> dict:
    return {k: scenarios[k][i] for k in SCENARIO_STATE}


# -- the env's contract -----------------------------------------------------------------------
@pytest.mark.parametrize("obs_kind", ["full", "no_uncertainty"])
def test_gymnasium_check_env(scenario_params, obs_kind):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # unbounded Box / unnormalised action warnings
        gym_check_env(PursuitEnv(scenario_params=scenario_params, obs_kind=obs_kind))


@pytest.mark.parametrize("obs_kind", ["full", "no_uncertainty"])
def test_sb3_check_env(scenario_params, obs_kind):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(PursuitEnv(scenario_params=scenario_params, obs_kind=obs_kind), warn=True)


def test_registered_id_makes_the_env(game):
    env = gymnasium.make(ENV_ID, game=game)
    try:
        assert isinstance(env.unwrapped, PursuitEnv)
        assert env.unwrapped.game == game
        obs, info = env.reset(seed=0)
        assert obs.shape == (18,)
        obs, r, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert np.isfinite(r) and not truncated
    finally:
        env.close()


def test_default_registered_env_is_table5():
    env = gymnasium.make(ENV_ID)
    try:
        g = env.unwrapped.game
        assert (g.max_steps, g.turn_rate_deg, g.pursuer_max_speed, g.capture_radius) == (500, 30.0, 2.0, 50.0)
        np.testing.assert_allclose(env.action_space.high, [4.0, np.deg2rad(30.0)], rtol=1e-6)
    finally:
        env.close()


@pytest.mark.parametrize("obs_kind, dim", [("full", 18), ("no_uncertainty", 4)])
def test_observation_shapes_and_content(scenario_params, obs_kind, dim):
    env = PursuitEnv(scenario_params=scenario_params, obs_kind=obs_kind)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.shape == (dim,) and obs.shape == (dim,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.array([1.0, 0.1]))
    g = env.games
    x, P, me = g.tracker.x[0], g.tracker.P[0], g.pursuer_est[0]
    if obs_kind == "full":
        np.testing.assert_allclose(obs[:4], x, rtol=1e-6)
        np.testing.assert_allclose(obs[4:14], P[np.tril_indices(4)], rtol=1e-6)
        np.testing.assert_allclose(obs[14:], me, rtol=1e-6, atol=1e-4)
        assert obs[4] > 0 and obs[6] > 0 and obs[9] > 0 and obs[13] > 0   # the variances
    else:
        np.testing.assert_allclose(obs, np.concatenate([x[:2], me[:2]]), rtol=1e-6)


def test_bad_obs_kind_rejected(game):
    with pytest.raises(ValueError, match="obs_kind"):
        PursuitEnv(game=game, obs_kind="pixels")


def test_info_has_outcome_and_conditions(scenarios, game):
    env = PursuitEnv(game=game)
    _, info = env.reset(options={"scenario": _scenario(scenarios, 3)})
    assert info["outcome"] == "running"
    for c in CONDITIONS:
        assert info[c] == pytest.approx(float(scenarios[c][3]))
    assert info["seed"] == int(scenarios["seed"][3])
    done = False
    while not done:
        _, _, done, truncated, info = env.step(np.array([0.0, 0.0]))
        assert not truncated
        for c in CONDITIONS:
            assert info[c] == pytest.approx(float(scenarios[c][3]))
    assert info["outcome"] in ("win", "max_dist_loss", "timeout_loss")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def test_step_before_reset_raises(game):
    with pytest.raises(RuntimeError, match="reset"):
        PursuitEnv(game=game).step(np.zeros(2))


def _play(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, done, _, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if done:
            break
    return np.array(out), np.array(rewards)


def test_same_seed_same_trajectory(scenario_params):
    actions = np.random.default_rng(0).uniform([-4, -0.5], [4, 0.5], (40, 2))
    a_obs, a_r = _play(PursuitEnv(scenario_params=scenario_params), 11, actions)
    b_obs, b_r = _play(PursuitEnv(scenario_params=scenario_params), 11, actions)
    np.testing.assert_array_equal(a_obs, b_obs)
    np.testing.assert_array_equal(a_r, b_r)
    c_obs, _ = _play(PursuitEnv(scenario_params=scenario_params), 12, actions)
    assert not np.allclose(a_obs[0], c_obs[0])


def test_reset_draws_from_given_scenarios(scenarios, game):
    env = PursuitEnv(game=game, scenarios=scenarios)
    seeds = {env.reset(seed=s)[1]["seed"] for s in range(20)}
    assert seeds <= set(int(v) for v in scenarios["seed"])
    assert len(seeds) > 1


def test_out_of_range_action_is_clipped(scenarios, game):
    a, b = PursuitEnv(game=game), PursuitEnv(game=game)
    opts = {"scenario": _scenario(scenarios, 0)}
    a.reset(options=opts)
    b.reset(options=opts)
    h0 = a.games.h[0]
    obs_a, r_a, *_ = a.step(np.array([100.0, 10.0]))
    obs_b, r_b, *_ = b.step(b.action_space.high)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert r_a == r_b
    assert dyn.wrap_angle(a.games.h[0] - h0) == pytest.approx(np.deg2rad(30.0), rel=1e-6)
    assert a.games.s[0] <= game.pursuer_max_speed


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf]])
def test_nan_action_raises(scenarios, game, bad):
    env = PursuitEnv(game=game)
    env.reset(options={"scenario": _scenario(scenarios, 0)})
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(bad))


def test_render_rgb_array(scenario_params):
    env = PursuitEnv(scenario_params=scenario_params, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([1.0, 0.1]))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0


def test_env_accepts_a_slower_pursuer():
    env = PursuitEnv(game=GameParams(pursuer_max_speed=1.0))
    _, _ = env.reset(seed=0)
    assert env.games.s[0] <= 1.0


# -- batch simulator == env -------------------------------------------------------------------
BATCH_GAME = GameParams(max_steps=60, capture_radius=200.0, max_separation=800.0)


@pytest.fixture(scope="module")
def parity_scenarios():
    """12 scenarios of a game with a wide capture radius and a short leash, so random play ends all
    three ways."""
    return make_scenario_sets(PursuitScenarioParams(seed=0, n_train=1, n_test=12, game=BATCH_GAME))["test"]


def _actions(n: int, game: GameParams) -> np.ndarray:
    """Fixed pre-drawn actions, per game and step, up to twice the bounds (so clipping is exercised)."""
    high = dyn.action_bounds(game)[1]
    return np.random.default_rng(99).uniform(-2, 2, (n, game.max_steps, 2)) * high


def _batch_history(scen: dict, actions: np.ndarray, game: GameParams):
    """Snapshot of every game (scenario order) after reset and after each step."""
    games = PursuitGames(scen, game, tracker="batch")
    hist = [{k: games.in_scenario_order(v) for k, v in games.snapshot(slice(None)).items()}]
    while games.n_live:
        games.step(actions[games.live_index, games.k[: games.n_live]])
        hist.append({k: games.in_scenario_order(v) for k, v in games.snapshot(slice(None)).items()})
    return games, hist


def test_batch_and_env_play_the_same_games(parity_scenarios):
    game, scen = BATCH_GAME, parity_scenarios
    n = len(scen["seed"])
    actions = _actions(n, game)
    batch, hist = _batch_history(scen, actions, game)
    steps = batch.in_scenario_order(batch.k)
    outcomes = batch.in_scenario_order(batch.outcome)
    returns = batch.in_scenario_order(batch.returns)
    assert {int(o) for o in outcomes} == {dyn.WIN, dyn.MAX_DIST_LOSS, dyn.TIMEOUT_LOSS}, \
        "the parity set should end all three ways"
    for i in range(n):
        env = PursuitEnv(game=game)
        obs, _ = env.reset(options={"scenario": _scenario(scen, i)})
        k, total, done = 0, 0.0, False
        while True:
            snap = env.games.snapshot(slice(0, 1))
            for key, v in snap.items():
                np.testing.assert_allclose(v[0], hist[k][key][i], rtol=1e-9, atol=1e-9,
                                           err_msg=f"game {i} step {k} {key}")
            np.testing.assert_allclose(obs, _obs_from(hist[k], i), rtol=1e-6, atol=1e-3)
            if done:
                break
            obs, r, done, _, info = env.step(actions[i, k])
            total += r
            k += 1
        assert k == steps[i]
        assert info["outcome"] == dyn.OUTCOMES[outcomes[i]]
        assert total == pytest.approx(returns[i], rel=1e-9, abs=1e-6)


def _obs_from(snap: dict, i: int) -> np.ndarray:
    """The full observation rebuilt from a snapshot row."""
    return np.concatenate([[snap["est_x"][i], snap["est_y"][i], snap["est_vx"][i], snap["est_vy"][i]],
                           snap["cov"][i],
                           [snap["pursuer_est_x"][i], snap["pursuer_est_y"][i],
                            snap["pursuer_est_vx"][i], snap["pursuer_est_vy"][i]]]).astype(np.float32)


def test_a_game_does_not_depend_on_its_batch(parity_scenarios):
    game = BATCH_GAME
    big = {k: v[:8] for k, v in parity_scenarios.items()}
    actions = _actions(8, game)
    batch8, hist8 = _batch_history(big, actions, game)
    for i in (0, 5):
        alone = {k: v[i:i + 1] for k, v in big.items()}
        batch1, hist1 = _batch_history(alone, actions[i:i + 1], game)
        assert batch1.k[0] == batch8.in_scenario_order(batch8.k)[i]
        assert batch1.outcome[0] == batch8.in_scenario_order(batch8.outcome)[i]
        assert batch1.returns[0] == pytest.approx(batch8.in_scenario_order(batch8.returns)[i], rel=1e-12)
        for k in range(len(hist1)):
            for key in hist1[k]:
                np.testing.assert_allclose(hist1[k][key][0], hist8[k][key][i], rtol=1e-9, atol=1e-9,
                                           err_msg=f"game {i} step {k} {key}")


def test_live_index_held_across_a_step_is_unchanged(parity_scenarios):
    games = PursuitGames(parity_scenarios, BATCH_GAME)
    actions = _actions(len(parity_scenarios["seed"]), BATCH_GAME)
    while games.n_live:
        before = games.live_index
        expected = before.copy()
        n_before = games.n_live
        games.step(actions[before, games.k[: games.n_live]])
        if games.n_live < n_before:              # a game ended and the slots were reordered
            break
    np.testing.assert_array_equal(before, expected)
