"""Simulated planar LiDAR: MuJoCo ray casts across the camera's horizontal field of view.

The truth of a frame is the nearest obstacle return in view: its range (m), bearing (deg, + to
the left of the heading), kind, and the surface normal it hit. Only geoms in group 1 (obstacles)
reflect; the ground, the sky and the robot do not. A ray with no return reads ``max_range``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from stages.params import LidarParams  # noqa: E402

OBSTACLE_GROUP = 1
NO_KIND = "none"


@dataclass(frozen=True)
class Scan:
    """One LiDAR sweep: per ray, bearing (rad, + left), range (m), hit obstacle index (-1) and normal."""

    bearings: np.ndarray
    ranges: np.ndarray
    obstacle: np.ndarray
    normals: np.ndarray


@dataclass(frozen=True)
class Truth:
    """The LiDAR truth of a frame, with what the labels need."""

    range: float             # nearest return (m); max_range when none
    bearing_deg: float       # bearing of the nearest return (deg, + left); 0 when none
    kind: str                # kind of the nearest obstacle; "none"
    kind_ranges: dict        # kind -> nearest return of that kind (m)
    smooth_range: float      # nearest return off a smooth obstacle (m); inf when none
    sun_cos: float           # cos(normal at the nearest return, direction to the sun); nan when no sun
    blocked: bool


def ray_bearings(fov_deg: float, n_rays: int) -> np.ndarray:
    """Bearings of the rays, left edge (+fov/2) to right edge (−fov/2), rad."""
    half = math.radians(fov_deg) / 2
    return np.linspace(half, -half, n_rays)


def scan(model: mujoco.MjModel, data: mujoco.MjData, x: float, y: float, yaw: float,
         fov_deg: float, geom_obstacle: np.ndarray, params: LidarParams) -> Scan:
    """Cast ``params.n_rays`` level rays from (x, y, height) across ``fov_deg`` around ``yaw``.

    ``data`` must hold positions (``mj_kinematics``) for the model's current geoms.
    """
    bearings = ray_bearings(fov_deg, params.n_rays)
    ang = yaw + bearings
    vec = np.zeros((params.n_rays, 3))
    vec[:, 0], vec[:, 1] = np.cos(ang), np.sin(ang)
    geomid = np.full(params.n_rays, -1, dtype=np.int32)
    dist = np.full(params.n_rays, -1.0)
    normal = np.zeros((params.n_rays, 3))
    group = np.zeros(6, dtype=np.uint8)
    group[OBSTACLE_GROUP] = 1
    mujoco.mj_multiRay(model, data, np.array([x, y, params.height], dtype=float), vec.reshape(-1),
                       group, 1, -1, geomid, dist, normal.reshape(-1), params.n_rays, params.max_range)
    hit = (geomid >= 0) & (dist >= 0) & (dist < params.max_range)
    ranges = np.where(hit, dist, params.max_range)
    obstacle = np.where(hit, geom_obstacle[np.clip(geomid, 0, None)], -1)
    return Scan(bearings, ranges, obstacle, normal)


def truth(sc: Scan, kinds: list[str], smooth: np.ndarray, sun: np.ndarray | None,
          params: LidarParams) -> Truth:
    """Nearest obstacle in view from a scan.

    ``kinds[i]`` and ``smooth[i]`` are obstacle i's kind and whether it reads as smooth; ``sun`` is
    the unit vector towards the sun (None: no sun).
    """
    kind_ranges: dict[str, float] = {}
    smooth_range = math.inf
    for r, ob in zip(sc.ranges, sc.obstacle):
        if ob < 0:
            continue
        k = kinds[ob]
        kind_ranges[k] = min(kind_ranges.get(k, math.inf), float(r))
        if smooth[ob]:
            smooth_range = min(smooth_range, float(r))
    i = int(np.argmin(sc.ranges))
    if sc.obstacle[i] < 0:
        return Truth(params.max_range, 0.0, NO_KIND, {}, math.inf, math.nan, False)
    sun_cos = math.nan if sun is None else float(np.dot(sc.normals[i], sun))
    rng = float(sc.ranges[i])
    return Truth(rng, math.degrees(float(sc.bearings[i])), kinds[sc.obstacle[i]], kind_ranges,
                 smooth_range, sun_cos, rng < params.blocked_distance)
