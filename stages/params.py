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

import numpy as np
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
    track_velocity_sigma: float = spec(8.0, gt=0, doc="initial track velocity σ per axis (m/s); consistent when it "
                                                       "matches the scenarios' spread (target_max_speed/√6 for a "
                                                       "uniform speed and heading)")
    measurement_covariance_at: str = spec(
        "predicted", choices=("predicted", "measured"),
        doc="where the converted measurement's R is evaluated: at the filter's predicted position "
            "(consistent: mean NEES ≈ 4) or at the noisy measured range and bearing (the earlier form, "
            "overconfident: mean NEES ≈ 5)")
    line_of_sight_from: str = spec(
        "propagated", choices=("propagated", "current"),
        doc="with measurement_covariance_at: predicted, where R's line of sight to the prediction starts: "
            "the pursuer's previous self-estimate advanced one step (independent of this step's "
            "self-position noise, which is also in z) or this step's estimate (correlated with z's "
            "error: biases the track along the line of sight)")
    unbiased_conversion: bool = spec(
        True, doc="with measurement_covariance_at: predicted, scale the converted range by exp(σθ²/2) so "
                  "the converted position is unbiased (E[cos ε] = exp(−σθ²/2); Mo et al. 1998)")
    reward: str = spec("seed", choices=("seed", "closing", "potential"),
                       doc="seed: −distance per step (Eq. 8); closing: distance closed per step (not "
                           "policy-preserving); potential: exact potential-based shaping, Φ = −distance, "
                           "Φ(terminal) = 0 (stages.simulate.dynamics.reward)")
    shaping_gamma: float = spec(0.99, gt=0, le=1, doc="γ of the potential reward's shaping term; training "
                                                       "sets it to train.pursuit.gamma")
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
        g = self.game
        if g.capture_radius >= g.max_separation:
            raise ParamsError("params.yaml: simulate.pursuit.game.capture_radius must be < max_separation "
                              f"({g.max_separation}), got {g.capture_radius}")
        if g.arena_size * np.sqrt(2) <= g.capture_radius:
            raise ParamsError("params.yaml: simulate.pursuit.game.arena_size must exceed capture_radius/√2 "
                              f"({g.capture_radius / np.sqrt(2):.1f}) so a start outside capture exists, "
                              f"got {g.arena_size}")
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


# The DDPG variants (stages.train.ddpg.VARIANT_OBS names what each observes) and the guidance laws a
# residual policy may start from (stages.simulate.baselines.make_baselines).
PURSUIT_VARIANTS = ("full", "no_covariance", "no_uncertainty", "residual")
PURSUIT_LAWS = ("bearing", "bearing_full_speed", "intercept", "pn", "intercept_radius", "robust_intercept")


@dataclasses.dataclass(frozen=True)
class BaselineParams:
    """record.pursuit.baselines: the classical guidance laws."""

    policies: tuple[str, ...] = spec(
        PURSUIT_LAWS, choices=PURSUIT_LAWS,
        doc="which baselines play the test scenarios")
    pn_gain: float = spec(3.0, gt=0, doc="proportional-navigation gain N")
    capture_margin: float = spec(0.9, ge=0, le=1, doc="intercept_radius / robust_intercept aim this share of "
                                                       "the capture radius short of the target's centre")
    sigma_kappa: float = spec(1.0, gt=0, doc="robust_intercept's sigma-point spread κ (Julier and Uhlmann)")


@dataclasses.dataclass(frozen=True)
class RecordPursuitParams:
    """record.pursuit: every policy plays the fixed test scenarios in the batched simulator."""

    batch_size: int = spec(5000, ge=1, doc="games simulated at once")
    save_steps: bool = spec(True, doc="write the per-step table (large at full scale)")
    baselines: BaselineParams = spec(BaselineParams(), doc="classical baselines")
    ddpg_variants: tuple[str, ...] = spec(("full", "no_covariance", "no_uncertainty"), choices=PURSUIT_VARIANTS,
                                          doc="trained DDPG variants that play (data/train/pursuit_<v>.zip)")
    activations_variant: str = spec("full", choices=PURSUIT_VARIANTS,
                                    doc="the DDPG variant whose 702 actor activations are recorded")
    ddpg_batch_size: int = spec(1000, ge=1, doc="games at once for DDPG (bounds the activations in memory)")
    gallery_wins: int = spec(17, ge=0, doc="DDPG wins drawn in the trajectories figure (Figure 13)")
    speed_bins: tuple[float, ...] = spec((0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0), ge=0,
                                         doc="bin edges of target speed for the figures (m/s)")
    distance_bins: tuple[float, ...] = spec((0.0, 200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0), ge=0,
                                            doc="bin edges of initial distance (m)")
    angle_bins: int = spec(12, ge=2, doc="number of bins of initial angle over [−π, π]")
    seed_variants: tuple[str, ...] = spec((), choices=PURSUIT_VARIANTS,
                                          doc="variants whose every trained seed (train.pursuit.seed and "
                                              "extra_seeds) plays the test games for the over-seeds table")
    seed_differences: tuple[str, ...] = spec((), doc="paired differences over seeds and scenarios, each "
                                                     "'<a>_minus_<b>' (a a seed variant; b a seed variant or "
                                                     "a baseline, whose one deterministic run pairs every seed)")
    bootstrap: int = spec(2000, ge=100, doc="bootstrap draws of the over-seeds intervals")
    bootstrap_seed: int = spec(0, ge=0, doc="seed of the bootstrap draws")
    confidence: float = spec(0.95, gt=0, lt=1, doc="coverage of the over-seeds intervals")

    def __post_init__(self) -> None:
        for pair in self.seed_differences:
            a, sep, b = pair.partition("_minus_")
            if not sep or a not in self.seed_variants or b not in (*self.seed_variants, *self.baselines.policies):
                raise ParamsError(f"params.yaml: record.pursuit.seed_differences entries must be '<a>_minus_<b>' "
                                  f"with a in seed_variants {list(self.seed_variants)} and b a seed variant or a "
                                  f"baseline {list(self.baselines.policies)}, got {pair!r}")


# --------------------------------------------------------------------------------------------
# Obstacle world (Chapter 4, DESIGN.md §4): simulate.obstacles, train.obstacles, record.obstacles.
# --------------------------------------------------------------------------------------------
# pole..vehicle are the test world's shift: thin (pole, fence, cone), reflective (mirror panel),
# oddly coloured (crate), moving-looking (vehicle) and organic (tree) shapes the train world lacks.
# The last three are the shift world's own (a validation shift): a large blue sphere, a stack of
# purple / green boxes and an orange barrel, absent from both other worlds.
OBSTACLE_KINDS = ("building", "jersey_barrier", "wall", "red_smooth", "pole", "tree", "cone",
                  "fence", "mirror_panel", "crate", "vehicle", "boulder", "pillar", "barrel")
GROUND_MATERIALS = ("grass", "asphalt", "gravel", "dirt")
ENVIRONMENT_PROPERTIES = ("day", "dusk", "night", "rain", "snow", "lava_ground", "sand_ground",
                          "red_objects", "sensor_noise", "corrupted")
# ground / sky / tilted knock the camera out of its housing; black and smeared leave its pose alone
# and act on the image only (a covered lens; a smeared, greasy or cracked lens).
FAULT_MODES = ("ground", "sky", "tilted", "black", "smeared")
# The obstacle worlds, in seed order (world_rng keys on the index: append, never reorder): train,
# test, and shift (a validation shift used only to choose defaults, never reported).
WORLDS = ("train", "test", "shift")
# A world-level image condition applied to every frame of a world, on top of its property.
WORLD_CONDITIONS = ("none", "haze")


@dataclasses.dataclass(frozen=True)
class PropertyMixParams:
    """simulate.obstacles.property_mix: relative weight of each environment property (one per path)."""

    day: float = spec(1.0, ge=0, doc="daylight, high sun")
    dusk: float = spec(1.0, ge=0, doc="low orange sun, dim sky")
    night: float = spec(1.0, ge=0, doc="no sun; the robot's headlamp only")
    rain: float = spec(1.0, ge=0, doc="grey fog plus rain streaks drawn over the image")
    snow: float = spec(1.0, ge=0, doc="white fog, snow ground plus flakes drawn over the image")
    lava_ground: float = spec(1.0, ge=0, doc="glowing lava ground texture")
    sand_ground: float = spec(1.0, ge=0, doc="sand ground texture")
    red_objects: float = spec(1.0, ge=0, doc="every obstacle red and smooth (specular)")
    sensor_noise: float = spec(1.0, ge=0, doc="Gaussian pixel noise")
    corrupted: float = spec(1.0, ge=0, doc="blocks, stripes and JPEG compression artefacts")

    def __post_init__(self) -> None:
        if sum(dataclasses.astuple(self)) <= 0:
            raise ParamsError("params.yaml: simulate.obstacles.property_mix must have a weight > 0")


@dataclasses.dataclass(frozen=True)
class ObstacleLayoutParams:
    """simulate.obstacles.<world>: the obstacle layout and the paths driven through one world."""

    n_paths: int = spec(600, ge=1, doc="seeded paths driven in this world (frames = n_paths × steps_per_path)")
    n_obstacles: int = spec(70, ge=1, doc="obstacles placed in the arena")
    arena_size: float = spec(90.0, gt=10, doc="side of the square arena holding the obstacles (m)")
    min_gap: float = spec(3.0, ge=0, doc="minimum free gap between obstacle bounding circles (m)")
    kinds: tuple[str, ...] = spec(("building", "jersey_barrier", "wall", "red_smooth"),
                                  choices=OBSTACLE_KINDS, doc="obstacle kinds placed in this world")
    ground: str = spec("grass", choices=GROUND_MATERIALS,
                       doc="ground material of the properties that keep the world's own ground "
                           "(all but snow, lava_ground and sand_ground)")
    fault_paths_per_mode: int = spec(44, ge=0,
                                     doc="extra sensor-fault paths per fault mode, driven after the n_paths "
                                         "healthy ones (their properties follow the mix)")
    condition: str = spec("none", choices=WORLD_CONDITIONS,
                          doc="image condition of this world's paths, on top of their property "
                              "(haze: blended toward a warm grey haze, effects.haze_strength)")
    condition_share: float = spec(1.0, ge=0, le=1,
                                  doc="share of each property's paths that carry the condition (the rest "
                                      "show the world's kinds and ground alone)")

    def __post_init__(self) -> None:
        if not self.kinds:
            raise ParamsError("params.yaml: simulate.obstacles.<world>.kinds must name at least one kind")


@dataclasses.dataclass(frozen=True)
class LidarParams:
    """simulate.obstacles.lidar: the simulated planar LiDAR across the camera's field of view."""

    n_rays: int = spec(121, ge=3, doc="rays spread evenly across the horizontal field of view")
    height: float = spec(0.4, gt=0, doc="height of the scan plane above the ground (m)")
    max_range: float = spec(30.0, gt=0, doc="farthest return (m); no return reads as this range")
    blocked_distance: float = spec(6.0, gt=0, doc="a frame is 'blocked' if the nearest return is closer (m)")

    def __post_init__(self) -> None:
        if self.blocked_distance >= self.max_range:
            raise ParamsError("params.yaml: simulate.obstacles.lidar.blocked_distance must be < max_range "
                              f"({self.max_range}), got {self.blocked_distance}")


@dataclasses.dataclass(frozen=True)
class LabelParams:
    """simulate.obstacles.labels: thresholds of the expert condition labels (Table 12), from the truth."""

    near_range: float = spec(10.0, gt=0, doc="'object off to left/right': nearest obstacle closer than this (m)")
    side_bearing_deg: float = spec(10.0, ge=0, lt=90, doc="... and at least this far off the heading (deg)")
    clear_range: float = spec(10.0, gt=0, doc="'clear': no LiDAR return closer than this (m)")
    dark_luminance: float = spec(0.2, gt=0, lt=1, doc="'dark': mean image luminance in [0, 1] below this")
    shadow_range: float = spec(10.0, gt=0, doc="'shadow': the nearest face, closer than this (m), ...")
    shadow_cos: float = spec(0.05, ge=-1, le=1, doc="... faces away from the sun: cos(normal, sun) below this")
    building_close_range: float = spec(10.0, gt=0, doc="'building close': a building return closer than this (m)")
    barrier_range: float = spec(8.0, gt=0, doc="'barrier': a jersey barrier or wall return closer than this (m)")
    very_close_range: float = spec(3.0, gt=0, doc="'obstacle very close': nearest return closer than this (m)")
    close_range: float = spec(8.0, gt=0, doc="'obstacle close': nearest return in [very_close_range, this) (m)")
    smooth_range: float = spec(10.0, gt=0, doc="'smooth surface': a smooth (red) obstacle return closer than this (m)")

    def __post_init__(self) -> None:
        if self.very_close_range >= self.close_range:
            raise ParamsError("params.yaml: simulate.obstacles.labels.very_close_range must be < close_range "
                              f"({self.close_range}), got {self.very_close_range}")


@dataclasses.dataclass(frozen=True)
class EffectParams:
    """simulate.obstacles.effects: strengths of the image-space effects of some properties."""

    noise_sigma: float = spec(0.08, ge=0, le=1, doc="sensor_noise: Gaussian pixel noise σ (fraction of full scale)")
    rain_streaks: int = spec(90, ge=0, doc="rain: streaks drawn per frame (at 128 px; scales with area)")
    snow_flakes: int = spec(160, ge=0, doc="snow: flakes drawn per frame (at 128 px; scales with area)")
    fog_start: float = spec(4.0, ge=0, doc="rain/snow: fog starts at this distance (m)")
    fog_end: float = spec(35.0, gt=0, doc="rain/snow: fog is opaque beyond this distance (m)")
    jpeg_quality: int = spec(8, ge=1, le=100, doc="corrupted: JPEG quality of the compression artefacts")
    corrupt_blocks: int = spec(4, ge=0, doc="corrupted: at most this many displaced or coloured blocks")
    haze_strength: float = spec(0.35, ge=0, le=1,
                                doc="condition haze: weight of the warm grey haze blended into every frame")

    def __post_init__(self) -> None:
        if self.fog_start >= self.fog_end:
            raise ParamsError("params.yaml: simulate.obstacles.effects.fog_start must be < fog_end "
                              f"({self.fog_end}), got {self.fog_start}")


@dataclasses.dataclass(frozen=True)
class ObstacleWorldParams:
    """simulate.obstacles: the MuJoCo obstacle world, its paths, LiDAR truth and labels."""

    seed: int = spec(0, ge=0, doc="seed of layouts, paths, properties, faults and image effects")
    image_size: int = spec(128, ge=64, le=1024, doc="square frame side (px; the CNN needs ≥ 64); the seed used 800")
    fovy_deg: float = spec(60.0, gt=10, lt=150, doc="camera field of view (deg), vertical = horizontal")
    camera_height: float = spec(0.6, gt=0, doc="camera height above the ground (m)")
    steps_per_path: int = spec(20, ge=1, doc="frames per path")
    step_length: float = spec(0.6, gt=0, doc="distance driven between frames (m)")
    start_distance_min: float = spec(3.0, ge=0, doc="a path starts this far or more from its target obstacle (m)")
    start_distance_max: float = spec(16.0, gt=0, doc="... and at most this far (m)")
    aim_jitter_deg: float = spec(25.0, ge=0, le=180, doc="initial heading = bearing to the target ± U(this) (deg)")
    heading_noise_deg: float = spec(3.0, ge=0, doc="heading random walk σ per step (deg)")
    clearance: float = spec(1.0, gt=0, doc="the robot keeps this far from every obstacle footprint (m)")
    fault_modes: tuple[str, ...] = spec(FAULT_MODES, choices=FAULT_MODES,
                                        doc="sensor faults: the camera knocked out of its housing (ground, "
                                            "sky, tilted) or its lens covered (black) or smeared")
    sheet_samples: int = spec(3, ge=1, le=10, doc="contact sheet: sample frames per property and world")
    property_mix: PropertyMixParams = spec(PropertyMixParams(), doc="mix of environment properties")
    lidar: LidarParams = spec(LidarParams(), doc="simulated LiDAR")
    labels: LabelParams = spec(LabelParams(), doc="expert label thresholds (Table 12)")
    effects: EffectParams = spec(EffectParams(), doc="image-space effects")
    train: ObstacleLayoutParams = spec(ObstacleLayoutParams(), doc="the train world")
    test: ObstacleLayoutParams = spec(
        ObstacleLayoutParams(n_paths=200, n_obstacles=90, arena_size=70.0, min_gap=2.0,
                             kinds=("pole", "tree", "cone", "fence", "mirror_panel", "crate", "vehicle"),
                             ground="asphalt", fault_paths_per_mode=10),
        doc="the test world: a denser layout of kinds absent from train, on another ground")
    shift: ObstacleLayoutParams = spec(
        ObstacleLayoutParams(n_paths=100, n_obstacles=70, arena_size=80.0, min_gap=3.0,
                             kinds=("boulder", "pillar", "barrel"), ground="grass",
                             fault_paths_per_mode=0, condition="haze", condition_share=0.5),
        doc="the shift world (validation shift, only to choose defaults): kinds absent from train and "
            "test on the train ground, and a haze on half of its paths")

    def __post_init__(self) -> None:
        if self.start_distance_min >= self.start_distance_max:
            raise ParamsError("params.yaml: simulate.obstacles.start_distance_min must be < start_distance_max "
                              f"({self.start_distance_max}), got {self.start_distance_min}")
        for world in WORLDS:
            if getattr(self, world).fault_paths_per_mode > 0 and not self.fault_modes:
                raise ParamsError("params.yaml: simulate.obstacles.fault_modes must name a mode when "
                                  f"simulate.obstacles.{world}.fault_paths_per_mode > 0")


@dataclasses.dataclass(frozen=True)
class ObstacleTrainParams:
    """train.obstacles: the AlexNet-shaped blocked/free classifier, trained on the train world only."""

    seed: int = spec(0, ge=0, doc="seed of the weights, the split and the batch order")
    epochs: int = spec(6, ge=1, doc="passes over the training frames")
    max_steps: int = spec(0, ge=0, doc="stop after this many optimiser steps (0: no limit; tiny runs)")
    batch_size: int = spec(64, ge=1, doc="frames per optimiser step")
    lr: float = spec(2.0e-4, gt=0, doc="Adam learning rate")
    weight_decay: float = spec(1.0e-4, ge=0, doc="Adam (L2) weight decay")
    dropout: float = spec(0.5, ge=0, lt=1, doc="dropout before the first two FC layers (AlexNet)")
    channels: tuple[int, ...] = spec((64, 192, 384, 256, 256), ge=1,
                                     doc="output channels of the 5 conv layers (torchvision AlexNet)")
    hidden: int = spec(4096, ge=1, doc="width of FC1 and of the penultimate FC2 layer (behaviour size)")
    val_fraction: float = spec(0.1, ge=0, lt=1, doc="share of train-world paths held out for validation")
    flip: bool = spec(True, doc="augment with horizontal flips (blocked/free is mirror-invariant)")
    eval_batch_size: int = spec(256, ge=1, doc="frames per inference batch")
    threads: int = spec(2, ge=1, doc="torch CPU threads")

    def __post_init__(self) -> None:
        if len(self.channels) != 5:
            raise ParamsError("params.yaml: train.obstacles.channels must list 5 conv widths, "
                              f"got {len(self.channels)}")


@dataclasses.dataclass(frozen=True)
class RecordObstacleParams:
    """record.obstacles: the classifier over every frame, with its penultimate activations."""

    batch_size: int = spec(256, ge=1, doc="frames per inference batch")
    activation_dtype: str = spec("float16", choices=("float16", "float32"),
                                 doc="storage type of the 4096 penultimate activations")
    threads: int = spec(2, ge=1, doc="torch CPU threads")
    seed: int = spec(0, ge=0, doc="seed of the roles' draw of paths (stages.record.roles)")
    calibrate_fraction: float = spec(0.5, gt=0, lt=1,
                                     doc="share of held-out train-world paths (per property) and of train-world "
                                         "fault episodes (per mode) that choose; the rest only report")
    report_only_fault_modes: tuple[str, ...] = spec(("smeared",), choices=FAULT_MODES,
                                                    doc="fault modes never chosen on: all their episodes report")


@dataclasses.dataclass(frozen=True)
class ResidualParams:
    """train.pursuit.residual: the residual variant (Silver et al. 2018; Johannink et al. 2019): the action
    is a guidance law's command from the Kalman estimate plus a learned, bounded correction."""

    law: str = spec("intercept", choices=PURSUIT_LAWS, doc="the guidance law under the correction")
    bound: float = spec(0.5, gt=0, le=2, doc="the correction's bound as a share of each action's half-range "
                                             "(max_accel, ω·dt): 1 lets it cancel the law's command, 2 "
                                             "reach any action from any command")
    init_scale: float = spec(0.0, ge=0, le=1, doc="the actor's output layer starts at this times SB3's "
                                                  "initialisation (0: a zero correction, so the untrained "
                                                  "agent plays the law)")
    keep_law: bool = spec(False, doc="validate the untrained agent (step 0: the law itself) too, so keep_best "
                                     "may keep it")
    critic_burn_in: int = spec(0, ge=0, doc="env steps after learning_starts during which only the critic "
                                            "learns (the actor's learning rate is 0): the burn-in of Silver "
                                            "et al. 2018, so a still-random critic does not steer the "
                                            "correction away from the law")


@dataclasses.dataclass(frozen=True)
class TrainPursuitParams:
    """train.pursuit: SB3 DDPG on the train scenarios (Table 8); one model per (variant, seed)."""

    seed: int = spec(0, ge=0, doc="seed of SB3, the envs and the noise of the named agents "
                                  "(data/train/pursuit_<variant>.zip, which the later stages read)")
    extra_seeds: tuple[int, ...] = spec((), ge=0, doc="further seeds of the variants in seed_variants, for "
                                                      "the over-seeds table (data/train/pursuit_seeds/)")
    seed_variants: tuple[str, ...] = spec(("full", "no_covariance", "residual"), choices=PURSUIT_VARIANTS,
                                          doc="variants trained on every seed; the others on `seed` alone")
    residual: ResidualParams = spec(ResidualParams(), doc="the residual variant")
    total_timesteps: int = spec(300_000, ge=1, doc="env steps of training (the seed: 30,000 episodes)")
    learning_starts: int = spec(10_000, ge=0, doc="warm-up env steps before the first update")
    warmup_policy: str = spec("random", choices=("random", "bearing", "bearing_full_speed", "intercept", "pn"),
                              doc="who acts in the warm-up: uniform random actions (SB3's default) or a "
                                  "guidance law plus the exploration noise")
    buffer_size: int = spec(1_000_000, ge=1, doc="replay buffer capacity (transitions)")
    batch_size: int = spec(64, ge=1, doc="minibatch size (Table 8: 64)")
    gamma: float = spec(0.99, gt=0, le=1, doc="discount (Table 8: 0.99)")
    n_steps: int = spec(5, ge=1, doc="n-step returns in the critic's target (SB3 NStepReplayBuffer; 1 = the seed's)")
    tau: float = spec(0.01, gt=0, le=1, doc="SB3 tau: share of the online weights per update (= 1 − the seed's 0.99)")
    learning_rate: float = spec(1.0e-3, gt=0, doc="Adam learning rate, actor and critic (SB3 uses one)")
    learning_rate_final: float = spec(0.0, ge=0, doc="if > 0, the learning rate decays linearly to this by the "
                                                     "end of training (0: constant)")
    hidden: tuple[int, ...] = spec((400, 300), ge=1, doc="hidden layer widths (Table 8: 400 × 300)")
    batch_norm: bool = spec(False, doc="batch normalisation on the hidden layers (the seed's setting; chosen on the "
                                       "selection set, scripts/pursuit_levers.py)")
    obs_transform: str = spec("egocentric", choices=("egocentric", "scaled"),
                              doc="input transform of the variants with velocities (full, no_covariance); "
                                  "no_uncertainty always uses scaled")
    reward: str = spec("closing", choices=("seed", "closing", "potential"),
                       doc="reward paid in training (stages.simulate.dynamics.reward)")
    reward_scale: float = spec(1.0e-3, gt=0, doc="rewards are multiplied by this in training")
    capture_bonus: float = spec(1500.0, doc="training's terminal reward on capture is this minus the time")
    loss_penalty: float = spec(0.0, doc="training's terminal penalty on a loss (the closing reward "
                                        "already charges the distance lost, so 0 adds no flee incentive)")
    noise: str = spec("gaussian", choices=("gaussian", "ornstein_uhlenbeck", "none"),
                      doc="exploration noise process N (the seed names none)")
    noise_sigma: float = spec(0.2, ge=0, doc="noise std in normalised action units ([-1, 1])")
    noise_sigma_final_share: float = spec(1.0, ge=0, le=1,
                                          doc="share of noise_sigma left at the end of training, reached by a "
                                              "linear decay (1: constant noise)")
    curriculum_steps: int = spec(0, ge=0, doc="> 0: a curriculum on target speed. Over the first this many env "
                                              "steps the envs draw only train scenarios whose target is no "
                                              "faster than a cap rising linearly from curriculum_start_speed to "
                                              "the fastest; 0: every scenario from the start")
    curriculum_start_speed: float = spec(2.0, ge=0, doc="the curriculum's first target-speed cap (m/s; the "
                                                        "pursuer's top speed is 2)")
    n_envs: int = spec(4, ge=1, doc="vectorised training envs")
    train_freq: int = spec(1, ge=1, doc="env steps (per env) between updates")
    gradient_steps: int = spec(1, ge=-1, doc="gradient steps per update (-1: as many as env steps)")
    eval_every: int = spec(20_000, ge=1, doc="env steps between validation runs")
    eval_games: int = spec(1000, ge=1, doc="train scenarios held out as the fixed validation set that picks "
                                           "the checkpoint")
    select_games: int = spec(1000, ge=0, doc="the next train scenarios, held out as a second validation set: the "
                                             "kept checkpoint's capture rate there (no max over checkpoints) is "
                                             "what defaults and levers are chosen on")
    keep_best: bool = spec(True, doc="keep the checkpoint with the best validation capture rate")
    torch_threads: int = spec(1, ge=1, doc="torch threads (1 is fastest for this network on CPU)")
    # TD3's three additions to DDPG (Fujimoto et al. 2018), each a lever; all off is DDPG.
    twin_critics: bool = spec(False, doc="two critics, the target takes their minimum (TD3)")
    policy_delay: int = spec(1, ge=1, doc="critic updates per actor and target update (TD3: 2)")
    target_policy_noise: float = spec(0.0, ge=0, doc="std of the target-policy smoothing noise, normalised action "
                                                     "units (TD3: 0.2; 0: none, DDPG)")
    target_noise_clip: float = spec(0.5, ge=0, doc="clip of the target-policy smoothing noise (TD3: 0.5)")

    def __post_init__(self) -> None:
        if len(self.hidden) != 2:
            raise ParamsError(f"params.yaml: train.pursuit.hidden must list 2 widths, got {list(self.hidden)}")
        if self.seed in self.extra_seeds or len(set(self.extra_seeds)) != len(self.extra_seeds):
            raise ParamsError(f"params.yaml: train.pursuit.extra_seeds must be distinct and differ from seed "
                              f"({self.seed}), got {list(self.extra_seeds)}")
        if len(set(self.seed_variants)) != len(self.seed_variants):
            raise ParamsError(f"params.yaml: train.pursuit.seed_variants lists a variant twice: "
                              f"{list(self.seed_variants)}")

    @property
    def seeds(self) -> tuple[int, ...]:
        """Every seed of the over-seeds table, the named agents' first."""
        return (self.seed, *self.extra_seeds)


# --------------------------------------------------------------------------------------------
# Introspection of the pursuit agent (Chapter 3, DESIGN.md §3): cluster.pursuit.
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BehaviourParams:
    """cluster.pursuit.behaviours: how each game's (steps × channels) matrix becomes one fixed-length vector."""

    method: str = spec("resample", choices=("resample", "pad"),
                       doc="resample: linear interpolation of each game onto `length` points spread over its own "
                           "duration (shape, not duration); pad: zero-pad to max_steps in absolute time, then "
                           "average-pool into `length` bins (the seed's flattened 500 × 702, pooled)")
    length: int = spec(25, ge=1, doc="time points per behaviour (the vector is length × channels)")


@dataclasses.dataclass(frozen=True)
class EmbeddingParams:
    """cluster.pursuit.embedding: PCA then UMAP to 2-D (Table 10, step 2)."""

    pca_components: int = spec(50, ge=0, doc="PCA components before UMAP (0: none); bounds UMAP's cost on 17,550-d vectors")
    n_neighbors: int = spec(100, ge=2, doc="UMAP n_neighbors (the seed: 100)")
    min_dist: float = spec(0.1, ge=0, doc="UMAP min_dist")
    n_components: int = spec(2, ge=1, doc="UMAP output dimensions (the seed: 2)")
    n_epochs: int = spec(200, ge=0, doc="UMAP layout epochs (0: UMAP's default, 500 below 10,000 points; "
                                        "200, UMAP's choice for large data, halves the 5,000-game cost)")


@dataclasses.dataclass(frozen=True)
class KChoiceParams:
    """cluster.pursuit.k: the elbow sweep of TimeSeriesKMeans and the choice of k by outcome homogeneity."""

    k_min: int = spec(2, ge=1, doc="smallest k of the sweep")
    k_max: int = spec(20, ge=2, doc="largest k of the sweep")
    elbow_tolerance: float = spec(0.8, gt=0, le=1,
                                  doc="elbow range: every k whose distance below the chord of the normalised "
                                      "inertia curve is ≥ this × the largest (the knee)")
    homogeneity_tolerance: float = spec(0.01, ge=0,
                                        doc="choose the smallest elbow candidate whose weighted outcome entropy "
                                            "(nats) is within this of the lowest")
    force_k: int = spec(0, ge=0, doc="use this k, skipping the choice (0: choose)")
    n_init: int = spec(3, ge=1, doc="TimeSeriesKMeans restarts per k")
    max_iter: int = spec(100, ge=1, doc="TimeSeriesKMeans iterations")

    def __post_init__(self) -> None:
        if self.k_min >= self.k_max:
            raise ParamsError(f"params.yaml: k.k_min must be < k_max ({self.k_max}), got {self.k_min}")


@dataclasses.dataclass(frozen=True)
class CommitmentParams:
    """cluster.pursuit.commitment: receding-horizon volatility (Eq. 12–14, Table 11)."""

    horizon_step: int = spec(20, ge=1, doc="horizon start steps t0 ∈ {0, this, 2·this, …}; each horizon runs to the game's end")
    signed_channels: tuple[int, ...] = spec((700, 701), ge=0,
                                            doc="channels that may be negative (the actor's two tanh outputs); "
                                                "any other negative channel is an error")
    signed_mode: str = spec("shift", choices=("shift", "abs"),
                            doc="shift: add signed_shift (tanh's −1 lower bound → [0, 2]); abs: use |value|")
    signed_shift: float = spec(1.0, ge=0, doc="offset added to signed channels in shift mode")
    length_strata: tuple[int, ...] = spec((0, 50, 100, 200, 300, 400, 499, 500), ge=0,
                                          doc="game-length stratum edges (steps, (lo, hi]) of the length-controlled "
                                              "commitment tests; a time-out always lasts max_steps")

    def __post_init__(self) -> None:
        if len(self.length_strata) < 2 or any(b <= a for a, b in zip(self.length_strata, self.length_strata[1:])):
            raise ParamsError("params.yaml: cluster.pursuit.commitment.length_strata must be ≥ 2 increasing edges, "
                              f"got {list(self.length_strata)}")


@dataclasses.dataclass(frozen=True)
class InputsParams:
    """cluster.pursuit.inputs: the control of the separability claim — the actor's own inputs."""

    probe_games: int = spec(500, ge=2, doc="games whose every decision feeds the linear probe inputs → activations")
    probe_folds: int = spec(5, ge=2, doc="cross-validation folds of the probe (grouped by game)")
    outcome_components: int = spec(50, ge=1, doc="PCA components per block (inputs, activations) of the outcome "
                                                 "classifier that asks what the activations add")


@dataclasses.dataclass(frozen=True)
class DescriptorParams:
    """cluster.pursuit.descriptors: trajectory statistics and the rules of the suggested labels."""

    turn_window: int = spec(20, ge=1, doc="steps over which one 'single turn' is measured (heading change)")
    parallel_deg: float = spec(20.0, gt=0, le=90, doc="pursuer heading within this of the target's counts as parallel")
    end_steps: int = spec(5, ge=1, doc="final steps whose mean heading gives the approach angle")
    no_capture_win_share: float = spec(0.5, ge=0, le=1, doc="label 'no capture' below this share of wins")
    direct_straightness: float = spec(0.95, gt=0, le=1, doc="'direct': straightness ≥ this ...")
    direct_max_turn_deg: float = spec(45.0, ge=0, doc="... and total turn ≤ this (deg)")
    l_turn_deg: float = spec(60.0, gt=0, doc="'L-shaped': largest single turn ≥ this (deg) ...")
    l_turn_share: float = spec(0.6, gt=0, le=1, doc="... carrying ≥ this share of the total turn ...")
    l_turn_time: tuple[float, ...] = spec((0.1, 0.9), ge=0, le=1,
                                          doc="... and happening within this span of the game (fractions)")
    race_parallel_share: float = spec(0.5, gt=0, le=1, doc="'race': ≥ this share of the time parallel to the target")
    sweep_min_turn_deg: float = spec(45.0, gt=0, doc="'sweep': total turn ≥ this, spread out (not L-shaped)")
    sweep_min_straightness: float = spec(0.5, ge=0, le=1, doc="... with straightness ≥ this (an arc, not a loop)")

    def __post_init__(self) -> None:
        if len(self.l_turn_time) != 2 or self.l_turn_time[0] >= self.l_turn_time[1]:
            raise ParamsError("params.yaml: cluster.pursuit.descriptors.l_turn_time must be [low, high] with "
                              f"low < high, got {list(self.l_turn_time)}")


@dataclasses.dataclass(frozen=True)
class ClusterPursuitParams:
    """cluster.pursuit: the pursuit agent's behaviours → strategies, descriptors, commitment."""

    seed: int = spec(0, ge=0, doc="random_state of PCA, UMAP, k-means, the k-NN folds and the gallery draw")
    policy: str = spec("ddpg_full", doc="policy whose games are clustered (the one with recorded activations)")
    behaviours: BehaviourParams = spec(BehaviourParams(), doc="fixed-length behaviours")
    embedding: EmbeddingParams = spec(EmbeddingParams(), doc="PCA + UMAP")
    k: KChoiceParams = spec(KChoiceParams(), doc="elbow sweep and the choice of k")
    commitment: CommitmentParams = spec(CommitmentParams(), doc="receding-horizon volatility")
    descriptors: DescriptorParams = spec(DescriptorParams(), doc="trajectory descriptors and label rules")
    inputs: InputsParams = spec(InputsParams(), doc="the actor's inputs as the control of the behaviours")
    knn_neighbors: int = spec(15, ge=1, doc="k of the k-NN outcome classifier that measures separability")
    cv_folds: int = spec(5, ge=2, doc="stratified folds of the k-NN separability score")
    gallery_per_strategy: int = spec(9, ge=0, doc="trajectory images per strategy folder (Appendix)")
    max_volatility_curves: int = spec(1000, ge=1, doc="games drawn in the volatility-curve figure (Figure 23)")


# --------------------------------------------------------------------------------------------
# Experience encoder (Chapter 4 §2–3, DESIGN.md §6): encode.obstacles.
# --------------------------------------------------------------------------------------------
HDP_LIBRARIES = ("tomotopy", "gensim")


@dataclasses.dataclass(frozen=True)
class WordParams:
    """encode.obstacles.words: ORB (+ colour) visual words in a spatial grid (Figure 34)."""

    grid_rows: int = spec(3, ge=1, doc="spatial bins down the image")
    grid_cols: int = spec(3, ge=1, doc="spatial bins across the image")
    n_words: int = spec(128, ge=2, doc="ORB visual-word vocabulary (k-means on unpacked descriptor bits)")
    colour_words: int = spec(16, ge=0, doc="colour palette size (0: no colour tokens)")
    colour_blocks: int = spec(16, ge=1, doc="the frame is averaged to blocks² blocks, one colour token each")
    max_keypoints: int = spec(400, ge=1, doc="ORB keypoints per frame at most")
    patch_size: int = spec(15, ge=3, doc="ORB patch and border size (px); 31 loses most of a 128-px frame")
    fast_threshold: int = spec(10, ge=1, doc="ORB FAST corner threshold")
    n_levels: int = spec(4, ge=1, doc="ORB pyramid levels")
    max_fit_descriptors: int = spec(200_000, ge=100, doc="descriptors sampled to fit the vocabulary")
    fit_frames: int = spec(3000, ge=1, doc="train-world frames sampled to fit the vocabulary")


@dataclasses.dataclass(frozen=True)
class TopicParams:
    """encode.obstacles.topics: the HDP topic model, fitted on train-world frames and frozen."""

    library: str = spec("tomotopy", choices=HDP_LIBRARIES, doc="HDP implementation (chosen by benchmarks.hdp_recovery)")
    documents: str = spec("cell", choices=("cell", "frame"),
                          doc="a document per grid cell (region topics, a topic layout per frame) or per frame")
    gamma: float = spec(1.0, gt=0, doc="global (corpus-level) DP concentration: new topics")
    alpha: float = spec(3.0, gt=0, doc="document-level DP concentration (0.1 gives near one-hot mixes)")
    eta: float = spec(0.01, gt=0, doc="topic-word Dirichlet prior")
    initial_k: int = spec(10, ge=1, doc="topics to start the sampler with")
    iterations: int = spec(300, ge=1, doc="training iterations (Gibbs sweeps or online passes)")
    infer_iterations: int = spec(50, ge=1, doc="inference iterations per new document (frozen model)")
    min_topic_share: float = spec(0.01, ge=0, lt=1, doc="drop topics with a smaller global weight (0: keep all live)")
    max_docs: int = spec(6000, ge=1, doc="train-world frames sampled to fit the topics")


@dataclasses.dataclass(frozen=True)
class SimilarityParams:
    """encode.obstacles.similarity: Eq. 21 against the memory bank."""

    eps: float = spec(1.0e-3, gt=0, lt=1, doc="ε added to every topic weight before KL (no log 0)")
    kl_threshold: float = spec(0.0, ge=0, doc="'similar' = KL below this; 0: choose on held-out train-world frames")
    threshold_quantiles: tuple[float, ...] = spec((0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1), gt=0, lt=1,
                                                  doc="candidate thresholds: quantiles of held-out KL to the bank")
    min_coverage: float = spec(0.9, ge=0, le=1, doc="share of held-out frames that must have a similar experience")
    kth: int = spec(50, ge=1, doc="familiarity score: KL to the k-th most similar stored experience")
    sparse_floor: float = spec(3.0e-3, ge=0, lt=1, doc="stored topic weights below this count as absent "
                               "(a sparse bank: fast queries; 0: dense, every weight kept)")


@dataclasses.dataclass(frozen=True)
class FamiliarityParams:
    """encode.obstacles.familiarity: the practitioner's baselines on the 4096-d penultimate features."""

    knn_k: int = spec(50, ge=1, doc="k of the deep-KNN score (Sun et al. 2022)")
    keep_knn: bool = spec(False, doc="keep the deep-KNN fit (max_fit_rows × 4096 float32, ~100 MB) in the novelty "
                                     "model, for a performance predictor on predict.obstacles.performance's "
                                     "topics_p_blocked_knn: the service scores new frames with it")
    mahalanobis_components: int = spec(0, ge=0, doc="PCA components before the Mahalanobis score (0: all "
                                                    "features, Ledoit-Wolf-shrunk tied covariance)")
    max_fit_rows: int = spec(6000, ge=10, doc="train-world rows fitted by the baselines (a seeded sample)")
    parce_fit_frames: int = spec(4000, ge=0, doc="PaRCE: fit frames (a seeded sample) its autoencoder trains on "
                                                 "(0: no PaRCE baseline)")
    parce_epochs: int = spec(8, ge=1, doc="PaRCE: autoencoder epochs (the bound that binds, so runs repeat)")
    parce_max_seconds: float = spec(900.0, gt=0, doc="PaRCE: a guard on training time only (a run cut by it "
                                                     "is not repeatable)")


NOVELTY_CHANNELS = ("layout_kl", "image_stats", "image_stats_fine", "image_stats_local", "photometric", "word_distance",
                    "topic_fit", "reconstruction", "cnn_mahalanobis", "colour_rarity", "colour_pairs",
                    "colour_texture")


@dataclasses.dataclass(frozen=True)
class NoveltyParams:
    """encode.obstacles.novelty: the familiarity score, evidence channels combined (stages.encode.novelty)."""

    channels: tuple[str, ...] = spec(NOVELTY_CHANNELS, choices=NOVELTY_CHANNELS,
                                     doc="candidate channels; the combination keeps those that help on the "
                                         "choose roles (floating forward selection)")
    select: bool = spec(True, doc="choose the channels on calibrate vs shift and fault_calibrate "
                                  "(false: combine every listed channel)")
    combine: str = spec("auto", choices=("auto", "min_p", "fisher"),
                        doc="how channel p-values combine: the smallest (min_p), Fisher's sum of logs, "
                            "or the better of the two on the choose roles (auto)")
    image_stats_components: int = spec(50, ge=1, doc="PCA components of the image-statistics channel")
    image_stats_fine_components: int = spec(500, ge=1, doc="PCA components of the image_stats_fine channel (the "
                                            "same residual, with the train world's fine detail reconstructed)")
    grid_rows: int = spec(3, ge=1, doc="image-statistics grid rows")
    grid_cols: int = spec(3, ge=1, doc="image-statistics grid columns")
    far_quantile: float = spec(0.99, gt=0.5, lt=1, doc="a word distance is 'far' beyond this quantile of "
                                                       "the fit frames' distances")
    colour_bins: tuple[int, ...] = spec((45, 16, 16), ge=1, le=256, doc="colour-rarity channel: the fine "
                                        "HSV grid (H, S, V bins) its pixel colours are counted on")
    colour_quantile: float = spec(0.999, gt=0, lt=1, doc="the rarity channels (colour_rarity, colour_pairs, "
                                  "colour_texture): a frame's score is this quantile of its pixels' surprisal")
    coarse_colour_bins: tuple[int, ...] = spec((18, 4, 4), ge=1, le=256, doc="colour-pair and colour-texture "
                                               "channels: the HSV grid (H, S, V bins) of their colours")
    texture_margin: int = spec(4, ge=0, le=255, doc="colour-texture channel: a neighbour sets its bit of the "
                                                   "local binary pattern this many grey levels brighter")
    max_fit_rows: int = spec(6000, ge=10, doc="fit frames (a seeded sample) fitting each channel's model")
    reference_regions: tuple[int, ...] = spec((1,), ge=1, doc="candidate numbers of reference regions (k-means "
                                              "of the fit frames' image statistics): each channel's score is "
                                              "measured in its region's calibrate median and IQR before its "
                                              "p-value; 1 = one pooled reference. The choose roles pick one")
    region_components: int = spec(50, ge=1, doc="PCA components of the image statistics the regions are drawn in")
    min_region_frames: int = spec(30, ge=2, doc="a region with fewer calibrate frames takes the pooled median "
                                               "and IQR")
    choose_folds: int = spec(5, ge=0, doc="the choice's objective is cross-fitted over this many folds of "
                                          "calibrate paths: each fold's frames are scored against a reference "
                                          "drawn from the others, never against themselves (0: in-sample)")
    min_gain: float = spec(1.0e-3, ge=0, doc="forward selection stops when no channel adds this much AUROC")
    false_alarm: float = spec(0.05, gt=0, lt=1, doc="share of calibrate frames flagged unfamiliar (the "
                                                    "per-frame threshold) and of calibrate paths that "
                                                    "ever alarm (the window's)")
    windows: tuple[int, ...] = spec((1, 5, 10, 20), ge=1, doc="window lengths N (frames of a path so far)")
    online_window: int = spec(10, ge=1, doc="the window a stream's verdict uses (caml assess DIR)")
    window_aggregate: str = spec("auto", choices=("auto", "mean", "ks"),
                                 doc="how a window's familiarities aggregate: their mean, a one-sided KS "
                                     "test against calibrate's, or the better of the two on the choose "
                                     "roles at online_window frames (auto)")
    bootstrap: int = spec(1000, ge=0, doc="paired path-bootstrap resamples of ours minus each baseline on "
                                          "the headline report tasks (0: none)")

    def __post_init__(self) -> None:
        for name in ("colour_bins", "coarse_colour_bins"):
            if len(getattr(self, name)) != 3:
                raise ParamsError(f"params.yaml: encode.obstacles.novelty.{name} must be three bin counts "
                                  f"(H, S, V), got {list(getattr(self, name))}")


@dataclasses.dataclass(frozen=True)
class InterpreterParams:
    """encode.obstacles.interpreter: labels → topics (Figure 39)."""

    n_sigma: float = spec(2.0, gt=0, doc="a topic is high/low beyond mean ± n_sigma·σ over the train world")
    min_support: int = spec(20, ge=1, doc="frames that must be high and carry the label")
    min_lift: float = spec(1.5, ge=1, doc="a label names a topic when its lift is at least this")
    top_labels: int = spec(3, ge=1, doc="labels in a topic's name")


@dataclasses.dataclass(frozen=True)
class ConsistencyParams:
    """encode.obstacles.consistency: stability and consistency figures (35–37)."""

    pairs_per_cell: int = spec(400, ge=10, doc="sampled frame pairs per property × property cell")
    example_paths: int = spec(2, ge=1, doc="paths drawn in the frame-to-frame KL figure")


@dataclasses.dataclass(frozen=True)
class EncodeObstacleParams:
    """encode.obstacles: the experience encoder, memory bank and environment similarity."""

    seed: int = spec(0, ge=0, doc="seed of the vocabulary, the HDP, the samples and the pair draws")
    words: WordParams = spec(WordParams(), doc="visual words")
    topics: TopicParams = spec(TopicParams(), doc="HDP topic model")
    similarity: SimilarityParams = spec(SimilarityParams(), doc="environment similarity")
    familiarity: FamiliarityParams = spec(FamiliarityParams(), doc="baseline familiarity scores")
    novelty: NoveltyParams = spec(NoveltyParams(), doc="the familiarity score: novelty channels combined")
    interpreter: InterpreterParams = spec(InterpreterParams(), doc="Element Interpreter")
    consistency: ConsistencyParams = spec(ConsistencyParams(), doc="stability and consistency")
    threads: int = spec(2, ge=1, doc="CPU threads of the baselines' linear algebra")


# --------------------------------------------------------------------------------------------
# Obstacle strategies (Chapter 4 §4, DESIGN.md §6): cluster.obstacles — the generic clusterer on frames.
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ClusterObstacleParams:
    """cluster.obstacles: the classifier's 4096-d penultimate activations → strategies (one item = one frame)."""

    seed: int = spec(0, ge=0, doc="random_state of the fit sample, PCA, UMAP, k-means and the gallery draw")
    fit_rows: int = spec(6000, ge=10, doc="fit-split frames sampled to fit PCA + UMAP + k-means (bounds the cost); "
                                          "every frame is then assigned by the fitted clusterer")
    embedding: EmbeddingParams = spec(EmbeddingParams(pca_components=50, n_neighbors=50, n_epochs=200),
                                      doc="PCA + UMAP")
    k: KChoiceParams = spec(KChoiceParams(), doc="elbow sweep and the choice of k (outcome: correct / incorrect)")
    knn_neighbors: int = spec(15, ge=1, doc="k of the k-NN correct/incorrect classifier that measures separability")
    cv_folds: int = spec(5, ge=2, doc="stratified folds of the separability score")
    gallery_per_strategy: int = spec(16, ge=0, doc="frames per strategy in the gallery contact sheets")
    label_min_lift: float = spec(1.2, ge=1, doc="a property or expert label names a strategy when its lift is at least this")


# --------------------------------------------------------------------------------------------
# Competency predictors (Chapter 4 §5–7, DESIGN.md §6): predict.obstacles.
# --------------------------------------------------------------------------------------------
PREDICTOR_MODELS = ("auto", "hgb", "mlp")


@dataclasses.dataclass(frozen=True)
class TreeModelParams:
    """The gradient-boosted tree model (scikit-learn HistGradientBoostingClassifier)."""

    max_iter: int = spec(200, ge=1, doc="boosting iterations")
    learning_rate: float = spec(0.1, gt=0, doc="shrinkage")
    max_depth: int = spec(6, ge=1, doc="tree depth (bounds TreeExplainer's per-row cost)")
    max_leaf_nodes: int = spec(31, ge=2, doc="leaves per tree")
    l2_regularization: float = spec(0.0, ge=0, doc="L2 penalty on leaf values")
    early_stopping: bool = spec(True, doc="stop on an internal 10 % validation split of the fit rows")


@dataclasses.dataclass(frozen=True)
class MLPParams:
    """The torch MLP of the text (Figure 49): inputs → hidden ReLU layers → class logits."""

    hidden: tuple[int, ...] = spec((128, 64), ge=1, doc="hidden layer widths")
    epochs: int = spec(60, ge=1, doc="training epochs")
    lr: float = spec(1.0e-3, gt=0, doc="Adam learning rate")
    batch_size: int = spec(256, ge=1, doc="minibatch size")
    weight_decay: float = spec(1.0e-4, ge=0, doc="Adam weight decay")
    dropout: float = spec(0.1, ge=0, lt=1, doc="dropout after each hidden layer")


@dataclasses.dataclass(frozen=True)
class StrategyPredictorParams:
    """predict.obstacles.strategy: topics → strategy."""

    model: str = spec("auto", choices=PREDICTOR_MODELS, doc="auto: the higher calibration-split accuracy")
    features: str = spec("auto", choices=("auto", "topics", "topics_p_blocked"),
                         doc="topics (the text) or topics + the classifier's p(blocked), known online too; "
                             "auto: the higher calibration-split accuracy")
    tree: TreeModelParams = spec(TreeModelParams(), doc="tree model")
    mlp: MLPParams = spec(MLPParams(), doc="MLP")
    merge_groups: int = spec(4, ge=1, doc="merge the most-confused strategies down to this many groups (Figure 53)")
    sensitivity_k: tuple[int, ...] = spec((4, 6, 8, 11, 14), ge=2, doc="k values of the sensitivity table "
                                                                        "(k-means refitted on the same embedding)")


@dataclasses.dataclass(frozen=True)
class PerformancePredictorParams:
    """predict.obstacles.performance: topics + p(blocked) → will the classifier be right?"""

    model: str = spec("auto", choices=PREDICTOR_MODELS, doc="auto: the higher calibration-split failure AUROC")
    tree: TreeModelParams = spec(TreeModelParams(max_iter=200, learning_rate=0.05, max_depth=4), doc="tree model")
    mlp: MLPParams = spec(MLPParams(), doc="MLP")
    calibration: str = spec("isotonic", choices=("isotonic", "sigmoid"),
                            doc="calibration map fitted on the calibration split (isotonic or Platt)")
    calibration_by: str = spec("auto", choices=("auto", "pooled", "familiarity", "familiarity_tiers",
                                                "familiarity_logistic"),
                               doc="one map for every frame (pooled), one per familiarity verdict, one per "
                                   "tier (each verdict's frames in k equal-count tiers of their familiarity "
                                   "score, k from calibration_tiers), or one logistic map of logit(score), "
                                   "the familiarity score and their product; auto: the lowest mean held-out "
                                   "ECE over the calibration roles (held out as calibration_choice says)")
    calibration_choice: str = spec("path_cv", choices=("path_cv", "transfer"),
                                   doc="how auto holds calibration rows out: path_cv (path folds over all of "
                                       "them) or transfer (each calibration role scored by the map fitted on "
                                       "the other roles alone: how the map carries to a world it never saw)")
    calibration_tiers: tuple[int, ...] = spec((2, 3, 4), ge=2, le=10,
                                              doc="the tier counts k the familiarity_tiers map is tried with")
    features: str = spec("auto", choices=("auto", "topics_p_blocked", "topics_p_blocked_familiarity",
                                           "topics_p_blocked_knn"),
                         doc="topics + p(blocked) (the text), or with the familiarity score or the deep-KNN "
                             "familiarity of the classifier's features too; auto: the highest failure AUROC "
                             "on the choose roles among feature_candidates")
    feature_candidates: tuple[str, ...] = spec(("topics_p_blocked", "topics_p_blocked_familiarity"),
                                               choices=("topics_p_blocked", "topics_p_blocked_familiarity",
                                                        "topics_p_blocked_knn"),
                                               doc="the feature sets auto chooses among; topics_p_blocked_knn "
                                                   "(the service needs encode.obstacles.familiarity.keep_knn) "
                                                   "is left out by default: chosen on the validation shift, it "
                                                   "made the service's answers follow the classifier's rounding "
                                                   "(docs/results/predictors_and_analyzer.md)")
    choose_roles: tuple[str, ...] = spec(("shift",), choices=("calibrate", "shift"),
                                         doc="frames the source, model kind and features are chosen on "
                                             "(calibrate: held-out train-world paths; shift: the "
                                             "validation-shift world)")
    calibration_roles: tuple[str, ...] = spec(("calibrate", "shift"), choices=("calibrate", "shift"),
                                              doc="frames the calibration map is fitted on (a map fitted "
                                                  "where the shift is holds up better under shift)")
    bootstrap: int = spec(1000, ge=10, doc="paired path-bootstrap resamples of each reported difference")
    source: str = spec("auto", choices=("auto", "fit", "unseen"),
                       doc="frames whose errors it learns from: the classifier's own training frames (fit, the "
                           "text), the pool of frames it never trained on (unseen, cross-fitted by path), or "
                           "the better on the choose roles (auto)")
    unseen_roles: tuple[str, ...] = spec(("calibrate", "fault_calibrate"),
                                         choices=("calibrate", "shift", "fault_calibrate"),
                                         doc="the 'unseen' source's pool: choose-only frames the classifier "
                                             "never trained on (none of choose_roles)")
    folds: int = spec(5, ge=2, doc="path folds of the 'unseen' source's cross-fitting")

    def __post_init__(self) -> None:
        both = sorted(set(self.unseen_roles) & set(self.choose_roles))
        if both:
            # out-of-fold scores are honest frame by frame, but a choice between sources made on frames
            # from the pool's own distribution favours the pool (measured: it picked a predictor that
            # lost 0.07 test AUROC to the text's)
            raise ParamsError(f"params.yaml: predict.obstacles.performance: {both} in both unseen_roles and "
                              "choose_roles; the sources must be chosen on frames neither was fitted on")


@dataclasses.dataclass(frozen=True)
class BaselineScoreParams:
    """predict.obstacles.baselines: the practitioner's failure-detection scores."""

    trust_k: int = spec(10, ge=1, doc="Trust Score: k of the density filter")
    trust_alpha: float = spec(0.0, ge=0, lt=1, doc="Trust Score: share of low-density training points dropped")
    trust_pca: int = spec(50, ge=0, doc="Trust Score: PCA components of the penultimate features (0: all 4096)")
    confidnet_hidden: tuple[int, ...] = spec((256,), ge=1, doc="ConfidNet-style regressor hidden widths")
    confidnet_epochs: int = spec(30, ge=1, doc="ConfidNet-style regressor epochs")


@dataclasses.dataclass(frozen=True)
class ExplainParams:
    """predict.obstacles.explain: SHAP values, conditions and the Gini comparison (Figures 57, 59)."""

    n_sigma: float = spec(2.0, gt=0, doc="a topic is 'high'/'low' beyond its train-world mean ± n_sigma·σ")
    top_conditions: int = spec(3, ge=1, doc="driving topics named per prediction")
    mlp_background: int = spec(100, ge=1, doc="background rows of the MLP's SHAP explainer")
    beeswarm_rows: int = spec(1000, ge=10, doc="rows drawn in each beeswarm")
    forest_trees: int = spec(100, ge=1, doc="random forest of the Gini comparison")
    forest_depth: int = spec(10, ge=1, doc="its depth")


@dataclasses.dataclass(frozen=True)
class AnalyzerParams:
    """predict.obstacles.analyzer: 'continue normal operation' or 'manual override recommended'."""

    min_similar: int = spec(1, ge=0, doc="unfamiliar below this many similar stored experiences")
    min_expected_accuracy: float = spec(0.0, ge=0, le=1, doc="low expected performance below this (0: choose on "
                                                             "calibrate by Learn-then-Test: the lowest threshold that "
                                                             "guarantees target_passed_accuracy at confidence_level)")
    target_passed_accuracy: float = spec(0.98, gt=0, lt=1, doc="accuracy guaranteed on passed frames")
    confidence_level: float = spec(0.9, gt=0, lt=1, doc="... with this probability (Learn-then-Test on calibrate)")
    candidate_thresholds: int = spec(200, ge=2, doc="expected-accuracy thresholds tested (quantiles of calibrate)")
    ingested_min_similar: int = spec(5, ge=0, doc="online: override when at least this many similar ingested "
                                                 "experiences (POST /experiences, the user's outcomes) say the "
                                                 "classifier is below min_expected_accuracy here (0: never)")
    ingested_confidence: float = spec(0.95, gt=0, lt=1, doc="... said with this confidence: the upper quantile of "
                                                            "the Beta(1 + right, 1 + wrong) posterior of its accuracy "
                                                            "on them is below the threshold")


@dataclasses.dataclass(frozen=True)
class TriageParams:
    """predict.obstacles.triage: the text's 1,000-image scenario on a fixed, seeded mixed set."""

    train_world: int = spec(500, ge=0, doc="held-out train-world frames drawn")
    test_world: int = spec(400, ge=0, doc="test-world frames drawn")
    fault: int = spec(100, ge=0, doc="sensor-fault frames drawn")


@dataclasses.dataclass(frozen=True)
class PursuitTokenParams:
    """predict.pursuit.tokens: the pursuit front end of the encoder (stages.encode.pursuit.tokens)."""

    n_bins: int = spec(8, ge=2, doc="quantile bins per actor input feature")
    top_units: int = spec(3, ge=0, doc="most active hidden units named per decision")
    stride: int = spec(5, ge=1, doc="a prefix document takes every this-th decision")
    fit_games: int = spec(300, ge=1, doc="history games whose decisions fit the bins")


@dataclasses.dataclass(frozen=True)
class PredictPursuitParams:
    """predict.pursuit: the pursuit agent's competency — history, capture prediction, supervisor."""

    seed: int = spec(0, ge=0, doc="seed of the calibration split, the models and the topic model")
    history_games: int = spec(10000, ge=10, doc="train-stream scenarios (after the validation and selection "
                                                 "sets) the agent plays as its history")
    zero_wait_share: float = spec(0.5, gt=0, le=1, doc="share of the history pursued from t = 0; the rest is "
                                                       "split evenly over the later decision times")
    calibrate_fraction: float = spec(0.3, gt=0, lt=1, doc="history games held out to calibrate (by game)")
    check_times: tuple[int, ...] = spec((10, 30, 60, 120), ge=1, doc="in-game prediction times (s)")
    reevaluate_every: int = spec(30, ge=1, doc="a waiting supervisor re-evaluates every this many seconds")
    max_wait: int = spec(120, ge=0, doc="it declines after waiting this long")
    commitment_window: int = spec(20, ge=2, doc="trailing decisions of the in-situ commitment")
    tokens: PursuitTokenParams = spec(PursuitTokenParams(), doc="prefix tokens")
    topics: TopicParams = spec(TopicParams(documents="frame", iterations=200, max_docs=3000),
                               doc="the HDP over prefix documents (documents: frame = one per game prefix)")
    tree: TreeModelParams = spec(TreeModelParams(max_depth=4, learning_rate=0.05), doc="the gradient-boosted models")
    calibration: str = spec("isotonic", choices=("isotonic", "sigmoid"), doc="calibration map")
    thresholds: int = spec(201, ge=2, doc="supervisor / abort thresholds evaluated on [0, 1]")
    max_captures_lost: float = spec(0.05, ge=0, le=1, doc="the energy-saving metric's bound on captures lost")
    reliability_bins: int = spec(10, ge=2, doc="bins of the reliability diagram and ECE")
    batch_size: int = spec(500, ge=1, doc="games played together (bounds the activation memory)")

    def __post_init__(self) -> None:
        if self.topics.documents != "frame":
            raise ParamsError("params.yaml: predict.pursuit.topics.documents must be 'frame' (one document per "
                              f"game prefix), got {self.topics.documents!r}")
        if self.max_wait % self.reevaluate_every:
            raise ParamsError("params.yaml: predict.pursuit.max_wait must be a multiple of reevaluate_every "
                              f"({self.reevaluate_every}), got {self.max_wait}")


@dataclasses.dataclass(frozen=True)
class PredictObstacleParams:
    """predict.obstacles: strategy and performance predictors, conditions, analyzer, triage."""

    seed: int = spec(0, ge=0, doc="seed of the models and the draws (the roles come from record.obstacles)")
    threads: int = spec(2, ge=1, doc="CPU threads of torch and the tree models")
    strategy: StrategyPredictorParams = spec(StrategyPredictorParams(), doc="strategy predictor")
    performance: PerformancePredictorParams = spec(PerformancePredictorParams(), doc="performance predictor")
    baselines: BaselineScoreParams = spec(BaselineScoreParams(), doc="baseline scores")
    explain: ExplainParams = spec(ExplainParams(), doc="SHAP and conditions")
    analyzer: AnalyzerParams = spec(AnalyzerParams(), doc="information analyzer")
    triage: TriageParams = spec(TriageParams(), doc="triage experiment")
