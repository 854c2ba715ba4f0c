"""play_games: the games and steps tables of the record stage, and the capture bound holding."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from stages import artifacts
from stages.params import BaselineParams, RecordPursuitParams
from stages.record.results import capture_metrics
from stages.schemas import GAMES_SCHEMA, STEPS_SCHEMA, steps_table
from stages.simulate.play import play_games
from stages.simulate.baselines import make_baselines

OUTCOMES = {"win", "max_dist_loss", "timeout_loss"}

@pytest.fixture(scope="module")
def rollouts(rollout_scenarios, rollout_game):
    """Every baseline over the 60 scenarios, in batches of 25 (so batching is exercised)."""
    return {p.name: play_games(p, rollout_scenarios, rollout_game, batch_size=25)
            for p in make_baselines(BaselineParams(), rollout_game)}


def _steps(rollout) -> pd.DataFrame:
    return pa.concat_tables([steps_table(c) for c in rollout.steps]).to_pandas()


def test_one_games_row_per_scenario(rollouts, rollout_scenarios, rollout_game):
    for name, r in rollouts.items():
        g = r.games
        assert len(g) == len(rollout_scenarios["seed"])
        np.testing.assert_array_equal(g["game_id"], rollout_scenarios["game_id"])
        np.testing.assert_array_equal(g["seed"], rollout_scenarios["seed"])
        np.testing.assert_array_equal(g["capturable"], rollout_scenarios["capturable"])
        assert set(g["outcome"]) <= OUTCOMES
        assert (g["policy"] == name).all()
        assert g["steps"].between(1, rollout_game.max_steps).all()
        assert (g.loc[g["outcome"] == "timeout_loss", "steps"] == rollout_game.max_steps).all()
        assert (g.loc[g["outcome"] != "timeout_loss", "steps"] < rollout_game.max_steps).all()
        # the games table writes with its schema
        pa.Table.from_pandas(g, preserve_index=False).cast(GAMES_SCHEMA.arrow)


def test_steps_table_sorted_with_one_terminal_row_per_game(rollouts, rollout_game):
    for name, r in rollouts.items():
        assert len(r.steps) == 3                                # 60 games in batches of 25
        for cols in r.steps:
            assert steps_table(cols).schema.equals(STEPS_SCHEMA.arrow)
        s = _steps(r)
        key = list(zip(s["game_id"], s["step"]))
        assert key == sorted(key) and len(set(key)) == len(key)
        terminal = s[s["accel"].isna()]
        assert terminal["dphi"].isna().all() and terminal["reward"].isna().all()
        assert terminal["game_id"].is_unique and len(terminal) == len(r.games)
        # rows per game = steps + 1 (the decisions, then the terminal state)
        per_game = s.groupby("game_id").size()
        games = r.games.set_index("game_id")
        np.testing.assert_array_equal(per_game.loc[games.index], games["steps"] + 1)
        np.testing.assert_array_equal(terminal.set_index("game_id")["step"].loc[games.index], games["steps"])
        # each game's steps run 0 … steps, and only its last row has no action
        first = s.groupby("game_id")["step"].min()
        assert (first == 0).all()
        assert s.loc[~s["accel"].isna(), "accel"].notna().all()
        assert len(s) == int((games["steps"] + 1).sum())


def test_steps_rewards_add_up_to_returns(rollouts):
    for r in rollouts.values():
        s = _steps(r)
        total = s.groupby("game_id")["reward"].sum()            # NaN terminal rows skipped
        g = r.games.set_index("game_id")
        np.testing.assert_allclose(total.loc[g.index], g["return"], rtol=1e-5, atol=1.0)


def test_terminal_rows_match_outcomes(rollouts, rollout_game):
    for r in rollouts.values():
        s = _steps(r)
        last = s[s["accel"].isna()].set_index("game_id")
        g = r.games.set_index("game_id")
        d = last["distance"].loc[g.index]
        assert (d[g["outcome"] == "win"] < rollout_game.capture_radius).all()
        assert (d[g["outcome"] == "max_dist_loss"] > rollout_game.max_separation).all()


def test_recorded_actions_respect_the_action_box(rollouts, rollout_game):
    dphi = np.deg2rad(rollout_game.turn_rate_deg) * rollout_game.dt
    for name, r in rollouts.items():
        s = _steps(r).dropna(subset=["accel"])
        assert s["accel"].abs().max() <= rollout_game.max_accel + 1e-6
        assert s["dphi"].abs().max() <= dphi + 1e-6
        speed = np.hypot(s["pursuer_vx"], s["pursuer_vy"])
        assert speed.max() <= rollout_game.pursuer_max_speed + 1e-4
    assert (_steps(rollouts["bearing"]).dropna(subset=["accel"])["accel"] == 0).all()


def test_bearing_keeps_its_initial_speed(rollouts, rollout_scenarios):
    s = _steps(rollouts["bearing"])
    speed = np.hypot(s["pursuer_vx"], s["pursuer_vy"]).to_numpy()
    initial = rollout_scenarios["pursuer_speed"][s["game_id"].to_numpy()]
    np.testing.assert_allclose(speed, initial, rtol=1e-5, atol=1e-5)


def test_wins_lie_inside_the_capture_bound(rollouts):
    assert rollouts["bearing"].games["capturable"].sum() > 0
    for name, r in rollouts.items():
        g = r.games
        win = g["outcome"] == "win"
        assert not (win & ~g["capturable"]).any(), f"{name} won a game the bound calls uncapturable"
    # the bound is not vacuous: the better baselines reach it on these games, bearing falls short
    wins = {n: int((r.games["outcome"] == "win").sum()) for n, r in rollouts.items()}
    bound = int(rollouts["bearing"].games["capturable"].sum())
    assert 0 < wins["bearing"] < wins["intercept"] <= bound


def test_capture_metrics_from_the_rollouts(rollouts):
    games = pd.concat([r.games for r in rollouts.values()], ignore_index=True)
    m = capture_metrics(games, RecordPursuitParams())
    assert m["test_games"] == 60
    assert m["capturable"] == int(rollouts["bearing"].games["capturable"].sum())
    for name, r in rollouts.items():
        assert m["captures"][name] == int((r.games["outcome"] == "win").sum())
        assert m["wins_outside_bound"][name] == 0
        assert sum(m["outcomes"][name].values()) == 60
        assert sum(m["captures_by_speed"][name].values()) == m["captures"][name]


def test_batch_size_does_not_change_results(rollout_scenarios, rollout_game, rollouts):
    pol = make_baselines(BaselineParams(policies=("pn",)), rollout_game)[0]
    whole = play_games(pol, rollout_scenarios, rollout_game, batch_size=1000)
    pd.testing.assert_frame_equal(whole.games, rollouts["pn"].games)
    pd.testing.assert_frame_equal(_steps(whole), _steps(rollouts["pn"]))


def test_observer_and_no_steps(rollout_scenarios, rollout_game):
    pol = make_baselines(BaselineParams(policies=("bearing",)), rollout_game)[0]
    seen = []
    done = []

    def observer(ids, steps, obs, act):
        seen.append((ids.copy(), steps.copy(), obs.shape, act.shape))

    r = play_games(pol, rollout_scenarios, rollout_game, record_steps=False, batch_size=40,
                   observer=observer, progress=done.append)
    assert r.steps == [] and done == [40, 20]
    assert sum(len(i) for i, *_ in seen) == int(r.games["steps"].sum())
    assert all(o == (len(i), 18) and a == (len(i), 2) for i, _, o, a in seen)
    # every game is seen once per decision, at steps 0 … steps − 1
    per_game: dict[int, list[int]] = {}
    for ids, steps, *_ in seen:
        for i, k in zip(ids.tolist(), steps.tolist()):
            per_game.setdefault(i, []).append(k)
    assert set(per_game) == set(range(60))
    steps_of = r.games.set_index("game_id")["steps"]
    assert all(ks == list(range(steps_of[i])) for i, ks in per_game.items())


def test_steps_rows_match_the_game_played_alone(rollout_scenarios, rollout_game, rollouts):
    """Every recorded row is the state of *its* game: replay games alone and compare."""
    pol = make_baselines(BaselineParams(policies=("bearing",)), rollout_game)[0]
    s = _steps(rollouts["bearing"])
    g = rollouts["bearing"].games
    # the games ending earliest inside a batch of 25 are the ones whose rows could be mislabelled
    for i in g.sort_values("steps")["game_id"].head(3).tolist() + [0]:
        alone = play_games(pol, {k: v[i:i + 1] for k, v in rollout_scenarios.items()}, rollout_game)
        mine = s[s["game_id"] == i].reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, _steps(alone), check_exact=False,
                                      rtol=1e-4, atol=1e-3)


def test_games_table_round_trips_through_its_artifact(rollouts, tmp_path):
    g = rollouts["pn"].games
    path = artifacts.write_table(pa.Table.from_pandas(g, preserve_index=False), tmp_path / "games.parquet",
                                 GAMES_SCHEMA, {"x": 1})
    back = artifacts.read_table(path, GAMES_SCHEMA).to_pandas()
    pd.testing.assert_frame_equal(back, g, check_dtype=False)


def test_observations_rebuild_from_the_steps_table(rollout_scenarios, rollout_game):
    """The steps table holds what each policy saw: its rows give back ``observe`` exactly (float32)."""
    from stages.simulate.games import PursuitGames, observation_from_steps

    games = PursuitGames({k: v[:5] for k, v in rollout_scenarios.items()}, rollout_game)
    for _ in range(3):
        games.step(np.tile([1.0, 0.1], (games.n_live, 1)))
    snap = games.snapshot(games.live)
    for kind in ("full", "no_covariance", "no_uncertainty"):
        np.testing.assert_array_equal(observation_from_steps(snap, kind), games.observe(kind))
