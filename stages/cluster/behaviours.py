"""Fixed-length behaviours from variable-length sequences (domain-agnostic).

A behaviour is one item's record over time: an id and a (steps × channels) matrix, e.g. a pursuit
game's 702 actor activations per decision, its two actions per decision, or a single classifier
input's 4096 activations (one step). UMAP needs one vector per item, so every matrix is brought to
``length`` time points and flattened (row-major: time point 0's channels, then time point 1's, …).

Two ways, chosen by ``method`` (params ``cluster.<x>.behaviours``):

``resample`` (default)
    Linear interpolation of each channel onto ``length`` points spread evenly over the item's own
    duration, first to last step. Every game keeps its whole record in the same number of points,
    so behaviours compare the *shape* of what the network did (early, middle, late), not how long
    the game lasted. A one-step item is repeated.
``pad``
    The seed's literal reading (it flattens 500 × 702): zero-pad each item to ``max_steps`` in
    absolute time, then average-pool into ``length`` equal bins (so 500 steps → 25 bins of 20).
    Short games read as trailing zeros, i.e. duration becomes part of the behaviour.

Nothing here reads files: the callers stream (id, matrix) pairs in.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Iterable

import numpy as np

log = logging.getLogger(__name__)
METHODS = ("resample", "pad")


@dataclass
class Behaviours:
    """Fixed-length behaviours: ``ids[i]`` owns row ``X[i]`` (``length × channels`` values)."""

    ids: np.ndarray
    X: np.ndarray
    length: int
    channels: int


def resample(matrix: np.ndarray, length: int) -> np.ndarray:
    """Linearly interpolate a (steps × channels) matrix onto ``length`` evenly spaced points."""
    m = np.asarray(matrix, dtype=np.float32)
    if m.ndim != 2 or m.shape[0] == 0:
        raise ValueError(f"expected a non-empty (steps × channels) matrix, got shape {m.shape}")
    steps = m.shape[0]
    if steps == 1:
        return np.repeat(m, length, axis=0)
    pos = np.linspace(0.0, steps - 1, length)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, steps - 1)
    w = (pos - lo).astype(np.float32)[:, None]
    return m[lo] * (1 - w) + m[hi] * w


def pad_pool(matrix: np.ndarray, length: int, max_steps: int) -> np.ndarray:
    """Zero-pad a (steps × channels) matrix to ``max_steps`` rows, then mean-pool into ``length`` bins."""
    m = np.asarray(matrix, dtype=np.float32)
    if m.ndim != 2 or m.shape[0] == 0:
        raise ValueError(f"expected a non-empty (steps × channels) matrix, got shape {m.shape}")
    if m.shape[0] > max_steps:
        raise ValueError(f"a matrix of {m.shape[0]} steps does not fit max_steps = {max_steps}")
    edges = np.linspace(0, max_steps, length + 1)
    # the bins' sums from the cumulative sum over the real rows (padding adds zeros)
    csum = np.vstack([np.zeros((1, m.shape[1]), np.float64), np.cumsum(m, axis=0, dtype=np.float64)])
    idx = np.minimum(np.floor(edges).astype(int), m.shape[0])
    width = np.maximum(np.diff(np.floor(edges)), 1.0)[:, None]
    return ((csum[idx[1:]] - csum[idx[:-1]]) / width).astype(np.float32)


def to_fixed_length(matrix: np.ndarray, length: int, method: str = "resample",
                    max_steps: int | None = None) -> np.ndarray:
    """One item's matrix at ``length`` time points (see the module docstring), flattened."""
    if method == "resample":
        out = resample(matrix, length)
    elif method == "pad":
        if max_steps is None:
            raise ValueError("method 'pad' needs max_steps")
        out = pad_pool(matrix, length, max_steps)
    else:
        raise ValueError(f"unknown behaviour method {method!r}; allowed: {', '.join(METHODS)}")
    return out.ravel()


def assemble(items: Iterable[tuple[int, np.ndarray]], length: int, method: str = "resample",
             max_steps: int | None = None) -> Behaviours:
    """Stack the fixed-length behaviours of (id, matrix) pairs into one (n × length·channels) array.

    Items stream in one at a time, so the whole recording never sits in memory at once.
    """
    ids, rows, channels = [], [], None
    for item_id, matrix in items:
        m = np.asarray(matrix)
        if m.ndim == 1:                     # one vector per item (e.g. a classifier input)
            m = m[None, :]
        if channels is None:
            channels = m.shape[1]
        elif m.shape[1] != channels:
            raise ValueError(f"item {item_id}: {m.shape[1]} channels, expected {channels}")
        ids.append(item_id)
        rows.append(to_fixed_length(m, length, method, max_steps))
    if not rows:
        raise ValueError("no behaviours to assemble")
    X = np.vstack(rows)
    log.info("behaviours: %d items × %d values (%d points × %d channels, %s)", len(ids), X.shape[1], length,
             channels, method)
    return Behaviours(np.asarray(ids), X, length, int(channels))
