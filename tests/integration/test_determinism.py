"""Determinism: two clean runs of the obstacle chain on the same (tiny) params lock the same hashes.

The session fixture is one clean run; this test makes a second in a fresh copy and compares every
output's md5 in the two dvc.lock files (wall-clock timings are not outputs, see dvc.yaml). One
exception, compared by content instead: the clusterer's joblib, whose UMAP nearest-neighbour index
holds numba kernels that pickle with per-process ids.
"""
from __future__ import annotations

import joblib
import numpy as np
import pytest
import yaml

from tests.integration.conftest import OBSTACLE_CHAIN_TIMEOUT_S
from tests.integration.test_pipeline import copy_repo, dvc, write_tiny_params

pytestmark = pytest.mark.slow
CLUSTERER = "cluster_obstacles:data/cluster/obstacle_clusterer.joblib"
CHAIN = ("simulate_obstacles", "train_obstacles", "record_obstacles", "encode_obstacles", "cluster_obstacles",
         "predict_obstacles")


def locked_outs(root) -> dict[str, str]:
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    return {f"{stage}:{o['path']}": o["md5"] for stage in CHAIN for o in lock[stage]["outs"]}


def test_two_clean_runs_lock_identical_outputs(tiny_obstacle_repo, tmp_path):
    again = copy_repo(tmp_path / "again")
    write_tiny_params(again)
    dvc(again, "repro", "predict_obstacles", timeout=OBSTACLE_CHAIN_TIMEOUT_S)
    first, second = locked_outs(tiny_obstacle_repo), locked_outs(again)
    assert set(first) == set(second) and len(first) >= 15
    differ = sorted(k for k in first if first[k] != second[k] and k != CLUSTERER)
    assert not differ, f"outputs that differ between two identical runs: {differ}"

    a, b = (joblib.load(r / "data/cluster/obstacle_clusterer.joblib") for r in (tiny_obstacle_repo, again))
    for attr in ("embedding_", "labels_", "cluster_centers_"):
        np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr), err_msg=attr)
    assert (a.n_clusters_, a.sweep_) == (b.n_clusters_, b.sweep_)
    probe = np.random.default_rng(0).random((8, a.n_features_in_)).astype(np.float32)
    np.testing.assert_array_equal(a.transform(probe), b.transform(probe))
    assert not hasattr(a, "timings_")
