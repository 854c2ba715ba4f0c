"""Many pursuit games stepped together; the gymnasium env is one of them.

:class:`PursuitGames` holds N games as arrays and advances the live ones with the pure functions
of :mod:`stages.simulate.dynamics`. Every random number of game i comes from its own seed (a
noise block drawn at reset), so a game replays alone, in any batch, and in the env.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from filterpy.kalman import KalmanFilter

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.tracker import BatchTracker, covariance_tril, initial_track, make_filter

ObsKind = Literal["full", "no_covariance", "no_uncertainty"]


@dataclass(frozen=True)
class ObsLayout:
    """Where each part sits in an observation of one kind (slices of its columns; None: absent).

    target: the target estimate (x, y[, vx, vy]); cov: the 10 lower-triangular covariance entries;
    pursuer: the pursuer's self-estimate (x, y[, vx, vy]).
    """

    dim: int
    target: slice
    pursuer: slice
    cov: slice | None = None

    @property
    def has_velocity(self) -> bool:
        return self.target.stop - self.target.start == 4


# full (18): target estimate 0–3, covariance 4–13, pursuer estimate 14–17 (DESIGN.md §2).
# no_covariance (8): the same without the covariance — the ablation of the uncertainty alone.
# no_uncertainty (4): target and pursuer estimated positions only (the text's variant).
OBS_LAYOUT: dict[str, ObsLayout] = {
    "full": ObsLayout(18, target=slice(0, 4), cov=slice(4, 14), pursuer=slice(14, 18)),
    "no_covariance": ObsLayout(8, target=slice(0, 4), pursuer=slice(4, 8)),
    "no_uncertainty": ObsLayout(4, target=slice(0, 2), pursuer=slice(2, 4)),
}
OBS_DIM = {kind: layout.dim for kind, layout in OBS_LAYOUT.items()}

# Columns a scenario needs (see stages.simulate.scenarios.SCENARIO_SCHEMA).
SCENARIO_STATE = ("seed", "pursuer_x", "pursuer_y", "pursuer_heading", "pursuer_speed",
                  "target_x", "target_y", "target_heading", "target_speed")


# The steps table's columns that hold an observation (stages.schemas.STEPS_SCHEMA).
OBSERVATION_COLUMNS = ("est_x", "est_y", "est_vx", "est_vy", "cov",
                       "pursuer_est_x", "pursuer_est_y", "pursuer_est_vx", "pursuer_est_vy")


def observation_from_steps(cols, kind: ObsKind = "full") -> np.ndarray:
    """The observations a policy saw, rebuilt from steps-table (or snapshot) columns, laid out as
    ``OBS_LAYOUT[kind]`` — what :meth:`PursuitGames.observe` returned at those decisions."""
    target = np.stack([np.asarray(cols[c], dtype=np.float64) for c in OBSERVATION_COLUMNS[:4]], axis=-1)
    pursuer = np.stack([np.asarray(cols[c], dtype=np.float64) for c in OBSERVATION_COLUMNS[5:]], axis=-1)
    if kind == "no_uncertainty":
        return np.concatenate([target[:, :2], pursuer[:, :2]], axis=-1)
    if kind == "no_covariance":
        return np.concatenate([target, pursuer], axis=-1)
    cov = np.asarray(np.stack(list(cols["cov"])) if np.asarray(cols["cov"]).dtype == object else cols["cov"],
                     dtype=np.float64).reshape(len(target), 10)
    return np.concatenate([target, cov, pursuer], axis=-1)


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

    def predict(self, idx: np.ndarray | slice = slice(None)) -> None:
        for i in np.arange(len(self.filters))[idx]:
            self.filters[i].predict()

    def update(self, z: np.ndarray, R: np.ndarray, idx: np.ndarray | slice = slice(None)) -> None:
        for j, i in enumerate(np.arange(len(self.filters))[idx]):
            self.filters[i].update(z[j], R=R[j])

    def permute(self, perm: np.ndarray, n: int) -> None:
        """Reorder the first ``n`` filters by ``perm``."""
        self.filters[:n] = [self.filters[i] for i in perm]


class PursuitGames:
    """N pursuit games from scenario columns, stepped in lock-step until each ends.

    Internally the live games are kept first (slots ``[0, n_live)``): a game that ends is moved
    behind them, so each step works on contiguous slices instead of gathering by mask. ``index``
    maps a slot to the game's position in the scenarios given; the public methods say whether
    they speak in slots (live games, in slot order) or in scenario order.

    Parameters
    ----------
    scenarios : mapping of column name → array (N,), with at least ``SCENARIO_STATE``.
    game : the game's params.
    tracker : ``"batch"`` (vectorised numpy) or ``"filterpy"`` (one filterpy filter per game).
    """

    _PER_GAME = ("index", "p", "h", "s", "q", "k", "outcome", "returns", "d",
                 "pursuer_est", "range", "bearing", "z", "R")

    def __init__(self, scenarios: dict, game: GameParams, tracker: str = "batch"):
        self.game = game
        cols = {k: np.asarray(scenarios[k]) for k in SCENARIO_STATE}
        self.n = len(cols["seed"])
        self.n_live = self.n
        self.index = np.arange(self.n)
        self.noise = noise_blocks(cols["seed"], game)      # scenario order, never permuted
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
        self._measure(slice(None), self.noise[:, 0])
        x0, P0 = initial_track(self.z, self.R, game)
        self.tracker = BatchTracker(x0, P0, game) if tracker == "batch" else FilterpyTracker(x0, P0, game)

    # -- state ------------------------------------------------------------------------------
    @property
    def live(self) -> slice:
        """Slots of the live games."""
        return slice(0, self.n_live)

    @property
    def live_index(self) -> np.ndarray:
        """Scenario positions of the live games, in slot order (a copy: ``step`` reorders slots)."""
        return self.index[: self.n_live].copy()

    def in_scenario_order(self, values: np.ndarray) -> np.ndarray:
        """Reorder a per-slot array to the scenarios' order."""
        out = np.empty_like(values)
        out[self.index] = values
        return out

    def observe(self, kind: ObsKind = "full", slots: slice | None = None) -> np.ndarray:
        """Observations of the games in ``slots`` (default: the live ones, slot order), physical
        units, laid out as ``OBS_LAYOUT[kind]``."""
        m = self.live if slots is None else slots
        x = self.tracker.x[m]
        if kind == "no_uncertainty":
            return np.concatenate([x[:, :2], self.pursuer_est[m, :2]], axis=-1)
        if kind == "no_covariance":
            return np.concatenate([x, self.pursuer_est[m]], axis=-1)
        return np.concatenate([x, covariance_tril(self.tracker.P[m]), self.pursuer_est[m]], axis=-1)

    # -- dynamics ---------------------------------------------------------------------------
    def _measure(self, m: slice, rows: np.ndarray, predicted: np.ndarray | None = None,
                 predicted_cov: np.ndarray | None = None) -> None:
        """Measure the games in slots ``m`` with their noise ``rows`` for the current step;
        ``predicted`` is the filter's predicted target position (none at the first measurement)."""
        origin = None
        if predicted is not None and self.game.line_of_sight_from == "propagated":
            origin = dyn.propagate_pursuer_estimate(self.pursuer_est[m], self.game)   # before this step's noise
        self.pursuer_est[m] = dyn.pursuer_estimate(self.p[m], dyn.velocity(self.h[m], self.s[m]), rows, self.game)
        self.range[m], self.bearing[m] = dyn.measure(self.p[m], self.q[m, :2], rows, self.game)
        self.z[m], self.R[m] = dyn.convert_measurement(self.range[m], self.bearing[m],
                                                       self.pursuer_est[m, :2], self.game, predicted, predicted_cov,
                                                       origin)

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Advance the live games with ``actions`` (n_live, 2), in slot order.

        Returns their rewards (n_live,), in the slot order they had before the step; games that
        end are then moved behind the live ones.
        """
        m = self.live
        actions = np.asarray(actions)
        if actions.shape != (self.n_live, 2):
            raise ValueError(f"actions must have shape ({self.n_live}, 2) for the live games, got {actions.shape}")
        if self.n_live == 0:
            return np.zeros(0)
        act = dyn.check_actions(actions, self.game)
        self.p[m], self.h[m], self.s[m] = dyn.step_pursuer(self.p[m], self.h[m], self.s[m], act, self.game)
        self.k[m] += 1
        rows = self.noise[self.index[m], self.k[m]]
        self.q[m] = dyn.step_target(self.q[m], rows[:, dyn.NOISE_TARGET], self.game)
        d_prev = self.d[m].copy()
        self.d[m] = dyn.separation(self.p[m], self.q[m, :2])
        self.tracker.predict(m)
        self._measure(m, rows, self.tracker.x[m, :2], self.tracker.P[m, :2, :2])
        self.tracker.update(self.z[m], self.R[m], m)
        t = self.k[m] * self.game.dt
        out = dyn.outcome(self.d[m], t, self.game)
        rewards = dyn.reward(d_prev, self.d[m], t, out, self.game)
        self.returns[m] += rewards
        self.outcome[m] = out
        self._retire(out != dyn.RUNNING)
        return rewards

    def _retire(self, ended: np.ndarray) -> None:
        """Move the live games that just ended behind the live ones (stable)."""
        if not ended.any():
            return
        perm = np.concatenate([np.flatnonzero(~ended), np.flatnonzero(ended)])
        m = self.live
        for name in self._PER_GAME:
            arr = getattr(self, name)
            arr[m] = arr[m][perm]
        self.tracker.permute(perm, self.n_live)
        self.n_live -= int(ended.sum())

    def snapshot(self, slots: slice | np.ndarray) -> dict[str, np.ndarray]:
        """State columns of the games in ``slots`` (true, measured, estimated) for the steps table."""
        v = dyn.velocity(self.h[slots], self.s[slots])
        x, P = self.tracker.x[slots], self.tracker.P[slots]
        return {
            "step": self.k[slots].copy(),
            "pursuer_x": self.p[slots, 0].copy(), "pursuer_y": self.p[slots, 1].copy(),
            "pursuer_vx": v[:, 0], "pursuer_vy": v[:, 1],
            "target_x": self.q[slots, 0].copy(), "target_y": self.q[slots, 1].copy(),
            "target_vx": self.q[slots, 2].copy(), "target_vy": self.q[slots, 3].copy(),
            "range_meas": self.range[slots].copy(), "bearing_meas": self.bearing[slots].copy(),
            "est_x": x[:, 0].copy(), "est_y": x[:, 1].copy(), "est_vx": x[:, 2].copy(), "est_vy": x[:, 3].copy(),
            "cov": covariance_tril(P),
            "pursuer_est_x": self.pursuer_est[slots, 0].copy(), "pursuer_est_y": self.pursuer_est[slots, 1].copy(),
            "pursuer_est_vx": self.pursuer_est[slots, 2].copy(), "pursuer_est_vy": self.pursuer_est[slots, 3].copy(),
            "distance": self.d[slots].copy(),
        }
