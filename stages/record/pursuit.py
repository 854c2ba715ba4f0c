"""Stage record_pursuit: every policy plays the fixed test scenarios in the batched simulator.

Reads data/simulate/pursuit_test.parquet, data/train/pursuit_<variant>.zip, the extra seeds' models
in data/train/pursuit_seeds/ and params.yaml (simulate.pursuit.game, record.pursuit); writes
data/record/pursuit_games.parquet, data/record/pursuit_steps.parquet,
data/record/pursuit_activations.parquet (the DDPG actor's 702 activations per decision),
data/record/pursuit_seed_games.parquet (every seed of the seed variants: outcome per test game),
metrics/record_pursuit.json (with ``captures_over_seeds``) and plots/record_pursuit/ (CSV series
and PNG figures 5–13, captures over seeds); wall times in data/record/pursuit_timings.json.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import re
import time
import zipfile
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
                                   plot_binned, plot_heatmap, plot_seed_captures, plot_trajectories,
                                   plot_variants_by_distance, seed_bootstrap)
from stages.schemas import GAMES_SCHEMA, PURSUIT_ACTIVATIONS_SCHEMA, STEPS_SCHEMA, steps_table
from stages.train.ddpg import load_policy
from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS
from stages.simulate.baselines import make_baselines
from stages.simulate.consistency import coast, track_consistency
from stages.simulate.play import play_games
from stages.simulate.scenarios import SCENARIO_SCHEMA

log = logging.getLogger(__name__)
PLOTS = artifacts.PLOTS_DIR / "record_pursuit"
TRAIN = artifacts.DATA_DIR / "train"
SEEDS_DIR = TRAIN / "pursuit_seeds"        # stages.train.pursuit writes <variant>_seed<seed>.zip there
# Every seed of the seed variants on every test game: enough to recompute the over-seeds intervals.
SEED_GAMES_SCHEMA = artifacts.Schema("pursuit_seed_games", 1, pa.schema([
    ("variant", pa.string()), ("seed", pa.int64()), ("game_id", pa.int64()), ("outcome", pa.string()),
    ("steps", pa.int32())]))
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


def seed_models(variant: str) -> dict[int, Path]:
    """The variant's models by training seed: the named one and the extra seeds' (stages.train.pursuit)."""
    named = TRAIN / f"pursuit_{variant}.zip"
    try:    # SB3 keeps the model's seed in the zip's "data" JSON; no need to load the networks for it
        seed = int(json.loads(zipfile.ZipFile(named).read("data"))["seed"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise artifacts.ArtifactError(f"{named}: cannot read the model's training seed ({exc}): rerun "
                                      "train_pursuit") from None
    out = {seed: named}
    for path in sorted(SEEDS_DIR.glob(f"{variant}_seed*.zip")):
        m = re.fullmatch(rf"{re.escape(variant)}_seed(\d+)\.zip", path.name)
        if m:
            out[int(m.group(1))] = path
    return dict(sorted(out.items()))


def play_seeds(params: RecordPursuitParams, scenarios: dict, game: GameParams, named: dict[str, pd.DataFrame],
               timings: dict) -> tuple[pd.DataFrame, dict]:
    """Every seed of each seed variant on the test games (no steps kept; the named seed's games are
    reused from its full recording); the seed-games table and the over-seeds metrics."""
    frames, wins, seeds = [], {}, None
    for variant in params.seed_variants:
        models = seed_models(variant)
        if seeds is None:
            seeds = list(models)
        elif list(models) != seeds:
            raise artifacts.ArtifactError(f"{SEEDS_DIR}: variant {variant!r} has seeds {list(models)}, the others "
                                          f"{seeds}: rerun train_pursuit")
        rows = []
        for seed, path in models.items():
            if path.parent == TRAIN and f"ddpg_{variant}" in named:
                games = named[f"ddpg_{variant}"]
            else:
                t0 = time.perf_counter()
                policy = load_policy(path, f"ddpg_{variant}_seed{seed}", variant, game)
                games = play_games(policy, scenarios, game, record_steps=False, batch_size=params.ddpg_batch_size).games
                timings[f"{variant}_seed{seed}"] = time.perf_counter() - t0
                log.info("%s seed %d: %d captures (%.0f s)", variant, seed, int((games["outcome"] == "win").sum()),
                         timings[f"{variant}_seed{seed}"])
            games = games.sort_values("game_id")
            rows.append(games["outcome"].eq("win").to_numpy())
            frames.append(pd.DataFrame({"variant": variant, "seed": seed, "game_id": games["game_id"].to_numpy(),
                                        "outcome": games["outcome"].to_numpy(), "steps": games["steps"].to_numpy()}))
        wins[variant] = np.stack(rows)
    table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        {c: pd.Series(dtype=t) for c, t in (("variant", str), ("seed", "int64"), ("game_id", "int64"),
                                            ("outcome", str), ("steps", "int32"))})
    if not wins:
        return table, {}
    order = np.argsort(np.asarray(scenarios["game_id"]))
    strata = np.asarray(scenarios["capturable"])[order]
    base = {p: named[p].sort_values("game_id")["outcome"].eq("win").to_numpy() for p in params.baselines.policies}
    over = seed_bootstrap(wins, strata, params, seeds, base)
    artifacts.write_csv(table.assign(win=table["outcome"].eq("win")).groupby(["variant", "seed"], as_index=False)
                        ["win"].sum().rename(columns={"win": "captures"}), PLOTS / "captures_over_seeds.csv")
    artifacts.save_figure(plot_seed_captures(over, {p: int(w.sum()) for p, w in base.items()}, int(strata.sum())),
                          PLOTS / "captures_over_seeds.png")
    metrics = {"captures_over_seeds": over["variants"], "captures_over_seeds_differences": over["differences"],
               "captures_over_seeds_bootstrap": {"seeds": over["seeds"], "draws": over["bootstrap"],
                                                 "confidence": over["confidence"],
                                                 "strata": "capturable / not capturable"}}
    return table, metrics


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(RecordPursuitParams, "record.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_test", SCENARIO_SCHEMA).to_pydict().items()}
    meta = {"game": to_dict(game), "record": to_dict(params)}
    ddpg = [load_policy(TRAIN / f"pursuit_{v}.zip", f"ddpg_{v}", v, game) for v in params.ddpg_variants]
    frames, timings = [], {}
    with artifacts.table_writer(artifacts.artifact_path("record/pursuit_steps"), STEPS_SCHEMA, meta) as steps_w, \
            artifacts.table_writer(artifacts.artifact_path("record/pursuit_activations"), PURSUIT_ACTIVATIONS_SCHEMA,
                                   meta) as acts_w:
        for policy in make_baselines(params.baselines, game):
            frames.append(_play(policy, scenarios, game, params, params.batch_size, steps_w))
        for variant, policy in zip(params.ddpg_variants, ddpg):
            record = acts_w if variant == params.activations_variant else None
            t0 = time.perf_counter()
            frames.append(_play(policy, scenarios, game, params, params.ddpg_batch_size, steps_w, record))
            timings[f"{variant} (named, with steps)"] = time.perf_counter() - t0
    games = pd.concat(frames, ignore_index=True)
    artifacts.write(pa.Table.from_pandas(games, preserve_index=False), "record/pursuit_games", GAMES_SCHEMA, meta)
    seed_games, over_seeds = play_seeds(params, scenarios, game, {p: g for p, g in games.groupby("policy")}, timings)
    artifacts.write(pa.Table.from_pandas(seed_games, preserve_index=False), "record/pursuit_seed_games",
                    SEED_GAMES_SCHEMA, meta)
    write_results(games, params, extra={**filter_metrics(scenarios, game, params), **over_seeds})
    artifacts.write_json({"seconds_per_agent": timings}, artifacts.DATA_DIR / "record" / "pursuit_timings.json")
    size = artifacts.artifact_path("record/pursuit_activations").stat().st_size
    log.info("activations table: %.1f MB", size / 1e6)


if __name__ == "__main__":
    main()
