"""Many pursuit games stepped together; the gymnasium env is one of them.

:class:`PursuitGames` holds N games as arrays and advances the live ones with the pure functions
of :mod:`stages.simulate.dynamics`. Every random number of game i comes from its own seed (a
noise block drawn at reset), so a game replays alone, in any batch, and in the env.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from filterpy.kalman import KalmanFilter

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.tracker import BatchTracker, covariance_tril, initial_track, make_filter

ObsKind = Literal["full", "no_uncertainty"]
OBS_DIM = {"full": 18, "no_uncertainty": 4}

# Columns a scenario needs (see stages.simulate.scenarios.SCENARIO_SCHEMA).
SCENARIO_STATE = ("seed", "pursuer_x", "pursuer_y", "pursuer_heading", "pursuer_speed",
                  "target_x", "target_y", "target_heading", "target_speed")


def noise_blocks(seeds: np.ndarray, game: GameParams) -> np.ndarray:
    """Standard-normal noise (N, max_steps + 1, 10), game i's drawn from ``default_rng(seeds[i])``."""
    seeds = np.asarray(seeds, dtype=np.int64)
    out = np.empty((len(seeds), game.max_steps + 1, dyn.NOISE_COLUMNS))
    for i, seed in enumerate(seeds):
        np.random.default_rng(int(seed)).standard_normal(out=out[i])
    return out


class FilterpyTracker:
    """filterpy KalmanFilters behind the BatchTracker interface (one filter per game)."""

    def __init__(self, x: np.ndarray, P: np.ndarray, game: GameParams):
        self.filters: list[KalmanFilter] = [make_filter(x[i], P[i], game) for i in range(len(x))]

    @property
    def x(self) -> np.ndarray:
        return np.stack([kf.x[:, 0] for kf in self.filters])

    @property
    def P(self) -> np.ndarray:
        return np.stack([kf.P for kf in self.filters])

    def predict(self, mask: np.ndarray | None = None) -> None:
        for i in self._indices(mask):
            self.filters[i].predict()

    def update(self, z: np.ndarray, R: np.ndarray, mask: np.ndarray | None = None) -> None:
        for j, i in enumerate(self._indices(mask)):
            self.filters[i].update(z[j], R=R[j])

    def _indices(self, mask: np.ndarray | None) -> np.ndarray:
        n = len(self.filters)
        return np.arange(n) if mask is None else np.flatnonzero(mask)


class PursuitGames:
    """N pursuit games from scenario columns, stepped in lock-step until each ends.

    Parameters
    ----------
    scenarios : mapping of column name → array (N,), with at least ``SCENARIO_STATE``.
    game : the game's params.
    tracker : ``"batch"`` (vectorised numpy) or ``"filterpy"`` (one filterpy filter per game).
    """

    def __init__(self, scenarios: dict, game: GameParams, tracker: str = "batch"):
        self.game = game
        cols = {k: np.asarray(scenarios[k]) for k in SCENARIO_STATE}
        self.n = len(cols["seed"])
        self.noise = noise_blocks(cols["seed"], game)
        self.p = np.stack([cols["pursuer_x"], cols["pursuer_y"]], -1).astype(np.float64)
        self.h = cols["pursuer_heading"].astype(np.float64)
        self.s = cols["pursuer_speed"].astype(np.float64)
        self.q = np.concatenate([
            np.stack([cols["target_x"], cols["target_y"]], -1),
            dyn.velocity(cols["target_heading"].astype(np.float64), cols["target_speed"].astype(np.float64)),
        ], axis=-1)
        self.k = np.zeros(self.n, dtype=np.int64)          # steps taken
        self.outcome = np.full(self.n, dyn.RUNNING, dtype=np.int8)
        self.returns = np.zeros(self.n)
        self.d = dyn.separation(self.p, self.q[:, :2])
        self.pursuer_est = np.zeros((self.n, 4))
        self.range, self.bearing = np.zeros(self.n), np.zeros(self.n)
        self.z, self.R = np.zeros((self.n, 2)), np.zeros((self.n, 2, 2))
        self._measure(np.ones(self.n, dtype=bool))
        x0, P0 = initial_track(self.z, self.R, game)
        self.tracker = BatchTracker(x0, P0, game) if tracker == "batch" else FilterpyTracker(x0, P0, game)

    # -- state ------------------------------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        return self.outcome == dyn.RUNNING

    @property
    def t(self) -> np.ndarray:
        return self.k * self.game.dt

    def observe(self, kind: ObsKind = "full", idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Observations in physical units: full (18) or no_uncertainty (4), DESIGN.md §2."""
        x = self.tracker.x[idx]
        if kind == "no_uncertainty":
            return np.concatenate([x[:, :2], self.pursuer_est[idx][:, :2]], axis=-1)
        return np.concatenate([x, covariance_tril(self.tracker.P[idx]), self.pursuer_est[idx]], axis=-1)

    # -- dynamics ---------------------------------------------------------------------------
    def _measure(self, m: np.ndarray) -> None:
        """Measure the games in mask ``m`` with their noise row for the current step."""
        rows = self.noise[np.flatnonzero(m), self.k[m]]
        self.pursuer_est[m] = dyn.pursuer_estimate(self.p[m], dyn.velocity(self.h[m], self.s[m]), rows, self.game)
        self.range[m], self.bearing[m] = dyn.measure(self.p[m], self.q[m, :2], rows, self.game)
        self.z[m], self.R[m] = dyn.convert_measurement(self.range[m], self.bearing[m],
                                                       self.pursuer_est[m, :2], self.game)

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Advance the live games with ``actions`` (N, 2) (rows of ended games are ignored).

        Returns the rewards (N,), 0 for games that had already ended.
        """
        m = self.active
        rewards = np.zeros(self.n)
        if not m.any():
            return rewards
        act = dyn.check_actions(np.asarray(actions)[m], self.game)
        self.p[m], self.h[m], self.s[m] = dyn.step_pursuer(self.p[m], self.h[m], self.s[m], act, self.game)
        self.k[m] += 1
        rows = self.noise[np.flatnonzero(m), self.k[m]]
        self.q[m] = dyn.step_target(self.q[m], rows[:, dyn.NOISE_TARGET], self.game)
        d_prev = self.d[m]
        self.d[m] = dyn.separation(self.p[m], self.q[m, :2])
        self.tracker.predict(m)
        self._measure(m)
        self.tracker.update(self.z[m], self.R[m], m)
        out = dyn.outcome(self.d[m], self.t[m], self.game)
        rewards[m] = dyn.reward(d_prev, self.d[m], self.t[m], out, self.game)
        self.returns[m] += rewards[m]
        self.outcome[m] = out
        return rewards

    def snapshot(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """Per-game state columns for the steps table (true, measured, estimated)."""
        v = dyn.velocity(self.h[idx], self.s[idx])
        x, P = self.tracker.x[idx], self.tracker.P[idx]
        return {
            "step": self.k[idx].copy(),
            "pursuer_x": self.p[idx, 0].copy(), "pursuer_y": self.p[idx, 1].copy(),
            "pursuer_vx": v[:, 0], "pursuer_vy": v[:, 1],
            "target_x": self.q[idx, 0].copy(), "target_y": self.q[idx, 1].copy(),
            "target_vx": self.q[idx, 2].copy(), "target_vy": self.q[idx, 3].copy(),
            "range_meas": self.range[idx].copy(), "bearing_meas": self.bearing[idx].copy(),
            "est": x, "cov": covariance_tril(P), "pursuer_est": self.pursuer_est[idx].copy(),
            "distance": self.d[idx].copy(),
        }
