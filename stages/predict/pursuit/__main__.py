"""Stage predict_pursuit: the pursuit agent's competency — its history, P(capture) before and during
a game, the pursue / wait / decline supervisor and the abort rule (issue 13; beyond the text, which
leaves it as future work in Chapter 2 §5).

    python -m stages.predict.pursuit

Reads data/train/pursuit_full.zip, data/simulate/pursuit_{train,test}.parquet,
data/record/pursuit_games.parquet (to check the replayed test games) and
data/cluster/pursuit_clusterer.joblib (the strategy of each history game), and params.yaml
(predict.pursuit, simulate.pursuit.game, train.pursuit, record.pursuit, cluster.pursuit). Writes
data/predict/pursuit_history.parquet (the memory bank), data/predict/pursuit_assessments.parquet
(per test game and decision time: predictions, outcomes, distances), data/predict/pursuit_models/
(the calibrated predictors and the tokeniser), metrics/predict_pursuit.json and plots/predict_pursuit/.

Roles: the history is train-stream scenarios after the validation and selection sets (the agent's
own past games); a share of its games (``cal0``) is held out by game to calibrate. The 5,000 test
games only report.
"""
from __future__ import annotations

import logging

import joblib
import numpy as np
import torch

from stages import artifacts
from stages.params import (ClusterPursuitParams, GameParams, PredictPursuitParams, RecordPursuitParams,
                           TrainPursuitParams, load_params, to_dict)
from stages.predict.pursuit import outputs, plays as pl, predictors
from stages.predict.pursuit.history import PlaySettings, fit_tokeniser
from stages.timing import timed
from stages.train.ddpg import load_policy

log = logging.getLogger(__name__)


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
    policy = load_policy(artifacts.DATA_DIR / "train" / "pursuit_full.zip", "ddpg_full", "full")
    clusterer = joblib.load(artifacts.DATA_DIR / "cluster" / "pursuit_clusterer.joblib")
    history_sc = pl.history_scenarios(pl.read_scenarios("simulate/pursuit_train"), train_p, params.history_games)
    test_sc = pl.read_scenarios("simulate/pursuit_test")
    checks, tok = list(params.check_times), params.tokens
    tokeniser = fit_tokeniser(policy, pl.take(history_sc, 0, tok.fit_games), game, train_p.obs_transform,
                              tok.n_bins, tok.top_units, tok.stride)
    settings = PlaySettings([0, *checks], cluster_p.behaviours.length, params.commitment_window,
                            cluster_p.commitment.horizon_step, cluster_p.commitment.signed_channels,
                            train_p.obs_transform, tokeniser)
    with timed(timings, "play_s"):
        plays = pl.play_all(policy, history_sc, test_sc, game, settings, params)
    pl.check_replay(plays.test0)

    rng = np.random.default_rng(params.seed)          # draws, in order: cal0, then each wait's calibrate games
    cal0 = rng.random(len(plays.hist0.games)) < params.calibrate_fraction
    with timed(timings, "strategy_s"):                # the cluster stage's predict path
        strategy0 = clusterer.predict(plays.hist0.behaviours).astype(np.int32)
        strategy_test = clusterer.predict(plays.test0.behaviours).astype(np.int32)
    with timed(timings, "topics_s"):
        topics = predictors.fit_topics(plays, cal0, checks, tokeniser.n_vocab, params)
    pre = predictors.pre_game(plays, topics, cal0, test_sc, game, record_p, params, rng)
    ig = predictors.in_game(plays, topics, cal0, strategy0, strategy_test, checks, params)
    sup = predictors.supervise_test_games(plays, pre.models["start_now"], ig, params)

    bank = outputs.write_history(plays, strategy0, cal0, meta)
    outputs.write_assessments(plays, strategy_test, pre, sup, ig, checks, meta)
    outputs.save_models({**pre.models, **ig.models}, {
        "game": to_dict(game), "obs_transform": train_p.obs_transform, "tokeniser": tokeniser.to_dict(),
        "waits": plays.waits, "check_times": checks, "commitment_window": params.commitment_window,
        "signed_channels": list(cluster_p.commitment.signed_channels),
        "supervisor_threshold": sup.at_loss["supervisor (pursue / wait / decline)"]["threshold"],
        "abort_threshold": sup.at_loss["abort rule (raw prefix)"]["threshold"],
        "max_captures_lost": params.max_captures_lost})
    win0, win_test = pl.wins(plays.hist0), pl.wins(plays.test0)
    artifacts.write_metrics("predict_pursuit", {
        "history": {"games": int(len(bank)), "pursued_from_t0": int(len(plays.hist0.games)),
                    "capture_rate_t0": float(win0.mean()), "topics": int(topics.model.n_topics_),
                    "vocabulary": int(tokeniser.n_vocab),
                    "strategies": {str(s): int(c) for s, c in zip(*np.unique(strategy0, return_counts=True))}},
        "test_games": int(len(win_test)), "test_captures": int(win_test.sum()),
        "pre_game": pre.scores, "in_game": ig.metrics,
        "supervisor": {"energy_saved_at_max_lost": sup.at_loss, "max_captures_lost": params.max_captures_lost,
                       "oracles": sup.oracles, "waits_s": plays.waits}})
    artifacts.write_json({k: round(v, 2) for k, v in timings.items()}, outputs.OUT / "pursuit_timings.json")
    outputs.write_figures(plays, pre, ig, sup, checks, params.reliability_bins, params.max_captures_lost)
    log.info("pre-game AUROC %s; supervisor saves %.1f %% of the distance at ≤ %.0f %% captures lost",
             {k: v["auroc"] for k, v in pre.scores.items()},
             100 * sup.at_loss["supervisor (pursue / wait / decline)"]["distance_saved_share"],
             100 * params.max_captures_lost)


if __name__ == "__main__":
    main()
