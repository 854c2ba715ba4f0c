"""scripts.pursuit_information: the true-state observation and the radius-aware intercept law."""

import numpy as np
import pytest

from scripts.pursuit_information import TruthGames, capture_share
from stages.params import BaselineParams, GameParams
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
    # play_games observes through the games class it is given, the estimate by default
    seen = {}

    def observer(ids, steps, obs, act):
        seen.setdefault("first", obs[0, FULL.target].copy())

    law = InterceptPoint("intercept", game, True)
    play.play_games(law, s, game, record_steps=False, observer=observer, games_class=TruthGames)
    np.testing.assert_array_equal(seen.pop("first"), TruthGames(s, game).q[0])
    play.play_games(law, s, game, record_steps=False, observer=observer)
    np.testing.assert_array_equal(seen["first"], est[0, FULL.target])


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
    games = play.play_games(law, s, game, record_steps=False, games_class=TruthGames).games
    assert games["steps"].iloc[0] <= s["capture_time_bound"][0] / game.dt + 1


def test_information_table_rows_and_paired_differences(rollout_game, rollout_scenarios):
    from scripts.pursuit_information import information_table

    t = information_table({"s": rollout_scenarios}, rollout_game, BaselineParams(capture_margin=0.9), n_boot=50)
    assert len(t) == 5 and set(t["observation"]) == {"estimate", "truth"}
    ref = t[(t["law"] == "intercept") & (t["observation"] == "estimate")].iloc[0]
    assert ref["minus_intercept_estimate"] == 0.0 and ref["ci_low"] == ref["ci_high"] == 0.0
    for _, row in t.iterrows():
        assert row["minus_intercept_estimate"] == pytest.approx(row["capture_share"] - ref["capture_share"], abs=1e-4)
        assert row["ci_low"] <= row["minus_intercept_estimate"] <= row["ci_high"]
    np.testing.assert_allclose(t["capturable_share"], np.mean(rollout_scenarios["capturable"]), atol=1e-4)
