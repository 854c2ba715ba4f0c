"""The obstacle recording: its schema, and reading it back.

record_obstacles writes it; every stage downstream of the classifier (encode, cluster, predict)
reads it through :func:`read_obstacle_recording`, so the float16 → float32 widening and the
schema check live in one place. This module imports no torch and no simulator code.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from stages import artifacts
from stages.simulate.frames import FRAMES_SCHEMA

ACTIVATIONS = "record/obstacle_activations"
# the frames table's columns that travel with each recorded frame
META = ["frame_id", "world", "path", "step", "property", "condition", "fault", "fault_mode", "blocked",
        "obstacle_kind"]


def activation_schema(width: int, dtype: str) -> artifacts.Schema:
    """Schema of the recorded behaviours: one fixed-size list of ``width`` activations per frame."""
    value = pa.float16() if dtype == "float16" else pa.float32()
    fields = [f for f in FRAMES_SCHEMA.arrow if f.name in META]
    return artifacts.Schema("obstacle_activations", 4, pa.schema([
        *fields,
        pa.field("split", pa.string(), nullable=False),  # the classifier's: fit / val / test / shift / fault
        pa.field("role", pa.string(), nullable=False),   # stages.record.roles.ROLES
        pa.field("p_blocked", pa.float32(), nullable=False),
        pa.field("predicted_blocked", pa.bool_(), nullable=False),
        pa.field("correct", pa.bool_(), nullable=False),
        pa.field("activations", pa.list_(value, width), nullable=False),
    ]))


def fixed_list_matrix(table: pa.Table, column: str = "topics") -> np.ndarray:
    """The (rows, width) array of a fixed-size-list column, without a Python-level loop."""
    col = table.column(column).combine_chunks()
    width = col.type.list_size
    return col.values.to_numpy(zero_copy_only=False).reshape(-1, width)


def _written_schema(name: str) -> artifacts.Schema:
    """The recording's schema at the activations' width and dtype as written (4096 float32 when absent,
    so the read names the missing artifact)."""
    path = artifacts.artifact_path(name)
    field = pq.read_schema(path).field("activations") if path.exists() else None
    width = field.type.list_size if field is not None else 4096
    dtype = "float16" if field is not None and field.type.value_type == pa.float16() else "float32"
    return activation_schema(width, dtype)


def read_obstacle_recording(name: str = ACTIVATIONS) -> tuple[pd.DataFrame, np.ndarray]:
    """The classifier's recording: per-frame metadata (every column but the activations) and the
    (frames, 4096) activations as float32. The schema (width and dtype as written) is checked."""
    table = artifacts.read(name, _written_schema(name))
    acts = fixed_list_matrix(table, "activations").astype(np.float32)
    return table.drop_columns(["activations"]).to_pandas(), acts


def read_obstacle_metadata(name: str = ACTIVATIONS) -> pd.DataFrame:
    """The recording's per-frame metadata alone (every column but the activations, which are not
    read), schema-checked as :func:`read_obstacle_recording`: for readers of roles, paths and outcomes."""
    schema = _written_schema(name)
    return artifacts.read(name, schema, [f.name for f in schema.arrow if f.name != "activations"]).to_pandas()
