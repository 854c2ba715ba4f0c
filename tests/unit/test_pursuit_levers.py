"""scripts.pursuit_levers: every lever builds valid params, and an invalid one is refused by name up front."""
import pytest

from scripts import pursuit_levers
from stages.params import ParamsError, TrainPursuitParams


def test_every_lever_builds_valid_params_on_the_defaults():
    pursuit_levers.check_levers(list(pursuit_levers.LEVERS), TrainPursuitParams(seed=3, extra_seeds=(4, 5, 6, 7)))


def test_a_lever_whose_seed_clashes_with_the_extra_seeds_is_named_before_any_run(monkeypatch):
    monkeypatch.setitem(pursuit_levers.LEVERS, "clash", {"seed": 4})
    with pytest.raises(ParamsError, match=r"lever 'clash'.*extra_seeds"):
        pursuit_levers.check_levers(["default", "clash"], TrainPursuitParams(seed=3, extra_seeds=(4, 5, 6, 7)))
