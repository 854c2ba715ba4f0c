"""Figures of the encode stage (35: frame-to-frame KL, 37: property × property KL, familiarity)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402


def consecutive_figure(consecutive: pd.DataFrame, sequences: list, title: str):
    """Figure 35: KL from each frame to the next along a few paths."""
    fig, ax = plt.subplots(figsize=(6, 3))
    for s in sequences:
        sub = consecutive[consecutive["sequence"] == s]
        ax.plot(sub["order"], sub["kl"], marker="o", ms=3, label=str(s))
    ax.set_xlabel("frame (step along the path)")
    ax.set_ylabel("KL(frame ‖ next frame)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, title="train-world path", title_fontsize=7)
    fig.tight_layout()
    return fig


def grid_figure(grid: pd.DataFrame, names: tuple[str, ...], title: str):
    """Figure 37: mean KL between frames of every pair of properties."""
    m = np.full((len(names), len(names)), np.nan)
    idx = {n: i for i, n in enumerate(names)}
    for r in grid.itertuples():
        m[idx[r.group_a], idx[r.group_b]] = r.mean_kl
    fig, ax = plt.subplots(figsize=(6, 5))
    im = ax.imshow(m, cmap="magma")
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xlabel("stored frame's property (Q)")
    ax.set_ylabel("query frame's property (P)")
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(m[i, j]):
                ax.text(j, i, f"{m[i, j]:.1f}", ha="center", va="center", fontsize=6,
                        color="white" if m[i, j] < np.nanmean(m) else "black")
    fig.colorbar(im, ax=ax, label="mean KL(P ‖ Q)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def familiarity_figure(counts: dict[str, np.ndarray], title: str):
    """Histogram of similar-experience counts per frame group (log x)."""
    fig, ax = plt.subplots(figsize=(6, 3))
    top = max((c.max() for c in counts.values() if len(c)), default=1)
    bins = np.concatenate([[0], np.logspace(0, np.log10(max(top, 1) + 1), 30)])
    for name, c in counts.items():
        # share of the group's frames per bin (a density over log-width bins would hide the wide ones)
        ax.hist(np.asarray(c) + 0.5, bins=bins + 0.5, histtype="step", weights=np.full(len(c), 1 / max(len(c), 1)),
                label=f"{name} (n={len(c)})")
    ax.set_xscale("log")
    ax.set_xlabel("similar experiences in the memory bank (+0.5)")
    ax.set_ylabel("share of frames")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
