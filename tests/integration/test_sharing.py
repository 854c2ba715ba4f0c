"""Sharing artifacts through a DVC remote, and param sweeps on DVC's experiment queue.

Both tests start from a copy of the session's ``tiny_obstacle_repo`` (the real obstacle chain run
on tiny params, cache included), so nothing here reruns the chain. In the copy the pipeline is the
obstacle chain alone: ``dvc.yaml`` and ``dvc.lock`` keep its six stages, every one of which ran,
so every locked output is in the cache. That is the state of a real checkout after a full
``dvc repro``, and it lets the README's commands (``dvc push``, ``dvc pull``, ``dvc status``,
``dvc exp apply``) run here exactly as written, without targets. (With the whole ``dvc.yaml``, the
never-run pursuit stages have no hashes: an untargeted ``dvc pull`` or ``dvc exp apply`` exits
non-zero on their missing outputs.)
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.integration.test_pipeline import DVC, _env, dvc, git_commit, run, status

pytestmark = pytest.mark.slow

OBSTACLE_CHAIN = ("simulate_obstacles", "train_obstacles", "record_obstacles", "encode_obstacles",
                  "cluster_obstacles", "predict_obstacles")
SWEEP_PARAM = "predict.obstacles.analyzer.target_passed_accuracy"
SWEEP_VALUES = (0.9, 0.95)
QUEUE_TIMEOUT_S = 300
SYNC_TIMEOUT_S = 300


# -- helpers ------------------------------------------------------------------------------------
def obstacle_chain_copy(src: Path, dst: Path) -> Path:
    """``src`` (git history, data, cache; not .dvc/tmp) at ``dst``, its pipeline cut down to the
    obstacle chain, committed."""
    shutil.copytree(src, dst, symlinks=True, ignore=lambda d, names: ["tmp"] if Path(d) == src / ".dvc" else [])
    for name in ("dvc.yaml", "dvc.lock"):
        doc = yaml.safe_load((dst / name).read_text())
        missing = set(OBSTACLE_CHAIN) - set(doc["stages"])
        assert not missing, f"{name} lacks {missing}"
        doc["stages"] = {k: v for k, v in doc["stages"].items() if k in OBSTACLE_CHAIN}
        (dst / name).write_text(yaml.safe_dump(doc, sort_keys=False))
    assert status(dst) == {}, "the obstacle chain is not up to date in the copy"
    git_commit(dst, "tiny obstacle chain")
    return dst


def locked_outs(root: Path) -> list[str]:
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    return [out["path"] for stage in lock["stages"].values() for out in stage.get("outs", [])]


def detached(root: Path, log: Path, *args: str, timeout: float = 60) -> str:
    """A dvc command that leaves daemons behind (``dvc queue start``): output to a file, since its
    forked helper keeps pipes open until the workers exit and ``capture_output`` would wait on it."""
    with log.open("w") as fh:
        proc = subprocess.run([str(DVC), *args], cwd=root, env=_env(root), stdin=subprocess.DEVNULL,
                              stdout=fh, stderr=subprocess.STDOUT, timeout=timeout)
    text = log.read_text()
    if proc.returncode != 0:
        pytest.fail(f"dvc {' '.join(args)} exited {proc.returncode}\n{text[-6000:]}")
    return text


def wait_for_queue(root: Path, timeout: float) -> str:
    """``dvc queue status`` once nothing is queued or running; fails at once on a failed task."""
    deadline = time.monotonic() + timeout
    while True:
        out = dvc(root, "queue", "status").stdout
        tasks = [line for line in out.splitlines() if line.strip() and not line.startswith(("Task", "Worker"))]
        if any(re.search(r"\bFailed\b", line) for line in tasks):
            logs = "\n".join(run(root, DVC, "queue", "logs", line.split()[1], check=False).stdout[-3000:]
                             for line in tasks if re.search(r"\bFailed\b", line))
            pytest.fail(f"an experiment failed on the queue:\n{out}\n{logs}")
        if not any(re.search(r"\b(Queued|Running)\b", line) for line in tasks):
            return out
        if time.monotonic() > deadline:
            pytest.fail(f"queue not done after {timeout:.0f} s:\n{out}")
        time.sleep(3)


def experiments(show: list[dict]) -> dict[str, dict]:
    """``dvc exp show --json`` → {experiment name: its data (params, metrics)}."""
    found = {}
    for commit in show:
        for exp in commit.get("experiments") or []:
            for rev in exp["revs"]:
                found[rev["name"] or exp["name"]] = rev
    return found


def param(data: dict, dotted: str):
    node = data["params"]["params.yaml"]["data"]
    for key in dotted.split("."):
        node = node[key]
    return node


# -- tests --------------------------------------------------------------------------------------
def test_fresh_clone_pulls_every_output(tiny_obstacle_repo, tmp_path):
    root = obstacle_chain_copy(tiny_obstacle_repo, tmp_path / "repo")
    remote = tmp_path / "remote"
    dvc(root, "remote", "add", "-d", "-f", "tmpremote", str(remote))
    git_commit(root, "temp remote")                  # .dvc/config is committed: the clone gets it
    outs = locked_outs(root)
    assert len(outs) >= len(OBSTACLE_CHAIN)

    pushed = dvc(root, "push", timeout=SYNC_TIMEOUT_S).stdout
    assert "pushed" in pushed and any(remote.rglob("*")), pushed

    clone = tmp_path / "clone"
    run(tmp_path, "git", "clone", "-q", str(root), str(clone))
    assert not (clone / ".dvc" / "cache").exists()
    tracked = run(clone, "git", "ls-files").stdout.splitlines()
    cached = [o for o in outs if not any(t == o or t.startswith(f"{o}/") for t in tracked)]   # not cache: false
    assert "data/predict/obstacle_assessments.parquet" in cached, cached
    assert not [o for o in cached if (clone / o).exists()], "cached outputs in a fresh clone before the pull"
    dvc(clone, "pull", timeout=SYNC_TIMEOUT_S)

    assert status(clone) == {}, "dvc status not clean after dvc pull"
    assert not [o for o in outs if not (clone / o).exists()], "outputs missing after dvc pull"
    for rel in ("data/predict/obstacle_assessments.parquet", "data/train/obstacle_classifier.pt"):
        assert (clone / rel).read_bytes() == (root / rel).read_bytes(), rel
    out = dvc(clone, "repro", "predict_obstacles", timeout=SYNC_TIMEOUT_S).stdout
    assert "Running stage" not in out, out
    assert "Data and pipelines are up to date" in out, out
    for stage in OBSTACLE_CHAIN:
        assert f"Stage '{stage}' didn't change, skipping" in out, out


def test_param_sweep_on_the_experiment_queue(tiny_obstacle_repo, tmp_path):
    root = obstacle_chain_copy(tiny_obstacle_repo, tmp_path / "repo")

    # The queue's workers (`dvc exp queue-worker`, spawned by `dvc queue start`) inherit its
    # environment, _env's PATH and PYTHONPATH (= this copy) included; each stage runs in the
    # experiment's temp workspace (.dvc/tmp/exps/...), and its ``python -m stages...`` imports that
    # workspace's ``stages``: Python puts the working directory first on sys.path, ahead of
    # PYTHONPATH and of the editable install's finder (which would offer the main checkout's code).
    # That precedence, with no PYTHONPATH at all:
    bare_env = _env(root)
    bare_env.pop("PYTHONPATH")
    imported = subprocess.run([sys.executable, "-c", "import stages; print(stages.__file__)"], cwd=root,
                              env=bare_env, capture_output=True, text=True, check=True).stdout.strip()
    assert Path(imported).resolve() == (root / "stages" / "__init__.py").resolve(), imported

    names = {}
    for value in SWEEP_VALUES:
        out = dvc(root, "exp", "run", "--queue", "predict_obstacles", "-S", f"{SWEEP_PARAM}={value}").stdout
        m = re.search(r"Queued experiment '([^']+)'", out)
        assert m, out
        names[m.group(1)] = value
    try:
        detached(root, tmp_path / "queue_start.log", "queue", "start", "-j", "2")
        wait_for_queue(root, QUEUE_TIMEOUT_S)
    finally:                                         # the workers also exit once the queue is empty
        subprocess.run([str(DVC), "queue", "stop", "--kill"], cwd=root, env=_env(root), stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60)

    for name in names:                               # each reran predict_obstacles only
        log = dvc(root, "queue", "logs", name).stdout
        assert re.findall(r"Running stage '([^']+)'", log) == ["predict_obstacles"], log

    found = experiments(json.loads(dvc(root, "exp", "show", "--json").stdout))
    assert set(names) <= set(found), f"queued {sorted(names)}, dvc exp show lists {sorted(found)}"
    for name, value in names.items():
        data = found[name]["data"]
        assert param(data, SWEEP_PARAM) == value
        analyzer = data["metrics"]["metrics/predict_obstacles.json"]["data"]["analyzer"]
        assert isinstance(analyzer["min_expected_accuracy"], (int, float)), analyzer

    # dvc exp apply brings one grid point's params, metrics and outputs into the workspace
    name, value = max(names.items(), key=lambda kv: kv[1])
    dvc(root, "exp", "apply", name)
    params = yaml.safe_load((root / "params.yaml").read_text())
    assert params["predict"]["obstacles"]["analyzer"]["target_passed_accuracy"] == value
    metrics = json.loads((root / "metrics/predict_obstacles.json").read_text())
    assert metrics["analyzer"] == found[name]["data"]["metrics"]["metrics/predict_obstacles.json"]["data"]["analyzer"]
    assert status(root) == {}, "workspace not up to date after dvc exp apply"
