"""The pipeline's artifacts on the tiny params, once per session.

* ``tiny_obstacle_repo``: a temp copy of the repo with the tiny params and the real
  ``dvc repro predict_obstacles encode_index`` in it (simulate → train → record → encode → cluster →
  predict, and the bank's index, on a few dozen 64 px frames), for the online tests (service, UI,
  parity) and the crash-safety test's reference run;
* ``tiny_full_repo``: a copy of that one with plain ``dvc repro`` run in it: every other stage (the
  pursuit chain and the rest), the obstacle chain's stages skipped as locked. The whole pipeline
  thus runs once per session, not once per test that needs it (the end-to-end test and the pursuit UI).
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.integration.test_pipeline import FULL_TIMEOUT_S, copy_repo, dvc, write_tiny_params

OBSTACLE_CHAIN_TIMEOUT_S = 1800


@pytest.fixture(scope="session")
def tiny_obstacle_repo(tmp_path_factory) -> Path:
    root = copy_repo(tmp_path_factory.mktemp("online") / "repo")
    write_tiny_params(root)
    # the chain and the memory bank's index (what the online service searches)
    dvc(root, "repro", "predict_obstacles", "encode_index", timeout=OBSTACLE_CHAIN_TIMEOUT_S)
    return root


@dataclass(frozen=True)
class FullRun:
    root: Path
    stdout: str          # what the plain ``dvc repro`` printed


@pytest.fixture(scope="session")
def tiny_full_repo(tiny_obstacle_repo, tmp_path_factory) -> FullRun:
    root = tmp_path_factory.mktemp("full") / "repo"
    shutil.copytree(tiny_obstacle_repo, root, symlinks=True)
    return FullRun(root, dvc(root, "repro", timeout=FULL_TIMEOUT_S).stdout)
