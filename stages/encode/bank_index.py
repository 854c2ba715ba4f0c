"""The memory bank searched at scale: a compact exact scan (:class:`CompactBank`), and FAISS for
the k nearest (:class:`FaissKnn`) to compare it with.

Domain-agnostic, like :mod:`stages.encode.similarity`, whose :class:`~stages.encode.similarity.Bank`
both are built from: the bank's Parquet stays the source of truth, everything here is derived and
rebuilt, never edited (experiences ingested later are searched beside it:
:func:`familiarity_with_delta`). Reads and writes nothing but the file :func:`save` is given.

Symbols (as in :mod:`stages.encode.similarity`): P the smoothed query layout (K = B · topics, each
of its B blocks sums to 1), S_j the stored row's sparse log(1 + q / ε), log Z_j its normaliser, so
that D_KL(P ‖ Q_j) = Σ P log P − B log ε − σ_j with the *score* σ_j = P · S_j − log Z_j: ranking
by KL is ranking by score (a maximum-inner-product search of [P, 1] against [S_j, −log Z_j]), and
KL < threshold is σ_j > σ := Σ P log P − B log ε − threshold.

The compact scan. A query against 100k stored layouts used to read ~1.6 M kept weights as float64
+ int32 topic ids (12 bytes each) in a scipy matrix–vector product, latency-bound on each row's
short chain of additions. Here a kept weight is one 16-bit code, topic id · L + level (L ≤ 256
levels of S between its smallest and largest stored value), read through a per-query table
T[code] = P_topic · S_level. Rows are sorted by their dominant topic per block and cut into tiles
of ``TILE`` rows stored slot-major (each tile padded to its longest row), so the kernel adds a
tile's rows side by side. Tiles, groups of tiles and sections of groups keep upper bounds of their
rows' S and −log Z (tiles also lower bounds, over the topics all their rows keep); the scan visits
sections best bound first and skips what cannot reach the rows still needed, and built with the
rows' performance it counts a tile whose every row is similar, and none among the k nearest,
without reading it. The quantised score is within δ = B · max|S − level| (+ float32 rounding) of
the exact one; rows within δ of σ are refined from an int8 remainder per weight (error ≈ δ / 250)
while their tile is hot, and the few still undecided, with the candidates for the k nearest, are
recomputed from the float64 rows: similar counts, the k-th and the minimum KL are those of
:func:`stages.encode.similarity.kl_to_bank`, not approximations.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numba
import numpy as np

from stages.encode import similarity

TILE = 32                 # rows per tile: the kernel's inner loop (independent additions, one vector gather)
TILES_PER_GROUP = 8       # tiles per group (sparse bound) and
GROUPS_PER_SECTION = 8    # groups per section (dense bound): a query reads every section's bound, a
                          # group's only in the sections it visits, a tile's only in the groups it visits
_FLOAT32_REL = 1e-6     # float32 rounding budget per accumulated term (2⁻²⁴ ≈ 6e-8 per operation, with room)
# reassociation for the tile sums; not 'nnan'/'ninf': the heap compares against -inf
_FAST = {"reassoc", "contract", "nsz", "arcp"}


@numba.njit(cache=True, nogil=True)
def _dominant_topics(indptr, indices, data, n_blocks, per_block):
    """Per row and block, the kept topic with the largest S (``per_block`` where none is kept)."""
    n = len(indptr) - 1
    out = np.full((n, n_blocks), per_block, np.int16)
    best = np.empty(n_blocks)
    for i in range(n):
        best[:] = -1.0
        for t in range(indptr[i], indptr[i + 1]):
            c = indices[t] // per_block
            if data[t] > best[c]:
                best[c] = data[t]
                out[i, c] = indices[t] % per_block
    return out


@numba.njit(cache=True, nogil=True)
def _encode_codes(indices, data, lo, step, level_values, codes):
    """code = topic id · levels + the level nearest S; returns the largest |S − level value|."""
    levels = len(level_values)
    worst = 0.0
    for t in range(len(data)):
        v = 0
        if step > 0.0:
            v = min(levels - 1, max(0, int(np.rint((data[t] - lo) / step))))
        codes[t] = indices[t] * levels + v
        worst = max(worst, abs(np.float64(level_values[v]) - data[t]))
    return worst


@numba.njit(cache=True, nogil=True)
def _encode_residuals(codes, data, level_values, scale, resid):
    """The remainder S − level value in int8 steps of ``scale``; returns the largest error left."""
    levels = len(level_values)
    worst = 0.0
    for t in range(len(data)):
        lv = np.float64(level_values[codes[t] % levels])
        r = 0
        if scale > 0.0:
            r = min(127, max(-127, int(np.rint((data[t] - lv) / scale))))
        resid[t] = r
        worst = max(worst, abs(lv + r * scale - data[t]))
    return worst


@numba.njit(cache=True, nogil=True)
def _fill_tiles(order, indptr, codes_in, resid_in, tile_w, tile_ptr, tile, pad, codes_out, resid_out):
    n = len(order)
    for ti in range(len(tile_w)):
        r0 = ti * tile
        m = min(tile, n - r0)
        base = tile_ptr[ti]
        for k in range(tile_w[ti] * m):
            codes_out[base + k] = pad
            resid_out[base + k] = 0
        for j in range(m):
            row = order[r0 + j]
            k = 0
            for t in range(indptr[row], indptr[row + 1]):
                codes_out[base + k * m + j] = codes_in[t]
                resid_out[base + k * m + j] = resid_in[t]
                k += 1


@numba.njit(cache=True, nogil=True)
def _tile_bounds(order, indptr, indices, data, neg_log_z, tile, n_tiles, n_topics):
    """Per tile, the largest S of each topic over its rows, sparse (the topics some row keeps), and
    the largest −log Z. float64."""
    n = len(order)
    scratch = np.zeros(n_topics)
    ptr = np.zeros(n_tiles + 1, np.int64)
    for ti in range(n_tiles):            # pass 1: how many topics each tile keeps
        kept = 0
        for pos in range(ti * tile, min(n, (ti + 1) * tile)):
            row = order[pos]
            for t in range(indptr[row], indptr[row + 1]):
                if scratch[indices[t]] == 0.0:
                    scratch[indices[t]] = 1.0
                    kept += 1
        scratch[:] = 0.0
        ptr[ti + 1] = ptr[ti] + kept
    topic = np.empty(ptr[-1], np.int32)
    value = np.empty(ptr[-1])
    zmax = np.full(n_tiles, -np.inf)
    for ti in range(n_tiles):            # pass 2: the maxima
        for pos in range(ti * tile, min(n, (ti + 1) * tile)):
            row = order[pos]
            for t in range(indptr[row], indptr[row + 1]):
                if data[t] > scratch[indices[t]]:
                    scratch[indices[t]] = data[t]
            if neg_log_z[row] > zmax[ti]:
                zmax[ti] = neg_log_z[row]
        j = ptr[ti]
        for c in range(n_topics):
            if scratch[c] > 0.0:
                topic[j] = c
                value[j] = scratch[c]
                j += 1
                scratch[c] = 0.0
    return ptr, topic, value, zmax


@numba.njit(cache=True, nogil=True)
def _merge_bounds(ptr, topic, value, zmax, per, n_topics):
    """The bounds of each run of ``per`` consecutive entries: sparse maxima, and dense ones."""
    n_in = len(zmax)
    n_out = (n_in + per - 1) // per
    dense = np.zeros((n_out, n_topics))
    out_zmax = np.full(n_out, -np.inf)
    for i in range(n_in):
        g = i // per
        for t in range(ptr[i], ptr[i + 1]):
            dense[g, topic[t]] = max(dense[g, topic[t]], value[t])
        out_zmax[g] = max(out_zmax[g], zmax[i])
    out_ptr = np.zeros(n_out + 1, np.int64)
    for g in range(n_out):
        out_ptr[g + 1] = out_ptr[g] + np.sum(dense[g] > 0.0)
    out_topic = np.empty(out_ptr[-1], np.int32)
    out_value = np.empty(out_ptr[-1])
    for g in range(n_out):
        j = out_ptr[g]
        for c in range(n_topics):
            if dense[g, c] > 0.0:
                out_topic[j] = c
                out_value[j] = dense[g, c]
                j += 1
    return out_ptr, out_topic, out_value, out_zmax, dense


@numba.njit(cache=True, nogil=True)
def _tile_floors(order, indptr, indices, data, neg_log_z, groups, tile, n_tiles, n_topics):
    """Per tile, the smallest S of each topic every row keeps (sparse), the smallest −log Z, and
    the range of the rows' groups. float64."""
    n = len(order)
    seen = np.zeros(n_topics, np.int64)
    low = np.full(n_topics, np.inf)
    ptr = np.zeros(n_tiles + 1, np.int64)
    topic = np.empty(len(data), np.int32)
    value = np.empty(len(data))
    zmin = np.full(n_tiles, np.inf)
    gmin = np.empty(n_tiles, np.int64)
    gmax = np.empty(n_tiles, np.int64)
    j = 0
    for ti in range(n_tiles):
        r0 = ti * tile
        m = min(tile, n - r0)
        gmin[ti] = groups[order[r0]]
        gmax[ti] = groups[order[r0]]
        for pos in range(r0, r0 + m):
            row = order[pos]
            for t in range(indptr[row], indptr[row + 1]):
                seen[indices[t]] += 1
                if data[t] < low[indices[t]]:
                    low[indices[t]] = data[t]
            zmin[ti] = min(zmin[ti], neg_log_z[row])
            gmin[ti] = min(gmin[ti], groups[row])
            gmax[ti] = max(gmax[ti], groups[row])
        for c in range(n_topics):
            if seen[c] == m:
                topic[j] = c
                value[j] = low[c]
                j += 1
            seen[c] = 0
            low[c] = np.inf
        ptr[ti + 1] = j
    return ptr, topic[:j].copy(), value[:j].copy(), zmin, gmin, gmax


@numba.njit(cache=True, nogil=True)
def _tile_totals(order, correct, strategies, n_strategies, tile, n_tiles):
    """Per tile, Σ correct and the strategy counts of its rows."""
    n = len(order)
    csum = np.zeros(n_tiles)
    strat = np.zeros((n_tiles, n_strategies), np.int64)
    for pos in range(n):
        row = order[pos]
        ti = pos // tile
        csum[ti] += correct[row]
        if n_strategies > 0:
            st = strategies[row]
            if st >= 0 and st < n_strategies:
                strat[ti, st] += 1
    return csum, strat


@numba.njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _bound(base, ptr, topic, value, p, i):
    """Block ``i``'s score bound: its base plus the query's weights on its sparse bound entries."""
    acc = base[i]
    for c in range(ptr[i], ptr[i + 1]):
        acc += p[topic[c]] * value[c]
    return acc


@numba.njit(cache=True, nogil=True, inline="always")
def _heap_push(heap, size, k, value):
    """Keep the k largest values in a min-heap; returns the new size."""
    if size < k:
        i = size
        heap[i] = value
        while i > 0:
            parent = (i - 1) // 2
            if heap[parent] <= heap[i]:
                break
            heap[parent], heap[i] = heap[i], heap[parent]
            i = parent
        return size + 1
    if value <= heap[0]:
        return size
    heap[0] = value
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        small = left
        if left + 1 < size and heap[left + 1] < heap[left]:
            small = left + 1
        if heap[i] <= heap[small]:
            break
        heap[i], heap[small] = heap[small], heap[i]
        i = small
    return size


@numba.njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _query_table(p, level_values, section_zmax, section_bound, table):
    """Fill the query's lookup table T[code] = P_topic · S_level (the padding code reads 0) and return
    each section's score bound."""
    n_topics, levels = len(p), len(level_values)
    for c in range(n_topics):
        pc = np.float32(p[c])
        for v in range(levels):
            table[c * levels + v] = pc * level_values[v]
    table[n_topics * levels] = 0.0
    ub = np.empty(len(section_zmax))
    for g in range(len(section_zmax)):
        acc = section_zmax[g]
        for c in range(n_topics):
            acc += p[c] * section_bound[g, c]
        ub[g] = acc
    return ub


@numba.njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _refined(codes, resid, resid_scale, level_values, log_z, p, base, m, j, width, pad, levels):
    """Row j's score of a tile at ``base`` (m rows, ``width`` slots) from its int8 remainders and exact log Z."""
    fine = -log_z
    for s in range(width):
        code = codes[base + s * m + j]
        if code != pad:
            fine += p[code // levels] * (np.float64(level_values[code % levels]) + resid[base + s * m + j] * resid_scale)
    return fine


@numba.njit(cache=True, nogil=True, fastmath=_FAST)
def _scan(tiles, tile, tiles_per_group, tile_csum, tile_strat, p, qgroup,
          sigma, delta, k, table, buf_pos, buf_score, buf_err, heap, whole, whole_strat):
    """One query's pass: rows whose quantised score may matter go to the buffer.

    A row is kept when its quantised score exceeds the running cut min(σ − δ, h − 2δ), h the k-th
    largest quantised score so far (−inf until k rows are seen): every row that can be similar, or
    among the k nearest, is kept (the cut only rises). Groups and tiles whose score bound plus δ
    does not pass the cut are skipped. With tile totals (``tile_csum`` not empty), a tile whose
    lower bound passes σ (every row similar) and whose upper bound stays 2δ under h (none among the
    k nearest) is counted whole into ``whole`` (rows, Σ correct) and ``whole_strat`` unscanned.
    A kept row whose quantised score is within δ of σ is refined while its tile is hot, from the
    int8 remainders and the exact log Z: ``buf_score`` then holds the refined score and ``buf_err``
    its smaller error bound (δ elsewhere).
    Returns (rows kept, heap size, rows scanned).
    """
    (codes, tile_ptr, tile_w, neg_log_z, groups, level_values, section_bound, section_zmax, groups_per_section,
     gb_ptr, gb_topic, gb_value, group_zmax, tb_ptr, tb_topic, tb_value, tile_zmax,
     tl_ptr, tl_topic, tl_value, tile_zmin, tile_gmin, tile_gmax, resid, resid_scale, fine_delta, log_z) = tiles
    n, n_tiles, n_groups, n_sections = len(neg_log_z), len(tile_w), len(group_zmax), len(section_zmax)
    n_topics, levels = len(p), len(level_values)
    totals = len(tile_csum) > 0
    n_strategies = tile_strat.shape[1]
    sure = sigma + 1e-9 * (1.0 + abs(sigma))
    pad = n_topics * levels
    ub = _query_table(p, level_values, section_zmax, section_bound, table)
    visit = np.argsort(-ub)
    acc_rows = np.empty(tile, np.float32)
    n_buf = n_heap = scanned = 0
    cut = -np.inf
    for si in range(n_sections):
        sec = visit[si]
        if ub[sec] + delta <= cut:
            break                                   # every later section is bounded lower still
        for g in range(sec * groups_per_section, min(n_groups, (sec + 1) * groups_per_section)):
            acc = _bound(group_zmax, gb_ptr, gb_topic, gb_value, p, g)
            if acc + delta <= cut:
                continue
            for ti in range(g * tiles_per_group, min(n_tiles, (g + 1) * tiles_per_group)):
                acc = _bound(tile_zmax, tb_ptr, tb_topic, tb_value, p, ti)
                if acc + delta <= cut:
                    continue
                r0 = ti * tile
                m = min(tile, n - r0)
                if (totals and n_heap == k and acc + delta <= heap[0] - 2.0 * delta
                        and not (qgroup >= 0 and tile_gmin[ti] <= qgroup and qgroup <= tile_gmax[ti])):
                    low = _bound(tile_zmin, tl_ptr, tl_topic, tl_value, p, ti)
                    if low > sure:
                        whole[0] += m
                        whole[1] += tile_csum[ti]
                        for c in range(n_strategies):
                            whole_strat[c] += tile_strat[ti, c]
                        continue
                base = tile_ptr[ti]
                for j in range(m):
                    acc_rows[j] = neg_log_z[r0 + j]
                for s in range(tile_w[ti]):
                    off = base + s * m
                    for j in range(m):
                        acc_rows[j] += table[codes[off + j]]
                scanned += m
                for j in range(m):
                    score = np.float64(acc_rows[j])
                    # the cut stays 2δ below the heap's least, so only rows past it can enter the heap
                    if score > cut and not (qgroup >= 0 and groups[r0 + j] == qgroup):
                        buf_pos[n_buf] = r0 + j
                        buf_score[n_buf] = score
                        buf_err[n_buf] = delta
                        if abs(score - sigma) <= delta:
                            buf_score[n_buf] = _refined(codes, resid, resid_scale, level_values, log_z[r0 + j],
                                                        p, base, m, j, tile_w[ti], pad, levels)
                            buf_err[n_buf] = fine_delta
                        n_buf += 1
                        n_heap = _heap_push(heap, n_heap, k, score)
                        if n_heap == k:
                            cut = min(sigma - delta, heap[0] - 2.0 * delta)
    return n_buf, n_heap, scanned


@numba.njit(cache=True, nogil=True)
def _exact_dots(rows, indptr, indices, data, ps):
    """P · S_j in float64, summed in the order scipy's CSR product sums it."""
    out = np.empty(len(rows))
    for i in range(len(rows)):
        r = rows[i]
        acc = 0.0
        for t in range(indptr[r], indptr[r + 1]):
            acc += data[t] * ps[indices[t]]
        out[i] = acc
    return out



@numba.njit(cache=True, nogil=True, inline="always")
def _exact_kl(indptr, indices, data, ps, pos, neg_entropy, log_b_eps, log_z):
    """Row ``pos``'s exact KL, with :func:`similarity.kl_to_bank`'s operations in its order."""
    dot = 0.0
    for t in range(indptr[pos], indptr[pos + 1]):
        dot += data[t] * ps[indices[t]]
    return max(neg_entropy - ((log_b_eps + dot) - log_z), 0.0)


@numba.njit(cache=True, nogil=True)
def _familiarity_batch(tiles, tile, tiles_per_group, tile_csum, tile_strat, delta,
                       indptr, indices, data, log_z, rows_of, correct, strategies, n_strategies,
                       ps_all, neg_entropies, query_groups, log_b_eps, threshold, k,
                       table, buf_pos, buf_score, buf_err, cand_buf, count, min_kl, kth_kl, hist, strat, nearest):
    """:func:`similarity.familiarity` for every query, from the scan and the exact rechecks.

    The exact bank (``indptr``, ``indices``, ``data``, ``log_z``) is in position order; ``correct``
    and ``strategies`` are read at ``rows_of[pos]`` (``rows_of`` empty: by position). KL and the
    similar test are :func:`similarity.kl_to_bank`'s operations in its order
    (max(Σ P log P − ((B log ε + P · S_j) − log Z_j), 0) < threshold) wherever the scan's score
    leaves the answer open: within its error bound of σ, and for the candidates for the k nearest
    (skipping any whose bound cannot beat the k-th exact one found so far). ``nearest`` (n, k),
    unless it has no rows, receives each query's k smallest KLs, ascending (inf past the last).
    """
    heap = np.empty(k)
    best = np.empty(k)              # the k smallest exact KLs, negated (a min-heap keeps the largest)
    whole = np.zeros(2)
    whole_strat = np.zeros(n_strategies, np.int64)
    by_row = len(rows_of) > 0
    for i in range(len(ps_all)):
        ps = ps_all[i]
        sigma = neg_entropies[i] - log_b_eps - threshold          # KL < threshold  ⇔  score > σ
        whole[:] = 0.0
        whole_strat[:] = 0
        n_buf, n_heap, _ = _scan(tiles, tile, tiles_per_group, tile_csum, tile_strat, ps, query_groups[i],
                                 sigma, delta, k, table, buf_pos, buf_score, buf_err, heap, whole, whole_strat)
        h = -np.inf
        if n_heap == k:
            h = heap[0]
        c = np.int64(whole[0])
        hits = whole[1]
        for st in range(n_strategies):
            strat[i, st] += whole_strat[st]
        n_best = 0
        lowest = np.inf
        n_cand = 0
        for b in range(n_buf):
            a = buf_score[b]
            e = buf_err[b]
            pos = buf_pos[b]
            if abs(a - sigma) <= e:
                kl = _exact_kl(indptr, indices, data, ps, pos, neg_entropies[i], log_b_eps, log_z[pos])
                n_best = _heap_push(best, n_best, k, -kl)
                lowest = min(lowest, kl)
                similar = kl < threshold
            else:
                similar = a > sigma
                if a + e >= h - delta:                  # the k-th nearest's score is ≥ h − δ
                    cand_buf[n_cand] = b                # a candidate for the k nearest, checked below
                    n_cand += 1
            if similar:
                c += 1
                r = buf_pos[b] if not by_row else rows_of[buf_pos[b]]
                hits += correct[r]
                if n_strategies > 0:
                    st = strategies[r]
                    if st >= 0 and st < n_strategies:
                        strat[i, st] += 1
        # the candidates' exact KLs, in scan order: their rows lie in few tiles, so the exact rows are
        # read nearly in sequence (by best bound first they would be read at random)
        for ci in range(n_cand):
            b = cand_buf[ci]
            if n_best == k and neg_entropies[i] - log_b_eps - (buf_score[b] + buf_err[b]) > -best[0]:
                continue                                # cannot beat the k-th found so far
            pos = buf_pos[b]
            kl = _exact_kl(indptr, indices, data, ps, pos, neg_entropies[i], log_b_eps, log_z[pos])
            n_best = _heap_push(best, n_best, k, -kl)
            lowest = min(lowest, kl)
        count[i] = c
        hist[i] = hits / c if c > 0 else np.nan
        min_kl[i] = lowest
        if n_heap == k and n_best == k:
            kth_kl[i] = -best[0]
        if len(nearest) > 0:
            sel = np.sort(-best[:n_best])
            nearest[i, :] = np.inf
            nearest[i, :n_best] = sel


def _stored_totals(correct, strategies, n_strategies: int, order: np.ndarray, tile: int, n_tiles: int) -> dict:
    """The rows' stored performance (and strategies) in tile order, with each tile's totals."""
    n = len(order)
    correct = np.asarray(correct, np.float64)
    if len(correct) != n:
        raise ValueError(f"compact bank: {len(correct)} performance values for {n} experiences")
    st = np.zeros(0, np.int64) if strategies is None else np.asarray(strategies, np.int64)
    if strategies is not None and len(st) != n:
        raise ValueError(f"compact bank: {len(st)} strategies for {n} experiences")
    n_st = n_strategies if strategies is not None else 0
    csum, strat = _tile_totals(order, correct, st, n_st, tile, n_tiles)
    return dict(correct=correct[order], strategies=None if strategies is None else st[order],
                n_strategies=n_st, tile_csum=csum, tile_strat=strat)


@dataclass(frozen=True)
class CompactBank:
    """A :class:`~stages.encode.similarity.Bank` in 16-bit codes, tiled and bounded for the exact scan.

    Built by :meth:`from_bank`; :meth:`familiarity` answers as :func:`similarity.familiarity` does
    on the same bank. Position ``pos`` of the tiles holds bank row ``order[pos]``. Built with the
    rows' performance (and strategies), it also keeps per-tile totals of them, so a tile every row
    of which is similar (and none among the k nearest) is counted without being read: what keeps
    a familiar frame's hundreds of thousands of similar rows at 10 M stored cheap.
    """

    exact: similarity.Bank       # the bank's rows in position order, for the exact rechecks
    order: np.ndarray            # (n,) int64 position -> bank row
    codes: np.ndarray            # (slots,) uint16 (uint32 past 65,535): topic id · levels + level, by tile, slot-major
    resid: np.ndarray            # (slots,) int8 S − level value in steps of resid_scale, read only to refine a row
    tile_ptr: np.ndarray         # (n_tiles + 1,) int64 offsets into codes
    tile_w: np.ndarray           # (n_tiles,) int32 slots per row of each tile
    neg_log_z: np.ndarray        # (n,) float32 −log Z by position
    groups: np.ndarray           # (n,) int64 group by position
    level_values: np.ndarray     # (levels,) float32 the S each level stands for
    level_error: float           # max |S − its level's value| over the stored weights
    section_bound: np.ndarray    # (n_sections, K) float32, rounded up: max S per topic over a section
    section_zmax: np.ndarray     # (n_sections,) float64 max −log Z over the section (+ margin)
    group_bound_ptr: np.ndarray  # (n_groups + 1,) int64 per group of tiles, sparse as the tiles' below
    group_bound_topic: np.ndarray
    group_bound: np.ndarray
    group_zmax: np.ndarray
    tile_bound_ptr: np.ndarray   # (n_tiles + 1,) int64 per tile, sparse over the topics some row keeps:
    tile_bound_topic: np.ndarray  # int32 those topics,
    tile_bound: np.ndarray       # float32 rounded up: their max S over the tile's rows
    tile_zmax: np.ndarray        # (n_tiles,) float64 max −log Z over the tile (+ margin)
    tile_floor_ptr: np.ndarray   # (n_tiles + 1,) int64 per tile, sparse over the topics every row keeps:
    tile_floor_topic: np.ndarray  # int32 those topics,
    tile_floor: np.ndarray       # float32 rounded down: their min S over the tile's rows
    tile_zmin: np.ndarray        # (n_tiles,) float64 min −log Z over the tile (− margin)
    tile_gmin: np.ndarray        # (n_tiles,) int64 smallest group id in the tile
    tile_gmax: np.ndarray        # (n_tiles,) int64 largest
    delta: float                 # bound on |quantised score − exact score| of any row, for any query
    resid_scale: float           # the remainder's step
    fine_delta: float            # bound on |refined score − exact score|
    tile: int = TILE             # rows per tile
    tiles_per_group: int = TILES_PER_GROUP
    groups_per_section: int = GROUPS_PER_SECTION
    correct: np.ndarray | None = None       # (n,) float64 stored performance by position, when built with it
    strategies: np.ndarray | None = None    # (n,) int64 stored strategies by position (negative: unknown)
    n_strategies: int = 0
    tile_csum: np.ndarray = field(default_factory=lambda: np.zeros(0))                 # (n_tiles,) Σ correct
    tile_strat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))  # (n_tiles, n_strategies)
    _local: threading.local = field(default_factory=threading.local, repr=False, compare=False)

    @classmethod
    def from_bank(cls, bank: similarity.Bank, order: np.ndarray | None = None, tile: int = TILE,
                  tiles_per_group: int = TILES_PER_GROUP, groups_per_section: int = GROUPS_PER_SECTION,
                  correct: np.ndarray | None = None, strategies: np.ndarray | None = None,
                  n_strategies: int = 0) -> "CompactBank":
        """Encode ``bank``. ``order`` (a permutation of its rows) places similar rows in the same
        tiles — by default rows sorted by their dominant topic per block, then by kept weights.
        ``correct`` (and ``strategies`` into ``n_strategies``) are the rows' stored performance,
        for :meth:`familiarity` with ``correct=None``."""
        s = bank.s
        n, n_topics = s.shape
        if min(tile, tiles_per_group, groups_per_section) < 1:
            raise ValueError(f"compact bank: tile ({tile}), tiles_per_group ({tiles_per_group}) and "
                             f"groups_per_section ({groups_per_section}) must be ≥ 1")
        if not s.has_sorted_indices:
            s = s.sorted_indices()
        indptr, indices = s.indptr, s.indices
        nnz = np.diff(indptr)
        if order is None:
            dominant = _dominant_topics(indptr, indices, s.data, bank.blocks, n_topics // bank.blocks)
            order = np.lexsort([nnz, *dominant.T[::-1]]) if n else np.zeros(0, np.int64)
        order = np.asarray(order, np.int64)
        if order.shape != (n,) or (n and not np.array_equal(np.sort(order), np.arange(n))):
            raise ValueError(f"compact bank: order must be a permutation of the bank's {n} rows, "
                             f"got shape {order.shape}")
        levels = 256 if n_topics <= 255 else max(16, 65_535 // n_topics)
        wide = n_topics * levels + 1 > 65_536
        if wide:
            levels = 256
        lo, hi = (float(s.data.min()), float(s.data.max())) if s.nnz else (0.0, 0.0)
        step = (hi - lo) / (levels - 1) if hi > lo else 0.0
        level_values = (lo + step * np.arange(levels)).astype(np.float32)
        code_dtype = np.uint32 if wide else np.uint16
        codes_in = np.empty(s.nnz, code_dtype)
        level_error = float(_encode_codes(indices, s.data, lo, step, level_values, codes_in))
        resid_scale = level_error / 127 if level_error > 0 else 1.0
        resid_in = np.empty(s.nnz, np.int8)
        resid_error = float(_encode_residuals(codes_in, s.data, level_values, resid_scale, resid_in))
        n_tiles = -(-n // tile)
        tile_w = np.zeros(n_tiles, np.int32)
        if n:
            np.maximum.at(tile_w, np.arange(n) // tile, nnz[order])
        rows_in_tile = np.minimum(tile, n - tile * np.arange(n_tiles))
        tile_ptr = np.r_[0, np.cumsum(tile_w.astype(np.int64) * rows_in_tile)]
        codes = np.empty(int(tile_ptr[-1]), code_dtype)
        resid = np.empty(int(tile_ptr[-1]), np.int8)
        _fill_tiles(order, indptr, codes_in, resid_in, tile_w, tile_ptr, tile, code_dtype(n_topics * levels),
                    codes, resid)
        del codes_in, resid_in
        neg_log_z = -bank.log_z
        groups = np.asarray(bank.groups, np.int64)
        tb_ptr, tb_topic, bound, zmax = _tile_bounds(order, indptr, indices, s.data, neg_log_z, tile, n_tiles, n_topics)
        gb_ptr, gb_topic, gbound, gzmax, _ = _merge_bounds(tb_ptr, tb_topic, bound, zmax, tiles_per_group, n_topics)
        _, _, _, szmax, sbound = _merge_bounds(gb_ptr, gb_topic, gbound, gzmax, groups_per_section, n_topics)
        tf_ptr, tf_topic, floor, zmin, gmin, gmax = _tile_floors(
            order, indptr, indices, s.data, neg_log_z, groups, tile, n_tiles, n_topics)
        # the quantised score's error: level rounding on at most B units of query mass, float32 sums
        top = bank.blocks * hi + (float(np.abs(bank.log_z).max()) if n else 0.0)
        width = int(nnz.max()) if n else 0
        delta = bank.blocks * level_error + _FLOAT32_REL * (width + 4) * top + 1e-9
        # the refined score is summed in float64 from the exact log Z: its remainder error only
        fine_delta = bank.blocks * resid_error + 1e-9 * (1.0 + top)
        totals = {} if correct is None else _stored_totals(correct, strategies, n_strategies, order, tile, n_tiles)
        exact = similarity.Bank(s[order], bank.log_z[order], groups[order], bank.eps, bank.blocks)
        return cls(exact=exact, order=order,
                   codes=codes, resid=resid, tile_ptr=tile_ptr, tile_w=tile_w,
                   neg_log_z=neg_log_z[order].astype(np.float32), groups=groups[order],
                   level_values=level_values, level_error=level_error,
                   section_bound=_round(sbound, np.inf), section_zmax=szmax + _margin(szmax),
                   group_bound_ptr=gb_ptr, group_bound_topic=gb_topic, group_bound=_round(gbound, np.inf),
                   group_zmax=gzmax + _margin(gzmax),
                   tile_bound_ptr=tb_ptr, tile_bound_topic=tb_topic, tile_bound=_round(bound, np.inf),
                   tile_zmax=zmax + _margin(zmax),
                   tile_floor_ptr=tf_ptr, tile_floor_topic=tf_topic, tile_floor=_round(floor, -np.inf),
                   tile_zmin=zmin - _margin(zmin), tile_gmin=gmin, tile_gmax=gmax,
                   delta=delta, resid_scale=resid_scale, fine_delta=fine_delta, tile=tile,
                   tiles_per_group=tiles_per_group,
                   groups_per_section=groups_per_section, **totals)

    def __len__(self) -> int:
        return len(self.order)

    @property
    def nbytes(self) -> int:
        """Bytes of the compact structure (the exact bank kept beside it for rechecks not counted)."""
        arrays = [a for a in self._tiles() if isinstance(a, np.ndarray)]
        return sum(a.nbytes for a in arrays) + self.order.nbytes + self.tile_csum.nbytes + self.tile_strat.nbytes

    def _tiles(self) -> tuple:
        return (self.codes, self.tile_ptr, self.tile_w, self.neg_log_z, self.groups, self.level_values,
                self.section_bound, self.section_zmax, self.groups_per_section, self.group_bound_ptr,
                self.group_bound_topic, self.group_bound, self.group_zmax, self.tile_bound_ptr, self.tile_bound_topic,
                self.tile_bound,
                self.tile_zmax, self.tile_floor_ptr, self.tile_floor_topic, self.tile_floor, self.tile_zmin,
                self.tile_gmin, self.tile_gmax, self.resid, self.resid_scale, self.fine_delta, self.exact.log_z)

    def _workspace(self) -> tuple[np.ndarray, ...]:
        """This thread's scratch arrays (table, buffer positions, scores, error bounds, candidates),
        kept between queries: fresh ones cost a page fault per 4 KiB touched."""
        ws = getattr(self._local, "ws", None)
        if ws is None:
            n = max(len(self), 1)
            ws = self._local.ws = (np.empty(self.exact.n_topics * len(self.level_values) + 1, np.float32),
                                   np.empty(n, np.int64), np.empty(n), np.empty(n), np.empty(n, np.int64))
        return ws

    def search(self, ps: np.ndarray, sigma: float, k: int, query_group: int = -1):
        """The scan alone (no tile totals), for one smoothed query ``ps`` (K,): the rows (bank ids)
        that may have score > σ or be among the ``k`` highest, their scan scores and the error
        bound of each, the heap's size and the rows read. Rows of the query's group (≥ 0) are left out."""
        table, buf_pos, buf_score, buf_err, _ = self._workspace()
        n_buf, n_heap, scanned = _scan(self._tiles(), self.tile, self.tiles_per_group, np.zeros(0),
                                       np.zeros((0, 0), np.int64), np.asarray(ps, np.float64), int(query_group),
                                       sigma, self.delta, k, table, buf_pos, buf_score, buf_err, np.empty(max(k, 1)),
                                       np.zeros(2), np.zeros(0, np.int64))
        return (self.order[buf_pos[:n_buf]], buf_score[:n_buf].copy(), buf_err[:n_buf].copy(), n_heap, scanned)

    def familiarity(self, p: np.ndarray, correct: np.ndarray | None, threshold: float,
                    query_groups: np.ndarray | None = None, strategies: np.ndarray | None = None,
                    n_strategies: int = 0, kth: int = 1) -> similarity.Familiarity:
        """As :func:`similarity.familiarity` on the bank this was built from (same arguments, same
        answers; ``correct`` and ``strategies`` by bank row).

        ``correct=None``: the performance and strategies the bank was built with, and its tile
        totals (``strategies`` and ``n_strategies`` are then ignored)."""
        return self.familiarity_nearest(p, correct, threshold, query_groups, strategies, n_strategies, kth, False)[0]

    def familiarity_nearest(self, p: np.ndarray, correct: np.ndarray | None, threshold: float,
                            query_groups: np.ndarray | None = None, strategies: np.ndarray | None = None,
                            n_strategies: int = 0, kth: int = 1, nearest: bool = True
                            ) -> tuple[similarity.Familiarity, np.ndarray | None]:
        """:meth:`familiarity`, and with ``nearest`` each query's min(kth, n) smallest KLs,
        ascending (inf where fewer rows are left after the exclusion): what a merge with another
        bank (:func:`familiarity_with_delta`) needs for its k-th nearest."""
        exact = self.exact
        n_b = len(exact)
        if correct is None:
            if self.correct is None:
                raise ValueError("compact bank: built without performance values, so `correct` must be given")
            correct, s_all, n_st, rows_of = self.correct, self.strategies, self.n_strategies, np.zeros(0, np.int64)
            csum, tstrat = self.tile_csum, self.tile_strat
        else:
            correct = np.asarray(correct, dtype=np.float64)
            s_all, n_st, rows_of = strategies, n_strategies, self.order
            csum, tstrat = np.zeros(0), np.zeros((0, 0), np.int64)
        if len(correct) != n_b:
            raise ValueError(f"memory bank: {len(correct)} performance values for {n_b} experiences")
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        if p.shape[1] != exact.n_topics:
            raise ValueError(f"topic vector of length {p.shape[1]} does not match the memory bank's "
                             f"{exact.n_topics} (encoded by another encoder?)")
        ps = similarity.smooth(p, exact.eps, exact.blocks)
        n = len(p)
        qg = np.full(n, -1, np.int64) if query_groups is None else np.asarray(query_groups, np.int64)
        if qg.shape != (n,):
            raise ValueError(f"query groups: shape {qg.shape} for {n} queries")
        with_strategies = s_all is not None
        s_all = np.zeros(0, np.int64) if s_all is None else np.asarray(s_all, np.int64)
        if with_strategies and len(s_all) != n_b:
            raise ValueError(f"memory bank: {len(s_all)} strategies for {n_b} experiences")
        count = np.zeros(n, np.int64)
        min_kl = np.full(n, np.inf)
        kth_kl = np.full(n, np.inf)
        hist = np.full(n, np.nan)
        strat = np.zeros((n, n_st if with_strategies else 0), np.int64)
        k = min(max(kth, 1), max(n_b, 1))
        s = exact.s
        near = np.empty((n if nearest else 0, k))
        _familiarity_batch(self._tiles(), self.tile, self.tiles_per_group, csum, tstrat, self.delta,
                           s.indptr, s.indices, s.data, exact.log_z, rows_of, correct, s_all, strat.shape[1],
                           ps, (ps * np.log(ps)).sum(axis=1), qg, exact.blocks * np.log(exact.eps), float(threshold),
                           k, *self._workspace(), count, min_kl, kth_kl, hist, strat,
                           near)
        fam = similarity.Familiarity(count, min_kl, kth_kl, hist, strat if with_strategies else None)
        return fam, (near if nearest else None)


def familiarity_with_delta(p: np.ndarray, index: CompactBank, delta: similarity.Bank | None,
                           delta_correct: np.ndarray | None, threshold: float,
                           query_groups: np.ndarray | None = None, delta_strategies: np.ndarray | None = None,
                           kth: int = 1) -> similarity.Familiarity:
    """:func:`similarity.familiarity` against the index's bank followed by ``delta``'s rows (the
    experiences ingested since the index was built), without rebuilding the index.

    The index answers with the performance and strategies it was built with (``correct=None``);
    the delta (small) by :func:`similarity.familiarity_dense`. Counts and strategy counts add, the
    historical accuracy is the count-weighted mean, and the k-th nearest is read off the union of
    both banks' k nearest: the very answers of one bank holding both.
    """
    return familiarity_and_delta(p, index, delta, delta_correct, threshold, query_groups, delta_strategies, kth)[0]


def familiarity_and_delta(p: np.ndarray, index: CompactBank, delta: similarity.Bank | None,
                          delta_correct: np.ndarray | None, threshold: float,
                          query_groups: np.ndarray | None = None, delta_strategies: np.ndarray | None = None,
                          kth: int = 1) -> tuple[similarity.Familiarity, similarity.Familiarity | None]:
    """:func:`familiarity_with_delta`, and the delta's own part of it (None without a delta): the
    similar ingested experiences and the classifier's accuracy on them, which the analyzer reads."""
    with_strategies = index.strategies is not None
    n_total = len(index) + (0 if delta is None else len(delta))
    k = min(max(kth, 1), max(n_total, 1))
    main, near = index.familiarity_nearest(p, None, threshold, query_groups, kth=k)
    if delta is None or len(delta) == 0:
        return main, None
    if delta_correct is None or len(delta_correct) != len(delta):
        raise ValueError(f"delta bank: {0 if delta_correct is None else len(delta_correct)} performance values "
                         f"for {len(delta)} experiences")
    if with_strategies and (delta_strategies is None or len(delta_strategies) != len(delta)):
        raise ValueError(f"delta bank: strategies are needed for its {len(delta)} experiences, "
                         "as the index was built with them")
    extra = similarity.familiarity_dense(p, delta, delta_correct, threshold, query_groups,
                                         delta_strategies if with_strategies else None, index.n_strategies, kth=k)
    kl = similarity.kl_to_bank(p, delta, query_groups)
    both = np.sort(np.hstack([near, kl]), axis=1)
    count = main.similar_count + extra.similar_count
    hits = np.nan_to_num(main.historical_accuracy) * main.similar_count + \
        np.nan_to_num(extra.historical_accuracy) * extra.similar_count
    with np.errstate(invalid="ignore", divide="ignore"):
        hist = np.where(count > 0, hits / np.maximum(count, 1), np.nan)
    strat = None if not with_strategies else main.strategy_counts + extra.strategy_counts
    return similarity.Familiarity(count, np.minimum(main.min_kl, extra.min_kl), both[:, k - 1], hist, strat), extra


INDEX_FORMAT = "caml.bank_index/1"
_SCALARS = ("level_error", "delta", "resid_scale", "fine_delta", "tile", "tiles_per_group", "groups_per_section",
            "n_strategies")


def save(bank: CompactBank, path) -> None:
    """Write ``bank`` (with its exact rows) to one ``.npz`` (no pickles), atomically: a derived
    artifact, rebuilt from the memory bank's Parquet, never edited."""
    import json
    from pathlib import Path
    path = Path(path)
    arrays = {f: getattr(bank, f) for f in bank.__dataclass_fields__
              if isinstance(getattr(bank, f), np.ndarray)}
    ex = bank.exact
    arrays |= {"exact_data": ex.s.data, "exact_indices": ex.s.indices, "exact_indptr": ex.s.indptr,
               "exact_log_z": ex.log_z, "exact_groups": ex.groups}
    meta = {f: getattr(bank, f) for f in _SCALARS} | {"eps": ex.eps, "blocks": ex.blocks, "n_topics": ex.n_topics,
                                                      "has_correct": bank.correct is not None,
                                                      "has_strategies": bank.strategies is not None,
                                                      "format": INDEX_FORMAT}
    arrays["meta"] = np.array(json.dumps(meta))
    from stages import artifacts

    with artifacts.atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:   # a file: savez adds no suffix
        np.savez(f, **{k: v for k, v in arrays.items() if v is not None})


def load(path) -> CompactBank:
    """Read a compact bank written by :func:`save`; a missing or foreign file raises ArtifactError naming it."""
    import json
    from pathlib import Path

    from scipy import sparse

    from stages import artifacts

    if not Path(path).exists():
        raise artifacts.ArtifactError(f"{path}: memory-bank index not found (run the index stage: dvc repro)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            a = {k: z[k] for k in z.files if k != "meta"}
    except Exception as exc:  # noqa: BLE001 - any failure to read means "not ours"
        raise artifacts.ArtifactError(f"{path}: not a readable memory-bank index ({type(exc).__name__})") from None
    if meta.get("format") != INDEX_FORMAT:
        raise artifacts.ArtifactError(f"{path}: not a {INDEX_FORMAT} file (rerun encode_index)")
    s = sparse.csr_matrix((a.pop("exact_data"), a.pop("exact_indices"), a.pop("exact_indptr")),
                          shape=(len(a["order"]), meta["n_topics"]))
    exact = similarity.Bank(s, a.pop("exact_log_z"), a.pop("exact_groups"), meta["eps"], meta["blocks"])
    if not meta["has_correct"]:
        a.pop("correct", None)
    if not meta["has_strategies"]:
        a.pop("strategies", None)
    return CompactBank(exact=exact, **a, **{f: meta[f] for f in _SCALARS})


def _round(a: np.ndarray, toward: float) -> np.ndarray:
    """float64 -> float32, rounded toward ``toward`` (±inf): bounds must stay bounds."""
    b = a.astype(np.float32)
    off = b.astype(np.float64) < a if toward > 0 else b.astype(np.float64) > a
    b[off] = np.nextafter(b[off], np.float32(toward))
    return b


def _margin(a: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(a), 1e-9 + 1e-12 * np.abs(a), 0.0)


def _knn_vectors(bank: similarity.Bank, lo: int, hi: int) -> np.ndarray:
    """Rows lo:hi as FAISS vectors [S_j, −log Z_j] (float32): ⟨[P, 1], ·⟩ is the score σ_j."""
    out = np.zeros((hi - lo, bank.n_topics + 1), np.float32)
    out[:, :-1] = bank.s[lo:hi].toarray()
    out[:, -1] = -bank.log_z[lo:hi]
    return out


@dataclass
class FaissKnn:
    """The k nearest stored experiences by KL, from a FAISS inner-product index, reranked exactly.

    For a fixed query, KL order is score order, a maximum-inner-product search of [P, 1] against
    [S_j, −log Z_j] (dimension K + 1). ``kind``: ``"flat"`` (exact, IndexFlatIP), ``"ivf"``
    (IndexIVFFlat) or ``"ivf_sq8"`` (IndexIVFScalarQuantizer, 8 bits a dimension), both with an
    inner-product coarse quantiser of ``nlist`` lists. :meth:`nearest` takes ``candidates`` ≥ k
    from the index and recomputes their KL exactly from the bank, so its KLs are exact and only
    recall (which rows) is approximate. The index is derived from the bank and rebuilt, never edited.
    """

    index: object                # faiss.Index
    kind: str
    nlist: int = 0

    @classmethod
    def build(cls, bank: similarity.Bank, kind: str = "ivf_sq8", nlist: int = 1024, train_rows: int = 100_000,
              seed: int = 0, chunk: int = 100_000) -> "FaissKnn":
        import faiss  # an optional dependency of the scale path only
        kinds = ("flat", "ivf", "ivf_sq8")
        if kind not in kinds:
            raise ValueError(f"FaissKnn: kind must be one of {kinds}, got {kind!r}")
        d = bank.n_topics + 1
        n = len(bank)
        if kind == "flat":
            index = faiss.IndexFlatIP(d)
        else:
            if nlist < 1 or n < nlist:
                raise ValueError(f"FaissKnn: {n} stored rows cannot train {nlist} lists")
            quantizer = faiss.IndexFlatIP(d)
            index = (faiss.IndexIVFFlat(quantizer, d, nlist, faiss.METRIC_INNER_PRODUCT) if kind == "ivf" else
                     faiss.IndexIVFScalarQuantizer(quantizer, d, nlist, faiss.ScalarQuantizer.QT_8bit,
                                                   faiss.METRIC_INNER_PRODUCT))
            index.cp.seed = seed              # the coarse quantiser's k-means
            rows = np.sort(np.random.default_rng(seed).choice(n, min(n, max(train_rows, 39 * nlist)), replace=False))
            sample = np.zeros((len(rows), d), np.float32)
            sample[:, :-1] = bank.s[rows].toarray()
            sample[:, -1] = -bank.log_z[rows]
            index.train(sample)
        for lo in range(0, n, chunk):
            index.add(_knn_vectors(bank, lo, min(n, lo + chunk)))
        return cls(index, kind, nlist if kind != "flat" else 0)

    @property
    def nbytes(self) -> int:
        """Bytes of the stored codes and ids (the coarse centroids not counted)."""
        ix = self.index
        if self.kind == "flat":
            return ix.ntotal * ix.d * 4
        return ix.ntotal * (ix.code_size + 8)

    def nearest(self, p: np.ndarray, bank: similarity.Bank, k: int, candidates: int | None = None,
                nprobe: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest rows found and their exact KL, nearest first: (rows (n, k), kl (n, k));
        rows −1 and KL inf where fewer were found."""
        p = np.atleast_2d(np.asarray(p, np.float64))
        if p.shape[1] != bank.n_topics:
            raise ValueError(f"topic vector of length {p.shape[1]} does not match the memory bank's "
                             f"{bank.n_topics} (encoded by another encoder?)")
        ps = similarity.smooth(p, bank.eps, bank.blocks)
        if self.kind != "flat":
            self.index.nprobe = int(nprobe)
        cand = max(k, candidates or 4 * k)
        queries = np.hstack([ps, np.ones((len(ps), 1))]).astype(np.float32)
        _, ids = self.index.search(queries, cand)
        neg_entropy = (ps * np.log(ps)).sum(axis=1)
        log_b_eps = bank.blocks * np.log(bank.eps)
        rows = np.full((len(p), k), -1, np.int64)
        kl = np.full((len(p), k), np.inf)
        s = bank.s
        for i in range(len(p)):
            found = ids[i][ids[i] >= 0]
            dot = _exact_dots(found, s.indptr, s.indices, s.data, ps[i])
            d_kl = np.maximum(neg_entropy[i] - ((log_b_eps + dot) - bank.log_z[found]), 0.0)
            best = np.argsort(d_kl, kind="stable")[:k]
            rows[i, :len(best)] = found[best]
            kl[i, :len(best)] = d_kl[best]
        return rows, kl

    def count(self, p: np.ndarray, bank: similarity.Bank, threshold: float, nprobe: int = 16) -> np.ndarray:
        """Rows with KL < ``threshold`` by FAISS's range search (score above σ), on the index's own
        (for ``ivf_sq8`` quantised) scores and only in the lists probed: an approximation."""
        ps = similarity.smooth(np.atleast_2d(np.asarray(p, np.float64)), bank.eps, bank.blocks)
        if self.kind != "flat":
            self.index.nprobe = int(nprobe)
        sigma = (ps * np.log(ps)).sum(axis=1) - bank.blocks * np.log(bank.eps) - threshold
        out = np.zeros(len(ps), np.int64)
        for i in range(len(ps)):       # one radius per query: FAISS's range search takes one
            q = np.r_[ps[i], 1.0].astype(np.float32)[None, :]
            lims, _, _ = self.index.range_search(q, float(sigma[i]))
            out[i] = lims[1] - lims[0]
        return out
