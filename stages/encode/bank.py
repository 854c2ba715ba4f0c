"""Artifact schemas of the encode stage: per-frame topics, the memory bank, per-frame familiarity.

The memory bank is the train world's experiences as the competency system stores them: topic
distribution, the classifier's performance and p(blocked), strategy (null until the obstacle
cluster stage fills it), expert labels and property. It is plain Parquet: DuckDB and pandas read
it directly. Its file metadata carries the encoder's version fingerprint; :func:`read_bank`
refuses a bank written by another encoder.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from stages import artifacts
from stages.record.recording import fixed_list_matrix as topic_matrix  # noqa: F401  (the bank's readers use this name)

_FRAME_KEYS = [
    pa.field("frame_id", pa.int64(), nullable=False),
    pa.field("world", pa.string(), nullable=False),
    pa.field("path", pa.int32(), nullable=False),
    pa.field("step", pa.int32(), nullable=False),
    pa.field("property", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
]


def topics_schema(n_topics: int, width: int) -> artifacts.Schema:
    """data/encode/obstacle_topics.parquet: every frame's topic distribution and topic layout."""
    return artifacts.Schema("obstacle_topics", 1, pa.schema([
        *_FRAME_KEYS,
        pa.field("fault", pa.bool_(), nullable=False),
        pa.field("fault_mode", pa.string(), nullable=False),
        pa.field("topics", pa.list_(pa.float32(), n_topics), nullable=False),     # the frame's distribution
        pa.field("layout", pa.list_(pa.float32(), width), nullable=False),        # one per grid cell
        pa.field("token_count", pa.int32(), nullable=False),
        pa.field("orb_tokens", pa.int32(), nullable=False),
    ]))


def bank_schema(n_topics: int, width: int) -> artifacts.Schema:
    """data/encode/obstacle_memory_bank.parquet: the stored experiences."""
    return artifacts.Schema("obstacle_memory_bank", 1, pa.schema([
        *_FRAME_KEYS,
        pa.field("topics", pa.list_(pa.float32(), n_topics), nullable=False),
        pa.field("layout", pa.list_(pa.float32(), width), nullable=False),
        pa.field("blocked", pa.bool_(), nullable=False),
        pa.field("p_blocked", pa.float32(), nullable=False),
        pa.field("correct", pa.bool_(), nullable=False),
        pa.field("strategy", pa.int32(), nullable=True),
        pa.field("labels", pa.list_(pa.string()), nullable=False),
    ]))


FAMILIARITY_SCHEMA = artifacts.Schema("obstacle_familiarity", 2, pa.schema([
    pa.field("frame_id", pa.int64(), nullable=False),
    pa.field("similar_count", pa.int64(), nullable=False),
    pa.field("min_kl", pa.float32(), nullable=False),
    pa.field("kth_kl", pa.float32(), nullable=False),
    pa.field("historical_accuracy", pa.float32(), nullable=True),
    pa.field("msp", pa.float32(), nullable=False),
    pa.field("knn", pa.float32(), nullable=False),
    pa.field("mahalanobis", pa.float32(), nullable=False),
    pa.field("familiarity", pa.float32(), nullable=False),    # stages.encode.novelty: higher = more familiar
    pa.field("familiar", pa.bool_(), nullable=False),         # familiarity ≥ the threshold chosen on calibrate
]))


class BankVersionError(artifacts.ArtifactError):
    """A memory bank was written by another encoder than the one querying it."""


def bank_metadata(encoder_version: str, params: dict, similarity: dict | None = None) -> dict:
    """What the bank's file metadata records: the encoder fingerprint, the stage params and the
    similarity settings a query needs (the chosen KL threshold unrounded, ε, the sparse floor, k)."""
    return {"encoder_version": encoder_version, "params": params, "similarity": similarity or {}}


def read_bank(path: Path, encoder_version: str, n_topics: int, width: int) -> pa.Table:
    """Read a memory bank and check it was written by the encoder ``encoder_version``."""
    path = Path(path)
    if path.exists():
        try:
            stored = (artifacts.read_params(path) or {}).get("encoder_version")
        except Exception:  # unreadable: read_table below names the problem
            stored = encoder_version
        if stored != encoder_version:
            raise BankVersionError(f"{path}: memory bank written by encoder {stored!r}, but the encoder in use "
                                   f"is {encoder_version!r}; rebuild it (dvc repro encode_obstacles)")
    return artifacts.read_table(path, bank_schema(n_topics, width))


def synthetic_layouts(layout: np.ndarray, size: int, blocks: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A load-test bank of ``size`` layouts drawn from the stored ``layout`` rows: a seeded subset, or
    past its size, the rows repeated with ±10 % jitter (the first copy exact), renormalised per block so
    each is a layout again. Returns the layouts and each one's source row (for its outcome, strategy,
    path). What a fleet's bank looks like to the search, not new experience: answers change."""
    layout = np.asarray(layout, np.float64)
    n = len(layout)
    if not (isinstance(size, (int, np.integer)) and size >= 1):
        raise ValueError(f"synthetic bank size must be an int ≥ 1, got {size!r}")
    rng = np.random.default_rng(seed)
    if size <= n:
        src = np.sort(rng.choice(n, size, replace=False))
        return layout[src], src
    src = np.arange(size) % n
    out = layout[src]
    out[n:] *= rng.uniform(0.9, 1.1, out[n:].shape)
    per_block = out.reshape(size, blocks, -1)
    per_block /= per_block.sum(axis=2, keepdims=True)
    return out, src


def path_groups(worlds, paths) -> tuple[np.ndarray, dict[str, int]]:
    """One id per stored experience's path ("world/path"), numbered in order of first appearance,
    and the numbering: a query from a stored path excludes its own path's rows (as offline)."""
    keys = [f"{w}/{p}" for w, p in zip(worlds, paths)]
    code = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    return np.asarray([code[k] for k in keys], np.int64), code
