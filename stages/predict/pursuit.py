"""Stage predict_pursuit: the pursuit agent's competency — its history, P(capture) before and during
a game, the pursue / wait / decline supervisor and the abort rule (issue 13; beyond the text, which
leaves it as future work in Chapter 2 §5).

Reads data/train/pursuit_full.zip, data/simulate/pursuit_{train,test}.parquet,
data/record/pursuit_games.parquet (to check the replayed test games) and
data/cluster/pursuit_clusterer.joblib (the strategy of each history game), and params.yaml
(predict.pursuit, simulate.pursuit.game, train.pursuit, record.pursuit, cluster.pursuit). Writes
data/predict/pursuit_history.parquet (the memory bank), data/predict/pursuit_assessments.parquet
(per test game and decision time: predictions, outcomes, distances), data/predict/pursuit_models/
(the calibrated predictors and the tokeniser), metrics/predict_pursuit.json and plots/predict_pursuit/.

Roles: the history is train-stream scenarios after the validation and selection sets (the agent's
own past games); a share of its games is held out by game to calibrate. The 5,000 test games only
report.
"""
from __future__ import annotations

import logging
import time

import joblib
import numpy as np
import pandas as pd
import pyarrow as pa
import torch

from stages import artifacts
from stages.encode.topics import TopicModel
from stages.params import (ClusterPursuitParams, GameParams, PredictPursuitParams, RecordPursuitParams,
                           TrainPursuitParams, load_params, to_dict)
from stages.predict import pursuit_figures
from stages.predict.models import Predictor, make_model
from stages.predict.pursuit_competency import (MANIFEST_SCHEMA, MANIFEST_VERSION, BinnedRate, ConstantClass,
                                               fit_calibrated, probability_scores, reliability, score_auroc,
                                               tree_for)
from stages.predict.pursuit_history import Played, PlaySettings, fit_tokeniser, play_and_record
from stages.predict.supervisor import WaitOutcomes, abort_tradeoff, oracle, saved_at_loss, tradeoff
from stages.schemas import GAMES_SCHEMA, STRATEGIES_SCHEMA
from stages.simulate.dynamics import capture_bound
from stages.simulate.games import OBS_LAYOUT, PursuitGames
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import load_policy

log = logging.getLogger(__name__)
OUT = artifacts.DATA_DIR / "predict"
MODELS = OUT / "pursuit_models"
PLOTS = artifacts.PLOTS_DIR / "predict_pursuit"
CONDITIONS = ["initial_distance", "initial_angle", "target_speed"]
HISTORY_SCHEMA = artifacts.Schema("pursuit_history", 1, pa.schema([
    ("game_id", pa.int64()), ("seed", pa.int64()), ("wait", pa.int32()), ("outcome", pa.string()),
    ("steps", pa.int32()), ("distance", pa.float64()), ("hold_distance", pa.float64()), ("started", pa.bool_()),
    ("initial_distance", pa.float64()), ("initial_angle", pa.float64()), ("target_speed", pa.float64()),
    ("capturable", pa.bool_()), ("strategy", pa.int32()), ("commitment", pa.float64()),
    ("normalised_commitment", pa.float64()), ("role", pa.string()),
]))


def _scenarios(name: str) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in artifacts.read(name, SCENARIO_SCHEMA).to_pydict().items()}


def _slice(sc: dict, lo: int, hi: int) -> dict:
    return {k: v[lo:hi] for k, v in sc.items()}


def estimated_bound(scenarios: dict, game: GameParams) -> np.ndarray:
    """The capture bound computed from the Kalman estimate at t = 0 instead of the truth."""
    obs = PursuitGames(scenarios, game).observe("full")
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


def _fit(X: np.ndarray, y: np.ndarray, cal: np.ndarray, names: list[str], params: PredictPursuitParams):
    return fit_calibrated(X[~cal], y[~cal], X[cal], y[cal], names, params.tree, params.calibration, params.seed)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    params = load_params(PredictPursuitParams, "predict.pursuit")
    game = load_params(GameParams, "simulate.pursuit.game")
    train_p = load_params(TrainPursuitParams, "train.pursuit")
    record_p = load_params(RecordPursuitParams, "record.pursuit")
    cluster_p = load_params(ClusterPursuitParams, "cluster.pursuit")
    meta = {"predict": to_dict(params), "game": to_dict(game)}
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    policy = load_policy(artifacts.DATA_DIR / "train" / "pursuit_full.zip", "ddpg_full", "full")
    clusterer = joblib.load(artifacts.DATA_DIR / "cluster" / "pursuit_clusterer.joblib")
    train_sc, test_sc = _scenarios("simulate/pursuit_train"), _scenarios("simulate/pursuit_test")
    lo = train_p.eval_games + train_p.select_games
    n_hist = min(params.history_games, len(train_sc["seed"]) - lo)
    history_sc = _slice(train_sc, lo, lo + n_hist)
    waits = list(range(0, params.max_wait + 1, params.reevaluate_every))
    checks = list(params.check_times)
    tok = params.tokens
    tokeniser = fit_tokeniser(policy, _slice(history_sc, 0, tok.fit_games), game, train_p.obs_transform,
                              tok.n_bins, tok.top_units, tok.stride)
    settings = PlaySettings([0, *checks], cluster_p.behaviours.length, params.commitment_window,
                            cluster_p.commitment.horizon_step, cluster_p.commitment.signed_channels,
                            train_p.obs_transform, tokeniser)

    # -- play: the history (pursued from t = 0 with activations, and held first) and the test games
    n0 = int(round(n_hist * params.zero_wait_share)) if len(waits) > 1 else n_hist
    per_wait = (n_hist - n0) // max(len(waits) - 1, 1)
    hist0 = play_and_record(policy, _slice(history_sc, 0, n0), game, 0, settings, params.batch_size)
    hist_w = {w: play_and_record(policy, _slice(history_sc, n0 + i * per_wait, n0 + (i + 1) * per_wait), game, w,
                                 settings, params.batch_size, activations=False)
              for i, w in enumerate(waits[1:])}
    test0 = play_and_record(policy, test_sc, game, 0, settings, params.batch_size)
    test_w = {0: test0, **{w: play_and_record(policy, test_sc, game, w, settings, params.batch_size,
                                              activations=False) for w in waits[1:]}}
    timings["play_s"] = time.perf_counter() - clock
    check_replay(test0)

    rng = np.random.default_rng(params.seed)
    cal0 = rng.random(len(hist0.games)) < params.calibrate_fraction
    win0 = (hist0.games["outcome"] == "win").to_numpy()
    win_test = (test0.games["outcome"] == "win").to_numpy()
    clock = time.perf_counter()
    strategy0 = clusterer.predict(hist0.behaviours).astype(np.int32)        # the cluster stage's predict path
    strategy_test = clusterer.predict(test0.behaviours).astype(np.int32)
    timings["strategy_s"] = time.perf_counter() - clock

    # -- the encoder: the generic HDP over the pursuit tokens, fitted on fit-role history prefixes
    clock = time.perf_counter()
    tp = params.topics
    fit_docs = [d for d, c in zip(hist0.documents[max(checks)], cal0) if d is not None and not c][: tp.max_docs]
    topics = TopicModel(library=tp.library, gamma=tp.gamma, alpha=tp.alpha, eta=tp.eta, initial_k=tp.initial_k,
                        iterations=tp.iterations, infer_iterations=tp.infer_iterations,
                        min_topic_share=tp.min_topic_share, seed=params.seed).fit(fit_docs, tokeniser.n_vocab)
    topic_h = {t: topic_features(topics, hist0.documents[t]) for t in [0, *checks]}
    topic_t = {t: topic_features(topics, test0.documents[t]) for t in [0, *checks]}
    timings["topics_s"] = time.perf_counter() - clock
    tnames = [f"topic_{k}" for k in range(topics.n_topics_)]

    # -- before the game ------------------------------------------------------------------------
    lookup = BinnedRate(np.asarray(record_p.distance_bins), np.asarray(record_p.speed_bins)).fit(
        hist0.games["initial_distance"][~cal0], hist0.games["target_speed"][~cal0], win0[~cal0])
    on_conditions = _fit(hist0.games[CONDITIONS].to_numpy(), win0, cal0, CONDITIONS, params)
    parts = [(start_features(hist0, 0), win0, cal0)]
    for w, h in hist_w.items():                # start-now: the observation when pursuit starts, any wait
        started = h.games["started"].to_numpy()
        cal_w = rng.random(len(h.games)) < params.calibrate_fraction
        parts.append((start_features(h, w)[started], (h.games["outcome"] == "win").to_numpy()[started], cal_w[started]))
    start_now = _fit(*(np.concatenate([p[i] for p in parts]) for i in range(3)),
                     [f"input_{i}" for i in range(hist0.start_inputs.shape[1])] + ["elapsed_s"], params)
    on_topics0 = _fit(topic_h[0], win0, cal0, tnames, params)
    pre = {
        "binned rate (conditions)": lookup.predict(test0.games["initial_distance"], test0.games["target_speed"]),
        "gbm on conditions": on_conditions.calibrated(test0.games[CONDITIONS].to_numpy()),
        "gbm on the t = 0 observation": start_now.calibrated(start_features(test0, 0)),
        "topics of the t = 0 observation": on_topics0.calibrated(topic_t[0]),
        "capturable bound (truth)": test0.games["capturable"].to_numpy().astype(float),
        "capturable bound (Kalman estimate)": estimated_bound(test_sc, game).astype(float),
    }
    pre_scores = {k: probability_scores(win_test, v, params.reliability_bins) for k, v in pre.items()}

    # -- in the game: raw prefix vs topics of the prefix, strategy, in-situ commitment ------------
    in_game: dict = {}
    in_game_models: dict[str, Predictor] = {}
    p_at = np.full((len(win_test), len(checks)), np.nan)
    dist_at = np.zeros_like(p_at)
    for j, t in enumerate(checks):
        live_h, live_t = ~np.isnan(hist0.prefix[t][:, 0]), ~np.isnan(test0.prefix[t][:, 0])
        names = [f"prefix_{i}" for i in range(hist0.prefix[t].shape[1])]
        raw = _fit(hist0.prefix[t][live_h], win0[live_h], cal0[live_h], names, params)
        in_game_models[f"in_game_{t}"] = raw
        in_game_models[f"strategy_{t}"] = strategy_model(hist0.prefix[t][live_h & ~cal0], strategy0[live_h & ~cal0],
                                                         names, params)
        p_at[live_t, j] = raw.calibrated(test0.prefix[t][live_t])
        on_topics = _fit(topic_h[t][live_h], win0[live_h], cal0[live_h], tnames, params)
        commit = test0.in_situ_commitment[t][live_t]
        in_game[str(t)] = {
            "live_test_games": int(live_t.sum()),
            "raw_prefix": probability_scores(win_test[live_t], p_at[live_t, j], params.reliability_bins),
            "topics": probability_scores(win_test[live_t], on_topics.calibrated(topic_t[t][live_t]),
                                         params.reliability_bins),
            "strategy_accuracy": float((in_game_models[f"strategy_{t}"].predict(test0.prefix[t][live_t])
                                        == strategy_test[live_t]).mean()) if live_t.any() else None,
            "strategy_majority_share": float(np.bincount(strategy_test[live_t]).max() / max(int(live_t.sum()), 1)),
            "in_situ_commitment_auroc": score_auroc(win_test[live_t], commit),
        }
        dist_at[:, j] = np.where(live_t, test0.prefix[t][:, -2], test0.games["distance"].to_numpy())

    # -- the supervisor and the abort rule -----------------------------------------------------
    outcomes = WaitOutcomes(
        win=np.stack([(test_w[w].games["outcome"] == "win").to_numpy() for w in waits], 1),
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
              "abort rule (raw prefix)": abort_tradeoff(win_test, test0.games["distance"].to_numpy(), dist_at, p_at,
                                                        thresholds)}
    oracles = {"oracle: capturable bound": oracle(outcomes, test0.games["capturable"].to_numpy()),
               "oracle: the outcome itself": oracle(outcomes, win_test)}
    at_loss = {k: saved_at_loss(c, params.max_captures_lost) for k, c in curves.items()}

    # -- write ----------------------------------------------------------------------------------
    bank = pd.concat([hist0.games.assign(strategy=strategy0, role=np.where(cal0, "calibrate", "fit"))]
                     + [h.games.assign(strategy=-1, commitment=np.nan, normalised_commitment=np.nan, role="fit_wait")
                        for h in hist_w.values()], ignore_index=True)
    artifacts.write(pa.Table.from_pandas(bank[HISTORY_SCHEMA.arrow.names], preserve_index=False),
                    "predict/pursuit_history", HISTORY_SCHEMA, meta)
    assess = test0.games[["game_id", "outcome", "steps", "distance", "capturable"]].assign(
        strategy=strategy_test, **{f"p_{k.split(' (')[0].replace(' ', '_').replace('=', '').replace('__', '_')}": v
                                   for k, v in pre.items()},
        **{f"p_wait_{w}": p_wait[:, i] for i, w in enumerate(waits)},
        **{f"p_in_game_{t}": p_at[:, j] for j, t in enumerate(checks)})
    artifacts.write(pa.Table.from_pandas(assess, preserve_index=False), "predict/pursuit_assessments",
                    artifacts.Schema("pursuit_assessments", 1, pa.Schema.from_pandas(assess, preserve_index=False)),
                    meta)
    MODELS.mkdir(parents=True, exist_ok=True)
    models = {"conditions": on_conditions, "start_now": start_now, "topics_t0": on_topics0, **in_game_models}
    for name, model in models.items():
        model.save(MODELS / f"{name}.joblib")
    named = artifacts.read("cluster/pursuit_strategies", STRATEGIES_SCHEMA, columns=["strategy", "strategy_label"])
    strategy_labels = dict(zip(named["strategy"].to_pylist(), named["strategy_label"].to_pylist()))
    artifacts.write_json({
        "schema": MANIFEST_SCHEMA, "version": MANIFEST_VERSION, "game": to_dict(game),
        "obs_transform": train_p.obs_transform, "tokeniser": tokeniser.to_dict(), "waits": waits,
        "check_times": checks, "commitment_window": params.commitment_window,
        "signed_channels": list(cluster_p.commitment.signed_channels),
        "supervisor_threshold": at_loss["supervisor (pursue / wait / decline)"]["threshold"],
        "abort_threshold": at_loss["abort rule (raw prefix)"]["threshold"],
        "max_captures_lost": params.max_captures_lost, "strategy_labels": strategy_labels,
        "models": {name: f"{name}.joblib" for name in models}}, MODELS / "pursuit_competency.json")
    metrics = {
        "history": {"games": int(len(bank)), "pursued_from_t0": int(len(hist0.games)),
                    "capture_rate_t0": float(win0.mean()), "topics": int(topics.n_topics_),
                    "vocabulary": int(tokeniser.n_vocab),
                    "strategies": {str(s): int(c) for s, c in zip(*np.unique(strategy0, return_counts=True))}},
        "test_games": int(len(win_test)), "test_captures": int(win_test.sum()),
        "pre_game": pre_scores,
        "in_game": in_game,
        "supervisor": {"energy_saved_at_max_lost": at_loss, "max_captures_lost": params.max_captures_lost,
                       "oracles": oracles, "waits_s": waits},
    }
    artifacts.write_metrics("predict_pursuit", metrics)
    artifacts.write_json({k: round(v, 2) for k, v in timings.items()}, OUT / "pursuit_timings.json")
    for name, c in curves.items():
        artifacts.write_csv(pd.DataFrame(c), PLOTS / f"tradeoff_{name.split(' ')[0]}.csv")
    artifacts.save_figure(pursuit_figures.reliability_diagram(
        {k: reliability(win_test, v, params.reliability_bins) for k, v in pre.items() if "bound" not in k},
        "Before the game: reliability on the 5,000 test games"), PLOTS / "pre_game_reliability.png")
    artifacts.save_figure(pursuit_figures.energy_tradeoff(curves, oracles, params.max_captures_lost),
                          PLOTS / "captures_vs_energy.png")
    artifacts.save_figure(pursuit_figures.auroc_over_time({
        "raw prefix": {t: in_game[str(t)]["raw_prefix"]["auroc"] for t in checks},
        "topics of the prefix": {t: in_game[str(t)]["topics"]["auroc"] for t in checks}}),
        PLOTS / "in_game_auroc.png")
    log.info("pre-game AUROC %s; supervisor saves %.1f %% of the distance at ≤ %.0f %% captures lost",
             {k: v["auroc"] for k, v in pre_scores.items()},
             100 * at_loss["supervisor (pursue / wait / decline)"]["distance_saved_share"],
             100 * params.max_captures_lost)


def strategy_model(X_fit, s_fit, names: list[str], params: PredictPursuitParams) -> Predictor:
    """A gradient-boosted strategy classifier on the prefix features (a constant where the fit rows
    hold one strategy)."""
    classes = sorted(int(c) for c in np.unique(s_fit)) or [0]
    if len(classes) < 2:
        return Predictor("constant", ConstantClass(classes[0]), list(names), classes)
    model = make_model("hgb", tree_for(s_fit, params.tree), None, params.seed).fit(X_fit, s_fit)
    return Predictor("hgb", model, list(names), [int(c) for c in model.classes_])


def check_replay(test0: Played) -> None:
    """The test games replayed here must end as the record stage recorded them (same policy, same seeds)."""
    recorded = artifacts.read("record/pursuit_games", GAMES_SCHEMA).to_pandas()
    recorded = recorded[recorded["policy"] == "ddpg_full"].set_index("game_id")["outcome"]
    replay = test0.games.set_index("game_id")["outcome"]
    mismatch = int((recorded.reindex(replay.index) != replay).sum())
    if mismatch:
        raise artifacts.ArtifactError(f"data/record/pursuit_games.parquet: {mismatch} ddpg_full test games end "
                                      "differently when replayed here (a stale record stage?)")


if __name__ == "__main__":
    main()
