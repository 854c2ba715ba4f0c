"""The image front end: ORB + colour tokens in a grid, zero-keypoint frames, bad inputs, saved arrays."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from stages.encode.image_words import ImageWords


def _textured(seed: int, size: int = 96) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((size, size, 3), 90, np.uint8)
    for _ in range(25):
        x, y = rng.integers(0, size - 12, 2)
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.rectangle(img, (int(x), int(y)), (int(x) + int(rng.integers(4, 12)), int(y) + int(rng.integers(4, 12))),
                      colour, -1)
    return img


@pytest.fixture(scope="module")
def words() -> ImageWords:
    return ImageWords(grid_rows=2, grid_cols=3, n_words=8, colour_words=4, colour_blocks=4, seed=0).fit(
        [_textured(s) for s in range(12)])


def test_tokens_are_in_range_and_cell_of_a_keypoint_is_where_it_is(words):
    img = _textured(100)
    tok = words.tokens(img)
    assert tok.dtype == np.int64 and len(tok) > 16
    assert tok.min() >= 0 and tok.max() < words.n_vocab_ == 6 * (8 + 4)
    fam = words.token_family(tok)
    assert (fam == 1).sum() == 16  # one colour token per block
    cells, _ = words.keypoints(img)
    orb = tok[fam == 0]
    assert sorted((orb // words.n_words).tolist()) == sorted(cells.tolist())
    # a keypoint's cell: only a frame whose texture sits in the top-left corner has top-left tokens only
    corner = np.full((96, 96, 3), 90, np.uint8)
    yy, xx = np.mgrid[16:40, 16:30]
    corner[16:40, 16:30] = (((yy // 4 + xx // 4) % 2) * 200)[..., None].astype(np.uint8)  # a checkerboard
    cells, _ = words.keypoints(corner)
    assert len(cells) and set(cells.tolist()) <= {0}


def test_black_frame_is_a_valid_document(words):
    black = np.zeros((96, 96, 3), np.uint8)
    tok = words.tokens(black)
    assert (words.token_family(tok) == 0).sum() == 0          # no keypoints on a black lens
    assert len(tok) == 16 and len(set(tok.tolist())) <= 6     # one colour (black) per cell
    no_colour = ImageWords(n_words=8, colour_words=0, seed=0).fit([_textured(s) for s in range(12)])
    assert no_colour.tokens(black).size == 0                  # an empty document, not an error


def test_bad_images_are_named():
    w = ImageWords(n_words=4)
    with pytest.raises(ValueError, match="expected an RGB uint8 image"):
        w.keypoints(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="float64"):
        w.keypoints(np.zeros((10, 10, 3)))
    with pytest.raises(NotFittedError):
        w.tokens(_textured(0))
    with pytest.raises(ValueError, match="no images"):
        w.fit([])
    with pytest.raises(ValueError, match="fewer than n_words"):
        ImageWords(n_words=10_000).fit([_textured(0)])


def test_saved_arrays_reload_to_the_same_tokens(words):
    again = ImageWords.from_arrays(words.get_params(), words.fitted_arrays())
    for s in (200, 201):
        assert np.array_equal(again.tokens(_textured(s)), words.tokens(_textured(s)))
    with pytest.raises(ValueError, match="do not match"):
        ImageWords.from_arrays({**words.get_params(), "n_words": 9}, words.fitted_arrays())


def test_nearest_centre_matches_sklearn():
    from sklearn.metrics import pairwise_distances_argmin

    from stages.encode.image_words import nearest_centre

    rng = np.random.default_rng(4)
    bits = rng.integers(0, 2, (300, 256)).astype(np.float32)
    centres = rng.random((64, 256)).astype(np.float32)
    assert np.array_equal(nearest_centre(bits, centres), pairwise_distances_argmin(bits, centres))
    from sklearn.metrics import pairwise_distances_argmin_min

    idx, dist = nearest_centre(bits, centres, distances=True)
    ref_idx, ref_dist = pairwise_distances_argmin_min(bits, centres)
    assert np.array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-4)


def test_nearest_centre_does_not_depend_on_blas_threads():
    """The stage encodes with two BLAS threads, the service with one: the words must not change."""
    from threadpoolctl import threadpool_limits

    from stages.encode.image_words import nearest_centre

    rng = np.random.default_rng(5)
    x = rng.random((4000, 3)).astype(np.float32)          # colour blocks against a palette
    palette = rng.random((16, 3)).astype(np.float32)
    bits = rng.integers(0, 2, (2000, 256)).astype(np.float32)
    centres = rng.random((128, 256)).astype(np.float32)
    with threadpool_limits(1):
        one = [nearest_centre(x, palette, distances=True), nearest_centre(bits, centres, distances=True)]
    with threadpool_limits(2):
        two = [nearest_centre(x, palette, distances=True), nearest_centre(bits, centres, distances=True)]
    for (i1, d1), (i2, d2) in zip(one, two):
        assert np.array_equal(i1, i2)
        assert np.array_equal(d1, d2)    # float32 products moved these by up to 5e-6 between 1 and 2 threads


def test_tokens_and_distances_give_the_same_tokens_and_one_distance_per_descriptor_and_block():
    words = ImageWords(n_words=16, colour_words=4, colour_blocks=8, seed=0).fit([_textured(s) for s in range(4)])
    img = _textured(9)
    tok, orb, colour = words.tokens_and_distances(img)
    assert np.array_equal(tok, words.tokens(img))
    n_orb = int((words.token_family(tok) == 0).sum())
    assert orb.shape == (n_orb,) and colour.shape == (64,)
    assert (orb >= 0).all() and (orb <= 16).all()          # √Hamming to a centre in [0, 1]^256
    docs, orbs, colours = words.transform_with_distances([img, img])
    assert np.array_equal(docs[1], tok) and np.array_equal(orbs[0], orb) and np.array_equal(colours[1], colour)
