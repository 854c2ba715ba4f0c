"""The experience encoder: fit / transform / save / load round trip, byte-identical saves, bad files."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from stages.encode.encoder import EncoderFileError, ExperienceEncoder
from stages.encode.image_words import ImageWords
from stages.encode.topics import TopicModel

from tests.unit.test_encode_image_words import _textured


def _encoder() -> ExperienceEncoder:
    return ExperienceEncoder(ImageWords(grid_rows=2, grid_cols=2, n_words=8, colour_words=4, colour_blocks=4, seed=0),
                             TopicModel(initial_k=2, iterations=30, infer_iterations=10, seed=0))


@pytest.fixture(scope="module")
def fitted() -> ExperienceEncoder:
    return _encoder().fit([_textured(s) for s in range(30)])


def test_round_trip_gives_identical_topics_and_bytes(fitted, tmp_path):
    images = [_textured(s) for s in range(100, 106)] + [np.zeros((96, 96, 3), np.uint8)]
    before = fitted.transform(images)
    assert before.shape == (7, fitted.blocks * fitted.n_topics) and fitted.blocks == 4
    assert np.allclose(before.reshape(7, 4, -1).sum(axis=2), 1.0)
    assert np.allclose(fitted.frame_topics(before).sum(axis=1), 1.0)
    fitted.save(tmp_path / "a.npz")
    fitted.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()   # deterministic file
    again = ExperienceEncoder.load(tmp_path / "a.npz")
    assert again.version_ == fitted.version_
    assert np.array_equal(again.transform(images), before)


def test_frame_documents_give_one_distribution_per_frame():
    enc = ExperienceEncoder(ImageWords(grid_rows=2, grid_cols=2, n_words=8, colour_words=4, colour_blocks=4),
                            TopicModel(initial_k=2, iterations=20, infer_iterations=5), documents="frame")
    enc.fit([_textured(s) for s in range(20)])
    out = enc.transform([_textured(50)])
    assert enc.blocks == 1 and out.shape == (1, enc.n_topics) and np.allclose(out.sum(), 1.0)


def test_same_seed_same_encoder():
    images = [_textured(s) for s in range(30)]
    assert _encoder().fit(images).version_ == _encoder().fit(images).version_


def test_bad_files_are_named(fitted, tmp_path):
    with pytest.raises(EncoderFileError, match="not found"):
        ExperienceEncoder.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(EncoderFileError, match="bad.npz: not a readable encoder file"):
        ExperienceEncoder.load(bad)
    with pytest.raises(NotFittedError):
        _encoder().transform([_textured(0)])
