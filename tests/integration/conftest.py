"""The obstacle chain's artifacts, once per session, for the online tests (service, UI, parity).

A temp copy of the repo with the tiny params, and the real ``dvc repro predict_obstacles encode_index``
in it (simulate → train → record → encode → cluster → predict, and the bank's index, on a few dozen
64 px frames).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from tests.integration.test_pipeline import copy_repo, dvc, write_tiny_params

OBSTACLE_CHAIN_TIMEOUT_S = 1800


@pytest.fixture(scope="session")
def tiny_obstacle_repo(tmp_path_factory) -> Path:
    root = copy_repo(tmp_path_factory.mktemp("online") / "repo")
    write_tiny_params(root)
    # the chain and the memory bank's index (what the online service searches)
    dvc(root, "repro", "predict_obstacles", "encode_index", timeout=OBSTACLE_CHAIN_TIMEOUT_S)
    return root
