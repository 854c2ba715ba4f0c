"""The experience encoder: a front end (documents of tokens) plus the frozen HDP topic model.

``ExperienceEncoder(front_end, topics, documents)``: ``fit(items)`` learns the front end's
vocabulary and then the topics on the same train items; ``transform(items)`` gives each item's
*topic layout*. Only the front end knows what an item is (an image here; an observation
elsewhere); the topic model and everything after it see token documents only.

Two readings of "document" (``documents``):

* ``"frame"``: one item = one document of (cell, word) tokens; the layout is one topic
  distribution per item (``blocks = 1``).
* ``"cell"``: each grid cell of an item is a document of cell-free words, all cells sharing one
  HDP, so topics are regions (sky, ground, a facade, darkness); the layout is one topic
  distribution per cell (``blocks = n_cells``), flattened. A frame-level HDP puts a whole frame
  under one "property" topic whatever it shows, so a camera pointing at the ground or the sky looks
  like any frame of that property; per-cell topics keep where each region is.

``frame_topics(layout)`` is the item's overall topic distribution (the mean over its blocks): what
the predictors, SHAP and the interpreter read. Similarity compares whole layouts (Eq. 21 summed
over blocks, :mod:`stages.encode.similarity`).

Saved as one ``.npz`` (``allow_pickle=False``): the front end's params and arrays, the topic
model's own serialised bytes, and a version fingerprint (a hash of all of it) that the memory bank
records, so a bank is never queried with topics from another encoder.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from sklearn.exceptions import NotFittedError

from stages import artifacts
from stages.encode.image_words import ImageWords
from stages.encode.npz import npz_bytes
from stages.encode.topics import TopicModel

FORMAT = "caml.experience_encoder/1"
DOCUMENTS = ("cell", "frame")


class EncoderFileError(ValueError):
    """An encoder file is missing, corrupt or of another format."""


class ExperienceEncoder:
    """Front end + HDP topics: items → token documents → topic distributions."""

    def __init__(self, front_end: ImageWords, topics: TopicModel, documents: str = "cell") -> None:
        if documents not in DOCUMENTS:
            raise ValueError(f"documents must be one of {DOCUMENTS}, got {documents!r}")
        self.front_end = front_end
        self.topics = topics
        self.documents_mode = documents

    @property
    def blocks(self) -> int:
        """Topic distributions per item: the grid cells in ``"cell"`` mode, else 1."""
        return self.front_end.n_cells if self.documents_mode == "cell" else 1

    def topic_documents(self, docs: Sequence[np.ndarray]) -> tuple[list[np.ndarray], int]:
        """The documents the topic model sees, and their vocabulary size."""
        if self.documents_mode == "frame":
            return list(docs), self.front_end.n_vocab_
        return [c for d in docs for c in self.front_end.cell_documents(d)], self.front_end.cell_vocab

    def fit(self, items: Sequence[Any]) -> "ExperienceEncoder":
        """Fit the vocabulary and the topics on ``items`` (train-world only)."""
        self.front_end.fit(items)
        return self.fit_topics(self.front_end.transform(items))

    def fit_topics(self, docs: Sequence[np.ndarray]) -> "ExperienceEncoder":
        """Fit the topics on already tokenised train documents (the caller picks which)."""
        self.topics.fit(*self.topic_documents(docs))
        self.version_ = self._fingerprint()
        return self

    def documents(self, items: Sequence[Any]) -> list[np.ndarray]:
        return self.front_end.transform(items)

    def layout(self, docs: Sequence[np.ndarray]) -> np.ndarray:
        """Topic layouts (n, blocks · n_topics) of tokenised items; each block sums to 1."""
        self._check()
        topic_docs, _ = self.topic_documents(docs)
        return self.topics.transform(topic_docs).reshape(len(docs), self.blocks * self.n_topics)

    def transform(self, items: Sequence[Any]) -> np.ndarray:
        """Topic layouts (n, blocks · n_topics) of ``items``."""
        return self.layout(self.front_end.transform(items))

    def frame_topics(self, layout: np.ndarray) -> np.ndarray:
        """Each item's overall topic distribution (n, n_topics): the mean of its blocks."""
        layout = np.atleast_2d(layout)
        return layout.reshape(len(layout), self.blocks, self.n_topics).mean(axis=1)

    @property
    def n_topics(self) -> int:
        self._check()
        return self.topics.n_topics_

    def _check(self) -> None:
        if not hasattr(self, "version_"):
            raise NotFittedError("ExperienceEncoder is not fitted: call fit(train_items) first")

    # -- persistence -------------------------------------------------------------------------------
    def _payload(self) -> dict[str, np.ndarray]:
        meta = {"format": FORMAT, "front_end": type(self.front_end).__name__,
                "front_end_params": self.front_end.get_params(), "documents": self.documents_mode}
        out = {f"front_end.{k}": v for k, v in self.front_end.fitted_arrays().items()}
        out["topics"] = np.frombuffer(self.topics.to_bytes(), dtype=np.uint8)
        out["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
        return out

    def _fingerprint(self) -> str:
        h = hashlib.sha256()
        for key, value in sorted(self._payload().items()):
            h.update(key.encode())
            h.update(np.ascontiguousarray(value).tobytes())
        return h.hexdigest()[:16]

    def save(self, path: Path) -> Path:
        """Write the encoder atomically to ``path`` (.npz)."""
        self._check()
        payload = self._payload()
        payload["version"] = np.frombuffer(self.version_.encode(), dtype=np.uint8)
        with artifacts.atomic_path(Path(path), suffix=".npz") as tmp:
            tmp.write_bytes(npz_bytes(payload))
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> "ExperienceEncoder":
        """Load an encoder saved by :meth:`save`; a bad file raises EncoderFileError naming it."""
        path = Path(path)
        if not path.exists():
            raise EncoderFileError(f"{path}: encoder not found (run the encode stage first: dvc repro)")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(arrays["meta"].tobytes().decode())
        except Exception as exc:  # zip, npy or json errors all mean a corrupt file
            raise EncoderFileError(f"{path}: not a readable encoder file ({exc})") from None
        if meta.get("format") != FORMAT or meta.get("front_end") != ImageWords.__name__:
            raise EncoderFileError(f"{path}: expected format {FORMAT} with an ImageWords front end, "
                                   f"found {meta.get('format')} / {meta.get('front_end')}")
        front = ImageWords.from_arrays(meta["front_end_params"],
                                       {k.split(".", 1)[1]: v for k, v in arrays.items()
                                        if k.startswith("front_end.")})
        enc = cls(front, TopicModel.from_bytes(arrays["topics"].tobytes()), meta.get("documents", "frame"))
        enc.version_ = arrays["version"].tobytes().decode()
        if enc._fingerprint() != enc.version_:
            raise EncoderFileError(f"{path}: contents do not match the stored version {enc.version_}")
        return enc
