"""Typed, validated params: one frozen dataclass per ``params.yaml`` section.

Each field carries its bounds in ``metadata`` (``ge``, ``gt``, ``le``, ``lt``, ``choices``); the loader
checks every key and value against the dataclass and fails at once with one line naming the key, what
was given and what is allowed (:class:`ParamsError`).
"""
from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")

PARAMS_FILE = Path("params.yaml")


class ParamsError(ValueError):
    """A params.yaml key is unknown, missing, of the wrong type or out of range."""


def spec(default: Any = dataclasses.MISSING, *, doc: str = "", **bounds: Any) -> Any:
    """A dataclass field with a docstring and bounds (``ge``, ``gt``, ``le``, ``lt``, ``choices``)."""
    kwargs: dict[str, Any] = {"metadata": {"doc": doc, **bounds}}
    if default is dataclasses.MISSING:
        return dataclasses.field(**kwargs)
    if isinstance(default, (list, dict, tuple)) or dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda d=default: d, **kwargs)
    return dataclasses.field(default=default, **kwargs)


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (tuple, list):
        return f"a list of {_describe(get_args(tp)[0])}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp):
        return f"a mapping with keys {', '.join(f.name for f in dataclasses.fields(tp))}"
    return {int: "an int", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _convert(tp: Any, value: Any, key: str, where: str) -> Any:
    """Convert a yaml value to ``tp`` or raise ParamsError naming ``key``."""
    origin = get_origin(tp)
    bad = ParamsError(f"{where}: {key} must be {_describe(tp)}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad
        return build(tp, value, prefix=key, where=where)
    if origin is Literal:
        if value not in get_args(tp):
            raise bad
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in get_args(tp):
            try:
                return _convert(arg, value, key, where)
            except ParamsError:
                continue
        raise bad
    if tp is type(None):
        if value is not None:
            raise bad
        return None
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise bad
        (item_tp, *_rest) = get_args(tp)
        return tuple(_convert(item_tp, v, f"{key}[{i}]", where) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    raise TypeError(f"unsupported param type {tp!r} for {key}")


def _check_bounds(value: Any, meta: dict[str, Any], key: str, where: str) -> None:
    checks = {
        "ge": (lambda v, b: v >= b, "≥"),
        "gt": (lambda v, b: v > b, ">"),
        "le": (lambda v, b: v <= b, "≤"),
        "lt": (lambda v, b: v < b, "<"),
    }
    items = value if isinstance(value, tuple) else (value,)
    for name, (ok, sym) in checks.items():
        if name in meta and value is not None:
            for v in items:
                if isinstance(v, (int, float)) and not ok(v, meta[name]):
                    raise ParamsError(f"{where}: {key} must be {sym} {meta[name]}, got {value!r}")
    if "choices" in meta:
        for v in items:
            if v not in meta["choices"]:
                allowed = ", ".join(repr(c) for c in meta["choices"])
                raise ParamsError(f"{where}: {key} must be one of {allowed}, got {v!r}")


def build(cls: type[T], mapping: dict[str, Any], prefix: str = "", where: str = "params.yaml") -> T:
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and bad values by name."""
    if not isinstance(mapping, dict):
        raise ParamsError(f"{where}: {prefix or 'top level'} must be a mapping, got {mapping!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        allowed = ", ".join(fields)
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ParamsError(f"{where}: unknown key {key!r}; allowed keys: {allowed}")
    values = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in mapping:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ParamsError(f"{where}: missing key {key!r} ({_describe(hints[name])})")
            continue
        value = _convert(hints[name], mapping[name], key, where)
        _check_bounds(value, dict(f.metadata), key, where)
        values[name] = value
    try:
        obj = cls(**values)
    except ParamsError:
        raise
    except (TypeError, ValueError) as exc:
        raise ParamsError(f"{where}: {prefix or cls.__name__}: {exc}") from exc
    return obj


def read_yaml(path: Path = PARAMS_FILE) -> dict[str, Any]:
    """Read params.yaml, with a one-line error for a missing or malformed file."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ParamsError(f"{path}: file not found") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ParamsError(f"{path}: malformed YAML{at}: {problem}") from None
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: top level must be a mapping of sections, got {type(data).__name__}")
    return data


def load_params(cls: type[T], section: str, path: Path = PARAMS_FILE) -> T:
    """Load the dotted ``section`` (e.g. ``"simulate.pursuit"``) of params.yaml into ``cls``."""
    node: Any = read_yaml(path)
    walked = []
    for part in section.split("."):
        walked.append(part)
        if not isinstance(node, dict) or part not in node:
            raise ParamsError(f"{path}: missing section {'.'.join(walked)!r}")
        node = node[part]
    return build(cls, node, prefix=section, where=str(path))


def to_dict(obj: Any) -> Any:
    """Plain-data form of a params dataclass (for artifact metadata)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------
# Sections. One frozen dataclass per params.yaml section; the docstring under each field is its doc.
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GameParams:
    """simulate.pursuit.game: the pursuit game of Table 5 (DESIGN.md §2)."""

    dt: float = spec(1.0, gt=0, doc="simulation step (s)")
    max_steps: int = spec(500, ge=1, doc="game length limit in steps (500 s at dt = 1 s)")
    turn_rate_deg: float = spec(30.0, gt=0, le=180, doc="pursuer max turn rate ω (deg/s)")
    max_accel: float = spec(4.0, gt=0, doc="pursuer max |acceleration| (m/s²)")
    pursuer_max_speed: float = spec(2.0, gt=0, doc="pursuer max speed (m/s)")
    target_max_speed: float = spec(8.0, ge=0, doc="target speed is drawn U(0, this) (m/s)")
    capture_radius: float = spec(50.0, gt=0, doc="capture radius ε (m)")
    max_separation: float = spec(1200.0, gt=0, doc="separation that ends the game as a loss (m)")
    arena_size: float = spec(1200.0, gt=0, doc="side of the square arena for initial positions (m)")
    azimuth_noise_deg: float = spec(3.0, ge=0, doc="bearing measurement noise σθ (deg)")
    range_noise: float = spec(50.0, ge=0, doc="range measurement noise σr (m)")
    target_process_noise: float = spec(1.0e-10, ge=0, doc="target process-noise intensity q (Q·q)")
    pursuer_pos_sigma: float = spec(10.0, ge=0, doc="pursuer self-estimate position σ (m), 'GPS'")
    pursuer_vel_sigma: float = spec(0.1, ge=0, doc="pursuer self-estimate velocity σ (m/s)")
    track_velocity_sigma: float = spec(8.0, gt=0, doc="initial track velocity σ (m/s)")
    reward: str = spec("seed", choices=("seed", "closing"),
                       doc="seed: −distance per step (Eq. 8); closing: distance closed per step")
    capture_bonus: float = spec(1500.0, doc="terminal reward on capture is this minus the time")
    loss_penalty: float = spec(1500.0, doc="terminal reward on a loss is minus this")


@dataclasses.dataclass(frozen=True)
class PursuitScenarioParams:
    """simulate.pursuit: seeded train and test scenarios of the pursuit game."""

    seed: int = spec(0, ge=0, doc="seed of the scenario draw")
    n_train: int = spec(30000, ge=1, doc="train scenarios (30,000 in the seed)")
    n_test: int = spec(5000, ge=1, doc="fixed test scenarios, shared by every policy")
    pursuer_initial_speed_low: float = spec(0.0, ge=0, doc="pursuer initial speed ~ U(low, high) (m/s)")
    pursuer_initial_speed_high: float = spec(2.0, ge=0, doc="upper end; at most the pursuer max speed")
    game: GameParams = spec(GameParams(), doc="game dynamics (Table 5)")

    def __post_init__(self) -> None:
        if self.pursuer_initial_speed_high > self.game.pursuer_max_speed:
            raise ParamsError(
                "params.yaml: simulate.pursuit.pursuer_initial_speed_high must be ≤ "
                f"game.pursuer_max_speed ({self.game.pursuer_max_speed}), "
                f"got {self.pursuer_initial_speed_high}")
        if self.pursuer_initial_speed_low > self.pursuer_initial_speed_high:
            raise ParamsError(
                "params.yaml: simulate.pursuit.pursuer_initial_speed_low must be ≤ "
                f"pursuer_initial_speed_high ({self.pursuer_initial_speed_high}), "
                f"got {self.pursuer_initial_speed_low}")


@dataclasses.dataclass(frozen=True)
class BaselineParams:
    """record.pursuit.baselines: the classical guidance laws."""

    policies: tuple[str, ...] = spec(
        ("bearing", "bearing_full_speed", "intercept", "pn"),
        choices=("bearing", "bearing_full_speed", "intercept", "pn"),
        doc="which baselines play the test scenarios")
    pn_gain: float = spec(3.0, gt=0, doc="proportional-navigation gain N")


@dataclasses.dataclass(frozen=True)
class RecordPursuitParams:
    """record.pursuit: every policy plays the fixed test scenarios in the batched simulator."""

    batch_size: int = spec(5000, ge=1, doc="games simulated at once")
    save_steps: bool = spec(True, doc="write the per-step table (large at full scale)")
    baselines: BaselineParams = spec(BaselineParams(), doc="classical baselines")
    speed_bins: tuple[float, ...] = spec((0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0), ge=0,
                                         doc="bin edges of target speed for the figures (m/s)")
    distance_bins: tuple[float, ...] = spec((0.0, 200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0), ge=0,
                                            doc="bin edges of initial distance (m)")
    angle_bins: int = spec(12, ge=2, doc="number of bins of initial angle over [−π, π]")
