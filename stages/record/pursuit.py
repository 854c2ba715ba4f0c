"""Stage record_pursuit: every policy plays the fixed test scenarios in the batched simulator.

Reads data/simulate/pursuit_test.parquet, data/train/pursuit_<variant>.zip and params.yaml
(simulate.pursuit.game, record.pursuit); writes data/record/pursuit_games.parquet,
data/record/pursuit_steps.parquet, data/record/pursuit_activations.parquet (the DDPG actor's 702
activations per decision), metrics/record_pursuit.json and plots/record_pursuit/ (CSV series and
PNG figures 5–13).
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import torch
from tqdm import tqdm

from stages import artifacts
from stages.params import GameParams, RecordPursuitParams, load_params, to_dict
from stages.record.activations import recording, write_by_game
from stages.record.results import (bin_edges, binned_captures, capture_metrics, cumulative, ddpg_comparisons,
                                   plot_binned, plot_heatmap, plot_trajectories, plot_variants_by_distance)
from stages.schemas import GAMES_SCHEMA, PURSUIT_ACTIVATIONS_SCHEMA, STEPS_SCHEMA, steps_table
from stages.train.ddpg import VARIANT_OBS, load_policy
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS
from stages.simulate.baselines import make_baselines
from stages.simulate.consistency import coast, track_consistency
from stages.simulate.play import play_games
from stages.simulate.scenarios import SCENARIO_SCHEMA

log = logging.getLogger(__name__)
PLOTS = artifacts.PLOTS_DIR / "record_pursuit"
DDPG_FULL = "ddpg_full"
DDPG_ABLATIONS = ("ddpg_no_covariance", "ddpg_no_uncertainty")
FIGURES = {"target_speed": "Figures 5–6", "initial_distance": "Figures 7–8", "initial_angle": "Figures 9–10"}


def write_results(games: pd.DataFrame, params: RecordPursuitParams, plots: Path = PLOTS,
                  extra: dict | None = None) -> dict:
    """Metrics (plus ``extra``), CSV plot series and PNGs of the games table; returns the metrics."""
    for column, fig_name in FIGURES.items():
        binned = binned_captures(games, column, bin_edges(column, params))
        artifacts.write_csv(binned, plots / f"captures_by_{column}.csv")
        artifacts.write_csv(cumulative(binned), plots / f"cumulative_captures_by_{column}.csv")
        artifacts.save_figure(plot_binned(binned, column, f"Captures vs {column.replace('_', ' ')} ({fig_name})"),
                              plots / f"captures_by_{column}.png")
        variants = [v for v in (DDPG_FULL, *DDPG_ABLATIONS) if v in binned.columns]
        if column == "initial_distance" and DDPG_FULL in variants and len(variants) > 1:
            artifacts.save_figure(plot_variants_by_distance(binned, variants), plots / "ddpg_variants_by_distance.png")
    metrics = capture_metrics(games, params)
    metrics.update(ddpg_comparisons(games, params, DDPG_FULL, DDPG_ABLATIONS))
    metrics.update(extra or {})
    if DDPG_FULL in set(games["policy"]):
        artifacts.save_figure(plot_heatmap(games, DDPG_FULL, params), plots / "capture_rate_heatmap.png")
    artifacts.write_metrics("record_pursuit", metrics)
    return metrics


def filter_metrics(scenarios: dict, game: GameParams, params: RecordPursuitParams) -> dict:
    """The Kalman track's consistency (NEES) on the test games, and each baseline's captures with
    the earlier, overconfident measurement covariance (R at the measured range) for comparison."""
    policies = make_baselines(params.baselines, game)
    intercept = [p for p in policies if p.name == "intercept"]
    out = {"tracker_consistency": {"coast": track_consistency(coast, scenarios, game)}}
    if intercept:
        out["tracker_consistency"]["intercept"] = track_consistency(
            lambda g: intercept[0].act(g.observe("full")), scenarios, game)
    earlier = dataclasses.replace(game, measurement_covariance_at="measured")
    out["captures_with_measured_range_covariance"] = {
        p.name: int((play_games(p, scenarios, earlier, record_steps=False).games["outcome"] == "win").sum())
        for p in make_baselines(params.baselines, earlier)}
    return out


def _play(policy, scenarios: dict, game: GameParams, params: RecordPursuitParams, batch_size: int,
          steps_writer, activations_writer=None, plots: Path = PLOTS) -> pd.DataFrame:
    """Play one policy, streaming its steps (and activations) to the writers; its games table."""
    recorder_ctx = (recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM)
                    if activations_writer is not None else contextlib.nullcontext())
    with recorder_ctx as recorder, \
            tqdm(total=len(scenarios["seed"]), desc=f"record {policy.name}", unit="game") as bar:
        def batch_done(n: int) -> None:
            bar.update(n)
            if recorder is not None:
                write_by_game(activations_writer, recorder.table(PURSUIT_ACTIVATIONS_SCHEMA))

        result = play_games(policy, scenarios, game, record_steps=params.save_steps, batch_size=batch_size,
                            observer=recorder, progress=batch_done)
    tables = [steps_table(cols) for cols in result.steps]
    for table in tables:
        steps_writer.write_table(table, row_group_size=200_000)
    if policy.name == DDPG_FULL and tables and params.gallery_wins:
        steps = pa.concat_tables(tables).to_pandas()
        wins = result.games.loc[result.games["outcome"] == "win", "game_id"].head(params.gallery_wins).tolist()
        artifacts.save_figure(plot_trajectories(steps, wins, game, f"First {len(wins)} {DDPG_FULL} wins (Figure 13)"),
                              plots / "ddpg_wins_trajectories.png")
    log.info("%s: %d captures of %d games", policy.name, int((result.games["outcome"] == "win").sum()),
             len(result.games))
    return result.games


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(RecordPursuitParams, "record.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_test", SCENARIO_SCHEMA).to_pydict().items()}
    meta = {"game": to_dict(game), "record": to_dict(params)}
    ddpg = [load_policy(artifacts.DATA_DIR / "train" / f"pursuit_{v}.zip", f"ddpg_{v}", VARIANT_OBS[v])
            for v in params.ddpg_variants]
    frames = []
    with artifacts.table_writer(artifacts.artifact_path("record/pursuit_steps"), STEPS_SCHEMA, meta) as steps_w, \
            artifacts.table_writer(artifacts.artifact_path("record/pursuit_activations"), PURSUIT_ACTIVATIONS_SCHEMA,
                                   meta) as acts_w:
        for policy in make_baselines(params.baselines, game):
            frames.append(_play(policy, scenarios, game, params, params.batch_size, steps_w))
        for variant, policy in zip(params.ddpg_variants, ddpg):
            record = acts_w if variant == params.activations_variant else None
            frames.append(_play(policy, scenarios, game, params, params.ddpg_batch_size, steps_w, record))
    games = pd.concat(frames, ignore_index=True)
    artifacts.write(pa.Table.from_pandas(games, preserve_index=False), "record/pursuit_games", GAMES_SCHEMA, meta)
    write_results(games, params, extra=filter_metrics(scenarios, game, params))
    size = artifacts.artifact_path("record/pursuit_activations").stat().st_size
    log.info("activations table: %.1f MB", size / 1e6)


if __name__ == "__main__":
    main()
