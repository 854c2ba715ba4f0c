"""Shared fixtures: small pursuit-game params and a small seeded scenario set.

Everything here is tiny on purpose (a few dozen games, ≤ 150 steps) so each unit test runs in well
under a second on a 2-core machine.
"""
from __future__ import annotations

import numpy as np
import pytest

from stages.params import GameParams, PursuitScenarioParams
from stages.simulate.games import SCENARIO_STATE
from stages.simulate.scenarios import make_scenario_sets, scenario_conditions

@pytest.fixture(scope="session")
def game() -> GameParams:
    """Table 5 dynamics with a short game (60 steps)."""
    return GameParams(max_steps=60)


@pytest.fixture(scope="session")
def scenario_params(game: GameParams) -> PursuitScenarioParams:
    """A small train/test draw of the short game."""
    return PursuitScenarioParams(seed=7, n_train=8, n_test=40, game=game)


@pytest.fixture(scope="session")
def scenarios(scenario_params: PursuitScenarioParams) -> dict[str, np.ndarray]:
    """40 seeded test scenarios (with game_id, conditions and the capture bound)."""
    return make_scenario_sets(scenario_params)["test"]


@pytest.fixture(scope="session")
def rollout_game() -> GameParams:
    """Long enough (150 steps) for the baselines to win a few games of 60."""
    return GameParams(max_steps=150)


@pytest.fixture(scope="session")
def rollout_scenarios(rollout_game: GameParams) -> dict[str, np.ndarray]:
    """60 seeded test scenarios of the 150-step game."""
    params = PursuitScenarioParams(seed=7, n_train=4, n_test=60, game=rollout_game)
    return make_scenario_sets(params)["test"]


def one_scenario(game: GameParams, *, pursuer=(0.0, 0.0), pursuer_heading=0.0, pursuer_speed=0.0,
                 target=(500.0, 0.0), target_heading=0.0, target_speed=0.0, seed=1) -> dict[str, np.ndarray]:
    """A hand-built scenario (arrays of length 1) with its conditions and capture bound."""
    s = {
        "seed": np.array([seed], dtype=np.int64),
        "pursuer_x": np.array([pursuer[0]], dtype=float), "pursuer_y": np.array([pursuer[1]], dtype=float),
        "pursuer_heading": np.array([pursuer_heading], dtype=float),
        "pursuer_speed": np.array([pursuer_speed], dtype=float),
        "target_x": np.array([target[0]], dtype=float), "target_y": np.array([target[1]], dtype=float),
        "target_heading": np.array([target_heading], dtype=float),
        "target_speed": np.array([target_speed], dtype=float),
        "game_id": np.array([0], dtype=np.int64),
    }
    s.update(scenario_conditions(s, game))
    assert set(SCENARIO_STATE) <= set(s)
    return s


@pytest.fixture(scope="session")
def make_scenario():
    """The :func:`one_scenario` builder, as a fixture (tests don't import conftest)."""
    return one_scenario
