"""Gymnasium environment of the pursuit game (Chapter 2), registered as ``caml/Pursuit-v0``."""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from stages.params import GameParams, PursuitScenarioParams
from stages.simulate import dynamics as dyn
from stages.simulate.games import OBS_DIM, SCENARIO_STATE, ObsKind, PursuitGames
from stages.simulate.scenarios import sample_scenarios

ENV_ID = "caml/Pursuit-v0"


class PursuitEnv(gym.Env):
    """A slow pursuer chases a faster, non-evading target it sees only through noisy range and
    bearing, fused by a Kalman filter (filterpy). Table 5 of the seed; every value a param.

    ## Action Space
    ``Box(2,)`` in physical units, float32:

    | index | action | unit | range |
    |---|---|---|---|
    | 0 | acceleration along the new heading | m/s² | [−max_accel, max_accel] |
    | 1 | heading change φ | rad | [−ω·dt, ω·dt] |

    Finite actions outside the box are clipped (the actuator saturates); NaN or ±inf raise
    ``ValueError``.

    ## Observation Space
    ``full`` (18, float32, raw units): target estimate x, y, vx, vy (0–3); the 10 lower-triangular
    entries of its 4×4 covariance, row by row (4–13); the pursuer's own estimate x, y, vx, vy
    (14–17). ``no_uncertainty`` (4): target and pursuer estimated positions. Scaling for a network
    belongs to the policy.

    ## Rewards
    ``seed`` (Eq. 8): −distance each step. ``closing``: distance closed this step. Terminal rewards
    replace the step's: capture_bonus − t on capture, −loss_penalty on either loss.

    ## Starting State
    A scenario: ``options={"scenario": {...}}`` (the columns of ``SCENARIO_STATE``), else one drawn
    from the ``scenarios`` given at construction, else a fresh draw from ``self.np_random``.
    Positions uniform in the arena, headings uniform, target speed U(0, 8) m/s, pursuer speed
    U(low, high). All game noise comes from the scenario's own ``seed``, so a game replays exactly.

    ## Episode End
    | outcome | condition | flag |
    |---|---|---|
    | ``win`` | separation < capture radius | terminated |
    | ``max_dist_loss`` | separation > max separation | terminated |
    | ``timeout_loss`` | t ≥ max_steps·dt | terminated (it carries a terminal penalty, so it is part of the game, not a truncation) |

    ``info`` holds the outcome, the conditions (initial distance, initial angle, target speed) and
    the scenario's seed.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, game: GameParams | None = None, obs_kind: ObsKind = "full",
                 scenarios: dict[str, np.ndarray] | None = None,
                 scenario_params: PursuitScenarioParams | None = None,
                 render_mode: str | None = None):
        self.game = game or (scenario_params.game if scenario_params else GameParams())
        self.scenario_params = scenario_params or PursuitScenarioParams(
            game=self.game, pursuer_initial_speed_high=self.game.pursuer_max_speed)
        if obs_kind not in OBS_DIM:
            raise ValueError(f"obs_kind must be one of {sorted(OBS_DIM)}, got {obs_kind!r}")
        self.obs_kind = obs_kind
        self.scenarios = scenarios
        self.render_mode = render_mode
        low, high = dyn.action_bounds(self.game)
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM[obs_kind],), dtype=np.float32)
        self.games: PursuitGames | None = None
        self.max_target_speed: float | None = None     # a training curriculum's cap (None: all scenarios)
        self._info: dict[str, Any] = {}
        self._history: list[dict[str, np.ndarray]] = []

    def _pick_scenario(self, options: dict | None) -> dict[str, Any]:
        if options and "scenario" in options:
            s = options["scenario"]
            missing = [k for k in SCENARIO_STATE if k not in s]
            if missing:
                raise ValueError(f"options['scenario'] lacks {missing}")
            return {k: np.atleast_1d(s[k]) for k in s}
        if self.scenarios is not None:
            if self.max_target_speed is None:
                i = int(self.np_random.integers(len(self.scenarios["seed"])))
            else:
                slow = np.flatnonzero(np.asarray(self.scenarios["target_speed"]) <= self.max_target_speed)
                i = int(slow[self.np_random.integers(len(slow))]) if len(slow) else \
                    int(self.np_random.integers(len(self.scenarios["seed"])))
            return {k: np.atleast_1d(v[i]) for k, v in self.scenarios.items()}
        return sample_scenarios(self.np_random, 1, self.scenario_params)

    def set_max_target_speed(self, cap: float | None) -> None:
        """Draw later games only from train scenarios with target speed ≤ ``cap`` (None: from all)."""
        self.max_target_speed = None if cap is None else float(cap)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        s = self._pick_scenario(options)
        self.games = PursuitGames(s, self.game, tracker="filterpy")
        dist, angle = dyn.initial_conditions(self.games.p, self.games.q[:, :2], np.atleast_1d(s["target_heading"]))
        self._info = {"seed": int(s["seed"][0]), "initial_distance": float(dist[0]),
                      "initial_angle": float(angle[0]), "target_speed": float(np.atleast_1d(s["target_speed"])[0])}
        self._history = [self.games.snapshot(slice(0, 1))]
        return self._obs(), {**self._info, "outcome": "running"}

    def _obs(self) -> np.ndarray:
        return self.games.observe(self.obs_kind, slice(0, 1))[0].astype(np.float32)

    def step(self, action):
        if self.games is None:
            raise RuntimeError("call reset() before step()")
        if self.games.n_live == 0:
            raise RuntimeError("the game has ended: call reset()")
        r = self.games.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        self._history.append(self.games.snapshot(slice(0, 1)))
        out = int(self.games.outcome[0])
        info = {**self._info, "outcome": dyn.OUTCOMES[out], "distance": float(self.games.d[0]),
                "step": int(self.games.k[0])}
        return self._obs(), float(r[0]), out != dyn.RUNNING, False, info

    def render(self):
        if self.render_mode != "rgb_array" or self.games is None:
            return None
        from stages.simulate.render import render_game

        hist = {k: np.concatenate([h[k] for h in self._history]) for k in self._history[0]}
        return render_game(hist, self.game, outcome=dyn.OUTCOMES[int(self.games.outcome[0])])


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="stages.simulate.env:PursuitEnv")
