"""The supervisor's plays: a hold then the policy; holds of different lengths share their first
steps (what the supervisor's accounting assumes), and the per-game records add up."""
from __future__ import annotations

import numpy as np

from stages.params import BaselineParams, GameParams, PursuitScenarioParams
from stages.predict.pursuit.history import Held, PlaySettings, play_and_record
from stages.simulate.baselines import make_baselines
from stages.simulate.play import play_games
from stages.simulate.scenarios import make_scenario_sets

GAME = GameParams(max_steps=80)


def _setup():
    scen = make_scenario_sets(PursuitScenarioParams(seed=5, n_train=2, n_test=30, game=GAME))["test"]
    return scen, make_baselines(BaselineParams(policies=("intercept",)), GAME)[0]


def test_hold_brakes_then_hands_over_and_holds_share_their_start():
    scen, policy = _setup()
    runs = {w: play_games(Held(policy, w, GAME), scen, GAME, batch_size=30).steps[0] for w in (0, 5, 10)}
    for w in (5, 10):
        s = runs[w]
        hold = (s["step"] < w) & ~np.isnan(s["accel"])
        np.testing.assert_allclose(s["accel"][hold], -GAME.max_accel)
        np.testing.assert_allclose(s["dphi"][hold], 0.0)
    # the first 5 steps of the 5-s and 10-s holds are the same states
    a, b = runs[5], runs[10]
    for gid in np.unique(a["game_id"]):
        ka = (a["game_id"] == gid) & (a["step"] <= 5)
        kb = (b["game_id"] == gid) & (b["step"] <= 5)
        np.testing.assert_array_equal(a["pursuer_x"][ka], b["pursuer_x"][kb])
        np.testing.assert_array_equal(a["target_x"][ka], b["target_x"][kb])


def test_records_add_up():
    scen, policy = _setup()
    settings = PlaySettings([0, 10], 5, 10, 20, (), "egocentric")
    played = play_and_record(policy, scen, GAME, 10, settings, batch_size=12, activations=False)
    g = played.games
    assert len(g) == 30 and (g["wait"] == 10).all()
    np.testing.assert_array_equal(g["started"], g["steps"] > 10)
    assert (g["distance"] >= g["hold_distance"] - 1e-9).all()
    assert np.isnan(played.start_inputs[~g["started"].to_numpy()]).all()
    assert np.isfinite(played.start_inputs[g["started"].to_numpy()]).all()
    # full braking (4 m/s²) stops a ≤ 2 m/s pursuer in its first step (speed changes before the move,
    # Eq. 7), so a hold travels nothing; pursuing from t = 0 does travel
    np.testing.assert_allclose(g["hold_distance"], 0.0, atol=1e-9)
    zero = play_and_record(policy, scen, GAME, 0, settings, batch_size=30, activations=False)
    assert (zero.games["distance"] > 0).all() and (zero.games["hold_distance"] == 0).all()
