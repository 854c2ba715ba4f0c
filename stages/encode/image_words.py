"""The image front end of the experience encoder: a frame becomes a bag of (grid cell, visual word) tokens.

Two token families, both tied to a cell of a ``grid_rows × grid_cols`` spatial grid (Figure 34's
"ORB + spatial context"):

* **ORB words.** OpenCV ORB keypoints and their 256-bit descriptors; each descriptor is unpacked
  to 256 {0, 1} values and assigned to the nearest centre of a k-means vocabulary learned on
  train-world frames (Euclidean distance on unpacked bits is √Hamming, so k-means is the right
  quantiser). Token = (cell of the keypoint, word).
* **Colour words** (optional, ``colour_words > 0``). Each frame is block-averaged to a
  ``colour_blocks × colour_blocks`` image; each block's mean colour is assigned to a k-means
  palette learned on train-world blocks. Token = (cell of the block, colour). ORB sees only
  grey-level texture, so dark, night, lava and red conditions are invisible to it without these.

Token ids: ORB tokens are ``cell * n_words + word``; colour tokens follow them,
``n_cells * n_words + cell * colour_words + colour``. ``n_vocab_ = n_cells * (n_words + colour_words)``.

A frame with no keypoints (a black lens, a flat wall) is a valid document: it has no ORB tokens
(and only colour tokens if those are on); an empty document is defined downstream by the topic
model (:mod:`stages.encode.topics`).
"""
from __future__ import annotations

import logging
from typing import Sequence

import cv2
import numpy as np
from sklearn.cluster import MiniBatchKMeans
from sklearn.exceptions import NotFittedError

log = logging.getLogger(__name__)

DESCRIPTOR_BITS = 256


class ImageWords:
    """ORB (+ colour) visual words in a spatial grid; fit learns the vocabularies on train frames.

    Parameters
    ----------
    grid_rows, grid_cols : spatial bins of the image.
    n_words : size of the ORB visual-word vocabulary.
    colour_words : size of the colour palette (0: no colour tokens).
    colour_blocks : the frame is averaged to ``colour_blocks²`` blocks, one colour token each.
    max_keypoints, patch_size, fast_threshold, n_levels : ORB settings (a 31-px patch loses most
        keypoints of a 128-px frame to the border, so the default patch is 15).
    max_fit_descriptors : descriptors sampled to fit the vocabulary (k-means cost bound).
    seed : seed of the sampling and of both k-means fits.
    """

    def __init__(self, grid_rows: int = 3, grid_cols: int = 3, n_words: int = 128, colour_words: int = 16,
                 colour_blocks: int = 16, max_keypoints: int = 400, patch_size: int = 15,
                 fast_threshold: int = 10, n_levels: int = 4, max_fit_descriptors: int = 200_000,
                 seed: int = 0) -> None:
        self.grid_rows = grid_rows
        self.grid_cols = grid_cols
        self.n_words = n_words
        self.colour_words = colour_words
        self.colour_blocks = colour_blocks
        self.max_keypoints = max_keypoints
        self.patch_size = patch_size
        self.fast_threshold = fast_threshold
        self.n_levels = n_levels
        self.max_fit_descriptors = max_fit_descriptors
        self.seed = seed

    # -- features --------------------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        return self.grid_rows * self.grid_cols

    def _orb(self):
        if getattr(self, "_orb_detector", None) is None:
            self._orb_detector = cv2.ORB_create(
                nfeatures=self.max_keypoints, scaleFactor=1.2, nlevels=self.n_levels,
                edgeThreshold=self.patch_size, patchSize=self.patch_size, fastThreshold=self.fast_threshold)
        return self._orb_detector

    def _cells(self, x: np.ndarray, y: np.ndarray, width: int, height: int) -> np.ndarray:
        col = np.minimum((x * self.grid_cols / width).astype(np.int64), self.grid_cols - 1)
        row = np.minimum((y * self.grid_rows / height).astype(np.int64), self.grid_rows - 1)
        return row * self.grid_cols + col

    def keypoints(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ORB cells (k,) and unpacked descriptor bits (k, 256) float32 of one RGB uint8 frame."""
        _check_image(image)
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        kps, desc = self._orb().detectAndCompute(grey, None)
        if desc is None or not kps:
            return np.zeros(0, np.int64), np.zeros((0, DESCRIPTOR_BITS), np.float32)
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        cells = self._cells(xy[:, 0], xy[:, 1], image.shape[1], image.shape[0])
        return cells, np.unpackbits(desc, axis=1).astype(np.float32)

    def colour_blocks_of(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cells (b,) and mean RGB in [0, 1] (b, 3) of the ``colour_blocks²`` blocks of a frame."""
        _check_image(image)
        n = self.colour_blocks
        small = cv2.resize(image, (n, n), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        yy, xx = np.mgrid[0:n, 0:n]
        cells = self._cells((xx.ravel() + 0.5), (yy.ravel() + 0.5), n, n)
        return cells, small.reshape(-1, 3)

    # -- fit / transform ---------------------------------------------------------------------------
    def fit(self, images: Sequence[np.ndarray]) -> "ImageWords":
        """Learn the ORB vocabulary (and the colour palette) on ``images`` (train-world frames)."""
        if len(images) == 0:
            raise ValueError("ImageWords.fit: no images to learn a vocabulary from")
        rng = np.random.default_rng(self.seed)
        descs, colours = [], []
        for image in images:
            descs.append(self.keypoints(image)[1])
            if self.colour_words:
                colours.append(self.colour_blocks_of(image)[1])
        bits = np.concatenate(descs)
        if len(bits) < self.n_words:
            raise ValueError(f"ImageWords.fit: {len(bits)} ORB descriptors in {len(images)} images, fewer "
                             f"than n_words = {self.n_words}; use more frames or a smaller vocabulary")
        if len(bits) > self.max_fit_descriptors:
            bits = bits[rng.choice(len(bits), self.max_fit_descriptors, replace=False)]
        # only the centres are kept: assignment is the nearest centre, so the encoder saves as arrays
        self.word_centres_ = MiniBatchKMeans(self.n_words, random_state=self.seed, n_init=3, batch_size=4096,
                                             max_iter=100).fit(bits).cluster_centers_.astype(np.float32)
        self.descriptors_fitted_ = int(len(bits))
        if self.colour_words:
            blocks = np.concatenate(colours)
            if len(blocks) > self.max_fit_descriptors:
                blocks = blocks[rng.choice(len(blocks), self.max_fit_descriptors, replace=False)]
            self.palette_ = MiniBatchKMeans(self.colour_words, random_state=self.seed, n_init=3, batch_size=4096,
                                            max_iter=100).fit(blocks).cluster_centers_.astype(np.float32)
        else:
            self.palette_ = np.zeros((0, 3), np.float32)
        self.n_vocab_ = self.n_cells * (self.n_words + self.colour_words)
        log.info("vocabulary: %d ORB words from %d descriptors, %d colours; %d token ids", self.n_words,
                 self.descriptors_fitted_, self.colour_words, self.n_vocab_)
        return self

    def tokens(self, image: np.ndarray) -> np.ndarray:
        """The token ids (int64, sorted) of one RGB uint8 frame."""
        return self.tokens_and_distances(image)[0]

    def tokens_and_distances(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The token ids (int64, sorted) of one frame, and how far each ORB descriptor and each colour
        block lies from the word it was assigned (Euclidean; for unpacked bits √Hamming, in [0, 16]).

        The distances are the encoder's novelty evidence: quantising keeps only the nearest word, so a
        descriptor unlike every word and one at a word's centre would otherwise be the same token.
        """
        if not hasattr(self, "word_centres_"):
            raise NotFittedError("ImageWords is not fitted: call fit(train_images) first")
        cells, bits = self.keypoints(image)
        parts = []
        orb_dist = colour_dist = np.zeros(0, np.float32)
        if len(bits):
            word, orb_dist = nearest_centre(bits, self.word_centres_, distances=True)
            parts.append(cells * self.n_words + word)
        if self.colour_words:
            bcells, rgb = self.colour_blocks_of(image)
            offset = self.n_cells * self.n_words
            colour, colour_dist = nearest_centre(rgb, self.palette_, distances=True)
            parts.append(offset + bcells * self.colour_words + colour)
        tokens = np.sort(np.concatenate(parts)).astype(np.int64) if parts else np.zeros(0, np.int64)
        return tokens, orb_dist, colour_dist

    def transform(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Token ids of each frame."""
        return [self.tokens(im) for im in images]

    def transform_with_distances(self, images: Sequence[np.ndarray]):
        """Token ids of each frame, and each frame's ORB and colour distances to their words
        (three lists, one entry per frame; see :meth:`tokens_and_distances`)."""
        out = [self.tokens_and_distances(im) for im in images]
        return [o[0] for o in out], [o[1] for o in out], [o[2] for o in out]

    @property
    def cell_vocab(self) -> int:
        """Size of the cell-free vocabulary of :meth:`cell_documents` (ORB words, then colours)."""
        return self.n_words + self.colour_words

    def cell_documents(self, token_ids: np.ndarray) -> list[np.ndarray]:
        """The frame's tokens split by grid cell, each re-indexed to the cell-free vocabulary.

        Cell c's document holds word ids in ``[0, n_words)`` and colour ids in
        ``[n_words, n_words + colour_words)``: the same word in any cell is the same symbol, so one
        topic model learns region-level topics (sky, ground, a facade) shared by all cells.
        """
        tok = np.asarray(token_ids, dtype=np.int64)
        split = self.n_cells * self.n_words
        orb = tok < split
        cell = np.where(orb, tok // self.n_words, (tok - split) // max(1, self.colour_words))
        word = np.where(orb, tok % self.n_words, self.n_words + (tok - split) % max(1, self.colour_words))
        return [word[cell == c] for c in range(self.n_cells)]

    def token_family(self, token_ids: np.ndarray) -> np.ndarray:
        """0 for ORB tokens, 1 for colour tokens."""
        return (np.asarray(token_ids) >= self.n_cells * self.n_words).astype(np.int8)

    # -- state as plain arrays (saved without pickle by stages.encode.encoder) ----------------------
    PARAMS = ("grid_rows", "grid_cols", "n_words", "colour_words", "colour_blocks", "max_keypoints",
              "patch_size", "fast_threshold", "n_levels", "max_fit_descriptors", "seed")

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in self.PARAMS}

    def fitted_arrays(self) -> dict[str, np.ndarray]:
        if not hasattr(self, "word_centres_"):
            raise NotFittedError("ImageWords is not fitted")
        return {"word_centres": self.word_centres_, "palette": self.palette_}

    @classmethod
    def from_arrays(cls, params: dict, arrays: dict[str, np.ndarray]) -> "ImageWords":
        out = cls(**params)
        out.word_centres_ = np.asarray(arrays["word_centres"], np.float32)
        out.palette_ = np.asarray(arrays["palette"], np.float32)
        if out.word_centres_.shape != (out.n_words, DESCRIPTOR_BITS) or len(out.palette_) != out.colour_words:
            raise ValueError(f"vocabulary arrays {out.word_centres_.shape}, {out.palette_.shape} do not match "
                             f"n_words = {out.n_words}, colour_words = {out.colour_words}")
        out.n_vocab_ = out.n_cells * (out.n_words + out.colour_words)
        out.descriptors_fitted_ = 0
        return out


def nearest_centre(x: np.ndarray, centres: np.ndarray, distances: bool = False):
    """Index of the nearest centre (Euclidean) of each row of ``x``; with ``distances``, also the
    distance to it (float32).

    argmin_c ‖x − c‖² = argmin_c (‖c‖² − 2 x·c): one small matrix product. sklearn's
    ``pairwise_distances_argmin`` gives the same answer (a test holds them equal) but costs ~1 ms of
    set-up per call, a fifth of the per-frame budget online.

    In float64: BLAS sums a product in an order set by its blocking, which follows the thread count
    (the encode stage runs two, the service one). In float32 that broke a near tie in one of the
    23,400 recorded frames the other way, so the service gave that frame other words than the stage;
    float64 leaves only ties within ~1e-16, and costs ~0.1 ms a frame.
    """
    x, centres = np.asarray(x, np.float64), np.asarray(centres, np.float64)
    scores = (centres * centres).sum(axis=1) - 2.0 * (x @ centres.T)
    idx = np.argmin(scores, axis=1)
    if not distances:
        return idx
    sq = (x * x).sum(axis=1) + scores[np.arange(len(x)), idx]
    return idx, np.sqrt(np.maximum(sq, 0.0)).astype(np.float32)


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {got}")
