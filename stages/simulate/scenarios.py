"""Seeded pursuit scenarios: initial states, target speed, per-game seed, conditions, capturability."""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from stages.artifacts import Schema
from stages.params import GameParams, PursuitScenarioParams
from stages.simulate import dynamics as dyn

SCENARIO_SCHEMA = Schema("pursuit_scenarios", 1, pa.schema([
    ("game_id", pa.int64()),
    ("seed", pa.int64()),
    ("pursuer_x", pa.float64()), ("pursuer_y", pa.float64()),
    ("pursuer_heading", pa.float64()), ("pursuer_speed", pa.float64()),
    ("target_x", pa.float64()), ("target_y", pa.float64()),
    ("target_heading", pa.float64()), ("target_speed", pa.float64()),
    ("initial_distance", pa.float64()),
    ("initial_angle", pa.float64()),
    ("capturable", pa.bool_()),
    ("capture_time_bound", pa.float64()),
]))


def sample_scenarios(rng: np.random.Generator, n: int, params: PursuitScenarioParams) -> dict[str, np.ndarray]:
    """Draw ``n`` scenarios: uniform positions and headings, target speed U(0, max), pursuer speed
    U(low, high); pairs whose separation is ≥ max separation or inside the capture radius are
    redrawn. Returns the scenario columns, conditions and the capturability bound included."""
    g = params.game
    cols: dict[str, list[np.ndarray]] = {k: [] for k in (
        "pursuer_x", "pursuer_y", "pursuer_heading", "pursuer_speed",
        "target_x", "target_y", "target_heading", "target_speed")}
    have = 0
    while have < n:
        m = n - have
        draw = {
            "pursuer_x": rng.uniform(0, g.arena_size, m), "pursuer_y": rng.uniform(0, g.arena_size, m),
            "pursuer_heading": rng.uniform(-np.pi, np.pi, m),
            "pursuer_speed": rng.uniform(params.pursuer_initial_speed_low, params.pursuer_initial_speed_high, m),
            "target_x": rng.uniform(0, g.arena_size, m), "target_y": rng.uniform(0, g.arena_size, m),
            "target_heading": rng.uniform(-np.pi, np.pi, m),
            "target_speed": rng.uniform(0, g.target_max_speed, m),
        }
        d = np.hypot(draw["target_x"] - draw["pursuer_x"], draw["target_y"] - draw["pursuer_y"])
        ok = (d < g.max_separation) & (d >= g.capture_radius)
        for k, v in draw.items():
            cols[k].append(v[ok])
        have += int(ok.sum())
    out = {k: np.concatenate(v)[:n] for k, v in cols.items()}
    out["seed"] = rng.integers(0, 2**63 - 1, n, dtype=np.int64)
    out.update(scenario_conditions(out, g))
    return out


def scenario_conditions(s: dict[str, np.ndarray], g: GameParams) -> dict[str, np.ndarray]:
    """Conditions (initial distance, initial angle) and the capturability bound of scenarios."""
    p = np.stack([s["pursuer_x"], s["pursuer_y"]], -1)
    q = np.stack([s["target_x"], s["target_y"]], -1)
    dist, angle = dyn.initial_conditions(p, q, s["target_heading"])
    bound = dyn.capture_bound(p, q, dyn.velocity(s["target_heading"], s["target_speed"]), g)
    return {"initial_distance": dist, "initial_angle": angle,
            "capturable": ~np.isnan(bound), "capture_time_bound": bound}


def make_scenario_sets(params: PursuitScenarioParams) -> dict[str, dict[str, np.ndarray]]:
    """Train and test scenarios from independent streams of one seed, so changing ``n_train``
    leaves the test set as it was."""
    train_ss, test_ss = np.random.SeedSequence(params.seed).spawn(2)
    sets = {"train": sample_scenarios(np.random.default_rng(train_ss), params.n_train, params),
            "test": sample_scenarios(np.random.default_rng(test_ss), params.n_test, params)}
    for s in sets.values():
        s["game_id"] = np.arange(len(s["seed"]), dtype=np.int64)
    return sets
