"""Record a policy network's activations at every decision of a rollout.

The DDPG actor's 702 activations (400 + 300 post-ReLU, 2 post-tanh; Figure 15) are captured with
forward hooks (:mod:`stages.hooks`) only while the evaluation rollouts play. The table
is tidy: ``game_id``, ``step`` and the activations as one fixed-size float16 list, one Parquet row
group per game so a game reads alone. float16 keeps 3 significant digits, plenty for UMAP and
entropies, at half float32's size.
"""
from __future__ import annotations

import contextlib
from typing import Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from torch import nn

from stages.artifacts import Schema
from stages.schemas import run_bounds
from stages.hooks import capture_activations


class ActivationRecorder:
    """A rollout observer that pairs each decision with the hooked layers' outputs."""

    def __init__(self, hooks, dim: int):
        self.hooks, self.dim = hooks, dim
        self.ids: list[np.ndarray] = []
        self.steps: list[np.ndarray] = []
        self.values: list[np.ndarray] = []

    def __call__(self, game_ids: np.ndarray, steps: np.ndarray, obs: np.ndarray, actions: np.ndarray) -> None:
        acts = self.hooks.concat().numpy()
        self.hooks.clear()
        if acts.shape != (len(game_ids), self.dim):
            raise ValueError(f"expected {len(game_ids)} × {self.dim} activations, got {acts.shape}: the "
                             "policy must run exactly one forward pass per decision")
        self.ids.append(np.asarray(game_ids))
        self.steps.append(np.asarray(steps, dtype=np.int32))
        self.values.append(acts.astype(np.float16))

    def table(self, schema: Schema) -> pa.Table:
        """Everything recorded so far, sorted by (game_id, step); then forgets it."""
        ids, steps, values = (np.concatenate(x) for x in (self.ids, self.steps, self.values))
        order = np.lexsort((steps, ids))
        flat = pa.array(values[order].ravel(), type=pa.float16())
        self.ids, self.steps, self.values = [], [], []
        return pa.table({"game_id": ids[order], "step": steps[order],
                         "activations": pa.FixedSizeListArray.from_arrays(flat, self.dim)},
                        schema=schema.arrow)


@contextlib.contextmanager
def recording(model: nn.Module, layers: Sequence[str], dim: int) -> Iterator[ActivationRecorder]:
    """Hooks on ``layers`` of ``model`` for the block (always removed), feeding a recorder."""
    with capture_activations(model, list(layers)) as hooks:
        yield ActivationRecorder(hooks, dim)


def write_by_game(writer: pq.ParquetWriter, table: pa.Table) -> None:
    """Write a (game_id, step)-sorted table with one row group per game."""
    for lo, hi in zip(*run_bounds(table["game_id"].to_numpy())):
        writer.write_table(table.slice(lo, hi - lo))
