"""The obstacle world (Chapter 4, DESIGN.md §4): seeded layouts, seeded paths and the MJCF of a scene.

A world is a square arena of obstacles on a ground plane. Every environment property is a
render-time *variant* of the same scene: the geometry (and so the LiDAR truth) never changes, only
sky, fog, lights and materials do. ``build_mjcf(layout, property)`` writes the MJCF of one variant;
fog and the skybox are fixed when a renderer is created, so each (world, property) gets its own
compiled model and renderer (see :mod:`stages.simulate.camera`).

Symbols: (x, y) ground position (m), yaw heading about +z (rad, 0 = +x, counter-clockwise),
hx/hy half-extents of an obstacle's footprint rectangle (m).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from stages.params import (ENVIRONMENT_PROPERTIES, OBSTACLE_KINDS, WORLDS, ObstacleLayoutParams,  # noqa: F401
                           ObstacleWorldParams, ParamsError)

GROUND_SIZE_MARGIN = 150.0  # the ground plane reaches this far past the arena (m): a far horizon

# Obstacle kinds whose surface reads as "smooth" (Table 12: "this goes with the red objects").
SMOOTH_KINDS = ("red_smooth", "mirror_panel")
CRATE_MATERIALS = ("crate_magenta", "crate_cyan", "crate_yellow")
PILLAR_MATERIALS = ("pillar_purple", "pillar_green")
# Fault modes that leave the camera's pose alone and act on the image only (camera.apply_effects).
LENS_FAULT_MODES = ("black", "smeared")


@dataclass(frozen=True)
class Part:
    """One MuJoCo geom of an obstacle, in the obstacle's frame."""

    type: str                     # box | cylinder | ellipsoid | sphere
    size: tuple[float, ...]       # MuJoCo half-sizes
    offset: tuple[float, float, float]
    material: str


@dataclass(frozen=True)
class Obstacle:
    """An obstacle: its kind, its pose on the ground and its footprint rectangle."""

    kind: str
    x: float
    y: float
    yaw: float
    hx: float
    hy: float
    parts: tuple[Part, ...]

    @property
    def radius(self) -> float:
        """Bounding-circle radius of the footprint (m)."""
        return math.hypot(self.hx, self.hy)


@dataclass(frozen=True)
class Layout:
    """The obstacles of one world."""

    world: str
    obstacles: tuple[Obstacle, ...]
    arena_size: float
    ground: str = "grass"    # ground material of the properties that keep the world's own ground
    condition: str = "none"  # world-level image condition on top of every frame's property

    def footprints(self) -> np.ndarray:
        """(n, 5) array of x, y, yaw, hx, hy."""
        return np.array([[o.x, o.y, o.yaw, o.hx, o.hy] for o in self.obstacles], dtype=float).reshape(-1, 5)


@dataclass(frozen=True)
class Path:
    """A seeded drive through a world: poses per step and, for a fault episode, the knocked camera."""

    path: int
    world: str
    property: str
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    fault_mode: str          # "none" for a healthy episode
    fault_step: int          # first faulty step (steps_per_path when healthy)
    fault_pitch: float       # camera pitch offset once knocked (rad, + up)
    fault_roll: float        # camera roll offset once knocked (rad)
    condition: str = "none"  # image condition on top of the property (the world's, on its share of paths)


# ----------------------------------------------------------------------------------------------
# Obstacles
# ----------------------------------------------------------------------------------------------
def _building(rng):
    hx, hy, hz = rng.uniform(2.0, 4.0), rng.uniform(2.0, 4.0), rng.uniform(2.0, 5.0)
    return hx, hy, (Part("box", (hx, hy, hz), (0.0, 0.0, hz), "building"),)


def _jersey_barrier(rng):
    hx, hy = rng.uniform(1.0, 3.0), 0.3
    return hx, hy, (Part("box", (hx, 0.3, 0.15), (0.0, 0.0, 0.15), "barrier"),
                    Part("box", (hx, 0.13, 0.25), (0.0, 0.0, 0.55), "barrier"))


def _wall(rng):
    hx, hy, hz = rng.uniform(3.0, 6.0), 0.15, rng.uniform(0.9, 1.5)
    return hx, hy, (Part("box", (hx, hy, hz), (0.0, 0.0, hz), "wall"),)


def _red_smooth(rng):
    r = rng.uniform(0.6, 1.2)
    rz = r * rng.uniform(0.7, 1.3)
    return r, r, (Part("ellipsoid", (r, r, rz), (0.0, 0.0, rz), "red_smooth"),)


def _pole(rng):
    r, hz = rng.uniform(0.08, 0.18), rng.uniform(1.5, 3.0)
    return r, r, (Part("cylinder", (r, hz), (0.0, 0.0, hz), "pole"),)


def _tree(rng):
    r, hz = rng.uniform(0.15, 0.3), rng.uniform(1.0, 1.6)
    crown = rng.uniform(1.2, 2.0)
    return r, r, (Part("cylinder", (r, hz), (0.0, 0.0, hz), "bark"),
                  Part("ellipsoid", (crown, crown, crown * 1.2), (0.0, 0.0, 2 * hz + crown), "leaves"))


def _cone(rng):
    # a traffic cone: three stacked, narrowing cylinders, orange with a white band
    r, h = rng.uniform(0.25, 0.4), rng.uniform(0.7, 1.0)
    return r, r, (Part("cylinder", (r, h * 0.2), (0.0, 0.0, h * 0.2), "cone"),
                  Part("cylinder", (r * 0.7, h * 0.15), (0.0, 0.0, h * 0.55), "cone_band"),
                  Part("cylinder", (r * 0.4, h * 0.15), (0.0, 0.0, h * 0.85), "cone"))


def _fence(rng):
    # thin posts with two rails: mostly see-through; the lower rail sits at LiDAR height
    hx, hy = rng.uniform(2.0, 4.0), 0.05
    n_posts = int(hx / 0.8) * 2 + 1
    posts = tuple(Part("cylinder", (0.04, 0.6), (-hx + 2 * hx * i / (n_posts - 1), 0.0, 0.6), "fence")
                  for i in range(n_posts))
    return hx, hy, posts + (Part("box", (hx, 0.03, 0.03), (0.0, 0.0, 0.4), "fence"),
                            Part("box", (hx, 0.03, 0.03), (0.0, 0.0, 1.1), "fence"))


def _mirror_panel(rng):
    hx, hy, hz = rng.uniform(1.0, 2.5), 0.06, rng.uniform(0.8, 1.8)
    return hx, hy, (Part("box", (hx, hy, hz), (0.0, 0.0, hz), "mirror"),)


def _crate(rng):
    h = rng.uniform(0.35, 0.8)
    hx, hy = h * rng.uniform(0.8, 1.4), h * rng.uniform(0.8, 1.4)
    mat = CRATE_MATERIALS[int(rng.integers(len(CRATE_MATERIALS)))]
    return hx, hy, (Part("box", (hx, hy, h), (0.0, 0.0, h), mat),)


def _vehicle(rng):
    # a parked car: body, cabin and four flattened-ellipsoid wheels
    hx, hy = rng.uniform(1.8, 2.3), rng.uniform(0.8, 1.0)
    mat = ("vehicle_blue", "vehicle_yellow")[int(rng.integers(2))]
    wheels = tuple(Part("ellipsoid", (0.33, 0.1, 0.33), (sx * hx * 0.65, sy * (hy + 0.02), 0.33), "tyre")
                   for sx in (-1, 1) for sy in (-1, 1))
    return hx, hy, (Part("box", (hx, hy, 0.33), (0.0, 0.0, 0.6), mat),
                    Part("box", (hx * 0.5, hy * 0.9, 0.3), (-hx * 0.1, 0.0, 1.2), "glass")) + wheels


def _boulder(rng):
    # a large blue sphere, half-buried: widest (r) at its centre, not far above the scan plane
    r = rng.uniform(1.0, 1.8)
    return r, r, (Part("sphere", (r,), (0.0, 0.0, 0.6 * r), "boulder"),)


def _pillar(rng):
    # three or four boxes stacked, purple and green in turn, each a little narrower than the one below
    n = int(rng.integers(3, 5))
    hx, hy = rng.uniform(0.45, 0.8), rng.uniform(0.45, 0.8)
    first = int(rng.integers(2))
    parts, z = [], 0.0
    for i in range(n):
        shrink = 1.0 - 0.12 * i
        hz = rng.uniform(0.3, 0.5)
        parts.append(Part("box", (hx * shrink, hy * shrink, hz), (0.0, 0.0, z + hz), PILLAR_MATERIALS[(first + i) % 2]))
        z += 2 * hz
    return hx, hy, tuple(parts)


def _barrel(rng):
    # an orange drum with two dark hoops (the hoops stand out 3 % of its radius: the footprint)
    r, hz = rng.uniform(0.35, 0.5), rng.uniform(0.45, 0.6)
    return 1.03 * r, 1.03 * r, (Part("cylinder", (r, hz), (0.0, 0.0, hz), "barrel"),
                                Part("cylinder", (1.03 * r, 0.05 * hz), (0.0, 0.0, 0.6 * hz), "barrel_hoop"),
                                Part("cylinder", (1.03 * r, 0.05 * hz), (0.0, 0.0, 1.4 * hz), "barrel_hoop"))


# each kind's shape: (rng) -> (half extent x, half extent y, parts), its dimensions drawn from rng
SHAPES = {"building": _building, "jersey_barrier": _jersey_barrier, "wall": _wall, "red_smooth": _red_smooth,
          "pole": _pole, "tree": _tree, "cone": _cone, "fence": _fence, "mirror_panel": _mirror_panel,
          "crate": _crate, "vehicle": _vehicle, "boulder": _boulder, "pillar": _pillar, "barrel": _barrel}


def make_obstacle(kind: str, x: float, y: float, yaw: float, rng: np.random.Generator) -> Obstacle:
    """One obstacle of ``kind`` at (x, y, yaw) with seeded dimensions."""
    if kind not in SHAPES:
        raise ValueError(f"unknown obstacle kind {kind!r}; known: {', '.join(OBSTACLE_KINDS)}")
    hx, hy, parts = SHAPES[kind](rng)
    return Obstacle(kind, float(x), float(y), float(yaw), float(hx), float(hy), parts)


def make_layout(world: str, params: ObstacleLayoutParams, rng: np.random.Generator,
                key: str = "simulate.obstacles") -> Layout:
    """Place ``params.n_obstacles`` obstacles by rejection sampling, ``min_gap`` apart.

    Raises ParamsError naming the key when the arena cannot hold them (impossible world params).
    """
    half = params.arena_size / 2
    placed: list[Obstacle] = []
    tries = 0
    max_tries = 200 * params.n_obstacles
    while len(placed) < params.n_obstacles:
        tries += 1
        if tries > max_tries:
            raise ParamsError(
                f"params.yaml: {key}.{world}.n_obstacles = {params.n_obstacles} do not fit in an arena "
                f"of {params.arena_size} m with min_gap {params.min_gap} m (placed {len(placed)}); "
                f"lower n_obstacles or min_gap, or raise arena_size")
        kind = params.kinds[int(rng.integers(len(params.kinds)))]
        cand = make_obstacle(kind, rng.uniform(-half, half), rng.uniform(-half, half),
                             rng.uniform(-math.pi, math.pi), rng)
        if all(math.hypot(cand.x - o.x, cand.y - o.y) >= cand.radius + o.radius + params.min_gap
               for o in placed):
            placed.append(cand)
    return Layout(world, tuple(placed), params.arena_size, params.ground, params.condition)


def footprint_distance(points: np.ndarray, footprints: np.ndarray) -> np.ndarray:
    """Distance (m) from each 2-D point (p, 2) to each footprint rectangle (n, 5); 0 inside: (p, n)."""
    pts = np.atleast_2d(points)[:, None, :]
    dx, dy = pts[..., 0] - footprints[:, 0], pts[..., 1] - footprints[:, 1]
    c, s = np.cos(footprints[:, 2]), np.sin(footprints[:, 2])
    lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
    ox, oy = np.maximum(lx - footprints[:, 3], 0.0), np.maximum(ly - footprints[:, 4], 0.0)
    return np.hypot(ox, oy)


# ----------------------------------------------------------------------------------------------
# Paths
# ----------------------------------------------------------------------------------------------
def allocate(weights: dict[str, float], n: int) -> dict[str, int]:
    """Largest-remainder apportionment of ``n`` items to the weighted keys."""
    total = sum(weights.values())
    quotas = {k: n * w / total for k, w in weights.items()}
    counts = {k: int(math.floor(q)) for k, q in quotas.items()}
    for k in sorted(quotas, key=lambda k: (counts[k] - quotas[k], list(weights).index(k)))[: n - sum(counts.values())]:
        counts[k] += 1
    return counts


def _drive(layout_fp: np.ndarray, target: Obstacle, params: ObstacleWorldParams,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One approach towards ``target``; None if no clear start was found."""
    for _ in range(50):
        ang = rng.uniform(-math.pi, math.pi)
        dist = target.radius + rng.uniform(params.start_distance_min, params.start_distance_max)
        x0, y0 = target.x + dist * math.cos(ang), target.y + dist * math.sin(ang)
        if footprint_distance(np.array([x0, y0]), layout_fp).min() >= params.clearance:
            break
    else:
        return None
    yaw = math.atan2(target.y - y0, target.x - x0) + math.radians(rng.uniform(-1, 1) * params.aim_jitter_deg)
    turn = math.radians(30.0) * (1 if rng.random() < 0.5 else -1)
    xs, ys, yaws = [x0], [y0], [yaw]
    for _ in range(params.steps_per_path - 1):
        yaw += math.radians(rng.normal(0.0, params.heading_noise_deg))
        for _k in range(12):  # steer away (always to the same side) until the next step is clear
            nx = xs[-1] + params.step_length * math.cos(yaw)
            ny = ys[-1] + params.step_length * math.sin(yaw)
            if footprint_distance(np.array([nx, ny]), layout_fp).min() >= params.clearance:
                break
            yaw += turn
        else:
            nx, ny = xs[-1], ys[-1]  # boxed in: stand still and keep looking
        xs.append(nx)
        ys.append(ny)
        yaws.append(yaw)
    wrapped = (np.array(yaws) + math.pi) % (2 * math.pi) - math.pi
    return np.array(xs), np.array(ys), wrapped


def make_paths(layout: Layout, n_paths: int, params: ObstacleWorldParams,
               rng: np.random.Generator, fault_paths_per_mode: int = 0, condition_share: float = 1.0) -> list[Path]:
    """Seeded approach paths, their properties (the mix) and fault episodes.

    Each path starts ``start_distance_min..max`` from a random obstacle, heads for it with some aim
    jitter, drives ``steps_per_path`` steps of ``step_length`` and steers aside before it would
    come within ``clearance`` of any obstacle. The first ``n_paths`` paths are healthy; then come
    ``fault_paths_per_mode`` fault episodes of every mode in ``params.fault_modes``. Within each
    block the properties follow the mix (:func:`allocate`) and paths are numbered in property
    order, the order they are rendered in (healthy block, then fault block; modes take turns
    within a property, so each mode gets exactly ``fault_paths_per_mode`` paths). The world's
    condition (``layout.condition``) falls on ``condition_share`` of each property's paths, spread
    evenly along the block (no draw: the other paths are exactly as they would be without it).
    """
    mix = dataclasses.asdict(params.property_mix)
    weights = {k: mix[k] for k in ENVIRONMENT_PROPERTIES}
    counts = allocate(weights, n_paths)
    jobs = [(p, "none") for p in ENVIRONMENT_PROPERTIES for _ in range(counts[p])]
    modes = params.fault_modes
    n_faults = fault_paths_per_mode * len(modes)
    fault_counts = allocate(weights, n_faults)
    fault_props = [p for p in ENVIRONMENT_PROPERTIES for _ in range(fault_counts[p])]
    jobs += [(p, modes[i % len(modes)]) for i, p in enumerate(fault_props)]
    conditions = _spread_condition(jobs, layout.condition, condition_share)
    fp = layout.footprints()
    paths: list[Path] = []
    for i, (prop, mode) in enumerate(jobs):
        drive = None
        while drive is None:
            target = layout.obstacles[int(rng.integers(len(layout.obstacles)))]
            drive = _drive(fp, target, params, rng)
        step, pitch, roll = params.steps_per_path, 0.0, 0.0
        if mode != "none":
            step = int(rng.integers(0, max(1, params.steps_per_path // 2)))
            if mode == "ground":
                pitch = -math.radians(rng.uniform(55, 85))
            elif mode == "sky":
                pitch = math.radians(rng.uniform(50, 80))
            elif mode == "tilted":
                roll = math.radians(rng.uniform(25, 70)) * (1 if rng.random() < 0.5 else -1)
                pitch = -math.radians(rng.uniform(0, 25))
        paths.append(Path(i, layout.world, prop, *drive, fault_mode=mode, fault_step=step,
                          fault_pitch=pitch, fault_roll=roll, condition=conditions[i]))
    return paths


def _spread_condition(jobs: list[tuple[str, str]], condition: str, share: float) -> list[str]:
    """Each job's condition: the k-th path of a (property, healthy / fault) block has it when
    ⌊(k + 1) · share⌋ > ⌊k · share⌋, so a block of n gets round-down(n · share) of them, evenly spread."""
    seen: dict = {}
    out = []
    for prop, mode in jobs:
        key = (prop, mode == "none")
        k = seen.get(key, 0)
        seen[key] = k + 1
        on = condition != "none" and math.floor((k + 1) * share + 1e-9) > math.floor(k * share + 1e-9)
        out.append(condition if on else "none")
    return out


def world_rng(seed: int, world: str) -> np.random.Generator:
    """The generator of one world, independent of the other worlds' params."""
    return np.random.default_rng(np.random.SeedSequence([seed, WORLDS.index(world)]))


# ----------------------------------------------------------------------------------------------
# Looks of each property and the MJCF
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Look:
    """Render-time settings of one environment property (colours are linear RGB in [0, 1])."""

    sky_top: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    sun_dir: tuple[float, float, float]      # direction the light travels
    sun_diffuse: tuple[float, float, float]
    ambient: float
    headlamp: float = 0.0                    # robot spotlight (night)
    fog: tuple[float, float, float] | None = None
    ground: str = "grass"
    all_red: bool = False

    @property
    def has_sun(self) -> bool:
        """Whether the sun is strong enough to shade faces turned away from it."""
        return max(self.sun_diffuse) >= 0.2


_DAY = Look((0.35, 0.55, 0.9), (0.8, 0.87, 0.95), (-0.45, 0.3, -0.85), (0.75, 0.73, 0.68), 0.35)
LOOKS: dict[str, Look] = {
    "day": _DAY,
    "dusk": Look((0.25, 0.2, 0.4), (0.95, 0.5, 0.25), (-0.95, 0.2, -0.22), (0.75, 0.42, 0.2), 0.15),
    "night": Look((0.01, 0.01, 0.03), (0.04, 0.04, 0.08), (0.3, 0.2, -0.9), (0.03, 0.03, 0.05), 0.02,
                  headlamp=0.9),
    "rain": Look((0.38, 0.4, 0.43), (0.55, 0.57, 0.6), (-0.3, 0.3, -0.9), (0.3, 0.3, 0.32), 0.3,
                 fog=(0.5, 0.52, 0.55)),
    "snow": Look((0.7, 0.72, 0.76), (0.88, 0.89, 0.92), (-0.4, 0.3, -0.85), (0.5, 0.5, 0.52), 0.35,
                 fog=(0.85, 0.86, 0.89), ground="snow"),
    "lava_ground": dataclasses.replace(_DAY, ground="lava"),
    "sand_ground": dataclasses.replace(_DAY, ground="sand"),
    "red_objects": dataclasses.replace(_DAY, all_red=True),
    "sensor_noise": _DAY,
    "corrupted": _DAY,
}

_MATERIALS = """
    <texture name="grass" type="2d" builtin="flat" mark="random" random="0.25" width="256" height="256"
             rgb1="0.26 0.42 0.18" markrgb="0.42 0.36 0.22"/>
    <texture name="lava" type="2d" builtin="flat" mark="random" random="0.3" width="256" height="256"
             rgb1="0.18 0.03 0.02" markrgb="1.0 0.45 0.05"/>
    <texture name="sand" type="2d" builtin="flat" mark="random" random="0.3" width="256" height="256"
             rgb1="0.80 0.70 0.50" markrgb="0.62 0.52 0.36"/>
    <texture name="snow" type="2d" builtin="flat" mark="random" random="0.15" width="256" height="256"
             rgb1="0.92 0.93 0.96" markrgb="0.75 0.8 0.9"/>
    <texture name="asphalt" type="2d" builtin="flat" mark="random" random="0.2" width="256" height="256"
             rgb1="0.17 0.17 0.18" markrgb="0.55 0.55 0.5"/>
    <texture name="gravel" type="2d" builtin="flat" mark="random" random="0.45" width="256" height="256"
             rgb1="0.45 0.42 0.40" markrgb="0.25 0.23 0.22"/>
    <texture name="dirt" type="2d" builtin="flat" mark="random" random="0.35" width="256" height="256"
             rgb1="0.36 0.25 0.16" markrgb="0.22 0.15 0.09"/>
    <texture name="facade" type="2d" builtin="checker" width="64" height="64"
             rgb1="0.62 0.60 0.56" rgb2="0.25 0.28 0.34"/>
    <material name="ground_grass" texture="grass" texrepeat="60 60" specular="0.05"/>
    <material name="ground_lava" texture="lava" texrepeat="60 60" emission="0.6" specular="0.05"/>
    <material name="ground_asphalt" texture="asphalt" texrepeat="60 60" specular="0.1"/>
    <material name="ground_gravel" texture="gravel" texrepeat="60 60" specular="0.05"/>
    <material name="ground_dirt" texture="dirt" texrepeat="60 60" specular="0.03"/>
    <material name="ground_sand" texture="sand" texrepeat="60 60" specular="0.05"/>
    <material name="ground_snow" texture="snow" texrepeat="60 60" specular="0.2"/>
    <material name="building" texture="facade" texrepeat="1 1" texuniform="true" specular="0.1"/>
    <material name="barrier" rgba="0.78 0.77 0.72 1" specular="0.05"/>
    <material name="wall" rgba="0.55 0.45 0.38 1" specular="0.05"/>
    <material name="red_smooth" rgba="0.85 0.05 0.04 1" specular="1" shininess="0.9"/>
    <material name="pole" rgba="0.3 0.3 0.32 1" specular="0.6" shininess="0.6"/>
    <material name="bark" rgba="0.35 0.24 0.14 1" specular="0.02"/>
    <material name="leaves" rgba="0.12 0.38 0.1 1" specular="0.02"/>
    <material name="cone" rgba="1.0 0.4 0.02 1" specular="0.3"/>
    <material name="cone_band" rgba="0.95 0.95 0.95 1" specular="0.3"/>
    <material name="fence" rgba="0.55 0.56 0.6 1" specular="0.5" shininess="0.5"/>
    <material name="mirror" rgba="0.78 0.84 0.9 1" specular="1" shininess="1" reflectance="0.8"/>
    <material name="crate_magenta" rgba="0.85 0.1 0.75 1" specular="0.1"/>
    <material name="crate_cyan" rgba="0.05 0.85 0.85 1" specular="0.1"/>
    <material name="crate_yellow" rgba="0.95 0.9 0.05 1" specular="0.1"/>
    <material name="vehicle_blue" rgba="0.1 0.25 0.85 1" specular="0.8" shininess="0.8"/>
    <material name="vehicle_yellow" rgba="0.95 0.75 0.05 1" specular="0.8" shininess="0.8"/>
    <material name="glass" rgba="0.15 0.2 0.25 1" specular="1" shininess="1"/>
    <material name="tyre" rgba="0.05 0.05 0.05 1" specular="0.05"/>
    <material name="boulder" rgba="0.1 0.3 0.95 1" specular="0.3" shininess="0.4"/>
    <material name="pillar_purple" rgba="0.5 0.1 0.7 1" specular="0.1"/>
    <material name="pillar_green" rgba="0.15 0.8 0.25 1" specular="0.1"/>
    <material name="barrel" rgba="1.0 0.5 0.0 1" specular="0.4" shininess="0.5"/>
    <material name="barrel_hoop" rgba="0.12 0.1 0.08 1" specular="0.2"/>
"""


def _fmt(v) -> str:
    return " ".join(f"{float(a):.5g}" for a in v)


def geom_name(obstacle: int, part: int) -> str:
    """MJCF name of a part's geom; :func:`geom_obstacles` parses it back."""
    return f"obs{obstacle}_p{part}"


def build_mjcf(layout: Layout, prop: str, params: ObstacleWorldParams) -> str:
    """MJCF of ``layout`` rendered as environment property ``prop``.

    Obstacles are static world geoms in group 1 (the only group the LiDAR sees). Two mocap bodies
    carry the sensors: ``robot`` (the LiDAR, always level) and ``camera_mount`` (the camera,
    which a fault knocks out of the housing), plus the night headlamp.
    """
    if prop not in LOOKS:
        raise ValueError(f"unknown environment property {prop!r}; known: {', '.join(ENVIRONMENT_PROPERTIES)}")
    look = LOOKS[prop]
    size = params.image_size
    fog = ""
    if look.fog is not None:
        fog = (f'<map fogstart="{params.effects.fog_start}" fogend="{params.effects.fog_end}" '
               f'znear="0.05" zfar="400"/><rgba fog="{_fmt(look.fog)} 1" haze="{_fmt(look.fog)} 1"/>')
    else:
        fog = f'<map znear="0.05" zfar="400"/><rgba haze="{_fmt(look.sky_horizon)} 1"/>'
    ground = layout.arena_size / 2 + GROUND_SIZE_MARGIN
    geoms = []
    for i, ob in enumerate(layout.obstacles):
        c, s = math.cos(ob.yaw), math.sin(ob.yaw)
        for j, part in enumerate(ob.parts):
            px = ob.x + c * part.offset[0] - s * part.offset[1]
            py = ob.y + s * part.offset[0] + c * part.offset[1]
            mat = "red_smooth" if look.all_red else part.material
            geoms.append(
                f'<geom name="{geom_name(i, j)}" type="{part.type}" size="{_fmt(part.size)}" '
                f'pos="{px:.4f} {py:.4f} {part.offset[2]:.4f}" euler="0 0 {math.degrees(ob.yaw):.3f}" '
                f'material="{mat}" group="1" contype="0" conaffinity="0"/>')
    a = look.ambient
    lamp = ""
    if look.headlamp > 0:
        lamp = (f'<light name="headlamp" mode="fixed" pos="0 0 0.1" dir="1 0 -0.15" directional="false" '
                f'cutoff="40" exponent="8" castshadow="false" attenuation="1 0.05 0.01" '
                f'diffuse="{_fmt([look.headlamp] * 3)}" specular="0.1 0.1 0.1"/>')
    return f"""<mujoco model="obstacles_{layout.world}_{prop}">
  <compiler angle="degree"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <!-- no shadow map, no multisampling, coarser spheres: 2-3x faster on llvmpipe at 128 px -->
    <global offwidth="{size}" offheight="{size}" fovy="{params.fovy_deg}"/>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="10"/>
    <headlight ambient="{a} {a} {a}" diffuse="0 0 0" specular="0 0 0"/>
    {fog}
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" width="128" height="128"
             rgb1="{_fmt(look.sky_top)}" rgb2="{_fmt(look.sky_horizon)}"/>
    {_MATERIALS}
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0 0 100" dir="{_fmt(look.sun_dir)}"
           diffuse="{_fmt(look.sun_diffuse)}" specular="0.3 0.3 0.3"/>
    <geom name="ground" type="plane" size="{ground:.1f} {ground:.1f} 0.1" material="ground_{layout.ground if look.ground == 'grass' else look.ground}"
          group="0" contype="0" conaffinity="0"/>
    {chr(10).join('    ' + g for g in geoms)}
    <body name="robot" mocap="true" pos="0 0 {params.lidar.height}"/>
    <body name="camera_mount" mocap="true" pos="0 0 {params.camera_height}">
      <camera name="eye" fovy="{params.fovy_deg}" xyaxes="0 -1 0 0 0 1"/>
      {lamp}
    </body>
  </worldbody>
</mujoco>
"""


def geom_obstacles(model, n_obstacles: int) -> np.ndarray:
    """For each geom id of a compiled model, the obstacle index it belongs to (-1: not an obstacle)."""
    import mujoco

    out = np.full(model.ngeom, -1, dtype=np.int64)
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("obs"):
            idx = int(name[3:].split("_", 1)[0])
            if idx < n_obstacles:
                out[g] = idx
    return out


def sun_direction(prop: str) -> np.ndarray | None:
    """Unit vector *towards* the sun for ``prop``, or None when there is no sun to speak of."""
    look = LOOKS[prop]
    if not look.has_sun:
        return None
    v = -np.asarray(look.sun_dir, dtype=float)
    return v / np.linalg.norm(v)
