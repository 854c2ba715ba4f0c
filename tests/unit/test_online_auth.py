"""The write endpoints and the API token: ``caml serve`` off loopback refuses to start without one;
with one, POST /labels and POST /experiences answer 401 unless ``Authorization: Bearer <token>``.

The app is the real one (stages.online.service.create_app) around a stub assessor with a real
SQLite store, so an accepted write is read back from the file by a fresh connection.
"""
from __future__ import annotations

import io
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from stages.online import auth, cli
from stages.online.store import ExperienceStore

TOKEN = "s3cret-token-0123456789abcdef"
SIZE = 8


@pytest.fixture(autouse=True)
def no_token_in_env(monkeypatch):
    # a copy: cmd_serve sets CAML_ROOT / CAML_API_TOKEN_FILE for its workers, which must not leak
    monkeypatch.setattr(os, "environ", {k: v for k, v in os.environ.items()
                                        if k not in (auth.TOKEN_ENV, auth.TOKEN_FILE_ENV)})


class StubAssessor:
    """What create_app touches, with a real store; records what it was asked to ingest."""

    def __init__(self, store: Path):
        self.store = ExperienceStore(store)
        self.image_size, self.encoder_version, self.n_ingested = SIZE, "enc", 0
        self.encoder = SimpleNamespace(n_topics=4)
        self.n_stored = 3
        self.artifacts = {"classifier": "ab12cd34"}
        self.window_settings = {"frames": 10, "aggregate": "mean", "threshold": -1.0}
        self.ingested: list[bool] = []

    def assess_images(self, images):
        return [{"decision": "continue normal operation", "artifacts": dict(self.artifacts)} for _ in images]

    def ingest(self, image, correct, note=""):
        self.ingested.append(correct)
        return len(self.ingested)


def _client(tmp_path: Path, token: str | None):
    from stages.online.service import create_app

    stub = StubAssessor(tmp_path / "store.sqlite")
    return TestClient(create_app(stub, tmp_path, token)), stub


def _png() -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((SIZE, SIZE, 3), np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _upload():
    return {"files": {"image": ("f.png", _png(), "image/png")}, "data": {"correct": "true"}}


LABEL = {"target": "topic", "target_id": 1, "label": "wet road"}


def test_with_a_token_writes_need_it(tmp_path):
    client, stub = _client(tmp_path, TOKEN)
    for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"}, {"Authorization": TOKEN}):
        r = client.post("/labels", json=LABEL, headers=headers)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", (headers, r.text)
        assert client.post("/experiences", headers=headers, **_upload()).status_code == 401
    assert stub.ingested == [] and ExperienceStore(tmp_path / "store.sqlite").labels("topic") == {}
    # reads stay open: the page, /health and the read-only assessment
    assert client.get("/health").status_code == 200
    assert client.post("/assess", files=_upload()["files"]).json()["artifacts"] == {"classifier": "ab12cd34"}


def test_with_the_token_a_write_is_accepted_and_stored(tmp_path):
    client, stub = _client(tmp_path, TOKEN)
    ok = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/labels", json=LABEL, headers=ok)
    assert r.status_code == 200, r.text
    assert client.post("/experiences", headers=ok, **_upload()).status_code == 200
    assert stub.ingested == [True]
    assert ExperienceStore(tmp_path / "store.sqlite").labels("topic") == {1: ["wet road"]}   # on disk
    assert client.get("/health").json()["writes"] == "token required"


def test_without_a_token_loopback_writes_stay_open(tmp_path):
    client, _ = _client(tmp_path, None)
    assert client.post("/labels", json=LABEL).status_code == 200


def test_serve_off_loopback_without_a_token_refuses_to_start(monkeypatch, capsys):
    import uvicorn

    monkeypatch.setattr(uvicorn, "run", lambda *a, **k: pytest.fail("uvicorn started without a token"))
    for host in ("0.0.0.0", "::", "192.0.2.10"):
        assert cli.main(["serve", "--host", host]) == cli.EXIT_USAGE
        err = capsys.readouterr().err
        assert f"--host {host} is not a loopback address" in err and auth.TOKEN_ENV in err and err.count("\n") == 1


def test_serve_off_loopback_starts_with_a_token_file_that_stays_out_of_the_env(tmp_path, monkeypatch):
    import uvicorn

    from stages.online import trust

    started = {}
    monkeypatch.setattr(trust, "verify_all", lambda root, named: {})
    monkeypatch.setattr(uvicorn, "run", lambda *a, **k: started.update(k))
    secret = tmp_path / "token"
    secret.write_text(TOKEN + "\n")
    assert cli.main(["serve", "--host", "0.0.0.0", "--token-file", str(secret)]) == cli.EXIT_OK
    assert started["host"] == "0.0.0.0"
    assert os.environ[auth.TOKEN_FILE_ENV] == str(secret.resolve()) and auth.TOKEN_ENV not in os.environ
    assert auth.load_token() == TOKEN                       # what each worker reads


def test_token_sources_and_their_errors(tmp_path):
    assert auth.load_token({}) is None
    assert auth.load_token({auth.TOKEN_ENV: TOKEN}) == TOKEN
    with pytest.raises(auth.TokenError, match=f"{auth.TOKEN_ENV}: the token must be at least 16"):
        auth.load_token({auth.TOKEN_ENV: "short"})
    with pytest.raises(auth.TokenError, match=f"{auth.TOKEN_FILE_ENV}=.*missing: cannot read"):
        auth.load_token({auth.TOKEN_FILE_ENV: str(tmp_path / "missing")})
    with pytest.raises(auth.TokenError, match="both"):
        auth.load_token({auth.TOKEN_ENV: TOKEN, auth.TOKEN_FILE_ENV: "x"})


@pytest.mark.parametrize("host,loopback", [("127.0.0.1", True), ("127.8.0.1", True), ("::1", True),
                                           ("[::1]", True), ("localhost", True), ("0.0.0.0", False), ("::", False),
                                           ("192.0.2.10", False), ("no-such-host.invalid", False)])
def test_loopback(host, loopback):
    assert auth.is_loopback(host) is loopback
