"""The params loader: every bad params.yaml fails at once with one line naming the key and the value."""
from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import pytest
import yaml

from stages.params import (BaselineParams, GameParams, ParamsError, PursuitScenarioParams,
                           RecordPursuitParams, build, load_params, read_yaml, to_dict)

REPO = Path(__file__).resolve().parents[2]
DEFAULT = REPO / "params.yaml"


@pytest.fixture(scope="module")
def default_yaml() -> dict:
    return yaml.safe_load(DEFAULT.read_text())


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _edit(data: dict, dotted: str, value) -> dict:
    data = copy.deepcopy(data)
    *parents, last = dotted.split(".")
    node = data
    for p in parents:
        node = node[p]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return data


_DELETE = object()


def _error(tmp_path, data, cls=PursuitScenarioParams, section="simulate.pursuit") -> str:
    path = _write(tmp_path, data)
    with pytest.raises(ParamsError) as exc:
        load_params(cls, section, path)
    msg = str(exc.value)
    assert "\n" not in msg, f"not one line: {msg!r}"
    return msg


# -- the defaults -----------------------------------------------------------------------------
def test_default_params_yaml_loads():
    p = load_params(PursuitScenarioParams, "simulate.pursuit", DEFAULT)
    assert p.game == load_params(GameParams, "simulate.pursuit.game", DEFAULT)
    # Table 5 as DESIGN.md §2 reads it
    g = p.game
    assert (g.dt, g.max_steps, g.turn_rate_deg, g.max_accel, g.pursuer_max_speed) == (1.0, 500, 30.0, 4.0, 2.0)
    assert (g.target_max_speed, g.capture_radius, g.max_separation) == (8.0, 50.0, 1200.0)
    assert (g.azimuth_noise_deg, g.range_noise, g.target_process_noise) == (3.0, 50.0, 1.0e-10)
    assert (g.pursuer_pos_sigma, g.pursuer_vel_sigma) == (10.0, 0.1)
    assert (p.pursuer_initial_speed_low, p.pursuer_initial_speed_high) == (0.0, g.pursuer_max_speed)
    assert p.n_test == 5000
    r = load_params(RecordPursuitParams, "record.pursuit", DEFAULT)
    assert set(r.baselines.policies) == {"bearing", "bearing_full_speed", "intercept", "pn", "intercept_radius",
                                         "robust_intercept"}
    assert isinstance(r.speed_bins, tuple) and all(isinstance(v, float) for v in r.speed_bins)


def test_default_yaml_writes_every_pursuit_key(default_yaml):
    """params.yaml writes out every pursuit key (a user sees every number there)."""
    game = default_yaml["simulate"]["pursuit"]["game"]
    assert set(game) == {f.name for f in dataclasses.fields(GameParams)}
    assert set(default_yaml["simulate"]["pursuit"]) == {f.name for f in dataclasses.fields(PursuitScenarioParams)}


def test_params_are_frozen_and_round_trip_through_to_dict():
    p = PursuitScenarioParams(n_test=7, game=GameParams(max_steps=9))
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.n_test = 8  # type: ignore[misc]
    d = to_dict(p)
    assert d["game"]["max_steps"] == 9 and d["n_test"] == 7
    assert build(PursuitScenarioParams, d) == p
    assert to_dict(BaselineParams())["policies"] == ["bearing", "bearing_full_speed", "intercept", "pn", "intercept_radius",
                                                     "robust_intercept"]


def test_ints_are_accepted_for_floats_and_kept_as_floats(tmp_path, default_yaml):
    p = load_params(GameParams, "simulate.pursuit.game", _write(tmp_path, _edit(default_yaml, "simulate.pursuit.game.capture_radius", 60)))
    assert p.capture_radius == 60.0 and isinstance(p.capture_radius, float)


# -- failures, by name ------------------------------------------------------------------------
def test_unknown_key(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.game.capture_radiuss", 50.0))
    assert "'simulate.pursuit.game.capture_radiuss'" in msg and "unknown key" in msg
    assert "capture_radius" in msg.split("allowed keys:")[1]       # and says what is allowed


def test_unknown_key_at_section_level(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.n_tset", 5))
    assert "'simulate.pursuit.n_tset'" in msg


def test_wrong_type(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.game.max_steps", "ten"))
    assert "simulate.pursuit.game.max_steps" in msg and "'ten'" in msg and "int" in msg
    assert msg.startswith(str(tmp_path / "params.yaml"))


@pytest.mark.parametrize("key, value, given", [
    ("simulate.pursuit.game.max_steps", 10.5, "10.5"),
    ("simulate.pursuit.game.max_steps", True, "True"),
    ("simulate.pursuit.game.dt", "1e-3", "'1e-3'"),          # PyYAML's bare 1e-3 is a string
    ("simulate.pursuit.seed", None, "None"),
    ("simulate.pursuit.game", 5, "5"),
])
def test_other_wrong_types(tmp_path, default_yaml, key, value, given):
    msg = _error(tmp_path, _edit(default_yaml, key, value))
    assert key in msg and given in msg


def test_out_of_range(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.game.capture_radius", -1))
    assert "simulate.pursuit.game.capture_radius" in msg and "-1" in msg and "> 0" in msg


@pytest.mark.parametrize("key, value", [
    ("simulate.pursuit.game.max_steps", 0),
    ("simulate.pursuit.game.turn_rate_deg", 181.0),
    ("simulate.pursuit.game.range_noise", -0.5),
    ("simulate.pursuit.n_test", 0),
    ("simulate.pursuit.game.dt", float("nan")),
])
def test_other_out_of_range(tmp_path, default_yaml, key, value):
    msg = _error(tmp_path, _edit(default_yaml, key, value))
    assert key in msg


def test_bad_choice(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.game.reward", "foo"))
    assert "simulate.pursuit.game.reward" in msg and "'foo'" in msg
    assert "'seed'" in msg and "'closing'" in msg                 # the allowed values


def test_bad_choice_in_a_list(tmp_path, default_yaml):
    data = _edit(default_yaml, "record.pursuit.baselines.policies", ["bearing", "pure_pursuit"])
    msg = _error(tmp_path, data, RecordPursuitParams, "record.pursuit")
    assert "record.pursuit.baselines.policies" in msg and "'pure_pursuit'" in msg and "'pn'" in msg


def test_wrong_type_in_a_list(tmp_path, default_yaml):
    data = _edit(default_yaml, "record.pursuit.speed_bins", [0.0, "one", 2.0])
    msg = _error(tmp_path, data, RecordPursuitParams, "record.pursuit")
    assert "record.pursuit.speed_bins[1]" in msg and "'one'" in msg


def test_missing_key(tmp_path, default_yaml):
    # every field has a default: a missing key is fine, and takes the default
    p = load_params(PursuitScenarioParams, "simulate.pursuit",
                    _write(tmp_path, _edit(default_yaml, "simulate.pursuit.game.capture_radius", _DELETE)))
    assert p.game.capture_radius == GameParams().capture_radius


def test_missing_section(tmp_path, default_yaml):
    data = copy.deepcopy(default_yaml)
    del data["record"]
    msg = _error(tmp_path, data, RecordPursuitParams, "record.pursuit")
    assert "'record'" in msg


def test_initial_speed_above_pursuer_max_speed_rejected(tmp_path, default_yaml):
    msg = _error(tmp_path, _edit(default_yaml, "simulate.pursuit.pursuer_initial_speed_high", 3.0))
    assert "pursuer_initial_speed_high" in msg and "3.0" in msg and "pursuer_max_speed" in msg
    with pytest.raises(ParamsError, match="pursuer_initial_speed_high"):
        PursuitScenarioParams(pursuer_initial_speed_high=2.5)
    with pytest.raises(ParamsError, match="pursuer_initial_speed_low"):
        PursuitScenarioParams(pursuer_initial_speed_low=1.5, pursuer_initial_speed_high=1.0)
    # a faster pursuer makes room
    assert PursuitScenarioParams(pursuer_initial_speed_high=2.5,
                                 game=GameParams(pursuer_max_speed=3.0)).pursuer_initial_speed_high == 2.5


def test_capture_radius_beyond_max_separation_rejected():
    with pytest.raises(ParamsError, match="capture_radius"):
        PursuitScenarioParams(game=GameParams(capture_radius=1300.0))


def test_malformed_yaml(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("simulate:\n  pursuit:\n    seed: [1, 2\n    n_test: 5\n")
    with pytest.raises(ParamsError) as exc:
        load_params(PursuitScenarioParams, "simulate.pursuit", path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "malformed YAML" in msg and "line" in msg


def test_yaml_that_is_not_a_mapping(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("- just\n- a list\n")
    with pytest.raises(ParamsError, match="mapping"):
        read_yaml(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ParamsError) as exc:
        load_params(PursuitScenarioParams, "simulate.pursuit", path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "not found" in msg


def test_build_rejects_unknown_key_directly():
    with pytest.raises(ParamsError, match=r"'simulate\.pursuit\.game\.speed'"):
        build(GameParams, {"speed": 3}, prefix="simulate.pursuit.game")


# -- train.pursuit / record.pursuit: the residual variant and the over-seeds table (issue 23) ----
@pytest.mark.parametrize("key, value, says", [
    ("train.pursuit.residual.bound", 0.0, "> 0"),
    ("train.pursuit.residual.bound", 2.5, "≤ 2"),
    ("train.pursuit.residual.init_scale", -0.1, "≥ 0"),
    ("train.pursuit.residual.law", "magic", "'intercept'"),
    ("train.pursuit.seed_variants", ["full", "fancy"], "'residual'"),
    ("train.pursuit.extra_seeds", [4, 3], "differ from seed"),
    ("train.pursuit.extra_seeds", [4, 4], "distinct"),
])
def test_train_pursuit_residual_and_seed_errors(tmp_path, default_yaml, key, value, says):
    from stages.params import TrainPursuitParams

    msg = _error(tmp_path, _edit(default_yaml, key, value), TrainPursuitParams, "train.pursuit")
    assert key.rsplit(".", 1)[-1] in msg and says in msg, msg


def test_train_pursuit_seeds_put_the_named_seed_first(default_yaml):
    from stages.params import TrainPursuitParams

    params = build(TrainPursuitParams, default_yaml["train"]["pursuit"], prefix="train.pursuit")
    assert params.seeds[0] == params.seed and len(set(params.seeds)) == len(params.seeds) == 5


@pytest.mark.parametrize("pair", ["full_vs_no_covariance", "full_minus_fancy", "no_uncertainty_minus_full"])
def test_record_pursuit_seed_differences_are_checked(tmp_path, default_yaml, pair):
    msg = _error(tmp_path, _edit(default_yaml, "record.pursuit.seed_differences", [pair]), RecordPursuitParams,
                 "record.pursuit")
    assert "seed_differences" in msg and pair in msg
