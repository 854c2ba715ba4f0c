"""Pursue, wait or decline; and abort: the supervisor's decisions and their accounting in captures
and energy (distance travelled), from per-game, per-wait outcomes. Pure numpy; no games are played.

Legend: games i = 1…n, decision times w_k = k·N for k = 0…K (N the re-evaluation interval). For each
(i, k) the plays give what happens if the pursuer holds until w_k and then pursues: ``win[i, k]``,
``distance[i, k]`` (the whole game's), ``ended_in_hold[i, k]`` (the game ended during the hold: its
outcome is then fixed whatever the supervisor says) and ``hold_distance[i, k]`` (distance up to w_k),
and the predicted capture probability ``p[i, k]`` at w_k.

Rule at threshold θ: at k = 0, 1, …: if the game ended in the hold, that outcome stands; if
p[i, k] ≥ θ, pursue (win[i, k], distance[i, k]); else wait for k + 1. After K, decline: no capture,
hold_distance[i, K]. The holds of every k share their first steps (same scenario, same noise, same
braking), so the state at w_k is the same whichever later k the game would have reached.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class WaitOutcomes:
    """Per game (rows) and decision time (columns) of the supervisor's options."""

    win: np.ndarray             # bool (n, K+1)
    distance: np.ndarray        # (n, K+1)
    hold_distance: np.ndarray   # (n, K+1)
    ended_in_hold: np.ndarray   # bool (n, K+1)

    def __post_init__(self) -> None:
        shapes = {a.shape for a in (self.win, self.distance, self.hold_distance, self.ended_in_hold)}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise ValueError(f"every array must be (games, decision times), got {sorted(shapes)}")


def supervise(outcomes: WaitOutcomes, p: np.ndarray, threshold: float) -> dict[str, np.ndarray]:
    """Per game: the decision time pursued at (−1: declined), captured, distance travelled."""
    p = np.asarray(p, dtype=np.float64)
    if p.shape != outcomes.win.shape:
        raise ValueError(f"p {p.shape} must match the outcomes {outcomes.win.shape}")
    n, K1 = p.shape
    act = outcomes.ended_in_hold | (p >= threshold)          # the first such k decides
    first = np.where(act.any(axis=1), np.argmax(act, axis=1), -1)
    rows = np.arange(n)
    k = np.maximum(first, 0)
    decided = first >= 0
    win = np.where(decided, outcomes.win[rows, k], False)
    dist = np.where(decided, outcomes.distance[rows, k], outcomes.hold_distance[:, K1 - 1])
    pursued = np.where(decided & ~outcomes.ended_in_hold[rows, k], first, -1)
    return {"pursued_at": pursued, "win": win.astype(bool), "distance": dist}


def tradeoff(outcomes: WaitOutcomes, p: np.ndarray, thresholds: np.ndarray) -> dict[str, np.ndarray]:
    """Captures and distance over thresholds, as shares of always pursuing at t = 0 (column 0)."""
    base_wins = outcomes.win[:, 0].sum()
    base_dist = outcomes.distance[:, 0].sum()
    lost, saved, wins, declined = [], [], [], []
    for th in thresholds:
        r = supervise(outcomes, p, th)
        wins.append(int(r["win"].sum()))
        lost.append(1.0 - r["win"].sum() / base_wins if base_wins else 0.0)
        saved.append(1.0 - r["distance"].sum() / base_dist if base_dist else 0.0)
        declined.append(int((r["pursued_at"] < 0).sum()))
    return {"threshold": np.asarray(thresholds, float), "captures": np.asarray(wins),
            "captures_lost_share": np.asarray(lost), "distance_saved_share": np.asarray(saved),
            "not_pursued": np.asarray(declined)}


def saved_at_loss(curve: dict[str, np.ndarray], max_lost: float = 0.05) -> dict:
    """The largest distance saving whose captures lost ≤ ``max_lost`` (and its threshold)."""
    ok = curve["captures_lost_share"] <= max_lost + 1e-12
    if not ok.any():
        return {"distance_saved_share": 0.0, "threshold": None, "captures_lost_share": None}
    i = int(np.argmax(np.where(ok, curve["distance_saved_share"], -np.inf)))
    return {"distance_saved_share": float(curve["distance_saved_share"][i]), "threshold": float(curve["threshold"][i]),
            "captures_lost_share": float(curve["captures_lost_share"][i]), "captures": int(curve["captures"][i])}


def oracle(outcomes: WaitOutcomes, pursue: np.ndarray) -> dict:
    """Pursue at t = 0 exactly the games ``pursue`` marks (e.g. the capturable bound), decline the
    rest at once (no distance): captures lost and distance saved against always pursuing."""
    pursue = np.asarray(pursue, bool)
    win = outcomes.win[:, 0] & pursue
    dist = np.where(pursue, outcomes.distance[:, 0], 0.0)
    base_wins, base_dist = outcomes.win[:, 0].sum(), outcomes.distance[:, 0].sum()
    return {"captures": int(win.sum()), "captures_lost_share": float(1 - win.sum() / base_wins) if base_wins else 0.0,
            "distance_saved_share": float(1 - dist.sum() / base_dist) if base_dist else 0.0}


def abort_tradeoff(win: np.ndarray, distance: np.ndarray, distance_at: np.ndarray, p_at: np.ndarray,
                   thresholds: np.ndarray) -> dict[str, np.ndarray]:
    """The abort rule over thresholds: a pursuit stops at the first check time whose predicted
    capture probability is < θ (games already over by then are unaffected).

    ``win``/``distance`` (n,): the game pursued to its end; ``distance_at``/``p_at`` (n, checks):
    distance travelled by each check time and the prediction there (NaN where the game had ended).
    """
    win = np.asarray(win, bool)
    distance = np.asarray(distance, float)
    base_wins, base_dist = win.sum(), distance.sum()
    lost, saved, aborted, wins = [], [], [], []
    for th in thresholds:
        stop = np.nan_to_num(np.asarray(p_at, float), nan=np.inf) < th     # NaN: over, never aborts
        any_stop = stop.any(axis=1)
        j = np.argmax(stop, axis=1)
        d = np.where(any_stop, distance_at[np.arange(len(win)), j], distance)
        w = win & ~any_stop
        wins.append(int(w.sum()))
        lost.append(1 - w.sum() / base_wins if base_wins else 0.0)
        saved.append(1 - d.sum() / base_dist if base_dist else 0.0)
        aborted.append(int(any_stop.sum()))
    return {"threshold": np.asarray(thresholds, float), "captures": np.asarray(wins),
            "captures_lost_share": np.asarray(lost), "distance_saved_share": np.asarray(saved),
            "aborted": np.asarray(aborted)}
