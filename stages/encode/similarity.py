"""Environment similarity (Eq. 21) against a memory bank, and the historical competency it yields.

Domain-agnostic: topic distributions in, counts and historical outcomes out.

Symbols: P (n_q, K) the query distributions, Q (n_b, K) the stored ones, both smoothed by ε and
renormalised (:func:`smooth`) so no log 0 appears. A *layout* is B distributions side by side
(one per grid cell, K = B · topics): the layout's KL is the sum of its blocks' KLs (the KL of the
product distributions), computed by the very same formula on the flattened rows. D_KL(P ‖ Q) = Σ_k P_k log P_k − Σ_k P_k log Q_k:
the first term is one number per query and the second a matrix product with the stored log Q, so
a query against the whole bank is one matrix–vector product (no loop over experiences).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from scipy import sparse

if TYPE_CHECKING:
    from stages.encode import bank_index

# Queries per block of the (queries × bank) KL matrix: bounds memory to ~block × n_bank × 8 bytes.
QUERY_BLOCK = 512
# From this many stored rows on, :func:`familiarity` answers from the bank's compact exact form
# (stages.encode.bank_index.CompactBank: same answers, a fraction of the bytes read per query).
COMPACT_MIN_ROWS = 2048


def smooth(p: np.ndarray, eps: float, blocks: int = 1) -> np.ndarray:
    """Add ``eps`` to every topic weight and renormalise each row's ``blocks`` blocks (float64)."""
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"topic distributions must be a 2-D array (rows, topics), got shape {p.shape}")
    if p.shape[1] % blocks:
        raise ValueError(f"topic layout of width {p.shape[1]} is not {blocks} equal blocks")
    if not np.isfinite(p).all() or (p < 0).any():
        bad = int(np.flatnonzero(~np.isfinite(p).all(1) | (p < 0).any(1))[0])
        raise ValueError(f"topic distribution row {bad} has negative or non-finite weights")
    q = (p + eps).reshape(len(p), blocks, -1)
    return (q / q.sum(axis=2, keepdims=True)).reshape(p.shape)


@dataclass(frozen=True)
class Bank:
    """The stored side of Eq. 21, kept sparse, and the group of each row (for exclusion).

    A stored weight below ``floor`` counts as absent (0) before the ε smoothing, so each stored
    row is ε everywhere but on a few topics. With Q_ck = (q_ck + ε) / Z_c per block c,
    log Q_ck = log ε + S_ck − log Z_c where S_ck = log(1 + q_ck / ε) is zero off the kept
    topics; since every block of a smoothed query sums to 1,

        Σ P log Q = B · log ε + P · S − Σ_c log Z_c,

    a sparse matrix–vector product plus one stored number per row: exact for the floored bank,
    and what makes a query against 100k layouts cheap (a dense log Q is memory-bound). ``floor = 0``
    keeps every weight (the dense Eq. 21).
    """

    s: sparse.csr_matrix         # (n_b, K) S_ck = log(1 + q_ck / ε) on the kept weights
    log_z: np.ndarray            # (n_b,) Σ_c log Z_c
    groups: np.ndarray           # (n_b,) int64 group id (e.g. a path); -1: none
    eps: float
    blocks: int = 1              # distributions per row (a layout's grid cells)

    @classmethod
    def from_topics(cls, topics: np.ndarray, eps: float, groups: np.ndarray | None = None,
                    blocks: int = 1, floor: float = 0.0) -> "Bank":
        smooth(topics, eps, blocks)  # validates shape, blocks and values
        q = np.asarray(topics, dtype=np.float64)
        q = np.where(q >= floor, q, 0.0) if floor > 0 else q
        z = (q + eps).reshape(len(q), blocks, -1).sum(axis=2)
        g = np.full(len(q), -1, np.int64) if groups is None else np.asarray(groups, np.int64)
        if len(g) != len(q):
            raise ValueError(f"bank groups: {len(g)} ids for {len(q)} stored experiences")
        return cls(sparse.csr_matrix(np.log1p(q / eps)), np.log(z).sum(axis=1), g, eps, blocks)

    @property
    def n_topics(self) -> int:
        return self.s.shape[1]

    @cached_property
    def compact(self) -> "bank_index.CompactBank":
        """This bank in 16-bit codes, tiled and bounded (built on first use, then kept)."""
        from stages.encode import bank_index  # numba kernels: imported only where a bank is queried
        return bank_index.CompactBank.from_bank(self)

    def __len__(self) -> int:
        return self.s.shape[0]


def kl_to_bank(p: np.ndarray, bank: Bank, query_groups: np.ndarray | None = None) -> np.ndarray:
    """D_KL(P_i ‖ Q_j) for every query i and stored experience j: (n_q, n_b) float64.

    Rows of the bank in the same group as a query (``query_groups[i] == bank.groups[j] >= 0``)
    are set to +inf: a frame never counts its own path as past experience.
    """
    p = np.atleast_2d(np.asarray(p, dtype=np.float64))
    if p.shape[1] != bank.n_topics:
        raise ValueError(f"topic vector of length {p.shape[1]} does not match the memory bank's "
                         f"{bank.n_topics} (encoded by another encoder?)")
    ps = smooth(p, bank.eps, bank.blocks)
    neg_entropy = (ps * np.log(ps)).sum(axis=1, keepdims=True)
    cross = bank.blocks * np.log(bank.eps) + np.asarray(bank.s @ ps.T).T - bank.log_z[None, :]
    kl = neg_entropy - cross
    np.maximum(kl, 0.0, out=kl)  # rounding can leave -1e-16 where P == Q
    if query_groups is not None:
        qg = np.asarray(query_groups, np.int64)
        same = (qg[:, None] == bank.groups[None, :]) & (qg[:, None] >= 0)
        kl[same] = np.inf
    return kl


@dataclass(frozen=True)
class Familiarity:
    """Per query: how many stored experiences are similar, and how the machine did on them."""

    similar_count: np.ndarray        # (n_q,) int64
    min_kl: np.ndarray               # (n_q,) float64 (inf when every row was excluded)
    kth_kl: np.ndarray               # (n_q,) float64: KL to the k-th most similar stored experience
    historical_accuracy: np.ndarray  # (n_q,) float64, NaN when nothing is similar
    strategy_counts: np.ndarray | None  # (n_q, n_strategies) int64, None without strategies


def familiarity(p: np.ndarray, bank: Bank, correct: np.ndarray, threshold: float,
                query_groups: np.ndarray | None = None, strategies: np.ndarray | None = None,
                n_strategies: int = 0, kth: int = 1, block: int = QUERY_BLOCK) -> Familiarity:
    """Similar experiences (KL < ``threshold``) of each query, in blocks of queries.

    ``correct`` (n_b,) is the stored performance; ``strategies`` (n_b,) the stored strategy ids
    (negative: unknown), counted per query into ``n_strategies`` columns. Banks of
    ``COMPACT_MIN_ROWS`` rows or more are searched in their compact form (``bank.compact``), with
    the same answers: counts identical, KLs those of :func:`kl_to_bank`.
    """
    correct = np.asarray(correct, dtype=np.float64)
    if len(correct) != len(bank):
        raise ValueError(f"memory bank: {len(correct)} performance values for {len(bank)} experiences")
    if len(bank) >= COMPACT_MIN_ROWS:
        return bank.compact.familiarity(p, correct, threshold, query_groups, strategies, n_strategies, kth)
    return familiarity_dense(p, bank, correct, threshold, query_groups, strategies, n_strategies, kth, block)


def familiarity_dense(p: np.ndarray, bank: Bank, correct: np.ndarray, threshold: float,
                      query_groups: np.ndarray | None = None, strategies: np.ndarray | None = None,
                      n_strategies: int = 0, kth: int = 1, block: int = QUERY_BLOCK) -> Familiarity:
    """:func:`familiarity` from the whole (queries × bank) KL matrix of :func:`kl_to_bank`, a block
    of queries at a time: the reference the compact path is held to."""
    correct = np.asarray(correct, dtype=np.float64)
    if len(correct) != len(bank):
        raise ValueError(f"memory bank: {len(correct)} performance values for {len(bank)} experiences")
    p = np.atleast_2d(p)
    n = len(p)
    count = np.zeros(n, np.int64)
    min_kl = np.zeros(n)
    kth_kl = np.zeros(n)
    kth_index = min(max(kth, 1), max(len(bank), 1)) - 1
    hist = np.full(n, np.nan)
    strat = np.zeros((n, n_strategies), np.int64) if strategies is not None else None
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        kl = kl_to_bank(p[lo:hi], bank, None if query_groups is None else np.asarray(query_groups)[lo:hi])
        similar = kl < threshold
        c = similar.sum(axis=1)
        count[lo:hi] = c
        min_kl[lo:hi] = kl.min(axis=1) if len(bank) else np.inf
        kth_kl[lo:hi] = np.partition(kl, kth_index, axis=1)[:, kth_index] if len(bank) else np.inf
        with np.errstate(invalid="ignore", divide="ignore"):
            hist[lo:hi] = np.where(c > 0, similar @ correct / np.maximum(c, 1), np.nan)
        if strat is not None:
            s = np.asarray(strategies, np.int64)
            for k in range(n_strategies):
                strat[lo:hi, k] = (similar & (s == k)[None, :]).sum(axis=1)
    return Familiarity(count, min_kl, kth_kl, hist, strat)


def choose_threshold(p: np.ndarray, bank: Bank, correct_bank: np.ndarray, correct_query: np.ndarray,
                     query_groups: np.ndarray | None, quantiles: tuple[float, ...],
                     min_coverage: float) -> tuple[float, list[dict]]:
    """Pick the similarity threshold on held-out queries (frames the bank did not see).

    Candidates are quantiles of the held-out queries' KL to the bank. For each, the historical
    accuracy among the similar experiences is a prediction of each held-out frame's correctness;
    the threshold with the lowest Brier score among those where at least ``min_coverage`` of the
    queries have one similar experience or more wins (uncovered queries are predicted by the bank's
    overall accuracy). Returns the threshold and the table of candidates.
    """
    correct_query = np.asarray(correct_query, dtype=np.float64)
    base = float(np.mean(correct_bank))
    sample = []
    for lo in range(0, len(p), QUERY_BLOCK):
        qg = None if query_groups is None else np.asarray(query_groups)[lo:lo + QUERY_BLOCK]
        kl = kl_to_bank(p[lo:lo + QUERY_BLOCK], bank, qg)
        sample.append(np.sort(kl[np.isfinite(kl)])[:: max(1, kl.size // 2000)])
    pool = np.concatenate(sample)
    rows = []
    for q in quantiles:
        t = float(np.quantile(pool, q))
        fam = familiarity(p, bank, correct_bank, t, query_groups, kth=1)
        covered = fam.similar_count > 0
        pred = np.where(covered, fam.historical_accuracy, base)
        rows.append({"quantile": q, "threshold": t, "coverage": float(covered.mean()),
                     "brier": float(np.mean((pred - correct_query) ** 2)),
                     "median_similar": float(np.median(fam.similar_count))})
    ok = [r for r in rows if r["coverage"] >= min_coverage] or [max(rows, key=lambda r: r["coverage"])]
    best = min(ok, key=lambda r: (r["brier"], r["threshold"]))
    return best["threshold"], rows
