"""Automatic strategy descriptors: trajectory statistics and a rule-based suggested label.

Reads nothing; takes one game's track (per-step arrays, as in the steps table: pursuer_x/y,
pursuer_vx/vy, target_vx/vy) and returns its statistics; :func:`suggest_label` names a game or a
strategy (from its games' median statistics and its share of wins) with the seed's Chapter 2 §4.5
words.

Statistics (headings from the pursuer's displacement per step, steps that barely move skipped):

=====================  =====================================================================
straightness           net displacement / distance travelled (1 = straight line)
total_turn_deg         Σ |heading change| over the game
max_turn_deg           the largest net heading change within any ``turn_window`` steps
max_turn_time          when it happens: the window's middle as a fraction of the game (0 … 1)
approach_angle_deg     angle between the pursuer's mean heading over the last ``end_steps`` and
                       the target's heading: 0 = from behind, 90 = perpendicular, 180 = head-on
mean_speed             mean pursuer speed (m/s)
parallel_share         share of steps whose heading is within ``parallel_deg`` of the target's
distance_travelled     path length (m)
=====================  =====================================================================

Label rules, first match wins (thresholds are ``cluster.pursuit.descriptors`` params):

1. **no capture** — win share < ``no_capture_win_share``.
2. **L-shaped** — one concentrated turn: max_turn ≥ ``l_turn_deg``, carrying ≥ ``l_turn_share`` of
   the total turn, in the ``l_turn_time`` span of the game (not a last-moment correction).
3. **direct** — straightness ≥ ``direct_straightness`` and total turn ≤ ``direct_max_turn_deg``.
4. **race** — parallel_share ≥ ``race_parallel_share`` (runs beside the target, then turns in).
5. **sweep** — total turn ≥ ``sweep_min_turn_deg`` spread along the path, straightness ≥
   ``sweep_min_straightness`` (an arc, not a loop).
6. **unsure** — anything else (improvised, jagged approaches).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from stages.params import DescriptorParams
from stages.simulate.dynamics import wrap_angle as _wrap

LABELS = ("no capture", "L-shaped", "direct", "race", "sweep", "unsure")
DESCRIPTORS = ("straightness", "total_turn_deg", "max_turn_deg", "max_turn_time", "approach_angle_deg",
               "mean_speed", "parallel_share", "distance_travelled")
_MIN_MOVE = 1e-6


def _angle_between(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Unsigned angle between headings, degrees in [0, 180]."""
    return np.degrees(np.abs(_wrap(np.asarray(h1) - np.asarray(h2))))


def trajectory_descriptors(track: Mapping[str, np.ndarray], params: DescriptorParams = DescriptorParams()
                           ) -> dict[str, float]:
    """The statistics of one game's pursuer track (module docstring)."""
    px, py = np.asarray(track["pursuer_x"], float), np.asarray(track["pursuer_y"], float)
    if px.size < 2:
        raise ValueError(f"a track needs ≥ 2 positions, got {px.size}")
    dx, dy = np.diff(px), np.diff(py)
    seg = np.hypot(dx, dy)
    travelled = float(seg.sum())
    net = float(np.hypot(px[-1] - px[0], py[-1] - py[0]))
    moving = seg > _MIN_MOVE
    heading = np.arctan2(dy, dx)
    if moving.any():                          # carry the last heading over steps that barely move
        idx = np.where(moving, np.arange(seg.size), 0)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(moving))
        idx[:first] = first
        heading = heading[idx]
    dh = _wrap(np.diff(heading)) if heading.size > 1 else np.zeros(0)
    total_turn = float(np.degrees(np.abs(dh).sum()))
    if dh.size:
        w = min(params.turn_window, dh.size)
        c = np.concatenate([[0.0], np.cumsum(dh)])
        window = np.abs(c[w:] - c[:-w])
        j = int(np.argmax(window))
        max_turn = float(np.degrees(window[j]))
        max_turn_time = float((j + w / 2 + 1) / seg.size)
    else:
        max_turn, max_turn_time = 0.0, 0.0
    tvx = np.asarray(track["target_vx"], float)[: seg.size]
    tvy = np.asarray(track["target_vy"], float)[: seg.size]
    target_heading = np.arctan2(tvy, tvx)
    target_moves = np.hypot(tvx, tvy) > _MIN_MOVE
    parallel = (_angle_between(heading, target_heading) <= params.parallel_deg) & target_moves
    e = min(params.end_steps, seg.size)
    end_heading = np.arctan2(np.sin(heading[-e:]).mean(), np.cos(heading[-e:]).mean())
    approach = float(_angle_between(end_heading, target_heading[-1])) if target_moves[-1] else float("nan")
    if "pursuer_vx" in track:
        speed = np.hypot(np.asarray(track["pursuer_vx"], float), np.asarray(track["pursuer_vy"], float))
        mean_speed = float(np.nanmean(speed))
    else:
        mean_speed = travelled / seg.size
    return {
        "straightness": net / travelled if travelled > _MIN_MOVE else 1.0,
        "total_turn_deg": total_turn,
        "max_turn_deg": max_turn,
        "max_turn_time": max_turn_time,
        "approach_angle_deg": approach,
        "mean_speed": mean_speed,
        "parallel_share": float(parallel.mean()),
        "distance_travelled": travelled,
    }


def suggest_label(d: Mapping[str, float], win_share: float, params: DescriptorParams = DescriptorParams()) -> str:
    """The first label whose rule ``d`` (descriptors of a game, or a strategy's medians) meets."""
    if win_share < params.no_capture_win_share:
        return "no capture"
    lo, hi = params.l_turn_time
    if (d["max_turn_deg"] >= params.l_turn_deg
            and d["max_turn_deg"] >= params.l_turn_share * d["total_turn_deg"]
            and lo <= d["max_turn_time"] <= hi):
        return "L-shaped"
    if d["straightness"] >= params.direct_straightness and d["total_turn_deg"] <= params.direct_max_turn_deg:
        return "direct"
    if d["parallel_share"] >= params.race_parallel_share:
        return "race"
    if d["total_turn_deg"] >= params.sweep_min_turn_deg and d["straightness"] >= params.sweep_min_straightness:
        return "sweep"
    return "unsure"
