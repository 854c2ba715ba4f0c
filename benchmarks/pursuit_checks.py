"""Checks behind figures quoted in the README and the notes that no stage writes. Prints figures.

    python -m benchmarks.pursuit_checks nees   # the track's NEES: earlier vs consistent R, and what drives the rest
    python -m benchmarks.pursuit_checks hold   # test games captured while a pursuer only holds (brakes, waits)

``nees`` plays 1,000 train scenarios with intercept guidance under the earliest filter (R at the
measured range, initial velocity σ 8 m/s), the previous one (R at the prediction, oriented from
this step's self-estimate, biased conversion) and the current one, then 20,000 seeded scenarios
with a coasting pursuer (play that cannot select games by their estimate error) with each of the
current filter's two last fixes removed alone.
``hold`` needs the trained full DDPG (``dvc repro train_pursuit``).
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from stages import artifacts
from stages.params import BaselineParams, GameParams, PursuitScenarioParams, load_params
from stages.simulate.baselines import make_baselines
from stages.simulate.consistency import coast, track_consistency
from stages.simulate.scenarios import SCENARIO_SCHEMA, make_scenario_sets


def _scenarios(name: str, n: int) -> dict:
    return {k: np.asarray(v)[:n] for k, v in artifacts.read(name, SCENARIO_SCHEMA).to_pydict().items()}


def _row(label: str, res: dict) -> None:
    steps = " ".join(f"{k} s: {v['mean_nees']:.3f}{'' if v['inside'] else '*'}" for k, v in res["steps"].items())
    print(f"{label:52s} mean {res['mean_nees']:.3f} | {steps}  (* outside the 95 % band)")


def nees(_: argparse.Namespace) -> None:
    game = load_params(GameParams, "simulate.pursuit.game")
    earliest = dataclasses.replace(game, measurement_covariance_at="measured", track_velocity_sigma=8.0)
    previous = dataclasses.replace(game, line_of_sight_from="current", unbiased_conversion=False)
    train = _scenarios("simulate/pursuit_train", 1000)
    for label, g in (("intercept, earliest filter (1,000 train scenarios)", earliest),
                     ("intercept, previous filter", previous), ("intercept, consistent filter", game)):
        law = make_baselines(BaselineParams(policies=("intercept",)), g)[0]
        _row(label, track_consistency(lambda s: law.act(s.observe("full")), train, g, steps=(20, 50, 100, 200)))
    sc = make_scenario_sets(PursuitScenarioParams(seed=11, n_train=2, n_test=20_000, game=game))["test"]
    for label, change in (("coast, consistent filter (20,000 games)", {}),
                          ("coast, line of sight from this step's estimate", {"line_of_sight_from": "current"}),
                          ("coast, biased conversion", {"unbiased_conversion": False}),
                          ("coast, both (the previous filter)", {"line_of_sight_from": "current",
                                                                 "unbiased_conversion": False})):
        g = dataclasses.replace(game, **change)
        _row(label, track_consistency(coast, sc, g, steps=(20, 50, 100, 200, 300)))


def hold(args: argparse.Namespace) -> None:
    from stages.predict.pursuit.history import Held
    from stages.simulate.play import play_games
    from stages.train.ddpg import load_policy

    game = load_params(GameParams, "simulate.pursuit.game")
    test = _scenarios("simulate/pursuit_test", 10**9)
    policy = load_policy(artifacts.DATA_DIR / "train" / "pursuit_full.zip", "ddpg_full", "full")
    held = play_games(Held(policy, args.seconds, game), test, game, record_steps=False, batch_size=5000).games
    pursued = play_games(policy, test, game, record_steps=False, batch_size=5000).games
    during = (held["outcome"] == "win") & (held["steps"] <= args.seconds)
    print(f"{int(during.sum())} of {len(test['seed'])} test games end in a capture during a {args.seconds}-s hold; "
          f"{int((during & (pursued['outcome'] == 'win')).sum())} of them are among the "
          f"{int((pursued['outcome'] == 'win').sum())} captures of pursuing at once")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("nees").set_defaults(func=nees)
    h = sub.add_parser("hold")
    h.add_argument("--seconds", type=int, default=120)
    h.set_defaults(func=hold)
    args = ap.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
