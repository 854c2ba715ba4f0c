"""Train SB3 DDPG on the pursuit game, with validation captures logged against wall time.

Pure over in-memory scenarios: the stage entry (``stages.train.pursuit``) reads and writes files.
"""
from __future__ import annotations

import dataclasses
import io
import json
import logging
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise, VectorizedActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from stages.params import BaselineParams, GameParams, ResidualParams, TrainPursuitParams
from stages.simulate import dynamics as dyn
from stages.simulate.play import Policy, play_games
from stages.simulate.baselines import make_baselines
from stages.simulate.env import PursuitEnv
from stages.simulate.games import OBS_DIM, OBS_LAYOUT, ObsKind
from stages.train.pursuit_policy import RESIDUAL_LAYOUT, PursuitFeatures, PursuitPolicy

log = logging.getLogger(__name__)

# What each variant reads from the simulator. full: the text's agent; no_covariance: the same without
# the 10 covariance entries (the ablation of the uncertainty information alone); no_uncertainty: the
# text's 4-d positions-only variant; residual: the full observation and a guidance law's command on
# it, acting a correction to that command (the residual section below).
VARIANT_OBS: dict[str, ObsKind] = {"full": "full", "no_covariance": "no_covariance",
                                   "no_uncertainty": "no_uncertainty", "residual": "full"}
RESIDUAL_VARIANTS = frozenset({"residual"})


def model_obs_dim(variant: str) -> int:
    """Columns of the observation the variant's SB3 model takes."""
    return RESIDUAL_LAYOUT.dim if variant in RESIDUAL_VARIANTS else OBS_DIM[VARIANT_OBS[variant]]


class ModelFileError(ValueError):
    """A saved policy cannot be used: corrupt, not an SB3 zip, or for another observation size."""


# -- the residual variant --------------------------------------------------------------------------
# Residual policy learning (Silver et al. 2018; Johannink et al. 2019): a guidance law's command from
# the Kalman estimate plus a learned, bounded correction. Legend: o the simulator's ``full``
# observation (18), c = law(o) the law's command (accel, φ), δ the correction (the agent's action, in
# a box of ``bound`` × each action's half-range), a = clip(c + δ) the action played. The agent
# observes [o, c] (20 columns: the law's command beside the target estimate and its covariance) and
# acts δ, so SB3's DDPG is unchanged. The same two functions (residual_observation, residual_action)
# serve the training env (ResidualEnv) and the batched simulator's policy (DDPGPolicy with a law):
# training and evaluation play one policy.


def make_law(params: ResidualParams, game: GameParams) -> Policy:
    """The guidance law under the correction (it reads the ``full`` observation)."""
    return make_baselines(BaselineParams(policies=(params.law,)), game)[0]


def correction_bounds(params: ResidualParams, game: GameParams) -> tuple[np.ndarray, np.ndarray]:
    """The correction's box: ± bound × each action's half-range (the action box is symmetric)."""
    _, high = dyn.action_bounds(game)
    return -params.bound * high, params.bound * high


def residual_observation(obs: np.ndarray, law: Policy) -> np.ndarray:
    """[o, law(o)] for ``full`` observations (N, 18): (N, 20)."""
    obs = np.asarray(obs, dtype=np.float64)
    return np.concatenate([obs, law.act(obs)], axis=-1)


def residual_action(obs: np.ndarray, correction: np.ndarray, game: GameParams) -> np.ndarray:
    """The law's command in ``obs`` (N, 20) plus the correction (N, 2), clipped to the action box
    (the actuator saturates, as the env does with any action)."""
    low, high = dyn.action_bounds(game)
    return np.clip(np.asarray(obs)[:, RESIDUAL_LAYOUT.command] + np.asarray(correction, dtype=np.float64), low, high)


class ResidualEnv(gym.Wrapper):
    """A pursuit env with ``full`` observations seen as [o, law(o)] and a correction for action.

    The action space is the correction's box; the observation space has 20 columns. Everything
    else (rewards, episode end, info, env methods such as the curriculum's) is the wrapped env's.
    """

    def __init__(self, env: gym.Env, params: ResidualParams, game: GameParams):
        super().__init__(env)
        if env.unwrapped.obs_kind != "full":
            raise ValueError(f"the residual policy needs the full observation, got {env.unwrapped.obs_kind!r}")
        self.law, self.game = make_law(params, game), game
        low, high = correction_bounds(params, game)
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (RESIDUAL_LAYOUT.dim,), dtype=np.float32)
        self._obs: np.ndarray | None = None

    def _observe(self) -> np.ndarray:
        # From the game's float64 state, not the env's float32 copy: the command (and so the action
        # played) is then bit for bit the batched simulator's.
        self._obs = residual_observation(self.env.unwrapped.games.observe("full", slice(0, 1)), self.law)
        return self._obs[0].astype(np.float32)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        return self._observe(), info

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        played = residual_action(self._obs, np.asarray(action, dtype=np.float64).reshape(1, 2), self.game)[0]
        _, reward, terminated, truncated, info = self.env.step(played)
        return self._observe(), reward, terminated, truncated, info


@dataclass
class DDPGPolicy:
    """The policy interface of the baselines over an SB3 DDPG model (deterministic actor).

    With a ``law`` (the residual variant) the actor sees [o, law(o)] and its action is a correction
    added to the law's command (the residual section above); ``obs_kind`` is what the simulator gives.
    """

    name: str
    model: TD3
    obs_kind: ObsKind
    law: Policy | None = None
    game: GameParams | None = None

    @property
    def actor(self) -> th.nn.Module:
        return self.model.policy.actor

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.law is not None:
            obs = residual_observation(obs, self.law)
        self.actor.set_training_mode(False)
        with th.no_grad():
            scaled = self.actor(th.as_tensor(obs, dtype=th.float32)).numpy()
        action = self.model.policy.unscale_action(scaled).astype(np.float64)
        return action if self.law is None else residual_action(obs, action, self.game)


def make_policy(name: str, model: TD3, variant: str, game: GameParams,
                residual: ResidualParams | None = None) -> DDPGPolicy:
    """The batched simulator's policy for ``variant``'s model; the residual one's law comes from
    ``residual`` or else the params saved with the model."""
    if variant not in RESIDUAL_VARIANTS:
        return DDPGPolicy(name, model, VARIANT_OBS[variant])
    if residual is None:
        saved = getattr(model, "residual_params", None)
        if saved is None:
            raise ValueError(f"the {variant!r} variant plays a law plus a correction: give its ResidualParams "
                             "(the model holds none)")
        residual = ResidualParams(**saved)
    return DDPGPolicy(name, model, VARIANT_OBS[variant], law=make_law(residual, game), game=game)


class GuidedDDPG(TD3):
    """SB3's TD3 class configured as DDPG by default (one critic, no policy delay, no target-policy
    smoothing: exactly how SB3's own ``DDPG`` subclass sets it up), with TD3's additions as params,
    and warm-up steps (``learning_starts``) that may follow a guidance law plus the usual
    exploration noise instead of uniform random actions.

    DDPG is off-policy, so these transitions are ordinary replay data; they seed the buffer with
    captures, which random actions by a 4×-slower pursuer almost never make. The law reads the full
    Kalman observation from the envs themselves, so both variants get the same warm-up whatever
    their own observation is. Everything after the warm-up is plain DDPG.
    """

    warmup_policy: Any = None
    residual_law: Any = None     # the residual variant's law: the warm-up acts the correction to it
    # The residual variant's params (a dict, saved in the zip's data): a loaded model rebuilds its law.
    residual_params: dict[str, Any] | None = None
    actor_starts: int = 0        # env steps before which only the critic learns (residual.critic_burn_in)

    def _update_learning_rate(self, optimizers: Any) -> None:
        """SB3's schedule, then a zero actor learning rate while the critic burns in: Adam with lr 0
        leaves the actor (and so its polyak target) exactly as it is, the critic learns as usual."""
        super()._update_learning_rate(optimizers)
        if self.num_timesteps < self.actor_starts:
            for group in self.actor.optimizer.param_groups:
                group["lr"] = 0.0

    def _excluded_save_params(self) -> list[str]:
        # Also the wall clock (start_time, and the episode times in the info buffers, which only
        # feed SB3's training logger), and TD3's lists of the BN buffers (aliases of the policy's,
        # rebuilt on load; pickled, a tensor carries its address): a zip's bytes change only when
        # the model does.
        return [*super()._excluded_save_params(), "warmup_policy", "residual_law",
                "start_time", "ep_info_buffer", "ep_success_buffer", "actor_batch_norm_stats",
                "critic_batch_norm_stats", "actor_batch_norm_stats_target", "critic_batch_norm_stats_target"]

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        if self.warmup_policy is None or self.num_timesteps >= learning_starts:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        obs = np.concatenate([e.unwrapped.games.observe("full", slice(0, 1)) for e in self.env.envs])
        action = self.warmup_policy.act(obs)
        if self.residual_law is not None:   # the correction that plays the warm-up law (within its bound)
            action = action - self.residual_law.act(obs)
        scaled = np.clip(self.policy.scale_action(action), -1, 1)
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled), scaled


def split_validation(scenarios: dict[str, np.ndarray], n_val: int, n_select: int = 0) -> tuple[dict, dict, dict]:
    """The first ``n_val`` train scenarios become the fixed validation set (it picks the checkpoint),
    the next ``n_select`` the selection set (it scores the kept checkpoint once, to choose defaults
    on); the rest train."""
    n = len(scenarios["seed"])
    if n_val + n_select >= n:
        raise ValueError(f"train.pursuit.eval_games + select_games ({n_val} + {n_select}) must be < the train "
                         f"scenarios ({n})")
    cut = {k: np.asarray(v) for k, v in scenarios.items()}
    val = {k: v[:n_val] for k, v in cut.items()}
    select = {k: v[n_val:n_val + n_select] for k, v in cut.items()}
    train = {k: v[n_val + n_select:] for k, v in cut.items()}
    return train, val, select


def capture_rate(policy: Policy, scenarios: dict[str, np.ndarray], game: GameParams) -> float:
    """Share of ``scenarios`` the policy captures (batched simulator, no step records)."""
    games = play_games(policy, scenarios, game, record_steps=False).games
    return float((games["outcome"] == "win").mean())


def _action_noise(params: TrainPursuitParams, n_envs: int) -> Any:
    if params.noise == "none" or params.noise_sigma == 0:
        return None
    cls = NormalActionNoise if params.noise == "gaussian" else OrnsteinUhlenbeckActionNoise
    base = cls(mean=np.zeros(2), sigma=params.noise_sigma * np.ones(2))
    return VectorizedActionNoise(base, n_envs) if n_envs > 1 else base


def _learning_rate(params: TrainPursuitParams) -> float | Callable[[float], float]:
    if params.learning_rate_final <= 0:
        return params.learning_rate
    lr0, lr1 = params.learning_rate, params.learning_rate_final
    return lambda remaining: lr1 + (lr0 - lr1) * remaining      # SB3 passes 1 → 0 over training


def _td3_levers(params: TrainPursuitParams) -> dict[str, Any]:
    if params.target_policy_noise > 0:
        smoothing = {"target_policy_noise": params.target_policy_noise, "target_noise_clip": params.target_noise_clip}
    else:  # SB3's DDPG: a clip of 0 zeroes the noise (its std must stay > 0)
        smoothing = {"target_policy_noise": 0.1, "target_noise_clip": 0.0}
    return {"policy_delay": params.policy_delay, **smoothing}


def training_game(params: TrainPursuitParams, game: GameParams) -> GameParams:
    """The game as training pays it: train.pursuit's reward, terminal values and discount."""
    return dataclasses.replace(game, reward=params.reward, capture_bonus=params.capture_bonus,
                               loss_penalty=params.loss_penalty, shaping_gamma=params.gamma)


def make_model(params: TrainPursuitParams, game: GameParams, variant: str,
               train_scenarios: dict[str, np.ndarray]) -> GuidedDDPG:
    """DDPG (or TD3, by its levers) with the Table 8 policy on ``n_envs`` envs over the train scenarios.

    The residual variant's actor starts with its output layer scaled by ``residual.init_scale``
    (0: zero weights and bias, so tanh(0) = 0 and the untrained agent plays the law exactly).
    """
    train_game = training_game(params, game)
    scale = params.reward_scale
    obs_kind = VARIANT_OBS[variant]
    residual = variant in RESIDUAL_VARIANTS

    def make_env() -> gym.Env:
        env = PursuitEnv(game=train_game, obs_kind=obs_kind, scenarios=train_scenarios)
        if residual:
            env = ResidualEnv(env, params.residual, train_game)
        return gym.wrappers.TransformReward(env, lambda r: r * scale)

    env = make_vec_env(make_env, n_envs=params.n_envs, seed=params.seed, vec_env_cls=DummyVecEnv)
    transform = params.obs_transform if OBS_LAYOUT[obs_kind].has_velocity else "scaled"
    features_kwargs: dict[str, Any] = {"transform": transform}
    if residual:
        features_kwargs["command_scale"] = tuple(float(x) for x in dyn.action_bounds(game)[1])
    model = GuidedDDPG(
        PursuitPolicy, env,
        learning_rate=_learning_rate(params), buffer_size=params.buffer_size,
        learning_starts=params.learning_starts, batch_size=params.batch_size, tau=params.tau,
        gamma=params.gamma, n_steps=params.n_steps, train_freq=(params.train_freq, "step"), gradient_steps=params.gradient_steps,
        action_noise=_action_noise(params, params.n_envs),
        policy_kwargs={"net_arch": list(params.hidden), "batch_norm": params.batch_norm,
                       "n_critics": 2 if params.twin_critics else 1,
                       "features_extractor_class": PursuitFeatures,
                       "features_extractor_kwargs": features_kwargs},
        seed=params.seed, device="cpu", verbose=0, **_td3_levers(params),
    )
    if params.warmup_policy != "random":
        model.warmup_policy = make_baselines(BaselineParams(policies=(params.warmup_policy,)), game)[0]
    if residual:
        model.actor_starts = params.learning_starts + params.residual.critic_burn_in
        model.residual_law = make_law(params.residual, game)
        model.residual_params = dataclasses.asdict(params.residual)
        out = model.policy.actor.mu.out
        with th.no_grad():
            out.weight.mul_(params.residual.init_scale)
            out.bias.mul_(params.residual.init_scale)
        model.policy.actor_target.load_state_dict(model.policy.actor.state_dict())
    return model


def noise_sigmas(noise: Any) -> list[Any]:
    """The action-noise objects whose ``_sigma`` SB3 reads at every step (one per env)."""
    if noise is None:
        return []
    return list(noise.noises) if isinstance(noise, VectorizedActionNoise) else [noise]


class ScheduleCallback(BaseCallback):
    """Schedules over training's env steps: the exploration noise's linear decay
    (``noise_sigma_final_share``) and the curriculum's target-speed cap (``curriculum_steps``)."""

    def __init__(self, params: TrainPursuitParams, max_speed: float):
        super().__init__()
        self.params, self.max_speed = params, max_speed
        self.cap: float | None = None

    def _apply(self) -> None:
        p, frac = self.params, min(self.num_timesteps / self.params.total_timesteps, 1.0)
        if p.noise_sigma_final_share < 1.0:
            sigma = p.noise_sigma * (1.0 - (1.0 - p.noise_sigma_final_share) * frac)
            for noise in noise_sigmas(self.model.action_noise):
                noise._sigma = sigma * np.ones_like(noise._sigma)
        if p.curriculum_steps:
            done = self.num_timesteps >= p.curriculum_steps
            cap = None if done else p.curriculum_start_speed + (self.max_speed - p.curriculum_start_speed) * \
                self.num_timesteps / p.curriculum_steps
            if cap != self.cap:
                self.training_env.env_method("set_max_target_speed", cap)
                self.cap = cap

    def _on_training_start(self) -> None:
        self._apply()

    def _on_step(self) -> bool:
        self._apply()
        return True


@dataclass
class TrainingLog:
    """Validation curve: one row per evaluation."""

    rows: list[dict[str, float]] = field(default_factory=list)
    select_capture_rate: float = float("nan")
    best_capture_rate: float = -1.0
    best_step: int = 0
    best_state: dict[str, Any] | None = None


class ValidationCallback(BaseCallback):
    """Every ``every`` env steps: captures on the fixed validation games (batched simulator),
    mean recent training return, wall time; keeps the best policy's weights."""

    def __init__(self, val: dict[str, np.ndarray], game: GameParams, make: Callable[[TD3], Policy], every: int,
                 keep_best: bool, on_eval: Callable[[dict[str, float]], None] | None = None,
                 progress: Callable[[int], None] | None = None, at_start: bool = False):
        super().__init__()
        self.val, self.game, self.make, self.every = val, game, make, every
        self.keep_best, self.on_eval, self.progress, self.at_start = keep_best, on_eval, progress, at_start
        self.log = TrainingLog()
        self.returns: list[float] = []
        self.t0 = time.perf_counter()
        self._next = every
        self._last_steps = 0

    def _on_training_start(self) -> None:
        if self.at_start:
            self.evaluate()

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.returns.append(info["episode"]["r"])
        if self.progress is not None:
            self.progress(self.num_timesteps - self._last_steps)
            self._last_steps = self.num_timesteps
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.log.rows or self.log.rows[-1]["step"] != self.num_timesteps:
            self.evaluate()

    def evaluate(self) -> None:
        games = play_games(self.make(self.model), self.val, self.game, record_steps=False).games
        rate = float((games["outcome"] == "win").mean())
        row = {"step": self.num_timesteps, "wall_min": (time.perf_counter() - self.t0) / 60,
               "val_capture_rate": rate, "val_captures": int((games["outcome"] == "win").sum()),
               "train_return": float(np.mean(self.returns[-100:])) if self.returns else float("nan"),
               "updates": int(self.model._n_updates)}
        self.log.rows.append(row)
        if rate > self.log.best_capture_rate:
            self.log.best_capture_rate, self.log.best_step = rate, self.num_timesteps
            if self.keep_best:
                self.log.best_state = {k: v.clone() for k, v in self.model.policy.state_dict().items()}
        log.info("step %d (%.1f min): validation capture rate %.3f", row["step"], row["wall_min"], rate)
        if self.on_eval is not None:
            self.on_eval(row)


def train_ddpg(params: TrainPursuitParams, game: GameParams, variant: str, scenarios: dict[str, np.ndarray],
               on_eval: Callable[[dict[str, float]], None] | None = None,
               progress: Callable[[int], None] | None = None) -> tuple[GuidedDDPG, TrainingLog]:
    """Train one variant; returns the model (best validation weights if ``keep_best``) and its log."""
    th.set_num_threads(params.torch_threads)
    train, val, select = split_validation(scenarios, params.eval_games, params.select_games)
    model = make_model(params, game, variant, train)

    def make(m: TD3, name: str = "val") -> DDPGPolicy:
        return make_policy(name, m, variant, game, params.residual)

    callback = ValidationCallback(val, game, make, params.eval_every, params.keep_best, on_eval, progress,
                                  at_start=variant in RESIDUAL_VARIANTS and params.residual.keep_law)
    schedule = ScheduleCallback(params, float(np.max(train["target_speed"])))
    model.learn(total_timesteps=params.total_timesteps, callback=CallbackList([schedule, callback]))
    if params.keep_best and callback.log.best_state is not None:
        model.policy.load_state_dict(callback.log.best_state)
    if params.select_games:
        callback.log.select_capture_rate = capture_rate(make(model, "select"), select, game)
    return model, callback.log


def load_policy(path: Path, name: str, variant: str, game: GameParams | None = None) -> DDPGPolicy:
    """Load a saved DDPG zip of ``variant`` (a key of VARIANT_OBS; the residual one also needs the game
    params, for its law); a clear error names the file if it is corrupt or for another observation
    size."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: model file not found (run the train stage: dvc repro)")
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"{path}: not an SB3 model zip (corrupt or wrong file)")
    try:
        # n_steps=1: the saved replay_buffer_kwargs already carry the n-step return, so SB3's warning
        # that n_steps is "ignored" beside the saved NStepReplayBuffer would be noise to the user.
        model = GuidedDDPG.load(path, device="cpu", custom_objects={"policy_class": PursuitPolicy, "n_steps": 1})
    except Exception as exc:  # SB3 raises many kinds on a damaged zip
        raise ModelFileError(f"{path}: cannot load the SB3 model ({type(exc).__name__}: {exc})") from None
    got, want = model.observation_space.shape[0], model_obs_dim(variant)
    if got != want:
        raise ModelFileError(f"{path}: model takes {got}-d observations, the {variant!r} policy needs {want}-d")
    if variant in RESIDUAL_VARIANTS and game is None:
        raise ValueError(f"{path}: the {variant!r} policy plays a law plus a correction: give the game params")
    return make_policy(name, model, variant, game)


@dataclass(frozen=True)
class TrainJob:
    """One training of the stage: a variant with a seed (``named``: the seed whose model later stages read)."""

    variant: str
    seed: int
    named: bool


@dataclass
class JobResult:
    """A finished training: the SB3 zip's bytes and the validation log (no weights kept beside them)."""

    job: TrainJob
    model_zip: bytes
    log: TrainingLog


def training_jobs(params: TrainPursuitParams, variants: tuple[str, ...]) -> list[TrainJob]:
    """Every variant on ``params.seed``, then each of ``params.seed_variants`` on each extra seed: the
    named agents (which the later stages wait for) come first."""
    unknown = sorted(set(variants) - set(VARIANT_OBS))
    if unknown:
        raise ValueError(f"unknown variants {unknown}; known: {sorted(VARIANT_OBS)}")
    jobs = [TrainJob(v, params.seed, True) for v in variants]
    return jobs + [TrainJob(v, s, False) for s in params.extra_seeds for v in params.seed_variants if v in variants]


def train_job(job: TrainJob, params: TrainPursuitParams, game: GameParams,
              scenarios: dict[str, np.ndarray]) -> JobResult:
    """Train ``job`` (a Ray task or a serial call: the result is the same); the model as zip bytes."""
    one = dataclasses.replace(params, seed=job.seed, extra_seeds=())     # the params of this one training
    model, history = train_ddpg(one, game, job.variant, scenarios)
    history.best_state = None                  # already loaded into the model; not worth shipping twice
    buf = io.BytesIO()
    model.save(buf)
    return JobResult(job, stable_zip(buf.getvalue()), history)


def stable_zip(blob: bytes) -> bytes:
    """The same model zip, with the same bytes for the same model: every member stamped 1980-01-01
    (SB3 stamps them with the save time), and of ``data`` each pickled value kept without the
    readable reprs SB3 writes beside it (memory addresses; loading reads only ``:serialized:``)."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(blob)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            stamped = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
            stamped.compress_type, stamped.external_attr = info.compress_type, info.external_attr
            member = src.read(info.filename)
            if info.filename == "data":
                doc = json.loads(member)
                doc = {k: ({t: v[t] for t in (":type:", ":serialized:")} if isinstance(v, dict) and ":serialized:" in v
                           else v) for k, v in doc.items()}
                member = json.dumps(doc, indent=4).encode()
            dst.writestr(stamped, member)
    return out.getvalue()
