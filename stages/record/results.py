"""Chapter 2 results from a games table: captures per policy, against the capturable bound and
by condition bins (Figures 5–10), as metrics, plot series and PNGs."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from stages.params import RecordPursuitParams  # noqa: E402
from stages.schemas import ANGLE_CLASSES, OUTCOME_NAMES, angle_class  # noqa: E402


CONDITION_LABELS = {
    "target_speed": "target max speed (m/s)",
    "initial_distance": "initial distance (m)",
    "initial_angle": "initial angle to target (rad)",
}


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
        m["outcomes"][policy] = {o: int((g["outcome"] == o).sum()) for o in OUTCOME_NAMES}
        for column in ("target_speed", "initial_distance"):
            binned = binned_captures(g, column, bin_edges(column, params))
            by[column][policy] = dict(zip(map(_bin_key, binned["bin_low"], binned["bin_high"]),
                                          binned[policy].astype(int).tolist()))
        cls = angle_class(g["initial_angle"].to_numpy())
        by["angle_class"][policy] = {c: int(win[cls == c].sum()) for c in ANGLE_CLASSES}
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


def paired_test(a: np.ndarray, b: np.ndarray) -> dict:
    """Two policies' wins (bool) on the same games: the counts, the discordant pairs and the exact
    McNemar p-value (a two-sided binomial test on the discordant games)."""
    from scipy.stats import binomtest

    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    p = binomtest(only_a, only_a + only_b, 0.5).pvalue if only_a + only_b else 1.0
    return {"games": int(len(a)), "wins_a": int(a.sum()), "wins_b": int(b.sum()),
            "only_a": only_a, "only_b": only_b, "mcnemar_p": float(p)}


def _label_order(label: str) -> tuple:
    return (ANGLE_CLASSES.index(label), 0.0) if label in ANGLE_CLASSES else (0, float(label.split("-")[0]))


def condition_bins(games: pd.DataFrame, params: RecordPursuitParams) -> dict[str, np.ndarray]:
    """Per condition, each game's bin label (distance and speed bins, angle classes), in row order."""
    out = {}
    for column in ("initial_distance", "target_speed"):
        edges = bin_edges(column, params)
        idx = np.clip(np.digitize(games[column].to_numpy(), edges, right=True) - 1, 0, len(edges) - 2)
        out[column] = np.array([_bin_key(edges[i], edges[i + 1]) for i in idx], dtype=object)
    out["angle_class"] = angle_class(games["initial_angle"].to_numpy())
    return out


def ddpg_comparisons(games: pd.DataFrame, params: RecordPursuitParams, ddpg: str = "ddpg_full",
                     others: tuple[str, ...] = ("ddpg_no_covariance", "ddpg_no_uncertainty")) -> dict:
    """DDPG's captures as ratios of each policy's, and full vs each ablated variant, paired.

    All policies play the same scenarios, so the variants are compared game by game: the exact
    McNemar test on the discordant games, overall and within each condition bin (Figure 11's
    distance bins, the speed bins and the angle classes); Fisher's exact test on the two capture
    proportions is kept for the text's unpaired reading.
    """
    from scipy.stats import fisher_exact

    by_policy = {p: g.sort_values("game_id") for p, g in games.groupby("policy", sort=False)}
    wins = {p: g["outcome"].eq("win").to_numpy() for p, g in by_policy.items()}
    out: dict = {}
    if ddpg not in wins:
        return out
    out["ratio"] = {p: float(wins[ddpg].sum() / max(w.sum(), 1)) for p, w in wins.items() if p != ddpg}
    bins = condition_bins(by_policy[ddpg], params)
    for other in others:
        if other not in wins:
            continue
        a, b = wins[ddpg], wins[other]
        _, p_fisher = fisher_exact([[a.sum(), len(a) - a.sum()], [b.sum(), len(b) - b.sum()]], alternative="two-sided")
        row = {**paired_test(a, b), "fisher_p": float(p_fisher), "by": {}}
        for condition, labels in bins.items():
            order = sorted(set(labels.tolist()), key=_label_order)
            row["by"][condition] = {str(lab): paired_test(a[labels == lab], b[labels == lab]) for lab in order}
        out[f"full_vs_{other.removeprefix('ddpg_')}"] = row
    return out


def plot_heatmap(games: pd.DataFrame, policy: str, params: RecordPursuitParams) -> plt.Figure:
    """Capture rate over initial distance × target speed with the game count per cell (Figure 12)."""
    g = games[games["policy"] == policy]
    d_edges, s_edges = bin_edges("initial_distance", params), bin_edges("target_speed", params)
    di = np.clip(np.digitize(g["initial_distance"], d_edges) - 1, 0, len(d_edges) - 2)
    si = np.clip(np.digitize(g["target_speed"], s_edges) - 1, 0, len(s_edges) - 2)
    count = np.zeros((len(s_edges) - 1, len(d_edges) - 1))
    wins = np.zeros_like(count)
    np.add.at(count, (si, di), 1)
    np.add.at(wins, (si, di), (g["outcome"] == "win").to_numpy())
    rate = np.divide(wins, count, out=np.full_like(wins, np.nan), where=count > 0)
    fig, ax = plt.subplots(figsize=(7, 5))
    im = ax.imshow(rate, origin="lower", cmap="viridis", vmin=0, vmax=1, aspect="auto",
                   extent=(d_edges[0], d_edges[-1], s_edges[0], s_edges[-1]))
    for i in range(rate.shape[0]):
        for j in range(rate.shape[1]):
            x = (d_edges[j] + d_edges[j + 1]) / 2
            y = (s_edges[i] + s_edges[i + 1]) / 2
            label = "–" if count[i, j] == 0 else f"{rate[i, j]:.2f}\nn={int(count[i, j])}"
            ax.text(x, y, label, ha="center", va="center", fontsize=6, color="w")
    fig.colorbar(im, ax=ax, label="capture rate")
    ax.set_xlabel(CONDITION_LABELS["initial_distance"])
    ax.set_ylabel(CONDITION_LABELS["target_speed"])
    ax.set_title(f"{policy}: capture rate by distance × speed (Figure 12)")
    return fig


def plot_variants_by_distance(binned: pd.DataFrame, variants: list[str]) -> plt.Figure:
    """The DDPG variants' captures by initial distance (Figure 11: full vs ablated observations)."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    width = (binned["bin_high"] - binned["bin_low"]).to_numpy() * 0.8 / len(variants)
    for i, name in enumerate(variants):
        offset = (i - (len(variants) - 1) / 2) * width
        ax.bar(binned["bin_mid"] + offset, binned[name], width, label=name)
    ax.plot(binned["bin_mid"], binned["capturable"], "k--", label="capturable (bound)")
    ax.set_xlabel(CONDITION_LABELS["initial_distance"])
    ax.set_ylabel("captures")
    ax.legend(fontsize=7)
    ax.set_title("Full vs ablated observations (Figure 11)")
    return fig


def plot_trajectories(steps: pd.DataFrame, game_ids: list[int], game_params, title: str) -> plt.Figure:
    """A grid of game trajectories from a steps table (Figure 13)."""
    from stages.simulate.render import draw_game

    n = max(len(game_ids), 1)
    cols = min(6, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, gid in zip(axes.ravel(), game_ids):
        track = steps[steps["game_id"] == gid]
        ax.axis("on")
        draw_game(ax, {k: np.stack(track[k].to_numpy()) if k == "cov" else track[k].to_numpy()
                       for k in ("pursuer_x", "pursuer_y", "target_x", "target_y", "est_x", "est_y", "cov")},
                  game_params, title=f"game {gid}: {int(track['step'].max())} s")
        ax.tick_params(labelsize=5)
        ax.xaxis.label.set_size(6)
        ax.yaxis.label.set_size(6)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
