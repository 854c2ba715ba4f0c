"""``caml serve``: the competency assessment as a web service and the Competency UI (FastAPI).

Routes: ``GET /`` (the UI, static files under /static), ``GET /health``, ``POST /assess`` (an image
upload; with the stream's earlier familiarities, the stream's window verdict too), ``POST /labels`` and ``POST /experiences`` (the Element Ingester), ``GET /gallery`` and
``GET /gallery/{frame_id}.png`` (example frames of the recordings), ``GET /pursuit`` (the pursuit
agent's page) with ``GET /pursuit/games/{game_id}.json`` and ``.gif`` (a test game's competency
readout and its replay, from predict_pursuit's artifacts), OpenAPI docs at ``/docs``.
A bad request is a 4xx with a message; only a broken deployment (missing artifacts) can give 5xx.
With an API token (stages.online.auth) every request that can change what the service believes (all
but GET/HEAD/OPTIONS and the read-only ``POST /assess``) needs ``Authorization: Bearer <token>``, else
401. Every artifact it reads (the assessor's, the gallery's Parquet files) is first checked against
the served checkout's ``dvc.lock`` (stages.online.trust); /health and every assessment name their short hashes.
"""
from __future__ import annotations

import gc
import os
import threading
from pathlib import Path

import numpy as np
from fastapi import FastAPI, File, Form, HTTPException, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from stages.artifacts import ArtifactError
from stages.online import auth, trust
from stages.online.batcher import Batcher
from stages.online.assessor import MAX_UPLOAD_BYTES, ImageError, OnlineAssessor, decode_image
from stages.online.store import StoreError

STATIC = Path(__file__).parent / "static"
GALLERY_FRAMES = Path("data/simulate/obstacle_frames.parquet")
GALLERY_ROLES = Path("data/predict/obstacle_assessments.parquet")
ACCEPTED_TYPES = {"image/png", "image/jpeg", "application/octet-stream"}
MAX_STREAM_HISTORY = 10_000


class LabelIn(BaseModel):
    target: str = Field(pattern="^(topic|experience)$", description="'topic' or 'experience'")
    target_id: int = Field(ge=0, description="topic index, or the stored experience's frame id / store id")
    label: str = Field(min_length=1, max_length=80)


def parse_stream_history(text: str) -> list:
    """The ``stream_familiarity`` form field: a JSON list of at most MAX_STREAM_HISTORY values (each a
    finite number: the stream window checks them, :func:`stages.encode.window.StreamWindow`); anything
    else is a 422 that names the field."""
    import json

    try:
        values = json.loads(text)
    except ValueError:
        raise HTTPException(422, "stream_familiarity: not JSON (send a list of numbers, e.g. [0.1, -0.3])") from None
    if not isinstance(values, list):
        raise HTTPException(422, f"stream_familiarity: a JSON list of numbers, got {type(values).__name__}")
    if len(values) > MAX_STREAM_HISTORY:
        raise HTTPException(422, f"stream_familiarity: {len(values)} values, at most {MAX_STREAM_HISTORY} "
                                 "(only the window's last frames count)")
    return values


def gallery_examples(root: Path, per_group: int = 6, seed: int = 0) -> list[dict]:
    """A fixed, seeded set of reporting frames: held-out train world, test world and faults."""
    import pyarrow.parquet as pq

    roles_path, frames_path = root / GALLERY_ROLES, root / GALLERY_FRAMES
    if not roles_path.exists() or not frames_path.exists():
        return []
    trust.verify_all(root, {"assessments": GALLERY_ROLES, "frames": GALLERY_FRAMES})
    roles = pq.read_table(roles_path, columns=["frame_id", "role", "property", "correct"]).to_pandas()
    frames = pq.read_table(frames_path, columns=["frame_id", "world", "fault_mode", "blocked"]).to_pandas()
    df = roles.merge(frames, on="frame_id")
    rng = np.random.default_rng(seed)
    out = []
    for role, title in (("holdout", "train world"), ("test", "test world"), ("fault", "sensor fault")):
        g = df[df["role"] == role]
        for i in np.sort(rng.choice(len(g), min(per_group, len(g)), replace=False)) if len(g) else []:
            r = g.iloc[int(i)]
            out.append({"frame_id": int(r.frame_id), "group": title, "property": r.property,
                        "fault_mode": r.fault_mode, "truth": "blocked" if r.blocked else "free"})
    return out


def create_app(assessor: OnlineAssessor, root: Path = Path("."), token: str | None = None,
               max_batch: int = 1, max_wait_s: float = 0.0) -> FastAPI:
    """The app around one loaded assessor (one per worker process); with ``token``, the write
    endpoints answer 401 without ``Authorization: Bearer <token>``; with ``max_batch`` > 1, concurrent
    ``POST /assess`` requests share one assessment of up to ``max_batch`` frames (stages.online.batcher)."""
    app = FastAPI(title="CAML competency assessment", version="1.0",
                  description="One camera frame in, the competency assessment of the obstacle classifier out.")
    lock = threading.Lock()     # the assessor's torch model and bank refresh are not re-entrant
    examples = gallery_examples(root)

    def assess_frames(images: list[np.ndarray]) -> list[dict]:
        with lock:
            return assessor.assess_images(np.stack(images))

    batcher = Batcher(assess_frames, max_batch, max_wait_s)
    app.state.batcher = batcher
    example_ids = {e["frame_id"] for e in examples}
    png_cache: dict[int, bytes] = {}

    if token is not None:
        @app.middleware("http")
        async def _require_token(request: Request, call_next):
            # before routing and before the body is read: an unauthenticated upload costs nothing
            if auth.needs_token(request.method, request.url.path) and not auth.authorized(
                    request.headers.get("authorization"), token):
                return JSONResponse(status_code=401, headers={"WWW-Authenticate": "Bearer"},
                                    content={"error": "unauthorized",
                                             "detail": "this endpoint needs Authorization: Bearer <CAML_API_TOKEN>"})
            return await call_next(request)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        # loc/msg/type only: an error's ctx can hold an exception object and its input the raw upload,
        # neither JSON-serialisable (a 500 from the handler itself) nor worth echoing back
        detail = [{"loc": [x if isinstance(x, (int, str)) else str(x) for x in e.get("loc", ())],
                   "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))} for e in exc.errors()[:5]]
        return JSONResponse(status_code=422, content={"error": "invalid request", "detail": detail})

    def _read_image(upload: UploadFile) -> np.ndarray:
        ctype = (upload.content_type or "application/octet-stream").split(";")[0].strip().lower()
        if ctype not in ACCEPTED_TYPES:
            raise HTTPException(415, f"content type {ctype!r}: send image/png or image/jpeg")
        data = upload.file.read(MAX_UPLOAD_BYTES + 1)
        try:
            return decode_image(data, assessor.image_size)
        except ImageError as exc:
            raise HTTPException(413 if "limit" in str(exc) else 422, str(exc)) from None

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "encoder_version": assessor.encoder_version,
                "stored_experiences": assessor.n_stored, "ingested": assessor.n_ingested,
                "artifacts": dict(assessor.artifacts), "writes": "token required" if token else "open",
                "window": assessor.window_settings}

    @app.post("/assess")
    async def assess(image: UploadFile = File(..., description="a PNG or JPEG camera frame"),
                     stream_familiarity: str | None = Form(
                         None, description="the familiarities of the stream's earlier frames, oldest first, "
                                           "as a JSON list: the answer then carries the stream's window verdict")
                     ) -> dict:
        # the service keeps no stream state (any worker may answer any frame): the client sends it,
        # checked before the frame is assessed
        stream = None
        if stream_familiarity is not None:
            try:
                stream = assessor.stream_window(parse_stream_history(stream_familiarity))
            except ValueError as exc:
                raise HTTPException(422, f"stream_familiarity: {exc}") from None
        # decoding in the thread pool, the assessment in the batcher's thread: the event loop (and
        # /health) never waits on either
        arr = await run_in_threadpool(_read_image, image)
        a = await batcher.submit(arr)
        return a if stream is None else {**a, "window": stream.update(a["familiarity"])}

    @app.post("/labels")
    def labels(body: LabelIn) -> dict:
        n_topics = assessor.encoder.n_topics
        if body.target == "topic" and body.target_id >= n_topics:
            raise HTTPException(422, f"topic {body.target_id} does not exist (0…{n_topics - 1})")
        try:
            with lock:
                label_id = assessor.store.add_label(body.target, body.target_id, body.label)
        except StoreError as exc:
            raise HTTPException(422, str(exc)) from None
        return {"id": label_id, **body.model_dump()}

    @app.post("/experiences")
    def experiences(image: UploadFile = File(...), correct: bool = Form(...), note: str = Form("")) -> dict:
        arr = _read_image(image)
        with lock:
            exp_id = assessor.ingest(arr, correct, note)
            stored = assessor.n_stored
        return {"id": exp_id, "stored_experiences": stored}

    @app.get("/gallery")
    def gallery() -> list[dict]:
        return examples

    @app.get("/gallery/{frame_id}.png")
    def gallery_png(frame_id: int) -> Response:
        if frame_id not in example_ids:
            raise HTTPException(404, f"frame {frame_id} is not in the gallery")
        if frame_id not in png_cache:
            import pyarrow.parquet as pq

            try:
                trust.verify(root, GALLERY_FRAMES)  # cached: hashed again only if the file changed since start
            except ArtifactError as exc:
                raise HTTPException(503, str(exc)) from None
            t = pq.read_table(root / GALLERY_FRAMES, columns=["frame_id", "png"],
                              filters=[("frame_id", "=", frame_id)])
            png_cache[frame_id] = t.column("png")[0].as_py()
        return Response(png_cache[frame_id], media_type="image/png")

    @app.get("/")
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/pursuit")
    def pursuit_page() -> FileResponse:
        return FileResponse(STATIC / "pursuit.html")

    def _pursuit(call):
        try:
            with lock:         # one replay at a time: the DDPG policy and torch are shared
                return call()
        except ArtifactError as exc:
            raise HTTPException(503, str(exc)) from None
        except ValueError as exc:
            raise HTTPException(404, str(exc)) from None

    @app.get("/pursuit/games/{game_id}.json")
    def pursuit_game(game_id: int) -> dict:
        from stages.online.pursuit_play import readout

        return _pursuit(lambda: readout(game_id, root))

    @app.get("/pursuit/games/{game_id}.gif")
    def pursuit_gif(game_id: int) -> Response:
        from stages.online.pursuit_play import gif_bytes

        return Response(_pursuit(lambda: gif_bytes(game_id, root)), media_type="image/gif")

    if STATIC.exists():
        app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


def app_from_env() -> FastAPI:
    """uvicorn's factory for ``--workers`` > 1: each worker loads its own assessor."""
    root = Path(os.environ.get("CAML_ROOT", "."))
    store = os.environ.get("CAML_STORE")
    token = auth.load_token()              # `caml serve` checked it (and the bind address) before starting
    max_batch = int(os.environ.get("CAML_MAX_BATCH", "1"))
    max_wait_s = float(os.environ.get("CAML_MAX_WAIT_MS", "0")) / 1e3
    synthetic = int(os.environ["CAML_SYNTHETIC_BANK"]) if os.environ.get("CAML_SYNTHETIC_BANK") else None
    assessor = OnlineAssessor(root, Path(store) if store else None, synthetic_bank_size=synthetic)
    app = create_app(assessor, root, token, max_batch, max_wait_s)
    # The loaded artifacts live as long as the worker (~455k Python objects at 100k stored): out of
    # the collector's reach, a full collection no longer stalls the requests in flight (measured:
    # 205 ms a full collection before, the open-loop p99 tail). Only a server process does this.
    gc.freeze()
    return app
