"""The pursuit front end of the encoder on constructed games: bins, unit tokens, prefix documents,
and the generic topic model telling two constructed kinds of game apart from their tokens."""
from __future__ import annotations

import numpy as np
import pytest

from stages.encode.topics import TopicModel
from stages.predict.pursuit.competency import BinnedRate, fit_calibrated, probability_scores
from stages.params import TreeModelParams
from stages.encode.pursuit.tokens import PrefixTokeniser


def test_bins_units_and_layout():
    X = np.tile(np.arange(100, dtype=float)[:, None], (1, 2))       # two features, values 0…99
    tok = PrefixTokeniser.fit(X, n_bins=4, n_units=6, top_units=2, stride=1)
    assert tok.n_vocab == 2 * 4 + 6
    acts = np.zeros((3, 8))
    acts[:, 5] = 3.0
    acts[:, 1] = 2.0
    acts[:, 7] = 9.0                                                  # beyond n_units: never named
    t = tok.decision_tokens(np.array([[0.0, 99.0], [30.0, 60.0], [74.0, 75.1]]), acts)
    # feature f in bin b → f·4 + b; units → 8 + unit (5 first, then 1)
    np.testing.assert_array_equal(t[0], [0, 4 + 3, 8 + 5, 8 + 1])
    np.testing.assert_array_equal(t[1], [1, 4 + 2, 8 + 5, 8 + 1])
    np.testing.assert_array_equal(t[2], [2, 4 + 3, 8 + 5, 8 + 1])
    assert t.max() < tok.n_vocab
    with pytest.raises(ValueError, match="2 features"):
        tok.decision_tokens(np.zeros((3, 3)), acts)
    back = PrefixTokeniser.from_dict(tok.to_dict())
    np.testing.assert_array_equal(back.decision_tokens(np.zeros((3, 2)), acts), tok.decision_tokens(np.zeros((3, 2)), acts))


def test_prefix_documents_take_every_stride_th_decision_up_to_t():
    tok = PrefixTokeniser(np.zeros((1, 1)), n_units=3, top_units=1, stride=2)
    tokens = np.arange(10).reshape(5, 2)                              # 5 decisions × 2 tokens
    np.testing.assert_array_equal(tok.prefix_document(tokens, 0), [0, 1])
    np.testing.assert_array_equal(tok.prefix_document(tokens, 3), [0, 1, 4, 5])
    np.testing.assert_array_equal(tok.prefix_document(tokens, 99), [0, 1, 4, 5, 8, 9])   # capped at the game


def test_constructed_kinds_of_game_separate_through_the_generic_topic_model():
    """Two kinds of game: "chasers" sit in the low bins with units 0–2 active, "strays" in the high
    bins with units 3–5. The HDP learns topics from their prefix documents, and a model on the topic
    mix tells a held-out game's kind (a stand-in for its outcome) almost always."""
    rng = np.random.default_rng(0)

    def game(kind: int, steps: int = 30):
        X = rng.normal(-2.0 if kind == 0 else 2.0, 0.7, (steps, 3))
        A = rng.random((steps, 8)) * 0.1
        A[:, (0, 1, 2) if kind == 0 else (3, 4, 5)] += rng.random((steps, 3)) + 1.0
        return X, A

    games = [(k, *game(k)) for k in rng.integers(0, 2, 200)]
    tok = PrefixTokeniser.fit(np.concatenate([g[1] for g in games]), n_bins=4, n_units=6, top_units=2, stride=3)
    docs = [tok.prefix_document(tok.decision_tokens(X, A), 20) for _, X, A in games]
    kinds = np.array([k for k, *_ in games])
    topics = TopicModel(iterations=60, infer_iterations=20, seed=0).fit(docs[:120], tok.n_vocab)
    assert topics.n_topics_ >= 2
    mix = topics.transform(docs)
    pred = fit_calibrated(mix[:80], kinds[:80], mix[80:120], kinds[80:120], [f"t{i}" for i in range(mix.shape[1])],
                          TreeModelParams(max_iter=30, early_stopping=False), "isotonic", 0)
    scores = probability_scores(kinds[120:] == 1, pred.calibrated(mix[120:]))
    assert scores["auroc"] > 0.95


def test_binned_rate_is_the_smoothed_cell_rate():
    br = BinnedRate(np.array([0.0, 100.0, 200.0]), np.array([0.0, 4.0, 8.0]))
    br.fit(np.array([50, 50, 50, 150]), np.array([1.0, 1.0, 1.0, 6.0]), np.array([1, 1, 0, 0]))
    # cell (0, 0): 2 wins of 3 → (2 + 1) / (3 + 2); cell (1, 1): 0 of 1 → 1/3; empty cells → 1/2
    np.testing.assert_allclose(br.predict(np.array([10, 180, 180]), np.array([2.0, 7.0, 1.0])), [0.6, 1 / 3, 0.5])


def test_probability_scores_on_a_worked_case():
    s = probability_scores(np.array([1, 0, 1, 0]), np.array([0.9, 0.2, 0.6, 0.7]), bins=2)
    assert s["auroc"] == pytest.approx(0.75)
    assert s["brier"] == pytest.approx((0.01 + 0.04 + 0.16 + 0.49) / 4)
    assert probability_scores(np.array([0, 0]), np.array([0.1, 0.2]))["auroc"] is None
