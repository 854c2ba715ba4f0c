"""Benchmark of the HDP topic model's backends on a corpus with planted topics; it chose the default.

K planted topics over a vocabulary of V words, each a peaked distribution on its own random 40
words (Dirichlet(1) weights, 2 % spread over the whole vocabulary); documents of Poisson(150)
tokens with Dirichlet(0.2) topic mixes (mostly one to three topics each). Every (library,
concentration) setting of the grid is fitted on the train documents by
:class:`stages.encode.topics.TopicModel` — the class the encode stage uses — and scored on:

* ``topics``: topics kept (``n_topics_``), and ``≥1%``: those with a global share of 1 % or more;
* ``recovery``: Hungarian matching of planted to learned topics on cosine similarity of their word
  distributions; the mean over the K planted topics (0 for one left unmatched, so merging two
  planted topics costs);
* ``doc acc``: on held-out documents, the share whose dominant inferred topic is matched to their
  dominant planted topic (``oracle``: the same with the true topics, θ by EM);
* ``ll/tok``: held-out per-token log-likelihood by document completion
  (:meth:`TopicModel.log_likelihood`; ``oracle``: the true topics);
* fit seconds, batch transform ms/doc, and one ~300-token document's latency (median of repeated
  ``transform([doc])`` calls, the online assessor's use).

Then the chosen setting's ``infer_iterations`` is swept (latency against quality), and a batch of
16,000 documents is timed.

    nice -n 10 .venv/bin/python -m benchmarks.hdp_recovery [--quick]

``--quick`` runs one setting per library on a smaller corpus (a smoke run). Runs in ≈ 3–4 min on 2
shared cores.

Chosen (:class:`TopicModel`'s defaults): tomotopy, alpha = 3, gamma = 1, eta = 0.01, 300 sweeps,
infer_iterations = 50, min_topic_share = 0.01. On this corpus tomotopy recovers every planted topic
(cosine ≥ 0.99, plus one or two ≈ 2 % topics that take the uniform background) where gensim's online
HDP merges two (7 topics, recovery ≈ 0.8) and scores ≈ 0.2 nats/token worse held out; the document
concentration matters (alpha = 0.1, tomotopy's default, is the worst tomotopy row; 3 and 10 are the
best, within 0.01 nats/token and 0.5 % doc accuracy of each other: 3, the smaller, keeps documents' mixes
sparser), gamma barely does; inference sweeps beyond ≈ 20 buy nothing measurable (tomotopy returns one
Gibbs sample either way), 50 leaves a margin at ≈ 0.7 ms for 300 tokens. min_topic_share = 0.01 drops
the live topics that hold only a few tokens (13 → 10 at alpha = 3) and changes no score.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

from stages.encode.topics import TopicModel


@dataclasses.dataclass(frozen=True)
class PlantedCorpus:
    """Documents drawn from known topics: ``docs[i]`` from mix ``doc_topic[i]`` over ``topic_word``."""

    docs: list            # of 1-D int64 arrays
    topic_word: np.ndarray  # (K, V), rows sum to 1
    doc_topic: np.ndarray   # (n_docs, K), rows sum to 1


def planted_corpus(seed: int = 0, n_topics: int = 8, n_vocab: int = 400, n_docs: int = 2500,
                   doc_len: int = 150, concentration: float = 0.2, words_per_topic: int = 40,
                   background: float = 0.02) -> PlantedCorpus:
    """A corpus with ``n_topics`` planted topics (module docstring).

    Parameters
    ----------
    seed : int
        Seeds everything; the topics depend only on (seed, n_topics, n_vocab, words_per_topic,
        background), so two calls differing in the documents share their topics.
    n_topics, n_vocab, n_docs : int
        K, V and the number of documents.
    doc_len : int
        Mean tokens per document (Poisson).
    concentration : float
        Symmetric Dirichlet concentration of the documents' topic mixes.
    words_per_topic : int
        Words each topic concentrates on (chosen at random, so topics can share some).
    background : float
        Probability mass each topic spreads uniformly over the whole vocabulary.
    """
    rng = np.random.default_rng(seed)
    phi = np.zeros((n_topics, n_vocab))
    for k in range(n_topics):
        w = rng.choice(n_vocab, words_per_topic, replace=False)
        phi[k, w] = rng.dirichlet(np.ones(words_per_topic))
    phi = (1 - background) * phi + background / n_vocab
    docs_rng = np.random.default_rng((seed, 1))
    theta = docs_rng.dirichlet(np.full(n_topics, concentration), n_docs)
    lengths = docs_rng.poisson(doc_len, n_docs)
    # inverse-CDF draws of every token at once: row k's CDF shifted by k, so one sorted array serves all rows
    flat = (np.cumsum(phi, axis=1) + np.arange(n_topics)[:, None]).ravel()
    docs = []
    for d in range(n_docs):
        z = docs_rng.choice(n_topics, lengths[d], p=theta[d])
        w = np.searchsorted(flat, z + docs_rng.random(lengths[d]), side="right") - z * n_vocab
        docs.append(np.clip(w, 0, n_vocab - 1).astype(np.int64))
    return PlantedCorpus(docs, phi, theta)


def match_topics(planted: np.ndarray, learned: np.ndarray) -> tuple[float, dict[int, int]]:
    """Hungarian matching on cosine similarity: (mean over planted topics, learned → planted index).

    A planted topic left unmatched (fewer learned topics than planted) counts 0 in the mean.
    """
    a = planted / np.linalg.norm(planted, axis=1, keepdims=True)
    b = learned / np.linalg.norm(learned, axis=1, keepdims=True)
    cos = a @ b.T
    r, c = linear_sum_assignment(-cos)
    return float(cos[r, c].sum() / len(planted)), {int(j): int(i) for i, j in zip(r, c)}


def dominant_accuracy(theta: np.ndarray, planted_theta: np.ndarray, to_planted: dict[int, int]) -> float:
    """Share of documents whose dominant inferred topic is matched to their dominant planted topic."""
    guess = np.array([to_planted.get(int(k), -1) for k in theta.argmax(1)])
    return float(np.mean(guess == planted_theta.argmax(1)))


def oracle(corpus: PlantedCorpus, docs, iterations: int = 200) -> tuple[np.ndarray, float]:
    """θ by EM under the true topics (all tokens), and the true topics' document-completion ll/token."""
    phi = corpus.topic_word

    def em(d):
        ids, counts = np.unique(d, return_counts=True)
        th = np.full(len(phi), 1.0 / len(phi))
        p = phi[:, ids]
        for _ in range(iterations):
            r = th[:, None] * p
            th = (r / r.sum(0) * counts).sum(1)
            th /= th.sum()
        return th

    theta = np.array([em(d) for d in docs])
    total = n = 0
    for d in docs:
        even, odd = d[0::2], d[1::2]
        total += np.log(em(even) @ phi[:, odd]).sum()
        n += odd.size
    return theta, total / n


def latency_ms(model: TopicModel, doc: np.ndarray, repeats: int = 200) -> float:
    """Median wall time of ``transform([doc])`` (ms)."""
    model.transform([doc])
    t = []
    for _ in range(repeats):
        s = time.perf_counter()
        model.transform([doc])
        t.append(time.perf_counter() - s)
    return 1e3 * float(np.median(t))


def evaluate(corpus: PlantedCorpus, n_train: int, params: dict, long_doc: np.ndarray) -> tuple[dict, TopicModel]:
    train, test = corpus.docs[:n_train], corpus.docs[n_train:]
    model = TopicModel(**params)
    t = time.perf_counter()
    model.fit(train, corpus.topic_word.shape[1])
    fit_s = time.perf_counter() - t
    t = time.perf_counter()
    theta = model.transform(test)
    batch_ms = 1e3 * (time.perf_counter() - t) / len(test)
    recovery, to_planted = match_topics(corpus.topic_word, model.topic_word_)
    row = {"topics": model.n_topics_, "≥1%": int((model.topic_share_ >= 0.01).sum()), "recovery": recovery,
           "doc acc": dominant_accuracy(theta, corpus.doc_topic[n_train:], to_planted),
           "ll/tok": model.log_likelihood(test), "fit s": fit_s, "ms/doc": batch_ms,
           "300-tok ms": latency_ms(model, long_doc)}
    return row, model


COLUMNS = ("topics", "≥1%", "recovery", "doc acc", "ll/tok", "fit s", "ms/doc", "300-tok ms")
FORMATS = {"topics": "{:>6d}", "≥1%": "{:>4d}", "recovery": "{:>8.3f}", "doc acc": "{:>7.3f}", "ll/tok": "{:>7.3f}",
           "fit s": "{:>6.1f}", "ms/doc": "{:>6.2f}", "300-tok ms": "{:>10.2f}"}


def print_row(label: str, row: dict) -> None:
    cells = [FORMATS[c].format(row[c]) if c in row else " " * len(FORMATS[c].format(0)) for c in COLUMNS]
    print(f"  {label:44s} " + " ".join(cells), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one setting per library, a smaller corpus")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("gensim").setLevel(logging.ERROR)   # its per-chunk "likelihood is decreasing!" floods the table
    K, V = 8, 400
    n_train, n_test = (600, 200) if args.quick else (2000, 500)
    corpus = planted_corpus(seed=0, n_topics=K, n_vocab=V, n_docs=n_train + n_test)
    test = corpus.docs[n_train:]
    long_doc = np.concatenate(test[:2])                 # ≈ 300 tokens
    tomotopy_grid = [(0.1, 1.0), (1.0, 1.0), (1.0, 0.1), (3.0, 1.0), (10.0, 1.0)]
    gensim_grid = [(1.0, 1.0), (1.0, 0.1), (3.0, 1.0)]
    if args.quick:
        tomotopy_grid, gensim_grid = tomotopy_grid[3:4], gensim_grid[:1]
    settings = [dict(library="tomotopy", alpha=a, gamma=g, iterations=300) for a, g in tomotopy_grid]
    # gensim: 40 online updates of 256 documents ≈ 5 passes over 2,000 (one pass, its default,
    # leaves the random initial topics mostly in place; 40 already takes ≈ 20 s).
    settings += [dict(library="gensim", alpha=a, gamma=g, iterations=40) for a, g in gensim_grid]

    print(f"HDP recovery benchmark: K = {K} planted topics, V = {V}, {n_train} train + {n_test} held-out "
          f"documents of ≈ 150 tokens, Dirichlet(0.2) mixes; eta = 0.01, infer_iterations = 100, "
          f"min_topic_share = 0")
    print(f"  {'setting':44s} " + " ".join(f"{c:>{len(FORMATS[c].format(0))}s}" for c in COLUMNS))
    o_theta, o_ll = oracle(corpus, test)
    print_row("oracle (true topics)", {"topics": K, "≥1%": K, "recovery": 1.0,
                                       "doc acc": dominant_accuracy(o_theta, corpus.doc_topic[n_train:],
                                                                    {k: k for k in range(K)}),
                                       "ll/tok": o_ll})
    models = {}
    for s in settings:
        label = f"{s['library']} alpha={s['alpha']:g} gamma={s['gamma']:g} iter={s['iterations']}"
        row, model = evaluate(corpus, n_train, dict(s, eta=0.01, infer_iterations=100, min_topic_share=0.0, seed=0),
                              long_doc)
        models[label] = model
        print_row(label, row)

    chosen = dict(library="tomotopy", alpha=3.0, gamma=1.0, iterations=300)
    label = f"{chosen['library']} alpha={chosen['alpha']:g} gamma={chosen['gamma']:g} iter={chosen['iterations']}"
    model = models[label]
    print(f"\n{label}: infer_iterations (held-out documents; the model is not refitted)")
    _, to_planted = match_topics(corpus.topic_word, model.topic_word_)
    for it in (100, 50, 20, 10):
        model.set_params(infer_iterations=it)
        t = time.perf_counter()
        theta = model.transform(test)
        batch_ms = 1e3 * (time.perf_counter() - t) / len(test)
        acc = dominant_accuracy(theta, corpus.doc_topic[n_train:], to_planted)
        print_row(f"  infer_iterations={it}", {"doc acc": acc, "ll/tok": model.log_likelihood(test),
                                               "ms/doc": batch_ms, "300-tok ms": latency_ms(model, long_doc)})
    # the chosen default: tiny topics (a few tokens each) dropped, fewer inference sweeps
    m = TopicModel(**dict(chosen, eta=0.01, seed=0, min_topic_share=0.01, infer_iterations=50))
    row, _ = evaluate(corpus, n_train, m.get_params(), long_doc)
    print_row("  min_topic_share=0.01, infer_iterations=50", row)
    n_batch = 2000 if args.quick else 16_000
    batch = [test[i % len(test)] for i in range(n_batch)]
    model.set_params(infer_iterations=50)
    t = time.perf_counter()
    model.transform(batch)
    print(f"\nbatch transform of {n_batch} documents (≈ 150 tokens, infer_iterations=50): "
          f"{time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()
