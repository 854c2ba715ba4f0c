"""Figures of the competency predictors: confusion (Figure 53), per-class ROC (Figure 50), risk–coverage,
reliability, SHAP beeswarms (Figures 57, 59)."""
from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from sklearn.metrics import roc_curve  # noqa: E402


def confusion(matrix: np.ndarray, classes, names: Mapping[int, str], title: str) -> plt.Figure:
    m = np.asarray(matrix, dtype=float)
    rows = m / np.maximum(1, m.sum(axis=1, keepdims=True))
    fig, ax = plt.subplots(figsize=(1.0 * len(classes) + 3, 0.8 * len(classes) + 2))
    im = ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(classes)):
        for j in range(len(classes)):
            ax.text(j, i, int(m[i, j]), ha="center", va="center", fontsize=8,
                    color="white" if rows[i, j] > 0.5 else "black")
    labels = [f"{c}: {names.get(int(c), '')}"[:28] for c in classes]
    ax.set_xticks(range(len(classes)), [str(c) for c in classes])
    ax.set_yticks(range(len(classes)), labels, fontsize=8)
    ax.set_xlabel("predicted strategy")
    ax.set_ylabel("true strategy")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="share of the row")
    return fig


def roc_by_class(y_true: np.ndarray, proba: np.ndarray, classes, names: Mapping[int, str], title: str) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for j, c in enumerate(classes):
        pos = np.asarray(y_true) == c
        if 0 < pos.sum() < len(pos):
            fpr, tpr, _ = roc_curve(pos, proba[:, j])
            ax.plot(fpr, tpr, lw=1.2, label=f"{c}: {names.get(int(c), '')}"[:30])
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    return fig


def risk_coverage(curves: pd.DataFrame, title: str) -> plt.Figure:
    """``curves``: columns score, coverage, risk."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for name, g in curves.groupby("score", sort=False):
        ax.plot(g["coverage"], g["risk"], lw=1.2, label=name)
    ax.set_xlabel("coverage (share of frames accepted)")
    ax.set_ylabel("selective risk (error rate among accepted)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return fig


def reliability(tables: Mapping[str, pd.DataFrame], title: str) -> plt.Figure:
    """Per score, its reliability table (columns confidence, accuracy, count)."""
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    for name, t in tables.items():
        t = t[t["count"] > 0]
        ax.plot(t["confidence"], t["accuracy"], "o-", ms=3, lw=1, label=name)
    ax.set_xlabel("predicted P(correct)")
    ax.set_ylabel("observed accuracy")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return fig


def beeswarm(values: np.ndarray, X: np.ndarray, names: list[str], title: str, max_display: int = 15) -> plt.Figure:
    """SHAP beeswarm (colour: the feature's value, low blue → high red)."""
    import shap

    expl = shap.Explanation(values=np.asarray(values), data=np.asarray(X), feature_names=names)
    # shap shuffles the points' drawing order with numpy's global generator: seed it, so identical
    # runs draw identical PNGs, and give the caller its state back
    state = np.random.get_state()
    np.random.seed(0)
    try:
        shap.plots.beeswarm(expl, max_display=max_display, show=False, plot_size=(8, 0.4 * max_display + 1.5))
    finally:
        np.random.set_state(state)
    fig = plt.gcf()
    fig.suptitle(title, fontsize=9)
    return fig


def importance_comparison(gini: Mapping[str, float], shap_abs: Mapping[str, float], names: Mapping[str, str],
                          title: str, top: int = 12) -> plt.Figure:
    """Gini importance beside mean |SHAP| (each scaled to its maximum), the top features by SHAP."""
    feats = sorted(shap_abs, key=lambda f: -shap_abs[f])[:top][::-1]
    g = np.array([gini[f] for f in feats])
    s = np.array([shap_abs[f] for f in feats])
    y = np.arange(len(feats))
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(feats) + 1.5))
    ax.barh(y - 0.2, s / max(s.max(), 1e-12), 0.4, label="mean |SHAP| (scaled)")
    ax.barh(y + 0.2, g / max(g.max(), 1e-12), 0.4, label="Gini importance (scaled)")
    ax.set_yticks(y, [f"{f} {names.get(f, '')}"[:40] for f in feats], fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return fig
