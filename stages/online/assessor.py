"""One image in, the whole competency assessment out (Chapter 4 §8), from the pipeline's artifacts.

The same functions the stages call, in the same order: the classifier (stages.train.classifier),
the frozen experience encoder (stages.encode.encoder), environment similarity against the memory
bank (stages.encode.similarity, with the threshold the encode stage chose), and
:func:`stages.predict.obstacles.assess.assess_batch` (predictors, SHAP conditions, statements, analyzer).
What the Element Ingester adds (users' labels, new experiences) comes from an SQLite store and is
used by the next query.
"""
from __future__ import annotations

import dataclasses
import io
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from threadpoolctl import threadpool_limits

from stages import artifacts
from stages.encode import bank_index, novelty, parce, similarity, window
from stages.encode.bank import bank_schema, path_groups, synthetic_layouts, topic_matrix
from stages.encode.index import build_index
from stages.encode.encoder import ExperienceEncoder
from stages.online import trust
from stages.online.store import ExperienceStore
from stages.predict.obstacles.assess import CompetencyModel, FrameEvidence, assess_batch
from stages.train.classifier import infer_with_activations, load_model, to_tensor

CLASSIFIER = Path("data/train/obstacle_classifier.pt")
ENCODER = Path("data/encode/obstacle_encoder.npz")
NOVELTY = Path("data/encode/obstacle_novelty.joblib")
BANK = Path("data/cluster/obstacle_memory_bank.parquet")
INDEX = Path("data/encode/obstacle_bank_index.npz")
MODEL = Path("data/predict/obstacle_models/competency.json")
STORE = Path("data/online/ingested.sqlite")
# what an assessment is made of, by the name its "artifacts" field gives each short hash
ARTIFACTS = {"classifier": CLASSIFIER, "encoder": ENCODER, "novelty_model": NOVELTY, "competency_model": MODEL,
             "memory_bank": BANK, "bank_index": INDEX}
MAX_UPLOAD_BYTES = 4 * 1024 * 1024
MAX_PIXELS = 4096 * 4096


class ImageError(ValueError):
    """An input image cannot be assessed (says why); a service answers it with a 4xx."""


def decode_image(data: bytes, size: int, max_bytes: int = MAX_UPLOAD_BYTES, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """(size, size, 3) uint8 RGB from PNG or JPEG bytes; anything else raises ImageError.

    The header is read before any pixel is decoded, so a huge or bomb image costs nothing. Only
    8-bit RGB at the classifier's size is accepted: a resize or a colour conversion would change what
    the classifier and the vocabulary see, so the caller must send frames as the robot's camera does.
    """
    from PIL import Image, UnidentifiedImageError

    if not data:
        raise ImageError("empty upload (0 bytes)")
    if len(data) > max_bytes:
        raise ImageError(f"upload of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format not in ("PNG", "JPEG"):
                raise ImageError(f"unsupported image format {im.format!r}: send PNG or JPEG")
            w, h = im.size
            if w * h > max_pixels:
                raise ImageError(f"image of {w}×{h} pixels exceeds the {max_pixels}-pixel limit")
            if im.mode != "RGB":
                raise ImageError(f"image mode {im.mode!r}: send 8-bit RGB (no grayscale, alpha or 16-bit)")
            if im.format == "PNG" and data[24] != 8:   # IHDR's bit depth: Pillow opens 16-bit RGB as "RGB"
                raise ImageError(f"{data[24]}-bit PNG: send 8-bit RGB (no grayscale, alpha or 16-bit)")
            if (w, h) != (size, size):
                raise ImageError(f"image of {w}×{h} pixels: the classifier takes {size}×{size} camera frames")
            im.load()
            arr = np.asarray(im, dtype=np.uint8)
    except ImageError:
        raise
    except Image.DecompressionBombError:   # Pillow's own pixel cap, checked at open (not an OSError)
        raise ImageError(f"image exceeds the {max_pixels}-pixel limit (declared size too large)") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ImageError(f"not a decodable PNG or JPEG image ({type(exc).__name__})") from None
    if arr.shape != (size, size, 3):
        raise ImageError(f"decoded image has shape {arr.shape}, expected ({size}, {size}, 3)")
    return np.ascontiguousarray(arr)


class OnlineAssessor:
    """Loads every artifact once; :meth:`assess_images` assesses frames."""

    def __init__(self, root: Path = Path("."), store_path: Path | None = None, threads: int = 1,
                 synthetic_bank_size: int | None = None):
        """``synthetic_bank_size``: load tests only: the stage's bank replaced by that many stored
        experiences drawn from it (:func:`stages.encode.bank.synthetic_layouts`); answers are then not
        the pipeline's."""
        root = Path(root)
        torch.set_num_threads(threads)
        # the tree models' and BLAS's OpenMP pools too: unbounded, two service workers oversubscribe
        # the cores (measured 14.8 → 31.4 requests/s with one thread each)
        threadpool_limits(threads)
        # every artifact checked against the checkout's dvc.lock before any is read (some are pickles)
        self.artifacts = trust.verify_all(root, ARTIFACTS)
        self.classifier = load_model(root / CLASSIFIER)
        self.image_size = int(self.classifier.config["image_size"])
        self.encoder = ExperienceEncoder.load(root / ENCODER)
        self.novelty = novelty.NoveltyModel.load(root / NOVELTY)
        self.model = CompetencyModel.load(root / MODEL)
        if "knn" in self.model.performance.feature_names and getattr(self.novelty, "knn", None) is None:
            raise artifacts.ArtifactError(f"{root / NOVELTY}: the performance predictor reads the deep-KNN score, "
                                          f"but this novelty model keeps no deep-KNN fit (set "
                                          f"encode.obstacles.familiarity.keep_knn: true and rerun dvc repro)")
        bank_path = root / BANK
        meta = artifacts.read_params(bank_path) if bank_path.exists() else None
        if not meta:
            raise artifacts.ArtifactError(f"{bank_path}: memory bank not found (run dvc repro)")
        versions = {"encoder": self.encoder.version_, "memory bank": meta.get("encoder_version"),
                    "competency model": self.model.encoder_version, "novelty model": self.novelty.encoder_version}
        if len(set(versions.values())) != 1:
            raise artifacts.ArtifactError(f"artifacts from different encoders {versions}: rerun dvc repro")
        self.encoder_version = self.encoder.version_
        sim = meta.get("similarity")
        if not sim:
            raise artifacts.ArtifactError(f"{bank_path}: no similarity settings in its metadata (rerun dvc repro)")
        self.threshold, self.eps, self.floor, self.kth = (float(sim["kl_threshold"]), float(sim["eps"]),
                                                         float(sim["sparse_floor"]), int(sim["kth"]))
        k, width = self.encoder.n_topics, self.encoder.n_topics * self.encoder.blocks
        table = artifacts.read_table(bank_path, bank_schema(k, width),
                                     columns=["frame_id", "world", "path", "layout", "correct", "strategy"])
        # each stored experience's path, as offline: a frame of a stored path never counts its own path
        self._base_groups, self._path_code = path_groups(table.column("world").to_pylist(),
                                                         table.column("path").to_pylist())
        self._base_layout = topic_matrix(table, "layout").astype(np.float64)
        self._base_correct = table.column("correct").to_numpy().astype(bool)
        self._base_strategy = table.column("strategy").to_numpy(zero_copy_only=False).astype(np.int64)
        self.bank_frame_ids = table.column("frame_id").to_numpy()
        if synthetic_bank_size is None:
            # the stage's index of the same rows (encode_index): searched as is, never rebuilt here
            self.index = bank_index.load(root / INDEX)
            if len(self.index) != len(self._base_layout):
                raise artifacts.ArtifactError(f"{root / INDEX}: {len(self.index)} rows for a memory bank of "
                                              f"{len(self._base_layout)} (rerun dvc repro encode_index)")
        else:
            self._base_layout, src = synthetic_layouts(self._base_layout, synthetic_bank_size, self.encoder.blocks)
            self._base_groups, self._base_correct = self._base_groups[src], self._base_correct[src]
            self._base_strategy, self.bank_frame_ids = self._base_strategy[src], self.bank_frame_ids[src]
            self.index = build_index(self._base_layout, self._base_groups, self._base_correct, self._base_strategy,
                                     sim)
        self.n_strategies = max(self.model.strategy_names) + 1
        self.store = ExperienceStore(root / STORE if store_path is None else store_path)
        self._store_version = None
        self._refresh()
        # One throwaway frame: the first call pays for lazy set-up (ORB, the HDP, SHAP's first
        # tree walk: ~0.5 s), which should not land on the first user's request or its timings.
        self.assess_images(np.zeros((1, self.image_size, self.image_size, 3), np.uint8))

    # -- the bank: the pipeline's index plus the ingested ----------------------------------------
    def _refresh(self) -> None:
        """Experiences ingested since the last look: a small delta bank searched beside the index
        (folded into it at the next run of encode_index), so an ingest never rebuilds the index."""
        v = self.store.version()
        if v == self._store_version:
            return
        width = self._base_layout.shape[1]
        extra = self.store.experiences(self.encoder_version, width, self.novelty.embed_width)
        self.delta = (similarity.Bank.from_topics(extra.layout, self.eps, np.full(len(extra.ids), -1, np.int64),
                                                  self.encoder.blocks, self.floor) if len(extra.ids) else None)
        self.delta_correct = np.asarray(extra.correct, np.float64)
        self.delta_strategy = np.asarray(extra.strategy, np.int64)
        self.n_ingested = int(len(extra.ids))
        self.ingested_novelty = extra.novelty
        self.topic_labels = self.store.labels("topic")
        self._store_version = v

    @property
    def n_stored(self) -> int:
        """Stored experiences searched: the pipeline's bank and the ingested ones."""
        return len(self.index) + self.n_ingested

    def _model_with_labels(self) -> CompetencyModel:
        if not self.topic_labels:
            return self.model
        names = dict(self.model.topic_names)
        for t, labs in self.topic_labels.items():
            key = f"topic_{t:02d}"
            if key in names:
                names[key] = f"{names[key]} [user: {', '.join(labs)}]"
        return dataclasses.replace(self.model, topic_names=names)

    # -- assessment ----------------------------------------------------------------------------
    def classify(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p(blocked) and the penultimate activations of (n, H, W, 3) uint8 frames."""
        with torch.no_grad():
            return infer_with_activations(self.classifier, to_tensor(images))

    def encode(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Topic layouts and frame topics, rounded to float32 as the pipeline stores them."""
        layout, topics, _ = self.encode_with_words(images)
        return layout, topics

    def encode_with_words(self, images: np.ndarray):
        """Layouts and topics (as :meth:`encode`) and the encoder's words and word distances, which the
        novelty channels read (one pass of ORB and the colour palette)."""
        words = self.encoder.front_end.transform_with_distances(list(images))
        layout = self.encoder.layout(words[0]).astype(np.float32).astype(np.float64)
        # the topics too: the predictors' trees split on them, and offline they come from float32 Parquet
        return layout, self.encoder.frame_topics(layout).astype(np.float32).astype(np.float64), words

    def familiarity(self, images: np.ndarray, layout: np.ndarray, words, kth_kl: np.ndarray,
                    features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The familiarity score of each frame (stages.encode.novelty), as the encode stage computes it
        plus what the ingested experiences add, and each frame's novelty embedding (what ingesting it stores)."""
        m = self.novelty
        maha = m.models.get("cnn_mahalanobis")
        cnn = (maha.squared_distances(features).min(axis=1) if maha is not None
               else np.zeros(len(images)))
        ae = m.models.get("autoencoder")
        cells = None if ae is None else parce.cell_reconstruction_loss(ae, images, *m.grid)
        x = novelty.frame_inputs(images, m.grid, self.encoder, words[0], words[1], words[2], layout,
                                 (m.orb_far, m.colour_far), kth_kl, cnn, cells, **novelty.colour_inputs(m))
        return m.familiarity(x, self.ingested_novelty), m.embed(x)

    def knn_familiarity(self, features: np.ndarray, own_paths: list[str] | None = None) -> np.ndarray | None:
        """The deep-KNN familiarity of the classifier's features as encode_obstacles scored it (None
        where the performance predictor does not read it), rounded to float32 as the pipeline stores it; ``own_paths`` as in
        :meth:`_assess`: a recorded frame's own path is skipped, as offline."""
        if "knn" not in self.model.performance.feature_names:
            return None                 # the predictor does not read it: no search
        groups = None if own_paths is None else np.asarray(own_paths, dtype=object)
        return self.novelty.knn.score_samples(features, groups=groups).astype(np.float32).astype(np.float64)

    def assess_images(self, images: np.ndarray, frame_ids: list | None = None,
                      own_paths: list[str] | None = None) -> list[dict]:
        """The assessment of each frame as a JSON-ready dict (see :meth:`_assess`)."""
        return self._assess(images, frame_ids, own_paths)[0]

    def _assess(self, images: np.ndarray, frame_ids: list | None = None,
                own_paths: list[str] | None = None) -> tuple[list[dict], np.ndarray]:
        """The assessment of each frame as a JSON-ready dict, with per-component timings (ms), and each
        frame's novelty embedding (what ingesting it stores).

        ``own_paths``: each frame's "world/path" when it comes from a recorded path, so that (as
        offline) the stored experiences of its own path do not count; None for new frames.
        """
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[1:] != (self.image_size, self.image_size, 3) or images.dtype != np.uint8:
            raise ImageError(f"frames of shape {images.shape} {images.dtype}: expected (n, {self.image_size}, "
                             f"{self.image_size}, 3) uint8")
        self._refresh()
        n = len(images)
        t0 = time.perf_counter()
        p_blocked, features = self.classify(images)
        t1 = time.perf_counter()
        layout, topics, words = self.encode_with_words(images)
        t2 = time.perf_counter()
        query_groups = None if own_paths is None else np.asarray([self._path_code.get(k, -1) for k in own_paths],
                                                                  np.int64)
        # ingested: the delta's own part, the user's outcomes on similar frames (the analyzer's online gate)
        fam, ingested = bank_index.familiarity_and_delta(layout, self.index, self.delta, self.delta_correct,
                                                         self.threshold, query_groups, self.delta_strategy,
                                                         kth=self.kth)
        t3 = time.perf_counter()
        familiarity, embedding = self.familiarity(images, layout, words, fam.kth_kl, features)
        t4 = time.perf_counter()
        knn = self.knn_familiarity(features, own_paths)
        t4k = time.perf_counter()
        model = self._model_with_labels()
        assessed = assess_batch(FrameEvidence(topics, p_blocked.astype(np.float64), fam.similar_count,
                                              fam.historical_accuracy, self.encoder_version,
                                              familiarity >= self.novelty.threshold,
                                              # as stored offline (float32 Parquet): the trees split on it
                                              familiarity.astype(np.float32).astype(np.float64),
                                              None if ingested is None else ingested.similar_count,
                                              None if ingested is None else ingested.historical_accuracy,
                                              knn=knn), model)
        t5 = time.perf_counter()
        per = {"classifier": (t1 - t0), "encoder": (t2 - t1), "similarity": (t3 - t2), "familiarity": (t4 - t3),
               **({} if knn is None else {"knn": t4k - t4}), "assessment": (t5 - t4k)}
        out = []
        for i, a in enumerate(assessed):
            d = a.to_dict()
            counts = fam.strategy_counts[i]
            d.update({
                "frame_id": None if frame_ids is None else frame_ids[i],
                "p_blocked": float(p_blocked[i]),
                "ml_decision": "blocked" if p_blocked[i] >= 0.5 else "free",
                "similar_strategies": {model.strategy_names.get(s, str(s)): int(c)
                                       for s, c in enumerate(counts) if c > 0},
                "min_kl": float(fam.min_kl[i]), "kth_kl": float(fam.kth_kl[i]),
                "familiarity": float(familiarity[i]),
                "knn": None if knn is None else float(knn[i]),
                "thresholds": {"min_similar": model.thresholds.min_similar,
                               "min_familiarity": self.novelty.threshold,
                               "min_expected_accuracy": model.thresholds.min_expected_accuracy},
                "topics": [float(x) for x in topics[i]],
                "timings_ms": {k: round(1000 * v / n, 3) for k, v in per.items()}
                | {"total": round(1000 * sum(per.values()) / n, 3)},
                "batch_size": n,
                "artifacts": dict(self.artifacts),
            })
            out.append(d)
        return out, embedding

    @property
    def window_settings(self) -> dict:
        """A stream window's length, aggregate and alarm threshold (chosen by encode_obstacles)."""
        nv = self.novelty
        return {"frames": nv.window, "aggregate": nv.window_aggregate, "threshold": nv.window_threshold}

    def stream_window(self, history=()) -> "window.StreamWindow":
        """A stream's window (its length, aggregate and threshold chosen by encode_obstacles; the KS
        aggregate's reference is the calibrate frames' familiarity), new or resumed from ``history``
        (the stream's earlier familiarities, oldest first)."""
        nv = self.novelty
        return window.StreamWindow(nv.window, nv.window_threshold, nv.window_aggregate,
                                   nv.familiarity_reference if nv.familiarity_reference.size else None,
                                   history)

    def ingest(self, image: np.ndarray, correct: bool, note: str = "") -> int:
        """Add an assessed frame with its true outcome to the memory bank (the store); returns its id.
        Its strategy is the predicted one (the activation clusterer is an offline model); its novelty
        embedding makes frames near it familiar."""
        assessed, embedding = self._assess(image[None])
        a = assessed[0]
        layout, _ = self.encode(image[None])
        exp_id = self.store.add_experience(self.encoder_version, layout[0], a["p_blocked"], bool(correct),
                                           int(a["strategy"]), note, embedding[0])
        self._refresh()   # the bank (and /health's counts) include it now, not at the next assessment
        return exp_id


def frames_from_parquet(path: Path) -> tuple[list[int], list[bytes], list[dict]]:
    """Frame ids, PNG bytes and truth (world, property, fault, blocked) of an obstacle_frames file."""
    cols = ["frame_id", "world", "path", "step", "property", "fault", "fault_mode", "blocked", "png"]
    t = pq.read_table(path, columns=cols)
    truth = t.drop_columns(["png"]).to_pylist()
    return t.column("frame_id").to_pylist(), t.column("png").to_pylist(), truth
