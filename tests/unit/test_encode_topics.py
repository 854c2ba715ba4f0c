"""The HDP topic model: planted-topic recovery, the frozen model's determinism, save/load, edge cases.

A small planted corpus (5 topics over 200 words, 600 documents of ≈ 100 tokens) keeps each fit to
about a second; the whole file runs in ≈ 10 s on 2 cores.
"""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from benchmarks.hdp_recovery import dominant_accuracy, match_topics, planted_corpus
from stages.encode.topics import TopicModel

K, V, N_TRAIN, N_TEST = 5, 200, 500, 100
UNSEEN = 3                     # the model is told of 3 more words than the corpus uses
# benchmarks.hdp_recovery's choice, fewer sweeps for the small corpus
CHOSEN = dict(library="tomotopy", alpha=3.0, gamma=1.0, eta=0.01, iterations=150, infer_iterations=50,
              min_topic_share=0.01, seed=0)


@pytest.fixture(scope="module")
def corpus():
    return planted_corpus(seed=3, n_topics=K, n_vocab=V, n_docs=N_TRAIN + N_TEST, doc_len=100)


@pytest.fixture(scope="module")
def fitted(corpus) -> TopicModel:
    return TopicModel(**CHOSEN).fit(corpus.docs[:N_TRAIN], V + UNSEEN)


@pytest.fixture(scope="module")
def gensim_fitted(corpus) -> TopicModel:
    return TopicModel(library="gensim", alpha=1.0, gamma=1.0, iterations=4, seed=0).fit(corpus.docs[:N_TRAIN],
                                                                                         V + UNSEEN)


@pytest.fixture(params=["tomotopy", "gensim"])
def model(request, fitted, gensim_fitted) -> TopicModel:
    return fitted if request.param == "tomotopy" else gensim_fitted


def test_recovers_planted_topics(corpus, fitted):
    """Each planted topic has a learned match, the count is near K, held-out documents are read right."""
    test = corpus.docs[N_TRAIN:]
    recovery, to_planted = match_topics(corpus.topic_word[:, :V], fitted.topic_word_[:, :V])
    # [ranges] over 6 corpus × 2 model seeds; a uniform model fails recovery, accuracy and likelihood
    assert recovery >= 0.9                                         # [0.996, 0.998]
    assert K <= fitted.n_topics_ <= 2 * K + 2                      # [6, 10]: a background topic, splits
    theta = fitted.transform(test)
    assert dominant_accuracy(theta, corpus.doc_topic[N_TRAIN:], to_planted) >= 0.8   # [0.87, 0.96]
    # held-out fit clearly better than the train corpus's unigram distribution: [+0.48, +0.60] nats/token
    unigram = np.bincount(np.concatenate(corpus.docs[:N_TRAIN]), minlength=V + UNSEEN) + 1.0
    unigram_ll = np.mean(np.log(unigram / unigram.sum())[np.concatenate([d[1::2] for d in test])])
    assert fitted.log_likelihood(test) > unigram_ll + 0.3


def test_thresholds_reject_a_broken_model(corpus):
    """The recovery test's thresholds fail a model with uniform topics or uniform mixes."""
    uniform_topics = np.full((K, V), 1.0 / V)
    recovery, to_planted = match_topics(corpus.topic_word, uniform_topics)
    assert recovery < 0.5
    uniform_mix = np.full((N_TEST, K), 1.0 / K)
    assert dominant_accuracy(uniform_mix, corpus.doc_topic[N_TRAIN:], {k: k for k in range(K)}) < 0.5


def test_fitted_attributes(model):
    assert model.n_vocab_ == V + UNSEEN
    assert model.topic_word_.shape == (model.n_topics_, V + UNSEEN)
    np.testing.assert_allclose(model.topic_word_.sum(1), 1.0, rtol=1e-12)
    assert model.topic_share_.shape == (model.n_topics_,)
    np.testing.assert_allclose(model.topic_share_.sum(), 1.0, rtol=1e-12)
    assert np.all(np.diff(model.topic_share_) <= 0)             # numbered by decreasing share
    assert (model.topic_word_ > 0).all()                         # η-smoothed, never-seen words included


def test_transform_rows(model, corpus):
    theta = model.transform(corpus.docs[N_TRAIN:])
    assert theta.shape == (N_TEST, model.n_topics_) and theta.dtype == np.float64
    assert not np.isnan(theta).any()
    np.testing.assert_allclose(theta.sum(1), 1.0, rtol=1e-12)


def test_transform_is_bitwise_repeatable(model, corpus):
    """Same model, same documents: the same bits, alone or batched, in any order (online == offline)."""
    test = corpus.docs[N_TRAIN:N_TRAIN + 30]
    a = model.transform(test)
    assert np.array_equal(a, model.transform(test))
    assert np.array_equal(a, np.vstack([model.transform([d]) for d in test]))
    assert np.array_equal(a, model.transform(test[::-1])[::-1])


def test_bytes_round_trip_is_bitwise(model, corpus):
    test = corpus.docs[N_TRAIN:N_TRAIN + 30] + [np.empty(0, np.int64)]
    b = model.to_bytes()
    loaded = TopicModel.from_bytes(b)
    assert loaded.get_params() == model.get_params()
    for name in ("n_topics_", "n_vocab_"):
        assert getattr(loaded, name) == getattr(model, name)
    assert np.array_equal(loaded.topic_word_, model.topic_word_)
    assert np.array_equal(loaded.topic_share_, model.topic_share_)
    assert np.array_equal(loaded.transform(test), model.transform(test))
    assert loaded.to_bytes() == b


def test_same_seed_same_model(corpus, fitted):
    again = TopicModel(**CHOSEN).fit(corpus.docs[:N_TRAIN], V + UNSEEN)
    assert np.array_equal(again.topic_word_, fitted.topic_word_)
    assert np.array_equal(again.transform(corpus.docs[N_TRAIN:]), fitted.transform(corpus.docs[N_TRAIN:]))


def test_empty_and_unseen_documents_get_the_prior_mean(model, corpus):
    """No tokens (a black frame), or only never-seen words: no evidence, so ``topic_share_``."""
    docs = [np.empty(0, np.int64), [], np.array([V, V + 1, V + 2]), corpus.docs[N_TRAIN]]
    theta = model.transform(docs)
    for row in theta[:3]:
        assert np.array_equal(row, model.topic_share_)
    assert not np.array_equal(theta[3], model.topic_share_)
    assert np.array_equal(model.transform([[]]), model.topic_share_[None])


@pytest.mark.parametrize("doc, message", [
    (np.array([3, 900]), "document 1: token id 900 outside the vocabulary of 203"),
    (np.array([-1, 2]), "document 1: token id -1 outside the vocabulary of 203"),
    (np.array([1.0, 2.0]), "document 1: token ids must be integers, got dtype float64"),
    (np.array([["a"]]), r"document 1: expected a 1-D array of token ids, got shape \(1, 1\)"),
    (np.array(["1", "2"]), "document 1: token ids must be integers"),
])
def test_bad_documents_are_named(fitted, doc, message):
    good = np.array([0, 1, 2])
    with pytest.raises(ValueError, match=message):
        fitted.transform([good, doc])
    with pytest.raises(ValueError, match=message):
        TopicModel(**CHOSEN).fit([good, doc], V + UNSEEN)


def test_bad_corpus_and_params():
    with pytest.raises(ValueError, match="empty corpus"):
        TopicModel().fit([], 10)
    with pytest.raises(ValueError, match="all 2 documents are empty"):
        TopicModel().fit([[], np.empty(0, np.int64)], 10)
    with pytest.raises(ValueError, match="n_vocab must be an int"):
        TopicModel().fit([[1]], 0)
    with pytest.raises(ValueError, match="library must be one of"):
        TopicModel(library="mallet").fit([[1]], 10)
    with pytest.raises(ValueError, match="alpha must be a float > 0"):
        TopicModel(alpha=0).fit([[1]], 10)
    with pytest.raises(ValueError, match=r"min_topic_share must be a float in \[0, 1\)"):
        TopicModel(min_topic_share=1.0).fit([[1]], 10)
    with pytest.raises(ValueError, match="not a saved TopicModel"):
        TopicModel.from_bytes(b"not a model")


def test_not_fitted_raises():
    m = TopicModel()
    for call in (lambda: m.transform([[1]]), lambda: m.log_likelihood([[1, 2]]), m.to_bytes):
        with pytest.raises(NotFittedError):
            call()


def test_log_likelihood_needs_tokens_to_score(fitted):
    with pytest.raises(ValueError, match="at least one document with 2 tokens"):
        fitted.log_likelihood([[1], []])
