"""stages.online.trust: what ``caml`` loads is what ``dvc.lock`` records, or it refuses by name.

A temp checkout laid out like the repo (the five artifacts the online assessor loads, the
competency-model directory among them) with a dvc.lock whose hashes are computed here independently
of DVC (md5 of the bytes; a directory's ``.dir`` hash from DVC's documented listing format); one
model file is then tampered with and the assessor (and ``caml assess``) must refuse before loading anything.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import pytest
import yaml

from stages.online import trust
from stages.online.assessor import ARTIFACTS, OnlineAssessor

STAGE_OF = {"classifier": "train_obstacles", "encoder": "encode_obstacles", "novelty_model": "encode_obstacles",
            "competency_model": "predict_obstacles", "memory_bank": "cluster_obstacles",
            "bank_index": "encode_index"}
MODEL_DIR = ARTIFACTS["competency_model"].parent          # data/predict/obstacle_models


def _md5(data: bytes) -> str:
    return hashlib.md5(data).hexdigest()


def _dir_md5(d: Path) -> tuple[str, list[dict]]:
    """DVC's .dir hash by its format: md5 of the sorted JSON listing of {md5, relpath}, plus ".dir"."""
    listing = sorted(({"md5": _md5(f.read_bytes()), "relpath": f.relative_to(d).as_posix()}
                      for f in d.rglob("*") if f.is_file()), key=lambda e: e["relpath"])
    return _md5(json.dumps(listing, sort_keys=True).encode()) + ".dir", listing


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """Artifacts with dummy bytes, a dvc.lock recording them and the .dir listing in the local DVC cache."""
    root = tmp_path / "repo"
    for name, rel in ARTIFACTS.items():
        if name == "competency_model":
            continue
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(os.urandom(4096) + name.encode())
    (root / MODEL_DIR / "sub").mkdir(parents=True)
    (root / ARTIFACTS["competency_model"]).write_text('{"schema": "caml.competency_model"}')
    (root / MODEL_DIR / "strategy.joblib").write_bytes(os.urandom(2048))
    (root / MODEL_DIR / "sub" / "background.npy").write_bytes(os.urandom(512))
    stages: dict = {}
    for name, rel in ARTIFACTS.items():
        if name == "competency_model":
            md5, listing = _dir_md5(root / MODEL_DIR)
            out = {"path": MODEL_DIR.as_posix(), "hash": "md5", "md5": md5, "nfiles": len(listing)}
            cached = root / ".dvc/cache/files/md5" / md5[:2] / md5[2:]
            cached.parent.mkdir(parents=True)
            cached.write_text(json.dumps(listing))
        else:
            out = {"path": rel.as_posix(), "hash": "md5", "md5": _md5((root / rel).read_bytes())}
        stages.setdefault(STAGE_OF[name], {"cmd": "python -m x", "outs": []})["outs"].append(out)
    (root / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": stages}))
    return root


def _lock_md5(root: Path, rel: Path) -> str:
    doc = yaml.safe_load((root / "dvc.lock").read_text())
    return next(o["md5"] for s in doc["stages"].values() for o in s["outs"] if o["path"] == rel.as_posix())


def test_untouched_artifacts_verify_and_give_the_locks_short_hashes(checkout):
    got = trust.verify_all(checkout, ARTIFACTS)
    want = {name: _lock_md5(checkout, MODEL_DIR if name == "competency_model" else rel)[:8]
            for name, rel in ARTIFACTS.items()}
    assert got == want and all(len(h) == 8 for h in got.values())


def test_dir_hash_is_dvcs_own(checkout):
    value, files = trust.dvc_hash(checkout / MODEL_DIR)
    want, listing = _dir_md5(checkout / MODEL_DIR)
    assert value == want
    assert files == {e["relpath"]: e["md5"] for e in listing}


def test_a_tampered_model_file_is_refused_before_anything_loads(checkout, monkeypatch):
    import stages.online.assessor as assessor_mod

    def must_not_load(*_a, **_k):
        raise AssertionError("an artifact was loaded before the hash check")

    monkeypatch.setattr(assessor_mod, "load_model", must_not_load)
    trust.verify_all(checkout, ARTIFACTS)                   # cached as good: the tamper must still be seen
    model = checkout / MODEL_DIR / "strategy.joblib"
    model.write_bytes(model.read_bytes()[:-1] + b"!")
    with pytest.raises(trust.UntrustedArtifactError) as err:
        OnlineAssessor(checkout, checkout / "store.sqlite")
    msg = str(err.value)
    assert "\n" not in msg
    assert str(checkout / MODEL_DIR) in msg and "changed: strategy.joblib" in msg
    assert "dvc repro predict_obstacles" in msg and f"dvc checkout {MODEL_DIR.as_posix()}" in msg


def test_a_rewrite_that_keeps_size_and_mtime_is_still_caught(checkout):
    path = checkout / ARTIFACTS["classifier"]
    trust.verify(checkout, ARTIFACTS["classifier"])
    st = path.stat()
    time.sleep(0.01)
    data = bytearray(path.read_bytes())
    data[0] ^= 0xFF
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))     # as a careful attacker would
    with pytest.raises(trust.UntrustedArtifactError, match="obstacle_classifier.pt: md5 .*`dvc repro train_obstacles`"):
        trust.verify(checkout, ARTIFACTS["classifier"])


def test_a_file_added_to_a_directory_output_is_refused(checkout):
    (checkout / MODEL_DIR / "extra.joblib").write_bytes(b"payload")
    with pytest.raises(trust.UntrustedArtifactError, match=r"changed: extra.joblib"):
        trust.verify(checkout, ARTIFACTS["competency_model"])


def test_no_lock_no_entry_and_missing_file_are_refused_by_name(checkout, tmp_path):
    with pytest.raises(trust.UntrustedArtifactError, match=r"dvc.lock: not found"):
        trust.verify(tmp_path / "empty", ARTIFACTS["classifier"])
    (checkout / "data/other.joblib").write_bytes(b"x")
    with pytest.raises(trust.UntrustedArtifactError, match=r"other.joblib: not an output recorded in .*dvc.lock"):
        trust.verify(checkout, Path("data/other.joblib"))
    (checkout / ARTIFACTS["memory_bank"]).unlink()
    with pytest.raises(trust.UntrustedArtifactError,
                       match=r"obstacle_memory_bank.parquet: not found .*dvc repro cluster_obstacles"):
        trust.verify(checkout, ARTIFACTS["memory_bank"])


def test_caml_assess_exits_3_with_one_line_naming_the_file(checkout, tmp_path, capsys):
    from stages.online import cli

    (checkout / ARTIFACTS["encoder"]).write_bytes(b"not the recorded encoder")
    frame = tmp_path / "f.png"
    frame.write_bytes(b"\x89PNG")
    assert cli.main(["assess", str(frame), "--root", str(checkout)]) == cli.EXIT_ARTIFACTS
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "obstacle_encoder.npz" in err and "dvc repro encode_obstacles" in err
