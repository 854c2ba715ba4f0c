"""Artifact schemas shared by several stages, in a light module: pyarrow and the Schema record only,
no simulator, policy or domain code, so a stage that reads an artifact depends on its schema and not
on the code that wrote it.

Legend: the pursuit games table (one row per policy × game), the steps table (one row per decision
plus one terminal row per game, DESIGN.md §2) and the activations tables (one fixed-size float16
list per row).
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from stages.artifacts import Schema

# -- the pursuit games' vocabulary, defined once -------------------------------------------------
# Game outcomes (the games table's ``outcome``; dynamics codes them 1, 2, 3 after 0 = running).
OUTCOME_NAMES = ("win", "max_dist_loss", "timeout_loss")
# Initial-angle classes (Figures 9–10): |angle| ≤ BEHIND_ANGLE rad chases from behind, ≥ FAVOURABLE_ANGLE
# meets the target head-on side; between them, from the side.
BEHIND_ANGLE, FAVOURABLE_ANGLE = 1.0, 2.0
ANGLE_CLASSES = ("behind", "side", "favourable")


def angle_class(angle: np.ndarray) -> np.ndarray:
    """'behind', 'side' or 'favourable' for each initial angle (rad)."""
    a = np.abs(np.asarray(angle))
    return np.where(a <= BEHIND_ANGLE, "behind", np.where(a >= FAVOURABLE_ANGLE, "favourable", "side"))


def run_bounds(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) rows of each run of equal ids in a sorted id column (one run per
    game in a table sorted by game)."""
    ids = np.asarray(ids)
    if ids.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    return starts, np.r_[starts[1:], len(ids)]


GAMES_SCHEMA = Schema("pursuit_games", 1, pa.schema([
    ("policy", pa.string()),
    ("game_id", pa.int64()),
    ("seed", pa.int64()),
    ("outcome", pa.string()),
    ("steps", pa.int32()),
    ("return", pa.float64()),
    ("initial_distance", pa.float64()),
    ("initial_angle", pa.float64()),
    ("target_speed", pa.float64()),
    ("capturable", pa.bool_()),
]))

_F32_STEP_COLUMNS = (
    "pursuer_x", "pursuer_y", "pursuer_vx", "pursuer_vy",
    "target_x", "target_y", "target_vx", "target_vy",
    "range_meas", "bearing_meas",
    "est_x", "est_y", "est_vx", "est_vy",
    "pursuer_est_x", "pursuer_est_y", "pursuer_est_vx", "pursuer_est_vy",
    "accel", "dphi", "reward", "distance",
)
STEPS_SCHEMA = Schema("pursuit_steps", 1, pa.schema(
    [("policy", pa.string()), ("game_id", pa.int64()), ("step", pa.int32())]
    + [(c, pa.float32()) for c in _F32_STEP_COLUMNS[:14]]
    + [("cov", pa.list_(pa.float32(), 10))]
    + [(c, pa.float32()) for c in _F32_STEP_COLUMNS[14:]]
))


def steps_table(columns: dict[str, np.ndarray]) -> pa.Table:
    """A steps table from per-row column arrays (``cov`` as an (n, 10) array)."""
    cols = {}
    for c in STEPS_SCHEMA.arrow.names:
        v = columns[c]
        if c == "cov":
            cols[c] = pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(v, np.float32).ravel()), 10)
        elif c == "policy":
            cols[c] = pa.array(np.asarray(v, dtype=object), pa.string())
        else:
            cols[c] = np.asarray(v).astype(STEPS_SCHEMA.arrow.field(c).type.to_pandas_dtype())
    return pa.table(cols, schema=STEPS_SCHEMA.arrow)


def activation_schema(name: str, dim: int) -> Schema:
    """Schema of an activations table with ``dim`` activations per row."""
    return Schema(name, 1, pa.schema([
        ("game_id", pa.int64()),
        ("step", pa.int32()),
        ("activations", pa.list_(pa.float16(), dim)),
    ]))


# The DDPG actor's hooked activations: 400 + 300 post-ReLU, 2 post-tanh (Figure 15). record_pursuit
# writes this table and cluster_pursuit reads it; the policy module takes its width from here.
POLICY_ACTIVATION_DIM = 702
PURSUIT_ACTIVATIONS_SCHEMA = activation_schema("pursuit_activations", POLICY_ACTIVATION_DIM)


# The cluster stage's pursuit tables (v2: the inputs' embedding, input_x/y; the length-normalised
# commitment and the game's steps).
STRATEGIES_SCHEMA = Schema("pursuit_strategies", 2, pa.schema([
    ("game_id", pa.int64()), ("x", pa.float32()), ("y", pa.float32()), ("strategy", pa.int32()),
    ("strategy_label", pa.string()), ("action_x", pa.float32()), ("action_y", pa.float32()),
    ("input_x", pa.float32()), ("input_y", pa.float32()), ("outcome", pa.string()),
]))
COMMITMENT_SCHEMA = Schema("pursuit_commitment", 2, pa.schema([
    ("game_id", pa.int64()), ("commitment", pa.float64()), ("normalised_commitment", pa.float64()),
    ("steps", pa.int32()), ("peak_start", pa.int32()),
    ("horizon_starts", pa.list_(pa.int32())), ("volatility", pa.list_(pa.float64())),
]))

