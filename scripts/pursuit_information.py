"""What limits a pursuer that reads the Kalman estimate: the information or the aim (issue 23).

The intercept law captures 0.315 of the selection set where 0.347 is capturable at all (the
scenarios' ``capturable`` bound: a straight run at top speed from the start reaches the target's path
within the capture radius). This script splits that gap by playing the laws twice on the same
scenarios, once on the estimate (what every agent reads) and once on the true target and pursuer
state (what no agent can read):

* ``intercept``: the project's law (``stages.simulate.baselines.InterceptPoint``), which aims where
  a straight run meets the target exactly (radius 0);
* ``intercept_radius``: the same aim point solved with the capture radius, |r + v·t| = V·t + R
  (``record.pursuit.baselines.capture_margin`` of the game's radius, or ``--radius-share``), which
  wastes no time reaching the target's centre;
* ``robust_intercept``: the radius-aware aim hedged over the estimate's sigma points
  (``stages.simulate.baselines.RobustIntercept``); on the truth its covariance is 0 and it is the
  radius-aware law.

On the truth, the gap between a law and the bound is its aim; between a law on the estimate and on
the truth, what the estimate's error costs. The train-stream scenarios only (validation, selection and
the training games: no law is fitted on any); the test games are not played.

    python scripts/pursuit_information.py [--out plots/checks/pursuit_information.csv]

The true-state observation is a subclass of the batched games here (:class:`TruthGames`, played
through ``play_games(games_class=...)``): the simulator itself observes the estimate only.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from stages import artifacts, bootstrap
from stages.params import BaselineParams, GameParams, TrainPursuitParams, load_params
from stages.simulate import dynamics as dyn
from stages.simulate import play
from stages.simulate.baselines import RobustIntercept, make_baselines
from stages.simulate.games import OBS_LAYOUT, PursuitGames
from stages.simulate.scenarios import SCENARIO_SCHEMA
from stages.train.ddpg import split_validation

TRAIN_SCENARIOS = "simulate/pursuit_train"


class TruthGames(PursuitGames):
    """The batched games, observed without error: the ``full`` layout filled with the true target
    state and the true pursuer position and velocity; the covariance entries are 0 (nothing is
    uncertain)."""

    def observe(self, kind="full", slots=None) -> np.ndarray:
        if kind != "full":
            raise ValueError(f"TruthGames observes the full layout only, got {kind!r}")
        m = self.live if slots is None else slots
        layout = OBS_LAYOUT["full"]
        out = np.zeros((len(self.q[m]), layout.dim))
        out[:, layout.target] = self.q[m]
        out[:, layout.pursuer] = np.concatenate([self.p[m], dyn.velocity(self.h[m], self.s[m])], axis=-1)
        return out


def captures(law, scenarios: dict, game: GameParams, truth: bool) -> np.ndarray:
    """Per scenario (in order), whether ``law`` captured, on the truth or on the estimate."""
    games = play.play_games(law, scenarios, game, record_steps=False,
                            games_class=TruthGames if truth else PursuitGames).games
    return (games["outcome"] == dyn.OUTCOMES[dyn.WIN]).to_numpy()


def capture_share(law, scenarios: dict, game: GameParams, truth: bool) -> float:
    return float(captures(law, scenarios, game, truth).mean())


LAWS = ("intercept", "intercept_radius", "robust_intercept")


def information_table(scenario_sets: dict[str, dict], game: GameParams, baselines: BaselineParams,
                      n_boot: int = 1000) -> pd.DataFrame:
    """One row per (set, law, observation): the capture share, its difference to the intercept law on
    the estimate (what the agents are measured against) with a 95 % bootstrap interval paired by game,
    and the set's capturable bound. The laws are record_pursuit's (``make_baselines``) on ``baselines``."""
    laws = make_baselines(dataclasses.replace(baselines, policies=LAWS), game)
    rows = []
    for name, sc in scenario_sets.items():
        bound = float(np.mean(sc["capturable"]))
        # robust_intercept on the truth is the radius-aware law (no uncertainty to hedge over): not played
        won = {(law.name, truth): captures(law, sc, game, truth).astype(np.float64)
               for law in laws for truth in ((False,) if isinstance(law, RobustIntercept) else (False, True))}
        reference = won[("intercept", False)]
        games = np.arange(len(reference))
        for (law, truth), w in won.items():
            diff = bootstrap.paired_difference(lambda _y, x: float(x.mean()), reference, w, reference, games,
                                               n_boot=n_boot)
            rows.append({"set": name, "law": law, "observation": "truth" if truth else "estimate",
                         "games": len(w), "capture_share": round(float(w.mean()), 4),
                         "minus_intercept_estimate": diff["mean"], "ci_low": diff["ci_low"],
                         "ci_high": diff["ci_high"], "capturable_share": round(bound, 4)})
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="plots/checks/pursuit_information.csv")
    ap.add_argument("--radius-share", type=float, default=None,
                    help="the radius-aware laws aim this share of the capture radius short of the target "
                         "(default: record.pursuit.baselines.capture_margin)")
    args = ap.parse_args()
    game = load_params(GameParams, "simulate.pursuit.game")
    baselines = load_params(BaselineParams, "record.pursuit.baselines")
    if args.radius_share is not None:
        baselines = dataclasses.replace(baselines, capture_margin=args.radius_share)
    tp = load_params(TrainPursuitParams, "train.pursuit")
    scenarios = {k: np.asarray(v) for k, v in artifacts.read(TRAIN_SCENARIOS, SCENARIO_SCHEMA).to_pydict().items()}
    train, val, select = split_validation(scenarios, tp.eval_games, tp.select_games)
    # the train scenarios too: no law is fitted on them, so they are only more games of the same kind
    # (a tighter figure than the selection set's 1,000)
    out = information_table({"validation": val, "selection": select, "train": train}, game, baselines)
    print(out.to_string(index=False))
    artifacts.write_csv(out, Path(args.out))


if __name__ == "__main__":
    main()
