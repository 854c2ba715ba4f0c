"""The DDPG pursuit policy: Table 8 shapes, batch norm in train/eval mode, hooks, tiny learn,
saving/loading, and activation recordings that replay game by game."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch as th

from stages import artifacts
from stages.params import BaselineParams, GameParams, PursuitScenarioParams, ResidualParams, TrainPursuitParams
from stages.record.activations import recording, write_by_game
from stages.schemas import activation_schema, steps_table
from stages.hooks import named_module
from stages.simulate import dynamics as dyn
from stages.simulate.baselines import make_baselines
from stages.simulate.env import PursuitEnv
from stages.simulate.play import play_games
from stages.simulate.scenarios import make_scenario_sets
from stages.train.ddpg import (DDPGPolicy, ModelFileError, ResidualEnv, capture_rate, load_policy, make_model,
                               make_policy, residual_action, split_validation, train_ddpg, training_jobs)
from stages.train.jobs import run_jobs
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS

GAME = GameParams(max_steps=60)
TINY = TrainPursuitParams(total_timesteps=200, learning_starts=50, buffer_size=2000, n_envs=2,
                          eval_every=100, eval_games=4, select_games=4, hidden=(400, 300), batch_norm=True)


@pytest.fixture(scope="module")
def scenarios():
    return make_scenario_sets(PursuitScenarioParams(n_train=24, n_test=6, game=GAME))


@pytest.fixture(scope="module")
def model(scenarios):
    th.manual_seed(0)
    return make_model(TINY, GAME, "full", scenarios["train"])


def _linear_shapes(seq) -> list[tuple[int, int]]:
    return [(m.in_features, m.out_features) for m in seq if isinstance(m, th.nn.Linear)]


def test_actor_and_critic_have_table8_shape(model):
    actor, critic = model.policy.actor, model.policy.critic
    assert _linear_shapes(actor.mu) == [(18, 400), (400, 300), (300, 2)]
    assert isinstance(actor.mu.tanh, th.nn.Tanh)
    assert isinstance(actor.mu.bn1, th.nn.BatchNorm1d) and isinstance(actor.mu.bn2, th.nn.BatchNorm1d)
    assert _linear_shapes(critic.q_networks[0]) == [(20, 400), (400, 300), (300, 1)]
    assert len(critic.q_networks) == 1


def test_batch_norm_off_switch(scenarios):
    m = make_model(dataclasses.replace(TINY, batch_norm=False), GAME, "full", scenarios["train"])
    assert not any(isinstance(x, th.nn.BatchNorm1d) for x in m.policy.modules())


def test_batch_norm_train_vs_eval(model):
    actor = model.policy.actor
    obs = th.as_tensor(np.random.default_rng(0).normal(0, 300, (32, 18)), dtype=th.float32)
    bn = actor.mu.bn1
    actor.set_training_mode(True)
    before = bn.running_mean.clone()
    train_out = actor(obs)
    assert not th.equal(before, bn.running_mean), "train mode must update running statistics"
    actor.set_training_mode(False)
    frozen = bn.running_mean.clone()
    eval_a = actor(obs)
    eval_b = actor(obs[:1])
    assert th.equal(frozen, bn.running_mean), "eval mode must not touch running statistics"
    assert th.allclose(eval_a[:1], eval_b, atol=1e-6), "eval output of a row must not depend on the batch"
    assert not th.allclose(train_out, eval_a)
    # SB3 keeps the target networks in eval mode
    assert not model.policy.actor_target.training and not model.policy.critic_target.training


def test_hooks_yield_702_and_are_removed(model):
    actor = model.policy.actor
    obs = th.as_tensor(np.random.default_rng(1).normal(0, 300, (5, 18)), dtype=th.float32)
    with recording(actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
        out = actor(obs)
        acts = rec.hooks.concat()
    assert acts.shape == (5, 702)
    assert th.all(acts[:, :700] >= 0), "hidden activations are post-ReLU"
    assert th.allclose(acts[:, 700:], out), "the last 2 are the tanh outputs"
    for name in ACTIVATION_LAYERS:
        assert not named_module(actor, name)._forward_hooks


def test_tiny_learn_runs_and_logs(scenarios):
    model, history = train_ddpg(TINY, GAME, "full", scenarios["train"])
    assert model.num_timesteps >= TINY.total_timesteps
    assert model._n_updates > 0
    assert [r["step"] for r in history.rows][-1] == model.num_timesteps
    assert 0.0 <= history.best_capture_rate <= 1.0
    assert 0.0 <= history.select_capture_rate <= 1.0


def test_schedules_decay_the_noise_and_raise_the_curriculum_cap(scenarios):
    """Noise σ falls linearly to its final share; the envs' target-speed cap rises from the start
    speed to the fastest over the curriculum, then is lifted."""
    from stages.train.ddpg import ScheduleCallback, noise_sigmas

    params = dataclasses.replace(TINY, noise_sigma=0.2, noise_sigma_final_share=0.25, curriculum_steps=100,
                                 curriculum_start_speed=2.0)
    m = make_model(params, GAME, "full", scenarios["train"])
    schedule = ScheduleCallback(params, max_speed=8.0)
    schedule.init_callback(m)
    seen = []
    for step in (0, 50, 100, 200):
        m.num_timesteps = step
        schedule.on_step()
        sigma = {round(float(n._sigma.mean()), 6) for n in noise_sigmas(m.action_noise)}
        seen.append((sigma, set(m.get_env().get_attr("max_target_speed"))))
    # total_timesteps 200: σ after 0, 25, 50 and 100 % of training
    assert [s for s, _ in seen] == [{0.2}, {round(0.2 * (1 - 0.75 * 0.25), 6)}, {round(0.2 * (1 - 0.75 * 0.5), 6)},
                                    {0.05}]
    assert [c for _, c in seen] == [{2.0}, {5.0}, {None}, {None}]


def test_a_capped_env_draws_only_slow_targets(scenarios):
    from stages.simulate.env import PursuitEnv

    env = PursuitEnv(game=GAME, scenarios=scenarios["train"])
    env.set_max_target_speed(3.0)
    speeds = [env.reset(seed=i)[1]["target_speed"] for i in range(60)]
    assert max(speeds) <= 3.0 and (scenarios["train"]["target_speed"] > 3.0).any()
    env.set_max_target_speed(None)
    assert max(env.reset(seed=i)[1]["target_speed"] for i in range(60)) > 3.0


def test_validation_selection_and_train_split_are_disjoint(scenarios):
    train, val, select = split_validation(scenarios["train"], 4, 5)
    ids = [set(part["game_id"].tolist()) for part in (train, val, select)]
    assert [len(i) for i in ids] == [15, 4, 5]
    assert not (ids[0] & ids[1]) and not (ids[0] & ids[2]) and not (ids[1] & ids[2])
    with pytest.raises(ValueError, match="select_games"):
        split_validation(scenarios["train"], 20, 4)


def test_no_covariance_variant_sees_the_same_state_without_the_covariance(scenarios):
    full = make_model(TINY, GAME, "full", scenarios["train"])
    ablated = make_model(TINY, GAME, "no_covariance", scenarios["train"])
    assert _linear_shapes(ablated.policy.actor.mu)[0] == (8, 400)
    assert ablated.policy.actor.features_extractor.transform == "egocentric"
    obs_full = np.random.default_rng(4).normal(0, 300, (6, 18))
    obs_ablated = np.concatenate([obs_full[:, 0:4], obs_full[:, 14:18]], axis=1)
    f_full = full.policy.actor.features_extractor(th.as_tensor(obs_full, dtype=th.float32))
    f_abl = ablated.policy.actor.features_extractor(th.as_tensor(obs_ablated, dtype=th.float32))
    th.testing.assert_close(f_abl, f_full[:, :8])     # exactly the 8 state features, covariance removed


def test_td3_levers_and_ddpg_default(scenarios):
    ddpg = make_model(TINY, GAME, "full", scenarios["train"])
    assert ddpg.policy.critic.n_critics == 1 and ddpg.policy_delay == 1 and ddpg.target_noise_clip == 0.0
    td3 = make_model(dataclasses.replace(TINY, twin_critics=True, policy_delay=2, target_policy_noise=0.2),
                     GAME, "full", scenarios["train"])
    assert td3.policy.critic.n_critics == 2 and td3.policy_delay == 2
    assert td3.target_policy_noise == 0.2 and td3.target_noise_clip == 0.5


def test_learning_rate_decays_linearly_when_asked(scenarios):
    m = make_model(dataclasses.replace(TINY, learning_rate=1e-3, learning_rate_final=1e-4), GAME, "full",
                   scenarios["train"])
    assert m.lr_schedule(1.0) == pytest.approx(1e-3) and m.lr_schedule(0.0) == pytest.approx(1e-4)
    assert m.lr_schedule(0.5) == pytest.approx(5.5e-4)


def test_warmup_policy_fills_buffer_with_guided_actions(scenarios):
    params = dataclasses.replace(TINY, warmup_policy="bearing", learning_starts=100, total_timesteps=60,
                                 noise="none")
    model = make_model(params, GAME, "no_uncertainty", scenarios["train"])
    model.learn(total_timesteps=60)
    acts = model.replay_buffer.actions[: model.replay_buffer.pos].reshape(-1, 2)
    assert np.allclose(acts[:, 0], 0.0, atol=1e-6), "bearing-following never accelerates"


def test_save_load_and_bad_files(model, tmp_path):
    path = tmp_path / "m.zip"
    model.save(path)
    policy = load_policy(path, "ddpg_full", "full")
    obs = np.random.default_rng(2).normal(0, 300, (4, 18))
    np.testing.assert_allclose(policy.act(obs), DDPGPolicy("x", model, "full").act(obs), atol=1e-6)
    with pytest.raises(ModelFileError, match="4-d"):
        load_policy(path, "ddpg_no_uncertainty", "no_uncertainty")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match="bad.zip"):
        load_policy(bad, "ddpg_full", "full")


def test_batched_recording_equals_single_game_replay(model, scenarios, tmp_path):
    policy = DDPGPolicy("ddpg_full", model, "full")
    test = scenarios["test"]
    schema = activation_schema("pursuit_activations", ACTIVATION_DIM)
    with recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
        batch = play_games(policy, test, GAME, observer=rec)
        table = rec.table(schema)
    path = tmp_path / "acts.parquet"
    with artifacts.table_writer(path, schema) as w:
        write_by_game(w, table)
    pf = pq.ParquetFile(path)
    assert pf.num_row_groups == len(test["seed"]), "one row group per game"
    steps = pa_steps = steps_table(batch.steps[0]).to_pandas()
    for i in (0, 3):
        one = {k: v[i:i + 1] for k, v in test.items()}
        with recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
            alone = play_games(policy, one, GAME, observer=rec)
            alone_acts = rec.table(schema)
        gid = int(test["game_id"][i])
        a = steps[steps["game_id"] == gid].reset_index(drop=True)
        b = steps_table(alone.steps[0]).to_pandas().reset_index(drop=True)
        np.testing.assert_allclose(a[["pursuer_x", "pursuer_y", "accel", "dphi"]].to_numpy(dtype=float),
                                   b[["pursuer_x", "pursuer_y", "accel", "dphi"]].to_numpy(dtype=float),
                                   atol=1e-4, equal_nan=True)
        group = pf.read_row_group(i)
        assert set(group["game_id"].to_numpy()) == {gid}
        np.testing.assert_allclose(np.stack(group["activations"].to_numpy(zero_copy_only=False)).astype(float),
                                   np.stack(alone_acts["activations"].to_numpy(zero_copy_only=False)).astype(float),
                                   atol=2e-3)
    assert len(table) == int((pa_steps["accel"].notna()).sum()), "one activation row per decision"


# -- the residual variant (issue 23) -----------------------------------------------------------------
RESIDUAL = dataclasses.replace(TINY, residual=ResidualParams(bound=0.5, init_scale=0.0))


def test_untrained_residual_plays_the_law_exactly(scenarios):
    model = make_model(RESIDUAL, GAME, "residual", scenarios["train"])
    assert _linear_shapes(model.policy.actor.mu)[0] == (20, 400)     # 18 features + the law's command
    policy = make_policy("ddpg_residual", model, "residual", GAME, RESIDUAL.residual)
    law = make_baselines(BaselineParams(policies=("intercept",)), GAME)[0]
    mine, theirs = play_games(policy, scenarios["test"], GAME), play_games(law, scenarios["test"], GAME)
    pd.testing.assert_frame_equal(mine.games.drop(columns="policy"), theirs.games.drop(columns="policy"))
    for a, b in zip(mine.steps, theirs.steps):
        np.testing.assert_array_equal(a["accel"], b["accel"])
        np.testing.assert_array_equal(a["dphi"], b["dphi"])


def test_residual_correction_is_bounded_and_added_to_the_law(scenarios):
    model = make_model(RESIDUAL, GAME, "residual", scenarios["train"])
    high = dyn.action_bounds(GAME)[1]
    np.testing.assert_allclose(model.action_space.high, 0.5 * high, rtol=1e-6)     # the correction's box
    obs = np.zeros((2, 20))
    obs[:, 18:20] = [[4.0, 0.1], [-4.0, -0.5]]
    played = residual_action(obs, np.array([[1.0, 0.2], [-1.0, 0.05]]), GAME)
    np.testing.assert_allclose(played, [[4.0, 0.3], [-4.0, -0.45]])                  # clipped to the action box


def test_residual_env_plays_what_the_batched_policy_plays(scenarios):
    """The env wrapper and the simulator's residual policy are one policy: the same actions, same end."""
    params = dataclasses.replace(RESIDUAL, residual=ResidualParams(bound=0.5, init_scale=1.0))
    model = make_model(params, GAME, "residual", scenarios["train"])
    policy = make_policy("r", model, "residual", GAME, params.residual)
    one = {k: np.asarray(v)[:1] for k, v in scenarios["test"].items()}
    batch = play_games(policy, one, GAME).steps[0]
    env = ResidualEnv(PursuitEnv(game=GAME, obs_kind="full"), params.residual, GAME)
    obs, _ = env.reset(options={"scenario": {k: v[0] for k, v in one.items()}})
    done, k = False, 0
    while not done:
        correction = policy.model.policy.unscale_action(
            policy.actor(th.as_tensor(obs[None], dtype=th.float32)).detach().numpy())
        played = residual_action(obs[None].astype(np.float64), correction, GAME)[0]
        np.testing.assert_allclose(played, [batch["accel"][k], batch["dphi"][k]], atol=1e-5)
        obs, _, done, _, info = env.step(correction[0])
        k += 1
    assert k == len(batch["step"]) - 1 and info["outcome"] in ("win", "max_dist_loss", "timeout_loss")


def test_residual_keep_law_validates_the_law_at_step_0(scenarios):
    params = dataclasses.replace(RESIDUAL, residual=ResidualParams(keep_law=True))
    _, log = train_ddpg(params, GAME, "residual", scenarios["train"])
    assert log.rows[0]["step"] == 0 and log.rows[0]["updates"] == 0
    law = make_baselines(BaselineParams(policies=("intercept",)), GAME)[0]
    _, val, _ = split_validation(scenarios["train"], params.eval_games, params.select_games)
    assert log.rows[0]["val_capture_rate"] == capture_rate(law, val, GAME)


def test_residual_save_load_rebuilds_its_law(scenarios, tmp_path):
    params = dataclasses.replace(RESIDUAL, residual=ResidualParams(law="pn", bound=0.25, init_scale=1.0))
    model = make_model(params, GAME, "residual", scenarios["train"])
    model.save(tmp_path / "r.zip")
    loaded = load_policy(tmp_path / "r.zip", "ddpg_residual", "residual", GAME)
    assert loaded.law.name == "pn"
    obs = np.random.default_rng(5).normal(0, 300, (4, 18))
    np.testing.assert_allclose(loaded.act(obs), make_policy("x", model, "residual", GAME, params.residual).act(obs),
                               atol=1e-6)
    with pytest.raises(ValueError, match="game params"):
        load_policy(tmp_path / "r.zip", "ddpg_residual", "residual")
    with pytest.raises(ModelFileError, match="20-d"):
        load_policy(tmp_path / "r.zip", "ddpg_full", "full")


def test_training_jobs_put_the_named_agents_first():
    params = dataclasses.replace(TINY, seed=3, extra_seeds=(4, 5), seed_variants=("full", "residual"))
    jobs = training_jobs(params, ("full", "no_uncertainty", "residual"))
    assert [(j.variant, j.seed, j.named) for j in jobs] == [
        ("full", 3, True), ("no_uncertainty", 3, True), ("residual", 3, True),
        ("full", 4, False), ("residual", 4, False), ("full", 5, False), ("residual", 5, False)]
    with pytest.raises(ValueError, match="unknown variants"):
        training_jobs(params, ("fancy",))


def test_serial_jobs_return_in_order_with_capped_threads():
    out = run_jobs(_threads_and_square, [3, 1, 2], 10, executor="serial", threads=1)
    assert out == [(1, 9 + 10), (1, 1 + 10), (1, 4 + 10)]
    with pytest.raises(ValueError, match="executor"):
        run_jobs(_threads_and_square, [1], 0, executor="dask")


def _threads_and_square(x: int, offset: int) -> tuple[int, int]:
    return th.get_num_threads(), x * x + offset


def test_critic_burn_in_leaves_the_actor_alone(scenarios):
    params = dataclasses.replace(RESIDUAL, residual=ResidualParams(init_scale=1.0, critic_burn_in=1000),
                                 learning_starts=50, total_timesteps=150)
    model = make_model(params, GAME, "residual", scenarios["train"])
    actor0 = {k: v.clone() for k, v in model.policy.actor.state_dict().items() if "running" not in k}
    critic0 = {k: v.clone() for k, v in model.policy.critic.state_dict().items()}
    model.learn(total_timesteps=150)
    assert model._n_updates > 0
    assert all(th.equal(v, model.policy.actor.state_dict()[k]) for k, v in actor0.items() if "num_batches" not in k)
    assert not all(th.equal(v, model.policy.critic.state_dict()[k]) for k, v in critic0.items())
