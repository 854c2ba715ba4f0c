"""Stage train_pursuit@<variant>: SB3 DDPG on the train scenarios, one model per variant.

    python -m stages.train.pursuit --variant full|no_covariance|no_uncertainty

Reads data/simulate/pursuit_train.parquet and params.yaml (simulate.pursuit.game, train.pursuit);
writes data/train/pursuit_<variant>.zip (SB3 format, written atomically),
metrics/train_pursuit_<variant>.json, the dvclive curves under plots/train_pursuit/<variant>/ and
its validation log (captures against steps and wall time) as validation.csv there.
"""
from __future__ import annotations

import argparse
import logging

import numpy as np
import pandas as pd
from dvclive import Live
from tqdm import tqdm

from stages import artifacts
from stages.params import GameParams, TrainPursuitParams, load_params
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import VARIANT_OBS, train_ddpg

log = logging.getLogger(__name__)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variant", choices=sorted(VARIANT_OBS), required=True)
    variant = ap.parse_args().variant
    game = load_params(GameParams, "simulate.pursuit.game")
    params = load_params(TrainPursuitParams, "train.pursuit")
    scenarios = {k: np.asarray(v) for k, v in
                 artifacts.read("simulate/pursuit_train", SCENARIO_SCHEMA).to_pydict().items()}
    live_dir = artifacts.PLOTS_DIR / "train_pursuit" / variant
    with Live(dir=str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None) as live, \
            tqdm(total=params.total_timesteps, desc=f"train {variant}", unit="step", mininterval=5) as bar:
        def on_eval(row: dict) -> None:
            live.step = row["step"]
            for key in ("val_capture_rate", "wall_min", "train_return"):
                live.log_metric(key, row[key], plot=True)

        model, history = train_ddpg(params, game, variant, scenarios, on_eval=on_eval, progress=bar.update)
    path = artifacts.DATA_DIR / "train" / f"pursuit_{variant}.zip"
    with artifacts.atomic_path(path, suffix=".zip") as tmp:
        model.save(tmp)
    artifacts.write_csv(pd.DataFrame(history.rows), live_dir / "validation.csv")
    last = history.rows[-1]
    artifacts.write_metrics(f"train_pursuit_{variant}", {
        "steps": last["step"], "updates": last["updates"],
        "best_val_capture_rate": history.best_capture_rate, "best_step": history.best_step,
        "final_val_capture_rate": last["val_capture_rate"], "val_games": params.eval_games,
        "select_capture_rate": history.select_capture_rate, "select_games": params.select_games,
    })
    artifacts.write_json({"train_minutes": last["wall_min"]},          # wall clock: not a metric
                         artifacts.DATA_DIR / "train" / f"pursuit_{variant}_timings.json")
    log.info("saved %s (best validation capture rate %.3f at step %d)", path, history.best_capture_rate,
             history.best_step)


if __name__ == "__main__":
    main()
