"""Filter consistency: the normalised estimation error squared (NEES) of the target track.

NEES_k = (x_k − x̂_k)ᵀ P_k⁻¹ (x_k − x̂_k) for the true target state x, the estimate x̂ and its
covariance P. For a consistent 4-state filter it is χ²(4): averaged over M independent games at a
step k, M·mean lies in the χ²(4M) two-sided 95 % band (Bar-Shalom, Li & Kirubarajan 2001, §5.4).
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.stats import chi2

from stages.params import GameParams
from stages.simulate import dynamics as dyn
from stages.simulate.games import PursuitGames

STATE_DIM = 4


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(N,) NEES of errors (N, 4) under covariances (N, 4, 4)."""
    return np.einsum("ni,ni->n", err, np.linalg.solve(P, err[..., None])[..., 0])


def nees_band(m: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean NEES over ``m`` independent games."""
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], STATE_DIM * m)
    return float(lo / m), float(hi / m)


def track_consistency(act: Callable[[PursuitGames], np.ndarray], scenarios: dict, game: GameParams,
                      steps: Sequence[int] = (10, 20, 50, 100), near_range: float = 200.0) -> dict:
    """Play the scenarios with ``act`` (live games → actions) and measure the track's NEES.

    Returns the mean NEES over every game still running at each of ``steps`` with its χ² band and
    whether it lies inside, the mean over all steps, and the mean split at ``near_range`` of the
    true separation (the conversion's approximations are worst close in).
    """
    games = PursuitGames(scenarios, game)
    per_step: dict[int, np.ndarray] = {}
    all_nees, all_d = [], []
    while games.n_live:
        m = games.live
        e = nees(games.q[m] - games.tracker.x[m], games.tracker.P[m])
        k = int(games.k[0])                     # live games step together: one k for all
        if k in steps:
            per_step[k] = e
        all_nees.append(e)
        all_d.append(games.d[m].copy())
        games.step(dyn.check_actions(act(games), game))
    e, d = np.concatenate(all_nees), np.concatenate(all_d)
    out: dict = {"mean_nees": float(e.mean()), "steps": {}}
    for k in steps:
        if k in per_step and len(per_step[k]):
            lo, hi = nees_band(len(per_step[k]))
            mean = float(per_step[k].mean())
            out["steps"][str(k)] = {"games": len(per_step[k]), "mean_nees": mean, "band_low": lo, "band_high": hi,
                                    "inside": bool(lo <= mean <= hi)}
    near = d < near_range
    out[f"mean_nees_below_{near_range:g}m"] = float(e[near].mean()) if near.any() else float("nan")
    out[f"mean_nees_beyond_{near_range:g}m"] = float(e[~near].mean()) if (~near).any() else float("nan")
    out[f"share_of_steps_below_{near_range:g}m"] = float(near.mean())
    return out


def coast(games: PursuitGames) -> np.ndarray:
    """No acceleration, no turn: play that cannot depend on the estimate (no selection by its error)."""
    return np.zeros((games.n_live, 2))
