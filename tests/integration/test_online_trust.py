"""Trusted artifacts and guarded writes on the tiny pipeline's real artifacts and the real ``caml serve``.

The assessor's, the CLI's and the API's assessments name the short hashes that the checkout's own
``dvc.lock`` records (so the ``.dir`` hash of obstacle_models/ computed online is DVC's); a copy of the
artifacts with one predictor file altered is refused by ``caml serve`` before it starts; with
``CAML_API_TOKEN`` set, the write endpoints answer 401 without it and accept a write with it.
"""
from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from stages.online.assessor import ARTIFACTS, OnlineAssessor, decode_image, frames_from_parquet
from tests.integration.serving import caml_serve

pytestmark = pytest.mark.slow
TOKEN = "integration-token-0123456789abcdef"


def _lock_short_hashes(root: Path) -> dict[str, str]:
    """The short hash dvc.lock records for each of the assessor's artifacts (a file, or its directory output)."""
    outs = {o["path"]: o["md5"] for s in yaml.safe_load((root / "dvc.lock").read_text())["stages"].values()
            for o in s.get("outs", [])}
    out = {}
    for name, rel in ARTIFACTS.items():
        key = rel.as_posix() if rel.as_posix() in outs else rel.parent.as_posix()
        out[name] = outs[key][:8]
    return out


def _first_png(root: Path) -> bytes:
    return pq.read_table(root / "data/simulate/obstacle_frames.parquet", columns=["png"]).column("png")[0].as_py()


def test_assessments_carry_the_locks_short_hashes(tiny_obstacle_repo, tmp_path):
    want = _lock_short_hashes(tiny_obstacle_repo)
    assert want["competency_model"] != want["classifier"]
    assessor = OnlineAssessor(tiny_obstacle_repo, tmp_path / "s.sqlite")
    _, pngs, _ = frames_from_parquet(tiny_obstacle_repo / "data/simulate/obstacle_frames.parquet")
    a = assessor.assess_images(decode_image(pngs[0], assessor.image_size)[None])[0]
    assert a["artifacts"] == want
    frame = tmp_path / "f.png"
    frame.write_bytes(pngs[0])
    proc = subprocess.run([sys.executable, "-m", "stages.online.cli", "assess", str(frame), "--root",
                           str(tiny_obstacle_repo), "--store", str(tmp_path / "s.sqlite")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[0])["artifacts"] == want


def test_serve_refuses_a_tampered_predictor(tiny_obstacle_repo, tmp_path):
    root = tmp_path / "copy"
    root.mkdir()
    shutil.copy2(tiny_obstacle_repo / "dvc.lock", root / "dvc.lock")
    shutil.copytree(tiny_obstacle_repo / "data", root / "data")
    # the performance predictor, whichever format the params chose (a joblib tree model or an MLP's .pt)
    model = next(f for f in sorted((root / "data/predict/obstacle_models").iterdir())
                 if f.stem == "performance" and f.suffix in (".joblib", ".pt"))
    model.write_bytes(model.read_bytes() + b"\x00")
    proc = subprocess.run([sys.executable, "-m", "stages.online.cli", "serve", "--root", str(root), "--port", "9"],
                          capture_output=True, text=True, timeout=300, cwd=tiny_obstacle_repo)
    assert proc.returncode == 3, proc.stderr
    err = proc.stderr.strip()
    assert err.count("\n") == 0 and "obstacle_models" in err and "dvc repro predict_obstacles" in err, err


def test_token_guards_the_writes_of_the_real_service(tiny_obstacle_repo, tmp_path, monkeypatch):
    monkeypatch.setenv("CAML_API_TOKEN", TOKEN)
    png = _first_png(tiny_obstacle_repo)
    with caml_serve(tiny_obstacle_repo, tmp_path) as url:
        label = {"target": "topic", "target_id": 0, "label": "seen it"}
        assert httpx.post(f"{url}/labels", json=label, timeout=30).status_code == 401
        files = {"image": ("f.png", io.BytesIO(png), "image/png")}
        assert httpx.post(f"{url}/experiences", files=files, data={"correct": "true"}, timeout=60).status_code == 401
        ok = {"Authorization": f"Bearer {TOKEN}"}
        r = httpx.post(f"{url}/labels", json=label, headers=ok, timeout=30)
        assert r.status_code == 200, r.text
        files = {"image": ("f.png", io.BytesIO(png), "image/png")}
        r = httpx.post(f"{url}/experiences", files=files, data={"correct": "true"}, headers=ok, timeout=120)
        assert r.status_code == 200, r.text
        health = httpx.get(f"{url}/health", timeout=30).json()
        assert health["ingested"] == 1 and health["artifacts"] == _lock_short_hashes(tiny_obstacle_repo)
        files = {"image": ("f.png", io.BytesIO(png), "image/png")}
        answer = httpx.post(f"{url}/assess", files=files, timeout=120).json()      # reads need no token
        assert answer["artifacts"] == health["artifacts"] and np.isfinite(answer["expected_accuracy"])
