"""params.yaml as the one source of values, and 100 malformed mutations → 100 one-line errors by key.

Every section's dataclass is walked: each of its fields must be written in params.yaml (so the yaml,
not a dataclass default, says what a run uses). Then seeded mutations of the real params.yaml — a
wrong type, an unknown key, an out-of-range value, a missing section — must each fail with one
ParamsError line that names the mutated key; any other exception (a traceback) fails the test.
"""
from __future__ import annotations

import copy
import dataclasses
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml

from stages.params import (ClusterObstacleParams, ClusterPursuitParams, EncodeObstacleParams, ObstacleTrainParams,
                           ObstacleWorldParams, ParamsError, PredictObstacleParams, PursuitScenarioParams,
                           RecordObstacleParams, RecordPursuitParams, TrainPursuitParams, load_params)

REPO = Path(__file__).resolve().parents[2]
SECTIONS = {
    "simulate.pursuit": PursuitScenarioParams, "simulate.obstacles": ObstacleWorldParams,
    "train.pursuit": TrainPursuitParams, "train.obstacles": ObstacleTrainParams,
    "record.pursuit": RecordPursuitParams, "record.obstacles": RecordObstacleParams,
    "encode.obstacles": EncodeObstacleParams, "cluster.pursuit": ClusterPursuitParams,
    "cluster.obstacles": ClusterObstacleParams, "predict.obstacles": PredictObstacleParams,
}
N_MUTATIONS = 100


@pytest.fixture(scope="module")
def default_yaml() -> dict:
    return yaml.safe_load((REPO / "params.yaml").read_text())


def _node(data: dict, dotted: str):
    for part in dotted.split("."):
        data = data[part]
    return data


def _fields(cls, prefix: str):
    """(dotted key, field, its dataclass) for every field, nested dataclasses walked."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}"
        yield key, f, hints[f.name]
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _fields(hints[f.name], key)


@pytest.mark.parametrize("section", SECTIONS)
def test_every_field_is_written_in_params_yaml(section, default_yaml):
    missing = []
    for key, _f, _tp in _fields(SECTIONS[section], section):
        try:
            _node(default_yaml, key)
        except (KeyError, TypeError):
            missing.append(key)
    assert not missing, f"params.yaml lacks {missing}"


def _mutations(default_yaml: dict) -> list[tuple[str, str, str, object]]:
    """(section, kind, dotted key, value) for every possible mutation."""
    out = []
    for section, cls in SECTIONS.items():
        out.append((section, "missing_section", section, None))
        for key, f, tp in _fields(cls, section):
            value = _node(default_yaml, key)
            if dataclasses.is_dataclass(tp):
                out.append((section, "unknown_key", f"{key}.bogus_key", 1))
                out.append((section, "wrong_type", key, "not-a-mapping"))
                continue
            if isinstance(value, bool):
                out.append((section, "wrong_type", key, "yes please"))
            elif isinstance(value, (int, float)):
                out.append((section, "wrong_type", key, "ten"))
                meta = f.metadata
                for bound in ("ge", "gt"):
                    if bound in meta:
                        low = meta[bound] - (1 if isinstance(value, int) else 1.0)
                        out.append((section, "out_of_range", key, low))
                for bound in ("le", "lt"):
                    if bound in meta:
                        out.append((section, "out_of_range", key, meta[bound] + (1 if isinstance(value, int) else 1.0)))
            elif isinstance(value, str):
                out.append((section, "wrong_type", key, 12345))
            elif isinstance(value, list):
                out.append((section, "wrong_type", key, "not-a-list"))
                if value:
                    out.append((section, "wrong_type_in_list", key, [{"a": 1}] + value[1:]))
        out.append((section, "unknown_key", f"{section}.bogus_key", 1))
    return out


def _apply(data: dict, kind: str, key: str, value) -> dict:
    data = copy.deepcopy(data)
    *parents, last = key.split(".")
    node = data
    for p in parents:
        node = node[p]
    if kind == "missing_section":
        del node[last]
    else:
        node[last] = value
    return data


def test_one_hundred_malformed_params_give_one_line_errors_naming_the_key(tmp_path, default_yaml):
    every = _mutations(default_yaml)
    assert len(every) >= N_MUTATIONS
    # every section once without its mapping, the rest a seeded draw of the other kinds
    sections = [i for i, m in enumerate(every) if m[1] == "missing_section"]
    others = [i for i, m in enumerate(every) if m[1] != "missing_section"]
    picks = sections + list(np.random.default_rng(12).choice(others, N_MUTATIONS - len(sections), replace=False))
    assert len(picks) == N_MUTATIONS
    kinds = {every[i][1] for i in picks}
    assert {"wrong_type", "unknown_key", "out_of_range", "missing_section"} <= kinds, kinds
    failures = []
    for i in picks:
        section, kind, key, value = every[i]
        path = tmp_path / f"params_{i}.yaml"
        path.write_text(yaml.safe_dump(_apply(default_yaml, kind, key, value), sort_keys=False))
        try:
            load_params(SECTIONS[section], section, path)
        except ParamsError as exc:
            msg = str(exc)
            named = key.rsplit(".", 1)[-1] if kind == "unknown_key" else key
            if "\n" in msg or named not in msg:
                failures.append(f"{kind} {key}: {msg!r}")
        except Exception as exc:  # a traceback, not a message
            failures.append(f"{kind} {key}: {type(exc).__name__}: {exc}")
        else:
            failures.append(f"{kind} {key} = {value!r}: accepted")
    assert not failures, "\n".join(failures)
