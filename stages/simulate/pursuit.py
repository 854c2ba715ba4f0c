"""Stage simulate_pursuit: seeded train and test scenarios of the pursuit game.

Reads params.yaml (simulate.pursuit); writes data/simulate/pursuit_train.parquet,
data/simulate/pursuit_test.parquet and metrics/simulate_pursuit.json.
"""
from __future__ import annotations

import logging

from stages import artifacts
from stages.params import PursuitScenarioParams, load_params, to_dict
from stages.simulate.scenarios import SCENARIO_SCHEMA, make_scenario_sets

log = logging.getLogger(__name__)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(PursuitScenarioParams, "simulate.pursuit")
    sets = make_scenario_sets(params)
    metrics = {}
    for split, cols in sets.items():
        artifacts.write(cols, f"simulate/pursuit_{split}", SCENARIO_SCHEMA, to_dict(params))
        metrics[split] = {"games": len(cols["seed"]), "capturable": int(cols["capturable"].sum()),
                          "capturable_share": float(cols["capturable"].mean())}
        log.info("%s: %d scenarios, %d capturable", split, len(cols["seed"]), cols["capturable"].sum())
    artifacts.write_metrics("simulate_pursuit", metrics)


if __name__ == "__main__":
    main()
