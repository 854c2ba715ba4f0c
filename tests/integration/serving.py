"""``caml serve`` as a subprocess for the browser tests: started on a repo's artifacts, bound to
loopback, waited on until /health answers, stopped afterwards."""
from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import httpx
import pytest

HEALTH_TIMEOUT_S = 60


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def log_tail(path: Path, n: int = 4000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else "(no log)"


@contextlib.contextmanager
def caml_serve(root: Path, tmp: Path) -> Iterator[str]:
    """Serve ``root``'s artifacts (its own copy of the code and static files); yields the base URL."""
    port = free_port()
    log = tmp / "serve.log"
    env = dict(os.environ, PYTHONPATH=str(root))
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "stages.online.cli", "serve", "--root", str(root),
                                 "--store", str(tmp / "store.sqlite"), "--host", "127.0.0.1", "--port", str(port)],
                                cwd=root, env=env, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + HEALTH_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"caml serve exited {proc.returncode}:\n{log_tail(log)}")
            try:
                if httpx.get(f"{url}/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"caml serve did not answer /health within {HEALTH_TIMEOUT_S} s:\n{log_tail(log)}")
            time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
