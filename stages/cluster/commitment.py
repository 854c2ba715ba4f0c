"""Commitment: receding-horizon volatility of a network's channels (Eq. 12–14, Table 11).

Domain-agnostic: one (steps × channels) activation matrix per item in, a volatility curve and a
commitment out. Legend: x[t, n] the activation of channel n at step t of a game of T steps;
t0 a horizon start; τ(t0) = {t0, t0 + 1, …, T − 1} the receding horizon to the game's end (the seed
has perfect foresight after the fact); starts t0 ∈ {0, s, 2s, …} < T with s = ``horizon_step``.

Per channel and horizon, Eq. 12 is Shannon entropy of the channel's values over the horizon,
normalised to a distribution as ``scipy.stats.entropy`` does: p_t = x_t / Σ_{τ} x,
H_n(τ) = −Σ_{t∈τ} p_t log p_t (nats). Volatility(τ) = Σ_n H_n(τ) (Eq. 14); commitment =
−max_τ volatility(τ) (Eq. 13), usually the first, longest horizon.

Channels the formula does not define, handled explicitly:

* **All-zero channel over a horizon** (a ReLU that never fires): scipy returns NaN (0/0). Here it
  contributes **0**: a silent channel does not fluctuate, and 0 is also the entropy of a channel that
  fires once. (A constant *non-zero* channel contributes log |τ|, the most: that is Eq. 12 as written,
  which measures how evenly the activation mass spreads over time, not how much it moves.)
* **Negative values** (the actor's tanh outputs in [−1, 1]; entropy needs p ≥ 0): the channels listed
  as ``signed`` are mapped before the entropy, by ``signed_mode``: ``"shift"`` adds ``signed_shift``
  (1 maps tanh's [−1, 1] onto [0, 2], order and spacing kept; a channel resting at −1 then reads as
  silent), ``"abs"`` takes |x| (the magnitude of the command). A negative value left after that, or in
  any channel not listed as signed, is an error naming the channel.

The vectorised form uses suffix sums, so every horizon of a game costs one pass:
H_n(t0) = log S_n(t0) − L_n(t0) / S_n(t0), with S_n(t0) = Σ_{t≥t0} x[t, n] and
L_n(t0) = Σ_{t≥t0} x[t, n] log x[t, n] (0 log 0 = 0).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from scipy.stats import mannwhitneyu

SIGNED_MODES = ("shift", "abs")


def prepare_channels(matrix: np.ndarray, signed: Sequence[int] = (), mode: str = "shift",
                     shift: float = 1.0) -> np.ndarray:
    """The non-negative (steps × channels) float64 matrix the entropies are taken of (module docstring)."""
    x = np.array(matrix, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"expected a (steps × channels) matrix, got shape {x.shape}")
    signed = np.asarray(signed, dtype=int)
    if signed.size:
        if signed.max() >= x.shape[1]:
            raise ValueError(f"signed channel {int(signed.max())} out of range for {x.shape[1]} channels")
        if mode == "shift":
            x[:, signed] += shift
        elif mode == "abs":
            x[:, signed] = np.abs(x[:, signed])
        else:
            raise ValueError(f"unknown signed_mode {mode!r}; allowed: {', '.join(SIGNED_MODES)}")
    if (x < 0).any():
        t, n = np.argwhere(x < 0)[0]
        what = "signed channel, after the shift" if n in signed else "channel not listed as signed"
        raise ValueError(f"channel {n} is negative ({x[t, n]:.4g} at step {t}; {what}): entropy needs "
                         "non-negative activations")
    return x


def horizon_starts(steps: int, horizon_step: int) -> np.ndarray:
    """t0 ∈ {0, s, 2s, …} < steps."""
    if steps < 1 or horizon_step < 1:
        raise ValueError(f"need steps ≥ 1 and horizon_step ≥ 1, got {steps} and {horizon_step}")
    return np.arange(0, steps, horizon_step)


def horizon_entropies(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """(len(starts) × channels) entropies H_n(τ(t0)) of a non-negative matrix; all-zero horizons give 0."""
    x = np.asarray(x, dtype=np.float64)
    xlogx = np.zeros_like(x)
    pos = x > 0
    xlogx[pos] = x[pos] * np.log(x[pos])
    S = np.cumsum(x[::-1], axis=0)[::-1][starts]          # suffix sums from each start
    L = np.cumsum(xlogx[::-1], axis=0)[::-1][starts]
    H = np.zeros_like(S)
    ok = S > 0
    H[ok] = np.log(S[ok]) - L[ok] / S[ok]
    return np.maximum(H, 0.0)                              # rounding can leave −1e-16 where H is 0


@dataclass
class Volatility:
    """One item's receding-horizon volatility curve and commitment (Eq. 12–14), and the same with
    each horizon's entropies divided by log |τ| (the length-controlled measure, 0 where |τ| = 1)."""

    starts: np.ndarray
    volatility: np.ndarray
    commitment: float
    peak_start: int
    normalised_volatility: np.ndarray | None = None
    normalised_commitment: float | None = None
    length: int = 0                      # the item's steps T

def normalise_by_horizon(vol: np.ndarray, starts: np.ndarray, steps: int) -> np.ndarray:
    """Volatility / log |τ(t0)|, |τ| = steps − t0. A constant non-zero channel scores log |τ| under
    Eq. 12, so this removes the part that only counts how long the horizon is (each channel then
    lies in [0, 1]: 1 = activation mass spread evenly over the horizon)."""
    length = (steps - np.asarray(starts)).astype(np.float64)
    log_len = np.log(length)
    return np.divide(vol, log_len, out=np.zeros_like(vol, dtype=np.float64), where=length > 1)


def volatility_curve(matrix: np.ndarray, horizon_step: int = 20, signed: Sequence[int] = (),
                     mode: str = "shift", shift: float = 1.0) -> Volatility:
    """Volatility(τ(t0)) for every start t0 and commitment = −max of it, for one item, with the
    length-normalised curve and commitment beside them."""
    x = prepare_channels(matrix, signed, mode, shift)
    starts = horizon_starts(x.shape[0], horizon_step)
    vol = horizon_entropies(x, starts).sum(axis=1)
    i = int(np.argmax(vol))
    norm = normalise_by_horizon(vol, starts, x.shape[0])
    return Volatility(starts, vol, -float(vol[i]), int(starts[i]), norm, -float(norm.max()), int(x.shape[0]))


def commitments(items: Iterable[tuple[int, np.ndarray]], horizon_step: int = 20, signed: Sequence[int] = (),
                mode: str = "shift", shift: float = 1.0) -> tuple[np.ndarray, list[Volatility]]:
    """The volatility of each streamed (id, matrix) pair: (ids, curves)."""
    ids, curves = [], []
    for item_id, matrix in items:
        try:
            curves.append(volatility_curve(matrix, horizon_step, signed, mode, shift))
        except ValueError as exc:
            raise ValueError(f"item {item_id}: {exc}") from None
        ids.append(item_id)
    return np.asarray(ids), curves


def length_controlled(values, groups, lengths, a: str, b: str, strata: Sequence[float]) -> dict:
    """Is group a's value above group b's once game length is held fixed?

    Two controls: one-sided Mann–Whitney within each length stratum (``strata`` edges, (lo, hi]),
    and an ordinary least-squares regression value ~ 1 + [group == a] + log(length) on the games of
    the two groups, whose coefficient on the group (with its two-sided p-value, statsmodels) is the
    difference at equal log length. Strata where either group is empty report None.
    """
    import statsmodels.api as sm

    values, groups, lengths = (np.asarray(v) for v in (values, groups, lengths))
    keep = (groups == a) | (groups == b)
    values, groups, lengths = values[keep].astype(float), groups[keep], lengths[keep].astype(float)
    edges = np.asarray(strata, dtype=float)
    out: dict = {"strata": {}}
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (lengths > lo) & (lengths <= hi)
        out["strata"][f"{lo:g}-{hi:g}"] = compare_groups(values[m], groups[m], [(a, b)])[f"{a}_gt_{b}"]
    X = sm.add_constant(np.c_[(groups == a).astype(float), np.log(np.maximum(lengths, 1.0))], has_constant="add")
    if len(np.unique(groups)) == 2 and np.ptp(X[:, 2]) > 0 and len(values) > 3:
        fit = sm.OLS(values, X).fit()
        out["regression_on_log_length"] = {"coef_group": float(fit.params[1]), "p_group": float(fit.pvalues[1]),
                                           "coef_log_length": float(fit.params[2]),
                                           "p_log_length": float(fit.pvalues[2]), "r2": float(fit.rsquared),
                                           "n": int(len(values))}
    else:
        out["regression_on_log_length"] = None
    return out


def compare_groups(values, groups, pairs: Sequence[tuple[str, str]]) -> dict[str, dict]:
    """One-sided Mann–Whitney U tests that group a's values exceed group b's, per (a, b) pair.

    Each result: ``u`` (scipy's U of a), ``p_value``, the group sizes, ``prob_superiority`` =
    U / (n_a n_b) (the chance a random a exceeds a random b, ties counted half: the common-language
    effect size) and ``rank_biserial`` = 2 · prob_superiority − 1 (−1 … 1). Values are None where a
    group is empty.
    """
    values, groups = np.asarray(values, dtype=float), np.asarray(groups)
    out = {}
    for a, b in pairs:
        va, vb = values[groups == a], values[groups == b]
        res: dict = {"n_a": int(va.size), "n_b": int(vb.size), "u": None, "p_value": None,
                     "prob_superiority": None, "rank_biserial": None}
        if va.size and vb.size:
            test = mannwhitneyu(va, vb, alternative="greater")
            ps = float(test.statistic) / (va.size * vb.size)
            res.update(u=float(test.statistic), p_value=float(test.pvalue), prob_superiority=ps,
                       rank_biserial=2 * ps - 1)
        out[f"{a}_gt_{b}"] = res
    return out
