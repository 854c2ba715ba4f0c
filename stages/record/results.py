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


def seed_bootstrap(wins: dict[str, np.ndarray], strata: np.ndarray, params: RecordPursuitParams,
                   seeds: list[int], baselines: dict[str, np.ndarray] | None = None) -> dict:
    """Test captures over training seeds with bootstrap intervals, and paired differences.

    ``wins[v]`` is variant v's (seeds × games) bool matrix, rows in the order of ``seeds`` (the same
    seeds for every variant), columns the test games in one order; ``baselines[b]`` a law's (games,)
    wins (deterministic: one run pairs every seed); ``strata`` a label per game.

    The interval is our own two-way bootstrap (rliable 1.2 needs arch < 8, whose 7.x release does not
    import beside pandas 3): each draw resamples the seeds with replacement, and the games with
    replacement *within each stratum* — capturable or not, so every draw keeps the test set's
    1,631-game bound —, and takes the mean over the drawn seeds of the captures on the drawn games;
    the interval is the percentile one at ``params.confidence`` over ``params.bootstrap`` draws.
    A difference ``a_minus_b`` is paired: the same drawn games and the same drawn seed positions for
    both, so scenario and seed luck cancel. The point estimates are on the test set as it is: the
    mean over seeds of each seed's captures.
    """
    baselines = baselines or {}
    rng = np.random.default_rng(params.bootstrap_seed)
    n_games, n_seeds, draws = len(strata), len(seeds), params.bootstrap
    counts = np.zeros((draws, n_games))
    rows = np.arange(draws)[:, None]
    for label in np.unique(strata):
        idx = np.flatnonzero(strata == label)
        np.add.at(counts, (rows, idx[rng.integers(0, len(idx), (draws, len(idx)))]), 1.0)
    pick = rng.integers(0, n_seeds, (draws, n_seeds))           # the drawn seed positions, shared
    lo_q, hi_q = 100 * (1 - params.confidence) / 2, 100 * (1 + params.confidence) / 2

    def drawn(name: str) -> np.ndarray:
        """Per draw, the mean over the drawn seeds of the captures on the drawn games."""
        if name in wins:
            per_seed = counts @ wins[name].T.astype(float)        # (draws, seeds)
            return np.take_along_axis(per_seed, pick, axis=1).mean(1)
        return counts @ baselines[name].astype(float)

    def point(name: str) -> float:
        return float(wins[name].sum(1).mean()) if name in wins else float(baselines[name].sum())

    def interval(est: float, dist: np.ndarray) -> dict:
        return {"mean": est, "ci_low": float(np.percentile(dist, lo_q)), "ci_high": float(np.percentile(dist, hi_q))}

    out: dict = {"seeds": [int(s) for s in seeds], "bootstrap": draws, "confidence": params.confidence,
                 "variants": {}, "differences": {}}
    for name, w in wins.items():
        per_seed = w.sum(1)
        row = {"per_seed": {str(s): int(c) for s, c in zip(seeds, per_seed)}, **interval(point(name), drawn(name))}
        row["seeds_above"] = {b: int((per_seed > bw.sum()).sum()) for b, bw in baselines.items()}
        out["variants"][name] = row
    for pair in params.seed_differences:
        a, _, b = pair.partition("_minus_")
        if a in wins and (b in wins or b in baselines):
            diff = drawn(a) - drawn(b)
            out["differences"][pair] = {**interval(point(a) - point(b), diff),
                                        "share_of_draws_above_0": float((diff > 0).mean())}
    return out


def plot_seed_captures(over: dict, baselines: dict[str, int], bound: int) -> plt.Figure:
    """Each variant's test captures per seed, its mean and interval, beside the laws and the bound."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    names = list(over["variants"])
    for i, name in enumerate(names):
        row = over["variants"][name]
        ax.plot([i] * len(row["per_seed"]), list(row["per_seed"].values()), "o", color="C0", alpha=0.6, ms=4)
        ax.errorbar([i], [row["mean"]], yerr=[[row["mean"] - row["ci_low"]], [row["ci_high"] - row["mean"]]],
                    fmt="s", color="k", capsize=4)
    for j, (name, captures) in enumerate(baselines.items()):
        ax.axhline(captures, color=f"C{j + 1}", ls=":", label=name)
    ax.axhline(bound, color="k", ls="--", label="capturable (bound)")
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("test captures")
    ax.legend(fontsize=7)
    ax.set_title(f"Captures over {len(over['seeds'])} seeds, {100 * over['confidence']:.0f} % intervals")
    return fig
