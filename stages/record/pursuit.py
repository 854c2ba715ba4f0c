"""Stage record_pursuit: every policy plays the fixed test scenarios in the batched simulator.

Reads data/simulate/pursuit_test.parquet and params.yaml (simulate.pursuit.game, record.pursuit);
writes data/record/pursuit_games.parquet, data/record/pursuit_steps.parquet,
metrics/record_pursuit.json and plots/record_pursuit/ (CSV series and PNG figures 5–10).
"""
from __future__ import annotations

import logging
from pathlib import Path

import pandas as pd
import pyarrow as pa
from tqdm import tqdm

from stages import artifacts
from stages.params import GameParams, RecordPursuitParams, load_params, to_dict
from stages.record.results import bin_edges, binned_captures, capture_metrics, cumulative, plot_binned
from stages.record.rollout import GAMES_SCHEMA, STEPS_SCHEMA, play_games
from stages.simulate.baselines import make_baselines
from stages.simulate.scenarios import SCENARIO_SCHEMA

log = logging.getLogger(__name__)
PLOTS = artifacts.PLOTS_DIR / "record_pursuit"
FIGURES = {"target_speed": "Figures 5–6", "initial_distance": "Figures 7–8", "initial_angle": "Figures 9–10"}


def write_results(games: pd.DataFrame, params: RecordPursuitParams, plots: Path = PLOTS) -> dict:
    """Metrics, CSV plot series and PNGs of the games table; returns the metrics."""
    for column, fig_name in FIGURES.items():
        binned = binned_captures(games, column, bin_edges(column, params))
        artifacts.write_csv(binned, plots / f"captures_by_{column}.csv")
        artifacts.write_csv(cumulative(binned), plots / f"cumulative_captures_by_{column}.csv")
        artifacts.save_figure(plot_binned(binned, column, f"Captures vs {column.replace('_', ' ')} ({fig_name})"),
                              plots / f"captures_by_{column}.png")
    metrics = capture_metrics(games, params)
    artifacts.write_metrics("record_pursuit", metrics)
    return metrics


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(RecordPursuitParams, "record.pursuit")
    scenarios = artifacts.read("simulate/pursuit_test", SCENARIO_SCHEMA).to_pydict()
    scenarios = {k: pd.Series(v).to_numpy() for k, v in scenarios.items()}
    meta = {"game": to_dict(game), "record": to_dict(params)}
    policies = make_baselines(params.baselines, game)
    frames = []
    steps_path = artifacts.artifact_path("record/pursuit_steps")
    with artifacts.table_writer(steps_path, STEPS_SCHEMA, meta) as writer:
        for policy in policies:
            with tqdm(total=len(scenarios["seed"]), desc=f"record {policy.name}", unit="game") as bar:
                result = play_games(policy, scenarios, game, record_steps=params.save_steps,
                                    batch_size=params.batch_size, progress=bar.update)
            for table in result.steps:
                writer.write_table(table, row_group_size=200_000)
            frames.append(result.games)
            wins = int((result.games["outcome"] == "win").sum())
            log.info("%s: %d captures of %d games", policy.name, wins, len(result.games))
    games = pd.concat(frames, ignore_index=True)
    artifacts.write(pa.Table.from_pandas(games, preserve_index=False), "record/pursuit_games", GAMES_SCHEMA, meta)
    write_results(games, params)


if __name__ == "__main__":
    main()
