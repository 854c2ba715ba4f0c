"""Chapter 2 results from a games table: captures per policy, against the capturable bound and
by condition bins (Figures 5–10), as metrics, plot series and PNGs."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from stages.params import RecordPursuitParams  # noqa: E402

BEHIND, FAVOURABLE = 1.0, 2.0  # |initial angle| ≤ 1 rad: from behind; ≥ 2 rad: favourable (head-on side)

CONDITION_LABELS = {
    "target_speed": "target max speed (m/s)",
    "initial_distance": "initial distance (m)",
    "initial_angle": "initial angle to target (rad)",
}


def angle_class(angle: np.ndarray) -> np.ndarray:
    """'behind' (|a| ≤ 1), 'favourable' (|a| ≥ 2) or 'side'."""
    a = np.abs(np.asarray(angle))
    return np.where(a <= BEHIND, "behind", np.where(a >= FAVOURABLE, "favourable", "side"))


def bin_edges(column: str, params: RecordPursuitParams) -> np.ndarray:
    if column == "target_speed":
        return np.asarray(params.speed_bins)
    if column == "initial_distance":
        return np.asarray(params.distance_bins)
    return np.linspace(-np.pi, np.pi, params.angle_bins + 1)


def binned_captures(games: pd.DataFrame, column: str, edges: np.ndarray) -> pd.DataFrame:
    """Wide table per bin of ``column``: games, capturable, and each policy's captures."""
    policies = list(dict.fromkeys(games["policy"]))
    first = games[games["policy"] == policies[0]]
    bins = pd.cut(first[column], edges, include_lowest=True, right=True)
    out = pd.DataFrame({"bin_low": edges[:-1], "bin_high": edges[1:], "bin_mid": (edges[:-1] + edges[1:]) / 2})
    out["games"] = first.groupby(bins, observed=False).size().to_numpy()
    out["capturable"] = first.groupby(bins, observed=False)["capturable"].sum().to_numpy().astype(int)
    for policy in policies:
        g = games[games["policy"] == policy]
        wins = (g["outcome"] == "win").groupby(pd.cut(g[column], edges, include_lowest=True), observed=False).sum()
        out[policy] = wins.to_numpy().astype(int)
    return out


def cumulative(binned: pd.DataFrame) -> pd.DataFrame:
    """Running totals over bins (the seed's cumulative figures)."""
    out = binned.copy()
    cols = [c for c in out.columns if c not in ("bin_low", "bin_high", "bin_mid")]
    out[cols] = out[cols].cumsum()
    return out


def _bin_key(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}"


def capture_metrics(games: pd.DataFrame, params: RecordPursuitParams) -> dict:
    """Flat-ish, stable metric keys: captures, capture_rate, share_of_bound per policy; by bins."""
    policies = list(dict.fromkeys(games["policy"]))
    first = games[games["policy"] == policies[0]]
    n, bound = len(first), int(first["capturable"].sum())
    m: dict = {"test_games": n, "capturable": bound, "capturable_share": bound / n,
               "captures": {}, "capture_rate": {}, "share_of_bound": {},
               "wins_outside_bound": {}, "outcomes": {}}
    by: dict = {"target_speed": {}, "initial_distance": {}, "angle_class": {}}
    for policy in policies:
        g = games[games["policy"] == policy]
        win = g["outcome"] == "win"
        m["captures"][policy] = int(win.sum())
        m["capture_rate"][policy] = float(win.mean())
        m["share_of_bound"][policy] = float(win.sum() / bound) if bound else 0.0
        m["wins_outside_bound"][policy] = int((win & ~g["capturable"]).sum())
        m["outcomes"][policy] = {o: int((g["outcome"] == o).sum()) for o in ("win", "max_dist_loss", "timeout_loss")}
        for column in ("target_speed", "initial_distance"):
            binned = binned_captures(g, column, bin_edges(column, params))
            by[column][policy] = dict(zip(map(_bin_key, binned["bin_low"], binned["bin_high"]),
                                          binned[policy].astype(int).tolist()))
        cls = angle_class(g["initial_angle"].to_numpy())
        by["angle_class"][policy] = {c: int(win[cls == c].sum()) for c in ("behind", "side", "favourable")}
    m["captures_by_speed"] = by["target_speed"]
    m["captures_by_distance"] = by["initial_distance"]
    m["captures_by_angle_class"] = by["angle_class"]
    return m


def plot_binned(binned: pd.DataFrame, column: str, title: str) -> plt.Figure:
    """Non-cumulative and cumulative captures per bin for every policy, with the bound."""
    policies = [c for c in binned.columns if c not in ("bin_low", "bin_high", "bin_mid", "games", "capturable")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, table, kind in ((axes[0], binned, "captures"), (axes[1], cumulative(binned), "cumulative captures")):
        x = table["bin_mid"]
        ax.plot(x, table["capturable"], "k--", label="capturable (bound)")
        for policy in policies:
            ax.plot(x, table[policy], marker="o", ms=3, label=policy)
        ax.set_xlabel(CONDITION_LABELS[column])
        ax.set_ylabel(kind)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    return fig
