"""predict_pursuit's predictors of P(capture): before the game (conditions, the t = 0 observation, its
topics, the capture bound) and during it (the raw prefix, its topics, the strategy, in-situ commitment),
then the supervisor and the abort rule built on them.

Roles: every model is fitted on the history's ``fit`` games and calibrated on its ``cal`` games (a
seeded share, by game); the test games only report."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.encode.topics import TopicModel
from stages.params import GameParams, PredictPursuitParams, RecordPursuitParams
from stages.predict.models import Predictor, make_model
from stages.predict.pursuit.competency import (BinnedRate, ConstantClass, fit_calibrated, probability_scores,
                                               score_auroc, tree_for)
from stages.predict.pursuit.history import Played
from stages.predict.pursuit.plays import CONDITIONS, Plays, observe_full, wins
from stages.predict.pursuit.supervisor import WaitOutcomes, abort_tradeoff, oracle, saved_at_loss, tradeoff
from stages.simulate.dynamics import capture_bound
from stages.simulate.games import OBS_LAYOUT


def estimated_bound(scenarios: dict, game: GameParams) -> np.ndarray:
    """The capture bound computed from the Kalman estimate at t = 0 instead of the truth."""
    obs = observe_full(scenarios, game)
    lay = OBS_LAYOUT["full"]
    target, pursuer = obs[:, lay.target], obs[:, lay.pursuer]
    return ~np.isnan(capture_bound(pursuer[:, :2], target[:, :2], target[:, 2:], game))


def start_features(played: Played, wait: int) -> np.ndarray:
    """The start-now features: the observation when pursuit starts, and how long the game has run."""
    return np.c_[played.start_inputs, np.full(len(played.start_inputs), float(wait))]


def topic_features(topics: TopicModel, docs: list) -> np.ndarray:
    """Topic mixes of the documents (NaN rows for games already over)."""
    out = np.full((len(docs), topics.n_topics_), np.nan)
    live = [i for i, d in enumerate(docs) if d is not None]
    if live:
        out[live] = topics.transform([docs[i] for i in live])
    return out


def fit_on_history(X: np.ndarray, y: np.ndarray, cal: np.ndarray, names: list[str], params: PredictPursuitParams):
    """A calibrated gradient-boosted model: fitted on the rows not in ``cal``, calibrated on ``cal``."""
    return fit_calibrated(X[~cal], y[~cal], X[cal], y[cal], names, params.tree, params.calibration, params.seed)


def strategy_model(X_fit, s_fit, names: list[str], params: PredictPursuitParams) -> Predictor:
    """A gradient-boosted strategy classifier on the prefix features (a constant where the fit rows
    hold one strategy)."""
    classes = sorted(int(c) for c in np.unique(s_fit)) or [0]
    if len(classes) < 2:
        return Predictor("constant", ConstantClass(classes[0]), list(names), classes)
    model = make_model("hgb", tree_for(s_fit, params.tree), None, params.seed).fit(X_fit, s_fit)
    return Predictor("hgb", model, list(names), [int(c) for c in model.classes_])


@dataclass
class Topics:
    """The generic HDP over the pursuit tokens and the topic mix of every history / test prefix."""

    model: TopicModel
    history: dict[int, np.ndarray]     # check time -> (history games × topics)
    test: dict[int, np.ndarray]

    @property
    def names(self) -> list[str]:
        return [f"topic_{k}" for k in range(self.model.n_topics_)]


def fit_topics(plays: Plays, cal0: np.ndarray, times: list[int], n_vocab: int,
               params: PredictPursuitParams) -> Topics:
    """The encoder's topic model fitted on ``fit`` history prefixes (those at the last check time, not
    in ``cal0``), then every prefix's topics."""
    tp = params.topics
    fit_docs = [d for d, c in zip(plays.hist0.documents[max(times)], cal0) if d is not None and not c][: tp.max_docs]
    model = TopicModel(library=tp.library, gamma=tp.gamma, alpha=tp.alpha, eta=tp.eta, initial_k=tp.initial_k,
                       iterations=tp.iterations, infer_iterations=tp.infer_iterations,
                       min_topic_share=tp.min_topic_share, seed=params.seed).fit(fit_docs, n_vocab)
    return Topics(model, {t: topic_features(model, plays.hist0.documents[t]) for t in [0, *times]},
                  {t: topic_features(model, plays.test0.documents[t]) for t in [0, *times]})


@dataclass
class PreGame:
    models: dict[str, Predictor]        # conditions, start_now, topics_t0
    predictions: dict[str, np.ndarray]  # by name: P(capture) of every test game
    scores: dict[str, dict]


def pre_game(plays: Plays, topics: Topics, cal0: np.ndarray, test_sc: dict, game: GameParams,
             record_p: RecordPursuitParams, params: PredictPursuitParams, rng: np.random.Generator) -> PreGame:
    """P(capture) before the game, from each source; ``rng`` draws the calibrate games of each wait."""
    hist0, test0 = plays.hist0, plays.test0
    win0, win_test = wins(hist0), wins(test0)
    lookup = BinnedRate(np.asarray(record_p.distance_bins), np.asarray(record_p.speed_bins)).fit(
        hist0.games["initial_distance"][~cal0], hist0.games["target_speed"][~cal0], win0[~cal0])
    on_conditions = fit_on_history(hist0.games[CONDITIONS].to_numpy(), win0, cal0, CONDITIONS, params)
    parts = [(start_features(hist0, 0), win0, cal0)]
    for w, h in plays.hist_w.items():          # start-now: the observation when pursuit starts, any wait
        started = h.games["started"].to_numpy()
        cal_w = rng.random(len(h.games)) < params.calibrate_fraction
        parts.append((start_features(h, w)[started], wins(h)[started], cal_w[started]))
    start_now = fit_on_history(*(np.concatenate([p[i] for p in parts]) for i in range(3)),
                               [f"input_{i}" for i in range(hist0.start_inputs.shape[1])] + ["elapsed_s"], params)
    on_topics0 = fit_on_history(topics.history[0], win0, cal0, topics.names, params)
    pre = {
        "binned rate (conditions)": lookup.predict(test0.games["initial_distance"], test0.games["target_speed"]),
        "gbm on conditions": on_conditions.calibrated(test0.games[CONDITIONS].to_numpy()),
        "gbm on the t = 0 observation": start_now.calibrated(start_features(test0, 0)),
        "topics of the t = 0 observation": on_topics0.calibrated(topics.test[0]),
        "capturable bound (truth)": test0.games["capturable"].to_numpy().astype(float),
        "capturable bound (Kalman estimate)": estimated_bound(test_sc, game).astype(float),
    }
    scores = {k: probability_scores(win_test, v, params.reliability_bins) for k, v in pre.items()}
    return PreGame({"conditions": on_conditions, "start_now": start_now, "topics_t0": on_topics0}, pre, scores)


@dataclass
class InGame:
    models: dict[str, Predictor]        # in_game_<t>, strategy_<t>
    p_at: np.ndarray                    # (test games × check times) P(capture) from the raw prefix
    distance_at: np.ndarray             # (test games × check times) distance travelled by then (or in all)
    metrics: dict[str, dict]


def in_game(plays: Plays, topics: Topics, cal0: np.ndarray, strategy0: np.ndarray, strategy_test: np.ndarray,
            checks: list[int], params: PredictPursuitParams) -> InGame:
    """At each check time: the raw prefix vs the topics of the prefix, the strategy, in-situ commitment."""
    hist0, test0 = plays.hist0, plays.test0
    win0, win_test = wins(hist0), wins(test0)
    metrics, models = {}, {}
    p_at = np.full((len(win_test), len(checks)), np.nan)
    dist_at = np.zeros_like(p_at)
    for j, t in enumerate(checks):
        live_h, live_t = ~np.isnan(hist0.prefix[t][:, 0]), ~np.isnan(test0.prefix[t][:, 0])
        names = [f"prefix_{i}" for i in range(hist0.prefix[t].shape[1])]
        raw = fit_on_history(hist0.prefix[t][live_h], win0[live_h], cal0[live_h], names, params)
        models[f"in_game_{t}"] = raw
        models[f"strategy_{t}"] = strategy_model(hist0.prefix[t][live_h & ~cal0], strategy0[live_h & ~cal0],
                                                 names, params)
        p_at[live_t, j] = raw.calibrated(test0.prefix[t][live_t])
        on_topics = fit_on_history(topics.history[t][live_h], win0[live_h], cal0[live_h], topics.names, params)
        metrics[str(t)] = {
            "live_test_games": int(live_t.sum()),
            "raw_prefix": probability_scores(win_test[live_t], p_at[live_t, j], params.reliability_bins),
            "topics": probability_scores(win_test[live_t], on_topics.calibrated(topics.test[t][live_t]),
                                         params.reliability_bins),
            "strategy_accuracy": float((models[f"strategy_{t}"].predict(test0.prefix[t][live_t])
                                        == strategy_test[live_t]).mean()) if live_t.any() else None,
            "strategy_majority_share": float(np.bincount(strategy_test[live_t]).max() / max(int(live_t.sum()), 1)),
            "in_situ_commitment_auroc": score_auroc(win_test[live_t], test0.in_situ_commitment[t][live_t]),
        }
        dist_at[:, j] = np.where(live_t, test0.prefix[t][:, -2], test0.games["distance"].to_numpy())
    return InGame(models, p_at, dist_at, metrics)


@dataclass
class Supervision:
    p_wait: np.ndarray                  # (test games × waits) P(capture) if pursuit starts at each wait
    curves: dict[str, dict]             # captures vs distance over thresholds, per rule
    oracles: dict[str, dict]
    at_loss: dict[str, dict]            # each rule at the largest saving within max_captures_lost


def supervise_test_games(plays: Plays, start_now: Predictor, ig: InGame, params: PredictPursuitParams) -> Supervision:
    """The pursue / wait / decline supervisor, deciding at t = 0 only, and the abort rule, on the test games."""
    test_w, waits, test0 = plays.test_w, plays.waits, plays.test0
    win_test = wins(test0)
    outcomes = WaitOutcomes(
        win=np.stack([wins(test_w[w]) for w in waits], 1),
        distance=np.stack([test_w[w].games["distance"].to_numpy() for w in waits], 1),
        hold_distance=np.stack([test_w[w].games["hold_distance"].to_numpy() for w in waits], 1),
        ended_in_hold=np.stack([~test_w[w].games["started"].to_numpy() for w in waits], 1))
    p_wait = np.stack([np.nan_to_num(start_now.calibrated(np.nan_to_num(start_features(test_w[w], w))), nan=0.0)
                       for w in waits], 1)
    thresholds = np.linspace(0, 1, params.thresholds)
    curves = {"supervisor (pursue / wait / decline)": tradeoff(outcomes, p_wait, thresholds),
              "decide at t = 0 only": tradeoff(WaitOutcomes(     # pursue or decline at once, no waiting
                  outcomes.win[:, :1], outcomes.distance[:, :1], np.zeros((len(win_test), 1)),
                  outcomes.ended_in_hold[:, :1]), p_wait[:, :1], thresholds),
              "abort rule (raw prefix)": abort_tradeoff(win_test, test0.games["distance"].to_numpy(), ig.distance_at,
                                                        ig.p_at, thresholds)}
    oracles = {"oracle: capturable bound": oracle(outcomes, test0.games["capturable"].to_numpy()),
               "oracle: the outcome itself": oracle(outcomes, win_test)}
    return Supervision(p_wait, curves, oracles,
                       {k: saved_at_loss(c, params.max_captures_lost) for k, c in curves.items()})
