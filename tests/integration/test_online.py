"""The online assessment against the offline stages, on the tiny pipeline's artifacts.

Parity: for every recorded frame, ``OnlineAssessor`` (PNG bytes in, as the service and the CLI get
them) gives the stage's topics, familiarity, predictions and decision. The CLI's contract: one JSON
line per frame and the documented exit codes.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from stages.encode.bank import topic_matrix
from stages.online.assessor import OnlineAssessor, decode_image, frames_from_parquet

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def assessor(tiny_obstacle_repo, tmp_path_factory):
    return OnlineAssessor(tiny_obstacle_repo, tmp_path_factory.mktemp("store") / "ingested.sqlite")


def test_online_assessment_equals_the_stage_outputs(tiny_obstacle_repo, assessor):
    root = tiny_obstacle_repo
    ids, pngs, truth = frames_from_parquet(root / "data/simulate/obstacle_frames.parquet")
    paths = pq.read_table(root / "data/simulate/obstacle_frames.parquet", columns=["path"]).column("path").to_pylist()
    images = np.stack([decode_image(p, assessor.image_size) for p in pngs])
    # offline, a frame never counts its own path as experience: the same here
    online = assessor.assess_images(images, ids, own_paths=[f"{t['world']}/{p}" for t, p in zip(truth, paths)])

    topics = topic_matrix(pq.read_table(root / "data/encode/obstacle_topics.parquet", columns=["topics"]))
    fam = pq.read_table(root / "data/encode/obstacle_familiarity.parquet").to_pandas()
    offline = pq.read_table(root / "data/predict/obstacle_assessments.parquet").to_pandas()
    assert [o["frame_id"] for o in online] == offline["frame_id"].tolist() == ids
    np.testing.assert_array_equal(np.asarray([o["topics"] for o in online], np.float32), topics)
    assert [o["similar_count"] for o in online] == fam["similar_count"].tolist()
    # the familiarity score: the same channels, references and rule as encode_obstacles
    np.testing.assert_allclose([o["familiarity"] for o in online], fam["familiarity"], rtol=1e-5, atol=1e-5)
    assert [o["familiar"] for o in online] == offline["familiar"].tolist()
    # deep KNN of the classifier's features (a predictor's feature when chosen): encode_obstacles' fit,
    # a recorded frame's own path skipped as offline; online features differ from the recorded ones
    # by the convolution's rounding (~1e-6)
    own = [f"{t['world']}/{p}" for t, p in zip(truth, paths)]
    knn = assessor.novelty.knn.score_samples(assessor.classify(images)[1], groups=np.asarray(own, dtype=object))
    np.testing.assert_allclose(knn, fam["knn"], rtol=0, atol=1e-4)
    uses_knn = "knn" in assessor.model.performance.feature_names
    assert all((o["knn"] is not None) == uses_knn for o in online)
    assert [o["strategy"] for o in online] == offline["predicted_strategy"].tolist()
    assert [o["decision"] for o in online] == offline["decision"].tolist()
    np.testing.assert_allclose([o["expected_accuracy"] for o in online], offline["expected_accuracy"], atol=1e-6)
    np.testing.assert_allclose([o["p_blocked"] for o in online],
                               pq.read_table(root / "data/record/obstacle_activations.parquet",
                                             columns=["p_blocked"]).column("p_blocked").to_numpy(), atol=1e-6)
    assert [list(o["statements"]) for o in online] == offline["statements"].map(list).tolist()


def test_the_latency_benchmark_times_the_assessors_steps(tiny_obstacle_repo, assessor):
    """benchmarks.online times each component by calling the assessor's steps one by one: they must
    stay the steps ``assess_images`` takes (a calibration map by familiarity tiers once broke the
    replica while the stage and the service used it), decision for decision."""
    from benchmarks.online import assess_one, bank_of_size, check_faithful, sample_frames

    images = sample_frames(tiny_obstacle_repo, 12, assessor.image_size)
    assert check_faithful(assessor, images, n=len(images)) == 0
    bank, ok, strat = bank_of_size(assessor._base_layout, assessor._base_correct, assessor._base_strategy,
                                   len(assessor._base_layout), assessor)
    times, _ = assess_one(assessor, images[0], bank, ok, strat)
    assert all(v >= 0.0 for v in times.values()) and times["total"] >= times["predictors"]


def _cli(root, *args):
    return subprocess.run([sys.executable, "-m", "stages.online.cli", "assess", "--root", str(root),
                           "--store", str(root / "cli-store.sqlite"), *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def test_cli_assesses_a_parquet_an_image_and_reports_bad_inputs(tiny_obstacle_repo, tmp_path):
    root = tiny_obstacle_repo
    frames = root / "data/simulate/obstacle_frames.parquet"
    proc = _cli(root, frames)
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(lines) == pq.ParquetFile(frames).metadata.num_rows
    first = lines[0]
    for key in ("p_blocked", "ml_decision", "expected_accuracy", "strategy_label", "similar_count",
                "familiarity", "window", "performance_conditions", "statements", "decision", "timings_ms", "truth"):
        assert key in first, key
    assert set(first["timings_ms"]) == {"classifier", "encoder", "similarity", "familiarity", "assessment", "total"}
    # a parquet file: one stream per path, the window grows along it
    by_path: dict = {}
    for line in lines:
        by_path.setdefault((line["truth"]["world"], line["truth"]["path"]), []).append(line["window"]["frames"])
    assert all(v == list(range(1, len(v) + 1)) for v in by_path.values())

    ids, pngs, _ = frames_from_parquet(frames)
    good = tmp_path / "frame.png"
    good.write_bytes(pngs[0])
    bad = tmp_path / "broken.png"
    bad.write_bytes(pngs[0][:40])
    proc = _cli(root, good, bad)
    assert proc.returncode == 1
    out = [json.loads(line) for line in proc.stdout.splitlines()]
    assert out[0]["decision"] == lines[0]["decision"] and "error" not in out[0]
    assert "error" in out[1] and "decodable" in out[1]["error"]
    assert _cli(root, tmp_path / "missing.png").returncode == 2

    # a directory is one stream, in file-name order: its window's mean is that of the frames so far
    stream = tmp_path / "stream"
    stream.mkdir()
    for i, png in enumerate(pngs[:3]):
        (stream / f"{i:03d}.png").write_bytes(png)
    proc = _cli(root, stream)
    assert proc.returncode == 0, proc.stderr
    out = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [o["window"]["frames"] for o in out] == [1, 2, 3]
    assert out[2]["window"]["mean_familiarity"] == pytest.approx(np.mean([o["familiarity"] for o in out]))
    assert all(o["window"]["verdict"] in ("familiar environment", "unfamiliar environment") for o in out)
    assert _cli(tmp_path, good).returncode == 3          # no artifacts under this root


def test_a_novelty_model_of_another_encoder_is_refused_by_name(tiny_obstacle_repo, tmp_path, monkeypatch):
    import dataclasses

    from stages import artifacts
    from stages.encode import novelty

    real = novelty.NoveltyModel.load

    def other_version(path):
        return dataclasses.replace(real(path), encoder_version="0123456789abcdef")

    monkeypatch.setattr(novelty.NoveltyModel, "load", staticmethod(other_version))
    with pytest.raises(artifacts.ArtifactError, match="different encoders.*novelty model"):
        OnlineAssessor(tiny_obstacle_repo, tmp_path / "s.sqlite")


def test_ingested_outcomes_on_similar_frames_reach_the_analyzer(tiny_obstacle_repo, tmp_path):
    """A user ingests a frame with the outcome "the classifier was wrong" (POST /experiences does the
    same): the frame assessed again sees those outcomes, and enough of them override it; ingested as
    right, they never do."""
    from scipy import stats

    from stages.predict.obstacles.assess import INGESTED_REASON

    _, pngs, _ = frames_from_parquet(tiny_obstacle_repo / "data/simulate/obstacle_frames.parquet")
    wrong = OnlineAssessor(tiny_obstacle_repo, tmp_path / "wrong.sqlite")
    right = OnlineAssessor(tiny_obstacle_repo, tmp_path / "right.sqlite")
    image = decode_image(pngs[0], wrong.image_size)
    before = wrong.assess_images(image[None])[0]
    assert before["ingested_similar"] == 0 and before["ingested_accuracy"] is None
    th = wrong.model.thresholds
    assert th.ingested_min_similar == 5                      # params.yaml's default reaches the manifest
    for _ in range(th.ingested_min_similar):
        wrong.ingest(image, False)
        right.ingest(image, True)
    after, fine = wrong.assess_images(image[None])[0], right.assess_images(image[None])[0]
    assert after["ingested_similar"] == fine["ingested_similar"] == th.ingested_min_similar
    assert after["ingested_accuracy"] == 0.0 and fine["ingested_accuracy"] == 1.0
    n, q = th.ingested_min_similar, th.ingested_confidence
    assert (INGESTED_REASON in after["reasons"]) == (stats.beta.ppf(q, 1, 1 + n) < th.min_expected_accuracy)
    # all right: overridden only if even n of n right leaves the threshold out of reach at that confidence
    assert (INGESTED_REASON in fine["reasons"]) == (stats.beta.ppf(q, 1 + n, 1) < th.min_expected_accuracy)
    assert stats.beta.ppf(q, 1, 1 + n) < stats.beta.ppf(q, 1 + n, 1)
    assert after["expected_accuracy"] == before["expected_accuracy"]      # the gate moves the decision only
