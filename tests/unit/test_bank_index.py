"""The compact exact scan and the FAISS index of the memory bank (stages/encode/bank_index.py):
the same answers as the dense Eq. 21 on constructed banks, recall of the approximate index, errors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from stages.encode import bank_index, similarity

EPS, FLOOR, BLOCKS = 1e-3, 3e-3, 3


def layouts(rng, n, blocks=BLOCKS, topics=8, alpha=0.2):
    """Sparse-ish topic layouts: a Dirichlet per block (many weights under the floor)."""
    return np.hstack([rng.dirichlet(np.full(topics, alpha), n) for _ in range(blocks)])


def replicated(rng, base, n, jitter=0.1):
    """``n`` rows drawn from ``base`` with multiplicative jitter: near-duplicates fill whole tiles."""
    return base[rng.integers(len(base), size=n)] * rng.uniform(1 - jitter, 1 + jitter, (n, base.shape[1]))


def assert_same(got: similarity.Familiarity, want: similarity.Familiarity, tol=1e-9):
    np.testing.assert_array_equal(got.similar_count, want.similar_count)
    np.testing.assert_allclose(got.min_kl, want.min_kl, rtol=0, atol=tol)
    np.testing.assert_allclose(got.kth_kl, want.kth_kl, rtol=0, atol=tol)
    np.testing.assert_allclose(got.historical_accuracy, want.historical_accuracy, rtol=0, atol=1e-12)
    if want.strategy_counts is None:
        assert got.strategy_counts is None
    else:
        np.testing.assert_array_equal(got.strategy_counts, want.strategy_counts)


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    base = layouts(rng, 60)
    stored = np.vstack([replicated(rng, base, 2500), layouts(rng, 500)])
    groups = rng.integers(-1, 12, len(stored))
    bank = similarity.Bank.from_topics(stored, EPS, groups, BLOCKS, FLOOR)
    correct = (rng.random(len(stored)) < 0.7).astype(float)
    strategies = rng.integers(-1, 6, len(stored))
    queries = np.vstack([replicated(rng, base, 40), layouts(rng, 40), stored[:5]])
    qgroups = rng.integers(-1, 12, len(queries))
    kl = similarity.kl_to_bank(queries, bank)
    return bank, correct, strategies, queries, qgroups, kl


@pytest.mark.parametrize("quantile", [0.001, 0.05, 0.3])
@pytest.mark.parametrize("kth", [1, 50])
def test_compact_equals_dense(case, quantile, kth):
    bank, correct, strategies, queries, qgroups, kl = case
    threshold = float(np.quantile(kl, quantile))
    compact = bank_index.CompactBank.from_bank(bank, tile=16, tiles_per_group=4, groups_per_section=4)
    got = compact.familiarity(queries, correct, threshold, qgroups, strategies, 6, kth)
    want = similarity.familiarity_dense(queries, bank, correct, threshold, qgroups, strategies, 6, kth)
    assert_same(got, want)
    assert_same(compact.familiarity(queries, correct, threshold, kth=kth),
                similarity.familiarity_dense(queries, bank, correct, threshold, kth=kth))


def test_tile_totals_count_whole_tiles_with_the_same_answers(case):
    """Built with the performance, a tile every row of which is similar is counted unread."""
    bank, correct, strategies, queries, qgroups, kl = case
    threshold = float(np.quantile(kl, 0.3))
    compact = bank_index.CompactBank.from_bank(bank, correct=correct, strategies=strategies, n_strategies=6)
    assert_same(compact.familiarity(queries, None, threshold, qgroups, kth=20),
                similarity.familiarity_dense(queries, bank, correct, threshold, qgroups, strategies, 6, 20))
    ps = similarity.smooth(queries, EPS, BLOCKS)
    table, buf_pos, buf_score, buf_err, _ = compact._workspace()
    whole = np.zeros(2)
    sigma = (ps[0] * np.log(ps[0])).sum() - BLOCKS * np.log(EPS) - threshold
    bank_index._scan(compact._tiles(), compact.tile, compact.tiles_per_group, compact.tile_csum, compact.tile_strat,
                     ps[0], -1, sigma, compact.delta, 20, table, buf_pos, buf_score, buf_err, np.empty(20), whole,
                     np.zeros(6, np.int64))
    assert whole[0] > 0                    # the path is exercised, not only its fallback


def test_the_dispatch_answers_as_the_dense_path(case, monkeypatch):
    bank, correct, strategies, queries, qgroups, kl = case
    monkeypatch.setattr(similarity, "COMPACT_MIN_ROWS", 1)
    threshold = float(np.quantile(kl, 0.05))
    fresh = similarity.Bank(bank.s, bank.log_z, bank.groups, bank.eps, bank.blocks)
    assert_same(similarity.familiarity(queries[0], fresh, correct, threshold, qgroups[:1], strategies, 6, 5),
                similarity.familiarity_dense(queries[0], bank, correct, threshold, qgroups[:1], strategies, 6, 5))
    assert "compact" in fresh.__dict__     # built once, then kept


def test_real_sized_layout_and_wide_codes():
    """K ≤ 255 packs a topic and a level in 16 bits; wider layouts fall back to fewer levels or 32 bits."""
    rng = np.random.default_rng(1)
    for blocks, topics, dtype in [(9, 26, np.uint16), (1, 300, np.uint16), (1, 5000, np.uint32)]:
        stored = layouts(rng, 300, blocks, topics, alpha=0.05)
        bank = similarity.Bank.from_topics(stored, EPS, blocks=blocks, floor=FLOOR)
        compact = bank_index.CompactBank.from_bank(bank)
        assert compact.codes.dtype == dtype
        q = layouts(rng, 6, blocks, topics, alpha=0.05)
        t = float(np.quantile(similarity.kl_to_bank(q, bank), 0.1))
        ok = rng.random(len(stored))
        assert_same(compact.familiarity(q, ok, t, kth=7), similarity.familiarity_dense(q, bank, ok, t, kth=7))


def test_edge_cases_follow_the_dense_path():
    rng = np.random.default_rng(2)
    stored = layouts(rng, 40)
    bank = similarity.Bank.from_topics(stored, EPS, np.zeros(40, np.int64), BLOCKS, FLOOR)
    ok = np.ones(40)
    compact = bank_index.CompactBank.from_bank(bank)
    q = stored[:3]
    for groups, kth in [(np.zeros(3, np.int64), 5), (np.array([-1, 0, 3]), 100), (None, 40)]:
        assert_same(compact.familiarity(q, ok, 5.0, groups, kth=kth),
                    similarity.familiarity_dense(q, bank, ok, 5.0, groups, kth=kth))
    empty = similarity.Bank(sparse.csr_matrix((0, 3 * 8)), np.zeros(0), np.zeros(0, np.int64), EPS, BLOCKS)
    assert_same(bank_index.CompactBank.from_bank(empty).familiarity(q, np.zeros(0), 1.0, kth=3),
                similarity.familiarity_dense(q, empty, np.zeros(0), 1.0, kth=3))


def test_delta_merge_equals_one_bank(case):
    bank, correct, strategies, queries, qgroups, kl = case
    rng = np.random.default_rng(3)
    extra_topics = layouts(rng, 30)
    extra = similarity.Bank.from_topics(extra_topics, EPS, None, BLOCKS, FLOOR)
    extra_ok = rng.random(30).round()
    extra_st = rng.integers(0, 6, 30)
    both = similarity.Bank(sparse.vstack([bank.s, extra.s], format="csr"), np.r_[bank.log_z, extra.log_z],
                           np.r_[bank.groups, extra.groups], EPS, BLOCKS)
    threshold = float(np.quantile(kl, 0.05))
    index = bank_index.CompactBank.from_bank(bank, correct=correct, strategies=strategies, n_strategies=6)
    got = bank_index.familiarity_with_delta(queries, index, extra, extra_ok, threshold, qgroups, extra_st, kth=30)
    want = similarity.familiarity_dense(queries, both, np.r_[correct, extra_ok], threshold, qgroups,
                                        np.r_[strategies, extra_st], 6, 30)
    assert_same(got, want)
    # the delta's own part (what the analyzer's ingested-outcome gate reads): the delta bank alone
    total, part = bank_index.familiarity_and_delta(queries, index, extra, extra_ok, threshold, qgroups, extra_st,
                                                   kth=30)
    assert_same(total, want)
    assert_same(part, similarity.familiarity_dense(queries, extra, extra_ok, threshold, qgroups, extra_st, 6, 30))
    assert bank_index.familiarity_and_delta(queries, index, None, None, threshold, qgroups, kth=30)[1] is None


def test_save_load_round_trip(case, tmp_path):
    bank, correct, strategies, queries, qgroups, kl = case
    index = bank_index.CompactBank.from_bank(bank, correct=correct, strategies=strategies, n_strategies=6)
    bank_index.save(index, tmp_path / "index.npz")
    again = bank_index.load(tmp_path / "index.npz")
    t = float(np.quantile(kl, 0.05))
    assert_same(again.familiarity(queries, None, t, qgroups, kth=9), index.familiarity(queries, None, t, qgroups, kth=9))


def test_load_names_a_missing_or_foreign_file(tmp_path):
    from stages.artifacts import ArtifactError

    with pytest.raises(ArtifactError, match="index.npz: memory-bank index not found"):
        bank_index.load(tmp_path / "index.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ArtifactError, match="junk.npz: not a readable memory-bank index"):
        bank_index.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", meta=np.array('{"format": "something/1"}'))
    with pytest.raises(ArtifactError, match="other.npz: not a caml.bank_index/1 file"):
        bank_index.load(tmp_path / "other.npz")


def test_a_killed_save_leaves_the_old_index(case, tmp_path, monkeypatch):
    bank, correct, strategies, *_ = case
    index = bank_index.CompactBank.from_bank(bank, correct=correct, strategies=strategies, n_strategies=6)
    path = tmp_path / "index.npz"
    bank_index.save(index, path)
    before = path.read_bytes()

    def dies(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(np, "savez", dies)
    with pytest.raises(KeyboardInterrupt):
        bank_index.save(index, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["index.npz"]


def test_faiss_recall_at_k(case):
    pytest.importorskip("faiss")
    bank, correct, strategies, queries, qgroups, kl = case
    k = 50
    truth = np.argsort(kl, axis=1, kind="stable")[:, :k]
    for kind, nlist, nprobe, floor in [("flat", 0, 1, 1.0), ("ivf", 16, 16, 1.0), ("ivf", 16, 8, 0.9),
                                       ("ivf_sq8", 16, 16, 0.99)]:
        knn = bank_index.FaissKnn.build(bank, kind, nlist=nlist or 1)
        rows, got_kl = knn.nearest(queries, bank, k, candidates=4 * k, nprobe=nprobe)
        recall = np.mean([len(set(r) & set(t)) / k for r, t in zip(rows, truth)])
        assert recall >= floor, (kind, recall)
        exact = np.take_along_axis(kl, np.maximum(rows, 0), axis=1)
        np.testing.assert_allclose(got_kl, exact, rtol=0, atol=1e-9)    # reranked exactly
    flat = bank_index.FaissKnn.build(bank, "flat")
    t = float(np.quantile(kl, 0.05))
    # the flat index's float32 scores: counts off only by rows within rounding of the threshold
    assert np.abs(flat.count(queries, bank, t) - (kl < t).sum(axis=1)).max() <= 2


def test_bad_input_is_named():
    rng = np.random.default_rng(4)
    bank = similarity.Bank.from_topics(layouts(rng, 20), EPS, blocks=BLOCKS, floor=FLOOR)
    compact = bank_index.CompactBank.from_bank(bank)
    q = layouts(rng, 2)
    with pytest.raises(ValueError, match="topic vector of length 5 does not match the memory bank's 24"):
        compact.familiarity(np.full((1, 5), 0.2), np.ones(20), 1.0)
    with pytest.raises(ValueError, match="3 performance values for 20 experiences"):
        compact.familiarity(q, np.ones(3), 1.0)
    with pytest.raises(ValueError, match="built without performance values"):
        compact.familiarity(q, None, 1.0)
    with pytest.raises(ValueError, match="query groups: shape"):
        compact.familiarity(q, np.ones(20), 1.0, query_groups=np.zeros(5))
    with pytest.raises(ValueError, match="2 strategies for 20 experiences"):
        compact.familiarity(q, np.ones(20), 1.0, strategies=np.zeros(2), n_strategies=3)
    with pytest.raises(ValueError, match="order must be a permutation of the bank's 20 rows"):
        bank_index.CompactBank.from_bank(bank, order=np.zeros(20, np.int64))
    with pytest.raises(ValueError, match="must be ≥ 1"):
        bank_index.CompactBank.from_bank(bank, tile=0)
    with pytest.raises(ValueError, match="negative or non-finite"):
        compact.familiarity(np.full((1, 24), np.nan), np.ones(20), 1.0)
    with pytest.raises(ValueError, match="kind must be one of"):
        bank_index.FaissKnn.build(bank, "hnsw")
    with pytest.raises(ValueError, match="cannot train 64 lists"):
        bank_index.FaissKnn.build(bank, "ivf", nlist=64)
