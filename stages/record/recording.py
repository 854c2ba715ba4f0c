"""Reading record_obstacles' recording back: per-frame metadata and the penultimate activations.

One reader for every stage downstream of the classifier (encode, cluster, predict), so the
float16 → float32 widening and the schema check live in one place.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from stages import artifacts
from stages.record.obstacles import ACTIVATIONS, activation_schema


def fixed_list_matrix(table: pa.Table, column: str = "topics") -> np.ndarray:
    """The (rows, width) array of a fixed-size-list column, without a Python-level loop."""
    col = table.column(column).combine_chunks()
    width = col.type.list_size
    return col.values.to_numpy(zero_copy_only=False).reshape(-1, width)


def read_obstacle_recording(name: str = ACTIVATIONS) -> tuple[pd.DataFrame, np.ndarray]:
    """The classifier's recording: per-frame metadata (every column but the activations) and the
    (frames, 4096) activations as float32. The schema (width and dtype as written) is checked."""
    path = artifacts.artifact_path(name)
    field = pq.read_schema(path).field("activations") if path.exists() else None
    width = field.type.list_size if field is not None else 4096
    dtype = "float16" if field is not None and field.type.value_type == pa.float16() else "float32"
    table = artifacts.read(name, activation_schema(width, dtype))
    acts = fixed_list_matrix(table, "activations").astype(np.float32)
    return table.drop_columns(["activations"]).to_pandas(), acts
