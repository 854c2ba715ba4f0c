"""scripts.pursuit_information: the true-state observation and the radius-aware intercept law."""
import dataclasses

import numpy as np
import pytest

from scripts.pursuit_information import RadiusIntercept, TruthGames, capture_share, observed_truthfully
from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate import play
from stages.simulate.baselines import InterceptPoint
from stages.simulate.games import OBS_LAYOUT

FULL = OBS_LAYOUT["full"]


def test_truth_observation_is_the_true_state(make_scenario):
    game = GameParams()
    s = make_scenario(game, pursuer=(10.0, -5.0), pursuer_heading=0.3, pursuer_speed=1.5,
                      target=(400.0, 200.0), target_heading=2.0, target_speed=6.0)
    games = TruthGames(s, game)
    for _ in range(3):
        obs = games.observe()
        np.testing.assert_array_equal(obs[:, FULL.target], games.q)
        np.testing.assert_allclose(obs[:, FULL.pursuer], np.c_[games.p, dyn.velocity(games.h, games.s)])
        assert not obs[:, FULL.cov].any()
        games.step(np.array([[1.0, 0.1]]))
    with pytest.raises(ValueError, match="full layout"):
        games.observe("no_covariance")


def test_truth_observation_differs_from_the_estimate(make_scenario):
    game = GameParams()
    s = make_scenario(game, target=(600.0, 100.0), target_heading=1.0, target_speed=5.0)
    est = play.PursuitGames(s, game).observe()
    assert np.abs(TruthGames(s, game).observe()[:, FULL.target] - est[:, FULL.target]).max() > 1.0
    with observed_truthfully():
        assert play.PursuitGames is TruthGames
    assert play.PursuitGames is not TruthGames


def _observations(n=400, seed=0):
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, FULL.dim))
    obs[:, FULL.target] = np.c_[rng.uniform(-800, 800, (n, 2)), rng.uniform(-8, 8, (n, 2))]
    obs[:, FULL.pursuer] = np.c_[rng.uniform(-50, 50, (n, 2)), rng.uniform(-2, 2, (n, 2))]
    return obs


def test_radius_law_with_no_margin_is_the_intercept_law():
    game = GameParams()
    radius = RadiusIntercept("r", game, True)
    radius.margin = 0.0
    obs = _observations()
    np.testing.assert_allclose(radius.aim(obs), InterceptPoint("i", game, True).aim(obs), atol=1e-9)


def test_radius_law_aims_where_the_target_comes_within_reach():
    # a target crossing at 4 m/s from (0, 1000) heading +x; the pursuer at the origin, top speed 2:
    # the aim point r + v t must lie at V t + R from the pursuer
    game = dataclasses.replace(GameParams(), pursuer_max_speed=2.0, capture_radius=50.0)
    law = RadiusIntercept("r", game, True)
    obs = np.zeros((1, FULL.dim))
    obs[0, FULL.target] = [-300.0, 200.0, 4.0, 0.0]
    aim = law.aim(obs)[0]
    R = law.margin * game.capture_radius
    # solve for t along the target's path in the aim direction, then check the reach equation
    r, v = np.array([-300.0, 200.0]), np.array([4.0, 0.0])
    t = (200.0 / np.tan(aim) + 300.0) / 4.0
    assert np.linalg.norm(r + v * t) == pytest.approx(2.0 * t + R, rel=1e-6)


def test_capture_share_on_the_estimate_is_the_law_s_own(rollout_game, rollout_scenarios):
    law = InterceptPoint("intercept", rollout_game, True)
    games = play.play_games(law, rollout_scenarios, rollout_game, record_steps=False).games
    assert capture_share(law, rollout_scenarios, rollout_game, truth=False) == pytest.approx(
        (games["outcome"] == dyn.OUTCOMES[dyn.WIN]).mean())


def test_on_the_truth_the_law_runs_straight_to_a_standing_target(make_scenario):
    # nothing to estimate: the law heads straight at top speed and captures within a step of the bound
    game = GameParams()
    s = make_scenario(game, target=(700.0, 0.0), pursuer_speed=2.0)
    law = InterceptPoint("intercept", game, True)
    assert capture_share(law, s, game, truth=True) == 1.0
    with observed_truthfully():
        games = play.play_games(law, s, game, record_steps=False).games
    assert games["steps"].iloc[0] <= s["capture_time_bound"][0] / game.dt + 1


def test_information_table_rows_and_paired_differences(rollout_game, rollout_scenarios):
    from scripts.pursuit_information import information_table

    t = information_table({"s": rollout_scenarios}, rollout_game, 0.9, n_boot=50)
    assert len(t) == 4 and set(t["observation"]) == {"estimate", "truth"}
    ref = t[(t["law"] == "intercept") & (t["observation"] == "estimate")].iloc[0]
    assert ref["minus_intercept_estimate"] == 0.0 and ref["ci_low"] == ref["ci_high"] == 0.0
    for _, row in t.iterrows():
        assert row["minus_intercept_estimate"] == pytest.approx(row["capture_share"] - ref["capture_share"], abs=1e-4)
        assert row["ci_low"] <= row["minus_intercept_estimate"] <= row["ci_high"]
    np.testing.assert_allclose(t["capturable_share"], np.mean(rollout_scenarios["capturable"]), atol=1e-4)
