"""Figures of the pursuit agent's competency: reliability of the pre-game predictors, captures kept
against energy saved (supervisor, abort rule, oracles) and in-game AUROC against time."""
from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def reliability_diagram(tables: Mapping[str, Mapping[str, np.ndarray]], title: str) -> plt.Figure:
    """Observed capture rate against predicted probability, one line per predictor."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
    for name, t in tables.items():
        ok = np.asarray(t["count"]) > 0
        ax.plot(np.asarray(t["confidence"])[ok], np.asarray(t["accuracy"])[ok], marker="o", ms=3, label=name)
    ax.set_xlabel("predicted P(capture)")
    ax.set_ylabel("observed capture rate")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=10)
    return fig


def energy_tradeoff(curves: Mapping[str, Mapping[str, np.ndarray]], points: Mapping[str, Mapping],
                    max_lost: float) -> plt.Figure:
    """Distance saved against captures lost (shares of always pursuing), curves over thresholds and
    single points (oracles)."""
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    for name, c in curves.items():
        ax.plot(100 * np.asarray(c["captures_lost_share"]), 100 * np.asarray(c["distance_saved_share"]),
                marker=".", ms=4, label=name)
    for name, pt in points.items():
        ax.scatter([100 * pt["captures_lost_share"]], [100 * pt["distance_saved_share"]], marker="*", s=90, label=name,
                   zorder=3)
    ax.axvline(100 * max_lost, color="grey", ls=":", lw=1)
    ax.set_xlabel("captures lost (% of always pursuing)")
    ax.set_ylabel("distance saved (% of always pursuing)")
    ax.set_xlim(-20, 100)
    ax.set_ylim(-5, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Pursue, wait or decline: captures vs energy")
    return fig


def auroc_over_time(series: Mapping[str, Mapping[int, float | None]]) -> plt.Figure:
    """Outcome AUROC of each in-game predictor against the prediction time."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, by_t in series.items():
        ts = sorted(by_t)
        ax.plot(ts, [np.nan if by_t[t] is None else by_t[t] for t in ts], marker="o", label=name)
    ax.set_xlabel("prediction time t (s)")
    ax.set_ylabel("outcome AUROC (games still running at t)")
    ax.set_ylim(0.5, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("In-game capture prediction")
    return fig
