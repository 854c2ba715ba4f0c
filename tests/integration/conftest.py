"""The pipeline's artifacts on the tiny params, once per session.

* ``tiny_obstacle_repo``: a temp copy of the repo with the tiny params and the real
  ``dvc repro predict_obstacles encode_index`` in it (simulate → train → record → encode → cluster →
  predict, and the bank's index, on a few dozen 64 px frames), for the online tests (service, UI,
  parity) and the crash-safety test's reference run;
* ``tiny_full_repo``: a copy of that one with plain ``dvc repro`` run in it: every other stage (the
  pursuit chain and the rest), the obstacle chain's stages skipped as locked. The whole pipeline
  thus runs once per session, not once per test that needs it (the end-to-end test and the pursuit UI).

Under pytest-xdist (``make test`` runs two workers) each is built once for the whole run, not once
per worker: the first worker to ask builds it in the run's shared temp folder under a file lock, the
others wait for it and reuse it (the tests only read these repos or copy them). A build that failed
is started afresh by the next worker that asks, so its error is seen by every test that needs it.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest
from filelock import FileLock

from tests.integration.test_pipeline import FULL_TIMEOUT_S, copy_repo, dvc, write_tiny_params

OBSTACLE_CHAIN_TIMEOUT_S = 1800


def built_once(tmp_path_factory, name: str, build: Callable[[Path], dict]) -> tuple[Path, dict]:
    """``build(folder)`` once per test run, shared by every xdist worker: (folder, what build returned,
    a JSON-able dict). Without xdist, simply built in this session's temp folder."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        folder = tmp_path_factory.mktemp(name)
        return folder, build(folder)
    shared = tmp_path_factory.getbasetemp().parent        # one per run, above every worker's own
    folder, done = shared / name, shared / f"{name}.done.json"
    with FileLock(str(shared / f"{name}.lock")):
        if done.exists():
            return folder, json.loads(done.read_text())
        shutil.rmtree(folder, ignore_errors=True)          # a build another worker began and failed
        folder.mkdir()
        result = build(folder)
        done.write_text(json.dumps(result))
        return folder, result


def _build_obstacle_repo(folder: Path) -> dict:
    root = copy_repo(folder / "repo")
    write_tiny_params(root)
    # the chain and the memory bank's index (what the online service searches)
    dvc(root, "repro", "predict_obstacles", "encode_index", timeout=OBSTACLE_CHAIN_TIMEOUT_S)
    return {}


@pytest.fixture(scope="session")
def tiny_obstacle_repo(tmp_path_factory) -> Path:
    folder, _ = built_once(tmp_path_factory, "online", _build_obstacle_repo)
    return folder / "repo"


@dataclass(frozen=True)
class FullRun:
    root: Path
    stdout: str          # what the plain ``dvc repro`` printed


@pytest.fixture(scope="session")
def tiny_full_repo(tiny_obstacle_repo, tmp_path_factory) -> FullRun:
    def build(folder: Path) -> dict:
        shutil.copytree(tiny_obstacle_repo, folder / "repo", symlinks=True)
        return {"stdout": dvc(folder / "repo", "repro", timeout=FULL_TIMEOUT_S).stdout}

    folder, result = built_once(tmp_path_factory, "full", build)
    return FullRun(folder / "repo", result["stdout"])
