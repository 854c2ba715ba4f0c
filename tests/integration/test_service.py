"""The real ``caml serve`` (uvicorn, a subprocess on a free loopback port) on the tiny pipeline's
artifacts: malformed uploads never give a 5xx, 50 concurrent clients get no error, and what the
Element Ingester stores survives a ``kill -9``.
"""
from __future__ import annotations

import collections
import io
import json
import math
import os
import signal
import socket
import sqlite3
import struct
import subprocess
import sys
import threading
import time
import zlib
from contextlib import closing, contextmanager
from pathlib import Path

import cv2
import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from stages.online.assessor import MAX_UPLOAD_BYTES

pytestmark = pytest.mark.slow

STARTUP_TIMEOUT_S = 120
SIZE = 64                      # the tiny params' frames (tests/integration/tiny_params*.yaml)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def serve(root: Path, store: Path, workers: int = 1, extra: tuple[str, ...] = (), startup_s: float = STARTUP_TIMEOUT_S):
    """``python -m stages.online.cli serve`` (with ``extra`` options) on a free port; yields (base url,
    process); always killed."""
    port = _free_port()
    log = open(store.parent / f"server-{port}.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "stages.online.cli", "serve", "--root", str(root),
                             "--store", str(store), "--port", str(port), "--workers", str(workers), *extra],
                            cwd=root, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + startup_s
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"server exited with {proc.returncode}: "
                                     f"{(store.parent / f'server-{port}.log').read_text()[-3000:]}")
            try:
                if httpx.get(url + "/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"server did not answer /health within {startup_s} s")
            time.sleep(0.25)
        yield url, proc
    finally:
        kill(proc)
        log.close()


def kill(proc: subprocess.Popen) -> None:
    """SIGKILL the server's process group (uvicorn and any workers), then reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)


@pytest.fixture(scope="module")
def frames(tiny_obstacle_repo) -> list[bytes]:
    t = pq.read_table(tiny_obstacle_repo / "data/simulate/obstacle_frames.parquet", columns=["png"])
    return t.column("png").to_pylist()


@pytest.fixture(scope="module")
def server(tiny_obstacle_repo, tmp_path_factory):
    with serve(tiny_obstacle_repo, tmp_path_factory.mktemp("service") / "store.sqlite") as (url, _):
        yield url


# -- malformed uploads -------------------------------------------------------------------------
def _encode(arr: np.ndarray, fmt: str, **kw) -> bytes:
    b = io.BytesIO()
    Image.fromarray(arr).save(b, fmt, **kw)
    return b.getvalue()


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png_header_only(w: int, h: int) -> bytes:
    """A valid PNG signature and IHDR declaring w×h 8-bit RGB pixels, a tiny IDAT, IEND."""
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + _png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _png_chunk(b"IEND", b""))


def malformed_uploads(valid_png: bytes, n: int = 1000, seed: int = 0) -> list[tuple[str, dict]]:
    """``n`` seeded bad requests for POST /assess: (kind, httpx keyword arguments)."""
    rng = np.random.default_rng(seed)
    rgb = np.asarray(Image.open(io.BytesIO(valid_png)).convert("RGB"))
    valid_jpg = _encode(rgb, "JPEG", quality=90)

    def img(data: bytes, ctype: str = "image/png", name: str = "frame.png") -> dict:
        return {"files": {"image": (name, data, ctype)}}

    def rand_rgb(h: int, w: int) -> np.ndarray:
        return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)

    def cv2_png(shape: tuple, dtype) -> bytes:     # cv2 writes 16-bit and 4-channel PNGs as given
        return cv2.imencode(".png", rng.integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype))[1].tobytes()

    def pil(mode: str, fmt: str) -> bytes:          # a frame converted to another Pillow mode
        return _to_bytes(Image.fromarray(rand_rgb(SIZE, SIZE)).convert(mode), fmt)

    wrong_sizes = [(SIZE, SIZE + 1), (SIZE + 1, SIZE), (2 * SIZE, 2 * SIZE), (SIZE - 1, SIZE - 1), (1, 1),
                   (SIZE, 3 * SIZE)]   # (rows, columns); 2 × SIZE: 128×128 for the 64 px model
    other_types = ["text/html", "application/json", "image/gif", "video/mp4"]

    fixed: list[tuple[str, dict]] = [
        ("zero bytes", img(b"")),
        ("zero bytes jpeg", img(b"", "image/jpeg", "f.jpg")),
        ("over the size limit", img(rng.integers(0, 256, MAX_UPLOAD_BYTES + 1, dtype=np.uint8).tobytes())),
        ("over the size limit, valid png start", img(valid_png + bytes(MAX_UPLOAD_BYTES))),
        ("png header 20000x20000", img(_png_header_only(20000, 20000))),
        ("png header 10000x10000", img(_png_header_only(10000, 10000))),
        ("png header 5000x5000", img(_png_header_only(5000, 5000))),
        ("png header 0x0", img(_png_header_only(0, 0))),
        ("png header 2^31x1", img(_png_header_only(2**31 - 1, 1))),
        ("missing field", {"files": {"frame": ("frame.png", valid_png, "image/png")}}),
        ("no body", {}),
        ("form field, not a file", {"data": {"image": "not a file"}}),
        ("json body", {"json": {"image": "aGVsbG8="}}),
        ("urlencoded body", {"content": b"image=abc",
                             "headers": {"content-type": "application/x-www-form-urlencoded"}}),
        ("broken multipart", {"content": b"--xyz\r\nnot multipart",
                              "headers": {"content-type": "multipart/form-data; boundary=xyz"}}),
    ]
    # kind → a generator of one request (seeded by rng)
    gens = {
        "random bytes": lambda: img(rng.integers(0, 256, int(rng.integers(1, 20000)), dtype=np.uint8).tobytes()),
        "text": lambda: img(("lorem ipsum " * int(rng.integers(1, 500))).encode(), "image/png"),
        "html": lambda: img(b"<!doctype html><html><body>" + b"<p>x</p>" * int(rng.integers(1, 200))
                            + b"</body></html>", "image/png", "page.png"),
        "truncated png": lambda: img(valid_png[:int(rng.integers(1, len(valid_png)))]),
        "truncated jpeg": lambda: img(valid_jpg[:int(rng.integers(1, len(valid_jpg) - 2))], "image/jpeg", "f.jpg"),
        "bad png signature": lambda: img(bytes([int(rng.integers(0, 256))]) + valid_png[1:]
                                         if rng.random() < 0.5 else valid_png[:4] + b"\0\0\0\0" + valid_png[8:]),
        "grayscale png": lambda: img(_encode(rand_rgb(SIZE, SIZE)[..., 0], "PNG")),
        "grayscale jpeg": lambda: img(_encode(rand_rgb(SIZE, SIZE)[..., 0], "JPEG"), "image/jpeg", "f.jpg"),
        "grayscale+alpha png": lambda: img(_encode(rand_rgb(SIZE, SIZE)[..., :2], "PNG")),
        "rgba png": lambda: img(cv2_png((SIZE, SIZE, 4), np.uint8)),
        "16-bit png": lambda: img(cv2_png((SIZE, SIZE, 3), np.uint16)),
        "16-bit grayscale png": lambda: img(cv2_png((SIZE, SIZE), np.uint16)),
        "palette png": lambda: img(pil("P", "PNG")),
        "1-bit png": lambda: img(pil("1", "PNG")),
        "cmyk jpeg": lambda: img(pil("CMYK", "JPEG"), "image/jpeg", "f.jpg"),
        "wrong size png": lambda: img(_encode(rand_rgb(*wrong_sizes[int(rng.integers(len(wrong_sizes)))]), "PNG")),
        "wrong size jpeg": lambda: img(_encode(rand_rgb(2 * SIZE, 2 * SIZE), "JPEG"), "image/jpeg", "f.jpg"),
        "text/plain content type": lambda: img(valid_png, "text/plain", "frame.txt"),
        "other content type": lambda: img(valid_png, other_types[int(rng.integers(len(other_types)))]),
        "gif": lambda: img(_encode(rand_rgb(SIZE, SIZE), "GIF"), "application/octet-stream", "f.gif"),
        "bmp": lambda: img(_encode(rand_rgb(SIZE, SIZE), "BMP"), "application/octet-stream", "f.bmp"),
        "webp": lambda: img(_encode(rand_rgb(SIZE, SIZE), "WEBP"), "application/octet-stream", "f.webp"),
        "tiff": lambda: img(_encode(rand_rgb(SIZE, SIZE), "TIFF"), "application/octet-stream", "f.tif"),
    }
    kinds = list(gens)
    out = list(fixed)
    while len(out) < n:
        kind = kinds[int(rng.integers(len(kinds)))]
        out.append((kind, gens[kind]()))
    return out


def _to_bytes(im: Image.Image, fmt: str) -> bytes:
    b = io.BytesIO()
    im.save(b, fmt)
    return b.getvalue()


def test_malformed_uploads_are_4xx_with_a_message(server, frames):
    cases = malformed_uploads(frames[0])
    assert len(cases) == 1000
    by_status: collections.Counter = collections.Counter()
    by_kind: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    bad = []
    with httpx.Client(base_url=server, timeout=60) as client:
        for kind, kw in cases:
            r = client.post("/assess", **kw)
            by_status[r.status_code] += 1
            by_kind[kind][r.status_code] += 1
            try:
                detail = r.json().get("detail")
            except ValueError:
                detail = None
            if not (400 <= r.status_code < 500) or not detail:
                bad.append((kind, r.status_code, r.text[:200]))
        print(f"\n1000 malformed uploads, responses by status: {dict(sorted(by_status.items()))}")
        for kind, c in sorted(by_kind.items()):
            print(f"  {kind:40s} {dict(sorted(c.items()))}")
        assert sum(c for s, c in by_status.items() if s >= 500) == 0, bad[:10]
        assert not bad, bad[:10]
        # the server is still up and still assesses
        assert client.get("/health").json()["status"] == "ok"
        r = client.post("/assess", files={"image": ("frame.png", frames[0], "image/png")})
        assert r.status_code == 200, r.text
        assert r.json()["decision"] in ("continue normal operation", "manual override recommended")



def test_a_stream_sent_with_its_history_gets_the_streams_window_verdict(tiny_obstacle_repo, server, tmp_path):
    """The service keeps no stream: a client sends the familiarities of its stream's earlier frames and
    gets the window verdict that the stream's own window (as in `caml assess DIR`) gives; a malformed
    history is a 422 naming the field."""
    from stages.online.assessor import OnlineAssessor

    t = pq.read_table(tiny_obstacle_repo / "data/simulate/obstacle_frames.parquet",
                      columns=["world", "path", "step", "png"]).to_pandas()
    key = t[["world", "path"]].drop_duplicates().iloc[0]
    one_path = t[(t["world"] == key["world"]) & (t["path"] == key["path"])].sort_values("step")
    expected = OnlineAssessor(tiny_obstacle_repo, tmp_path / "store.sqlite").stream_window()
    history: list[float] = []
    with httpx.Client(base_url=server, timeout=60) as client:
        plain = client.post("/assess", files={"image": ("f.png", one_path["png"].iloc[0], "image/png")})
        assert plain.status_code == 200 and "window" not in plain.json()      # no history sent, no window
        for png in one_path["png"]:
            r = client.post("/assess", files={"image": ("f.png", png, "image/png")},
                            data={"stream_familiarity": json.dumps(history)})
            assert r.status_code == 200, r.text
            a = r.json()
            assert a["window"] == pytest.approx(expected.update(a["familiarity"]))
            history.append(a["familiarity"])
        assert a["window"]["frames"] == min(len(one_path), expected.n)
        assert a["window"]["partial"] == (len(one_path) < expected.n)
        for bad, says in (("not json", "not JSON"), ('{"a": 1}', "a JSON list"), ("[0.1, \"x\"]", "finite"),
                          ("[NaN]", "finite"), ("[true]", "finite"), ("[1e999]", "finite"),
                          (f"[{10 ** 400}]", "finite"), (json.dumps([0.0] * 10_001), "at most")):
            r = client.post("/assess", files={"image": ("f.png", one_path["png"].iloc[0], "image/png")},
                            data={"stream_familiarity": bad})
            assert r.status_code == 422 and "stream_familiarity" in r.json()["detail"] and says in r.json()["detail"], r.text

# -- concurrency -------------------------------------------------------------------------------
def test_50_concurrent_clients_for_30_s_get_no_error(server, frames):
    n_clients, duration = 50, 30.0
    deadline = time.monotonic() + duration
    counts = collections.Counter()
    errors: list[str] = []
    lock = threading.Lock()

    def client_loop(i: int) -> None:
        rng = np.random.default_rng(i)
        ok = 0
        try:
            with httpx.Client(base_url=server, timeout=120) as client:
                while time.monotonic() < deadline:
                    png = frames[int(rng.integers(len(frames)))]
                    r = client.post("/assess", files={"image": ("frame.png", png, "image/png")})
                    h = client.get("/health")
                    if r.status_code != 200 or h.status_code != 200 or "decision" not in r.json():
                        with lock:
                            errors.append(f"client {i}: /assess {r.status_code}, /health {h.status_code}")
                        return
                    ok += 2
        except Exception as exc:   # noqa: BLE001 — any exception is a failure of the service under load
            with lock:
                errors.append(f"client {i}: {type(exc).__name__}: {exc}")
        finally:
            with lock:
                counts["requests"] += ok

    t0 = time.monotonic()
    threads = [threading.Thread(target=client_loop, args=(i,), daemon=True) for i in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=duration + 150)
    elapsed = time.monotonic() - t0
    assert not any(t.is_alive() for t in threads), "a client hung"
    print(f"\n{n_clients} concurrent clients, {elapsed:.1f} s: {counts['requests']} requests "
          f"({counts['requests'] // 2} /assess + as many /health), {counts['requests'] / elapsed:.1f} requests/s, "
          f"{counts['requests'] / 2 / elapsed:.1f} assessments/s, {len(errors)} errors")
    assert not errors, errors[:10]
    assert counts["requests"] >= 2 * n_clients


# The predictors' outputs: they read p(blocked), which a shared forward pass moves by an ulp.
CLASSIFIER_DOWNSTREAM = ("expected_accuracy", "competency_score", "strategy_probability", "shap")


def assert_same_answer(a, b, where: str = "answer") -> None:
    """Equal field by field: strings, counts and decisions exactly; numbers to float32 precision
    (relative 1e-5), since torch's float32 sums run in another order when frames share a forward pass
    (oneDNN and MKL pick other kernels for another batch size: p(blocked) moves by an ulp, 3e-8).

    The predictors' outputs and SHAP values to 1e-3: on the tiny run the classifier is untrained, so
    its p(blocked) spreads by 9e-5 (std) over the frames, and the predictors' standardization turns an
    ulp into 3e-4 standard deviations (measured: frame 1's expected accuracy moved by 1.3e-4; on the
    default run's spread, std 0.42, the same ulp is 7e-8 of one). An MLP's DeepExplainer (DeepLIFT's
    rescale rule, Δoutput / Δinput at each ReLU) magnifies it further where a unit sits near its kink
    (measured: 9e-5 in a SHAP value); the explainer itself gives identical rows identical values. A
    frame given another frame's answer still fails: the 24 frames' expected accuracies span 0 to 0.5,
    and their topics and familiarity, which no forward pass touches, must match to float32 precision.
    The timings and the batch size are not part of the answer."""
    if isinstance(a, dict):
        keys = set(a) - {"timings_ms", "batch_size"}
        assert keys == set(b) - {"timings_ms", "batch_size"}, where
        for k in keys:
            assert_same_answer(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_answer(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        field = where.rsplit(".", 1)[-1]
        downstream = any(f in field for f in CLASSIFIER_DOWNSTREAM)
        tol = {"rel_tol": 0.0, "abs_tol": 1e-3} if downstream else {"rel_tol": 1e-5, "abs_tol": 1e-6}
        assert math.isclose(a, b, **tol), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_batched_answers_equal_one_at_a_time(server, frames):
    """Concurrent requests share a batch (the default --max-batch 16) and get the answers each
    frame gets alone."""
    pngs = frames[:24]
    with httpx.Client(base_url=server, timeout=120) as client:
        alone = []
        for png in pngs:    # one request in flight at a time: batches of one
            r = client.post("/assess", files={"image": ("f.png", png, "image/png")})
            assert r.status_code == 200, r.text
            alone.append(r.json())
    assert all(a["batch_size"] == 1 for a in alone)
    together: list = [None] * len(pngs)
    start = threading.Barrier(len(pngs))

    def one(i: int) -> None:
        with httpx.Client(base_url=server, timeout=120) as client:
            start.wait()
            together[i] = client.post("/assess", files={"image": ("f.png", pngs[i], "image/png")}).json()

    for _ in range(3):      # the clients race the batcher: retry until some requests shared a batch
        threads = [threading.Thread(target=one, args=(i,)) for i in range(len(pngs))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        if max(a["batch_size"] for a in together) > 1:
            break
    assert max(a["batch_size"] for a in together) > 1, [a["batch_size"] for a in together]
    for i, (a, b) in enumerate(zip(alone, together)):
        assert_same_answer(a, b, f"frame {i}")


def test_two_workers_serve_the_same_answers(tiny_obstacle_repo, server, frames, tmp_path):
    """``--workers 2`` (the supervisor on stages.online.listen's socket): both processes come up
    and a frame gets the answer one worker gives it."""
    png = frames[0]
    with httpx.Client(base_url=server, timeout=120) as client:
        one = client.post("/assess", files={"image": ("f.png", png, "image/png")}).json()
    with serve(tiny_obstacle_repo, tmp_path / "store.sqlite", workers=2) as (url, _):
        with httpx.Client(base_url=url, timeout=120) as client:
            # several connections: the kernel spreads them over the workers' shared socket
            answers = [httpx.post(url + "/assess", files={"image": ("f.png", png, "image/png")}, timeout=120)
                       for _ in range(8)]
            assert client.get("/health").status_code == 200
    for r in answers:
        assert r.status_code == 200, r.text
        assert_same_answer(one, r.json())


# -- the Element Ingester ----------------------------------------------------------------------
def _condition_names(a: dict) -> list[str]:
    return [c["name"] for c in a["performance_conditions"] + a["strategy_conditions"]]


def _condition_features(a: dict) -> set[str]:
    return {c["feature"] for c in a["performance_conditions"] + a["strategy_conditions"]}


def test_ingested_label_and_experience_survive_kill_9(tiny_obstacle_repo, frames, tmp_path):
    store = tmp_path / "ingested.sqlite"
    post_png = lambda c, png: c.post("/assess", files={"image": ("frame.png", png, "image/png")})  # noqa: E731
    with serve(tiny_obstacle_repo, store) as (url, proc):
        with httpx.Client(base_url=url, timeout=60) as c:
            health = c.get("/health").json()
            assert health["ingested"] == 0
            stored_before = health["stored_experiences"]
            # a frame whose assessment names topic 0 among its conditions, if any of the first frames does
            before = None
            for png in frames[:64]:
                a = post_png(c, png).json()
                if "topic_00" in _condition_features(a):
                    frame, before = png, a
                    break
            if before is None:
                frame, before = frames[0], post_png(c, frames[0]).json()
            assert not any("tunnel" in n for n in _condition_names(before))

            r = c.post("/labels", json={"target": "topic", "target_id": 0, "label": "tunnel"})
            assert r.status_code == 200, r.text
            r = c.post("/experiences", files={"image": ("frame.png", frame, "image/png")}, data={"correct": "false"})
            assert r.status_code == 200, r.text
            assert r.json()["stored_experiences"] == stored_before + 1

            # bad ingester requests: 4xx with a message, nothing stored
            bad_labels = [
                {"target": "world", "target_id": 0, "label": "tunnel"},
                {"target": "", "target_id": 0, "label": "tunnel"},
                {"target": "topic", "target_id": 10_000, "label": "tunnel"},
                {"target": "topic", "target_id": -1, "label": "tunnel"},
                {"target": "topic", "target_id": "zero", "label": "tunnel"},
                {"target": "topic", "target_id": 0, "label": ""},
                {"target": "topic", "target_id": 0, "label": "   "},
                {"target": "topic", "target_id": 0, "label": "x" * 81},
                {"target": "topic", "target_id": 0},
                {"target": "topic", "label": "tunnel"},
                {},
            ]
            n_topics = len(before["topics"])
            bad_labels.append({"target": "topic", "target_id": n_topics, "label": "tunnel"})
            for body in bad_labels:
                r = c.post("/labels", json=body)
                assert 400 <= r.status_code < 500 and r.json().get("detail"), (body, r.status_code, r.text)
            for raw in (b"not json", b"[1, 2]", b'{"target": "topic"'):
                r = c.post("/labels", content=raw, headers={"content-type": "application/json"})
                assert 400 <= r.status_code < 500 and r.json().get("detail"), (raw, r.status_code, r.text)
            bad_experiences = [
                {"files": {"image": ("frame.png", frame, "image/png")}, "data": {"correct": "maybe"}},
                {"files": {"image": ("frame.png", frame, "image/png")}, "data": {"correct": "2"}},
                {"files": {"image": ("frame.png", frame, "image/png")}, "data": {"correct": ""}},
                {"files": {"image": ("frame.png", frame, "image/png")}},
                {"data": {"correct": "false"}},
                {"files": {"image": ("frame.png", frame[:100], "image/png")}, "data": {"correct": "false"}},
                {"files": {"image": ("frame.txt", frame, "text/plain")}, "data": {"correct": "true"}},
                {"files": {"image": ("frame.png", b"", "image/png")}, "data": {"correct": "true"}},
            ]
            for kw in bad_experiences:
                r = c.post("/experiences", **kw)
                assert 400 <= r.status_code < 500 and r.json().get("detail"), (kw.get("data"), r.status_code, r.text)
            assert c.get("/health").json()["ingested"] == 1
        kill(proc)          # kill -9: no shutdown, no checkpoint of the WAL

    with closing(sqlite3.connect(store)) as db:   # what the kill -9'd server committed (WAL included)
        assert db.execute("SELECT target, target_id, label FROM labels").fetchall() == [("topic", 0, "tunnel")]
        assert db.execute("SELECT correct FROM experiences").fetchall() == [(0,)]

    with serve(tiny_obstacle_repo, store) as (url, _):
        with httpx.Client(base_url=url, timeout=60) as c:
            health = c.get("/health").json()
            assert health["ingested"] == 1
            assert health["stored_experiences"] == stored_before + 1
            after = post_png(c, frame).json()
    # the frame's own stored copy is at KL 0: one more similar experience than before ingestion
    assert after["similar_count"] >= before["similar_count"] + 1
    # and its novelty embedding is at distance 0: the frame is now as familiar as the most familiar
    # calibrate frame (never less familiar than before)
    assert after["familiarity"] >= before["familiarity"]
    if "topic_00" in _condition_features(after):
        names = [cd["name"] for cd in after["performance_conditions"] + after["strategy_conditions"]
                 if cd["feature"] == "topic_00"]
        assert names and all("tunnel" in n for n in names), names
    print(f"\ningested experience: similar_count {before['similar_count']} → {after['similar_count']}; "
          f"topic 0 among the conditions: {'topic_00' in _condition_features(after)}; "
          f"names: {[n for n in _condition_names(after) if 'tunnel' in n]}")
