"""What predict_pursuit writes: the history (the pursuit memory bank), every test game's predictions,
the models with the manifest ``caml play`` loads, the metrics and the figures."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa

from stages import artifacts
from stages.predict.models import Predictor
from stages.predict.pursuit import figures as pursuit_figures
from stages.predict.pursuit.competency import MANIFEST_SCHEMA, MANIFEST_VERSION, reliability
from stages.predict.pursuit.plays import Plays, wins
from stages.predict.pursuit.predictors import InGame, PreGame, Supervision
from stages.schemas import STRATEGIES_SCHEMA

OUT = artifacts.DATA_DIR / "predict"
MODELS = OUT / "pursuit_models"
PLOTS = artifacts.PLOTS_DIR / "predict_pursuit"
HISTORY_SCHEMA = artifacts.Schema("pursuit_history", 1, pa.schema([
    ("game_id", pa.int64()), ("seed", pa.int64()), ("wait", pa.int32()), ("outcome", pa.string()),
    ("steps", pa.int32()), ("distance", pa.float64()), ("hold_distance", pa.float64()), ("started", pa.bool_()),
    ("initial_distance", pa.float64()), ("initial_angle", pa.float64()), ("target_speed", pa.float64()),
    ("capturable", pa.bool_()), ("strategy", pa.int32()), ("commitment", pa.float64()),
    ("normalised_commitment", pa.float64()), ("role", pa.string()),
]))


def write_history(plays: Plays, strategy0: np.ndarray, cal0: np.ndarray, meta: dict) -> pd.DataFrame:
    """data/predict/pursuit_history.parquet: every history game with its role (fit / calibrate, or
    fit_wait for the held-first games, which have no strategy)."""
    bank = pd.concat([plays.hist0.games.assign(strategy=strategy0, role=np.where(cal0, "calibrate", "fit"))]
                     + [h.games.assign(strategy=-1, commitment=np.nan, normalised_commitment=np.nan, role="fit_wait")
                        for h in plays.hist_w.values()], ignore_index=True)
    artifacts.write(pa.Table.from_pandas(bank[HISTORY_SCHEMA.arrow.names], preserve_index=False),
                    "predict/pursuit_history", HISTORY_SCHEMA, meta)
    return bank


def write_assessments(plays: Plays, strategy_test: np.ndarray, pre: PreGame, sup: Supervision, ig: InGame,
                      checks: list[int], meta: dict) -> None:
    """data/predict/pursuit_assessments.parquet: per test game, every P(capture) and the outcome."""
    def column(name: str) -> str:
        return f"p_{name.split(' (')[0].replace(' ', '_').replace('=', '').replace('__', '_')}"

    assess = plays.test0.games[["game_id", "outcome", "steps", "distance", "capturable"]].assign(
        strategy=strategy_test, **{column(k): v for k, v in pre.predictions.items()},
        **{f"p_wait_{w}": sup.p_wait[:, i] for i, w in enumerate(plays.waits)},
        **{f"p_in_game_{t}": ig.p_at[:, j] for j, t in enumerate(checks)})
    artifacts.write(pa.Table.from_pandas(assess, preserve_index=False), "predict/pursuit_assessments",
                    artifacts.Schema("pursuit_assessments", 1, pa.Schema.from_pandas(assess, preserve_index=False)),
                    meta)


def save_models(models: dict[str, Predictor], manifest: dict) -> None:
    """data/predict/pursuit_models/: each model, and the manifest naming them (with the cluster stage's
    strategy labels)."""
    MODELS.mkdir(parents=True, exist_ok=True)
    for name, model in models.items():
        model.save(MODELS / f"{name}.joblib")
    named = artifacts.read("cluster/pursuit_strategies", STRATEGIES_SCHEMA, columns=["strategy", "strategy_label"])
    artifacts.write_json({"schema": MANIFEST_SCHEMA, "version": MANIFEST_VERSION, **manifest,
                          "strategy_labels": dict(zip(named["strategy"].to_pylist(),
                                                      named["strategy_label"].to_pylist())),
                          "models": {name: f"{name}.joblib" for name in models}}, MODELS / "pursuit_competency.json")


def write_figures(plays: Plays, pre: PreGame, ig: InGame, sup: Supervision, checks: list[int],
                  bins: int, max_captures_lost: float) -> None:
    """The trade-off series, the pre-game reliability diagram, captures vs energy, in-game AUROC."""
    win_test = wins(plays.test0)
    for name, c in sup.curves.items():
        artifacts.write_csv(pd.DataFrame(c), PLOTS / f"tradeoff_{name.split(' ')[0]}.csv")
    artifacts.save_figure(pursuit_figures.reliability_diagram(
        {k: reliability(win_test, v, bins) for k, v in pre.predictions.items() if "bound" not in k},
        "Before the game: reliability on the 5,000 test games"), PLOTS / "pre_game_reliability.png")
    artifacts.save_figure(pursuit_figures.energy_tradeoff(sup.curves, sup.oracles, max_captures_lost),
                          PLOTS / "captures_vs_energy.png")
    artifacts.save_figure(pursuit_figures.auroc_over_time({
        "raw prefix": {t: ig.metrics[str(t)]["raw_prefix"]["auroc"] for t in checks},
        "topics of the prefix": {t: ig.metrics[str(t)]["topics"]["auroc"] for t in checks}}),
        PLOTS / "in_game_auroc.png")
