"""The novelty channels and their combination; the role discipline of every fit and choice."""
from dataclasses import replace as dataclasses_replace
from types import SimpleNamespace

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy import sparse

from stages.encode import novelty, ood_scores
from stages.encode.experience import fit_novelty
from stages.params import EncodeObstacleParams, NoveltyParams


def test_word_features_summarise_distances_and_mark_frames_without_keypoints():
    orb = [np.array([1.0, 3.0, 5.0], np.float32), np.zeros(0, np.float32)]
    colour = [np.array([0.1, 0.5], np.float32), np.array([0.2], np.float32)]
    f = novelty.word_features(orb, colour, orb_far=4.0, colour_far=0.3)
    np.testing.assert_allclose(f[0], [3.0, 5.0, 1 / 3, 0.3, 0.5, 0.5, np.log(4)], rtol=1e-6)
    np.testing.assert_allclose(f[1], [0, 0, 0, 0.2, 0.2, 0, 0], rtol=1e-6)


def test_topic_features_are_the_per_token_log_likelihood_and_the_unseen_share():
    phi = np.array([[0.7, 0.3, 0.0], [0.1, 0.9, 0.0]])          # word 2 never seen in training
    seen = np.array([True, True, False])
    layout = np.array([[1.0, 0.0, 0.5, 0.5]])                    # 2 blocks of 2 topics
    docs = [np.array([0, 2]), np.array([1, 1])]
    f = novelty.topic_features(layout, docs, 2, phi, seen)
    ll = np.log(0.7) + 2 * np.log(0.5 * 0.3 + 0.5 * 0.9)
    np.testing.assert_allclose(f[0], [-ll / 3, 1 / 4])
    empty = novelty.topic_features(layout, [np.zeros(0, int), np.array([2])], 2, phi, seen)
    np.testing.assert_allclose(empty[0], [0.0, 1.0])
    with pytest.raises(ValueError, match="3 documents for 1 frames × 2 blocks"):
        novelty.topic_features(layout, docs + [docs[0]], 2, phi, seen)


def test_p_values_count_the_calibrate_frames_at_least_as_novel():
    m = novelty.NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1)
    m.set_reference({"layout_kl": np.array([1.0, 2.0, 3.0])})
    p = m.p_values({"layout_kl": np.array([0.0, 2.0, 9.0])})["layout_kl"]
    np.testing.assert_allclose(p, [4 / 4, 3 / 4, 1 / 4])
    both = {"a": np.array([0.5, 0.1]), "b": np.array([0.2, 0.9])}
    np.testing.assert_allclose(m.combine(both, ("a", "b"), "min_p"), np.log([0.2, 0.1]))
    np.testing.assert_allclose(m.combine(both, ("a", "b"), "fisher"), np.log([0.1, 0.09]))


def _two_worlds(rng, n):
    """Inputs whose image statistics fall in two far-apart groups (the second: a world whose ordinary
    frames all score high on a channel), and that channel's scores."""
    stats = np.r_[rng.normal(0, 1, (n, 1179)), rng.normal(8, 1, (n, 1179))].astype(np.float32)
    x = novelty.NoveltyInputs(stats, np.zeros((2 * n, 7)), np.zeros((2 * n, 2)), np.zeros(2 * n), np.zeros(2 * n))
    return x, np.r_[rng.normal(0, 1, n), rng.normal(10, 1, n)]


def test_reference_regions_judge_a_score_against_frames_that_look_like_it():
    rng = np.random.default_rng(11)
    fit, _ = _two_worlds(rng, 200)
    cal, s_cal = _two_worlds(rng, 100)
    m = novelty.NoveltyModel(grid=(3, 3), per_cell=131, orb_far=1, colour_far=1, seed=0)
    m.fit_regions(fit, 2, 5)
    region = m.region(cal)
    assert m.n_regions == 2 and len(set(region[:100])) == 1 and set(region[:100]).isdisjoint(region[100:])
    m.set_reference({"a": s_cal}, region, min_region_frames=30)
    med, iqr = m.region_scale["a"]
    lo = region[0]
    assert abs(med[lo] - np.median(s_cal[:100])) < 1e-12
    np.testing.assert_allclose(iqr[lo], np.subtract(*np.quantile(s_cal[:100], [0.75, 0.25])))
    # a frame of the quiet world at 6: rare there (the frames like it score ~0), though the loud world
    # makes it ordinary against the pooled reference; a loud-world frame at 10 is ordinary in its region
    probe, _ = _two_worlds(rng, 1)
    p = m.p_values({"a": np.array([6.0, 10.0])}, m.region(probe))["a"]
    pooled = novelty.NoveltyModel(grid=(3, 3), per_cell=131, orb_far=1, colour_far=1)
    pooled.set_reference({"a": s_cal})
    p_pooled = pooled.p_values({"a": np.array([6.0, 10.0])})["a"]
    assert p[0] == 1 / 201 and p_pooled[0] > 0.4 and p[1] > 0.3
    with pytest.raises(ValueError, match="pass the rows' regions"):
        m.p_values({"a": s_cal})
    with pytest.raises(ValueError, match="pass the frames' regions"):
        m.set_reference({"a": s_cal})
    # a region with too few calibrate frames takes the pooled median and IQR
    m.set_reference({"a": s_cal}, region, min_region_frames=101)
    np.testing.assert_allclose(m.region_scale["a"][0], np.median(s_cal))
    # one region is the pooled reference exactly
    one = novelty.NoveltyModel(grid=(3, 3), per_cell=131, orb_far=1, colour_far=1).fit_regions(fit, 1, 5)
    one.set_reference({"a": s_cal}, one.region(cal))
    assert one.regions is None and not one.region_scale
    np.testing.assert_array_equal(one.p_values({"a": s_cal}, one.region(cal))["a"], pooled.p_values({"a": s_cal})["a"])


def _colours(n, rng, shift):
    """Pixel counts over 40 colour bins: in-distribution frames use the first 30, shifted ones the rest too."""
    p = np.r_[np.ones(30), np.full(10, shift)]
    return rng.multinomial(200, p / p.sum(), size=n)


def _inputs(n, rng, shift=0.0):
    return novelty.NoveltyInputs(rng.random((n, 9 * 131)).astype(np.float32) + shift, rng.normal(size=(n, 7)) + shift,
                                 rng.normal(size=(n, 2)), rng.random(n), rng.random(n) + shift,
                                 None, _colours(n, rng, shift), _colours(n, rng, shift), _colours(n, rng, shift))


def _table(rng):
    """Frames with roles: fit, calibrate, shift (novel in image statistics and words), fault_calibrate,
    and the report roles."""
    parts = [("fit", 300, 0.0), ("calibrate", 80, 0.0), ("shift", 60, 2.0), ("fault_calibrate", 40, 3.0),
             ("holdout", 80, 0.0), ("test", 80, 1.0), ("fault_holdout", 40, 3.0)]
    xs, meta = [], []
    for role, n, shift in parts:
        xs.append(_inputs(n, rng, shift))
        meta.append(pd.DataFrame({"role": role, "fault": role.startswith("fault"), "world": role,
                                  "path": np.arange(n) // 4}, index=range(n)))     # paths of 4 frames
    x = novelty.NoveltyInputs(*(np.concatenate([getattr(p, f) for p in xs]) for f in
                                ("image_stats", "words", "topic_fit", "kth_kl", "cnn_mahalanobis")), None,
                              *(sparse.csr_matrix(np.concatenate([getattr(p, f) for p in xs]))
                                for f in ("colour_hist", "colour_pairs", "colour_texture")))
    return x, pd.concat(meta, ignore_index=True)


def test_fit_novelty_detects_the_shift_and_chooses_on_choose_roles_only():
    rng = np.random.default_rng(0)
    x, meta = _table(rng)
    # two candidate region counts: the leak check below covers the regions' fit and their reference too
    params = EncodeObstacleParams(novelty=NoveltyParams(image_stats_components=5, max_fit_rows=300,
                                                        reference_regions=(1, 3), min_region_frames=10))
    enc = SimpleNamespace(far=(1.0, 1.0))
    model, table, _, fam_cal = fit_novelty(x, meta, enc, params)
    assert model.channels and table
    # the histogram channels are fitted, and the leak check below covers them
    assert {"colour_rarity", "colour_pairs", "colour_texture"} <= set(model.models)
    fam = model.familiarity(x)
    role = meta["role"].to_numpy()
    assert fam[role == "fault_holdout"].mean() < fam[role == "holdout"].mean()
    # calibrate sets the threshold: 5 % of its frames, each fold scored against the others' reference,
    # fall below it; against the full reference (which holds them) they look at least as familiar
    assert len(fam_cal) == (role == "calibrate").sum()
    assert np.mean(fam_cal < model.threshold) <= 0.05 + 1e-9
    assert np.mean(fam[role == "calibrate"]) >= np.mean(fam_cal)

    # the discipline: rows of a report role are never read by a fit or a choice. Change every
    # report row beyond recognition; the fitted model must not move.
    report = np.isin(role, ("holdout", "test", "fault_holdout", "fault_test"))
    poisoned = novelty.NoveltyInputs(*(np.where(report.reshape(-1, *[1] * (getattr(x, f).ndim - 1)),
                                                getattr(x, f) * -50 + 7, getattr(x, f))
                                       for f in ("image_stats", "words", "topic_fit", "kth_kl", "cnn_mahalanobis")),
                                     None, *(sparse.csr_matrix(np.where(report[:, None], h.toarray()[::-1] * 3, h.toarray()))
                                             for h in (x.colour_hist, x.colour_pairs, x.colour_texture)))
    again, table2, _, fam_cal2 = fit_novelty(poisoned, meta, enc, params)
    assert again.channels == model.channels and again.rule == model.rule and again.threshold == model.threshold
    assert again.n_regions == model.n_regions
    np.testing.assert_array_equal(fam_cal2, fam_cal)
    for k in model.region_scale:
        np.testing.assert_array_equal(np.asarray(again.region_scale[k]), np.asarray(model.region_scale[k]))
    assert {row["regions"] for row in table} == {1, 3}
    for k in model.reference:
        np.testing.assert_array_equal(again.reference[k], model.reference[k])
    assert pd.DataFrame(table2).equals(pd.DataFrame(table))
    keep = ~report
    np.testing.assert_array_equal(again.familiarity(poisoned)[keep], fam[keep])


def test_fit_novelty_needs_calibrate_frames():
    rng = np.random.default_rng(1)
    x, meta = _table(rng)
    meta.loc[meta["role"] == "calibrate", "role"] = "holdout"
    with pytest.raises(ValueError, match="calibrate frames"):
        fit_novelty(x, meta, SimpleNamespace(far=(1.0, 1.0)),
                    EncodeObstacleParams(novelty=NoveltyParams(image_stats_components=5)))


def test_novelty_model_round_trips_and_refuses_a_foreign_file(tmp_path):
    import joblib

    from stages.artifacts import ArtifactError

    rng = np.random.default_rng(2)
    x, meta = _table(rng)
    model, _, _, _ = fit_novelty(x, meta, SimpleNamespace(far=(1.0, 1.0)),
                              EncodeObstacleParams(novelty=NoveltyParams(image_stats_components=5)))
    model.save(tmp_path / "n.joblib")
    again = novelty.NoveltyModel.load(tmp_path / "n.joblib")
    np.testing.assert_array_equal(again.familiarity(x), model.familiarity(x))
    joblib.dump({"something": "else"}, tmp_path / "other.joblib")
    with pytest.raises(ArtifactError, match="other.joblib: not a caml.novelty_model"):
        novelty.NoveltyModel.load(tmp_path / "other.joblib")
    with pytest.raises(ArtifactError, match="not found"):
        novelty.NoveltyModel.load(tmp_path / "missing.joblib")


def test_ingested_experiences_make_a_frame_near_them_familiar():
    rng = np.random.default_rng(4)
    x, meta = _table(rng)
    params = EncodeObstacleParams(novelty=NoveltyParams(image_stats_components=5, max_fit_rows=300))
    model, _, _, _ = fit_novelty(x, meta, SimpleNamespace(far=(1.0, 1.0)), params)
    role = meta["role"].to_numpy()
    shifted = np.flatnonzero(role == "fault_holdout")              # a world the model calls unfamiliar
    seen, other = shifted[:20], shifted[20:]
    base = model.familiarity(x)
    with_ingest = model.familiarity(x, model.embed(x.subset(seen)))
    assert (with_ingest >= base).all()                              # ingesting never lowers familiarity
    assert with_ingest[seen].min() >= np.quantile(model.familiarity_reference, 1.0) - 1e-12   # d = 0: p = 1
    assert with_ingest[other].mean() > base[other].mean()          # that world's other frames rise
    np.testing.assert_array_equal(model.familiarity(x, np.zeros((0, 3))), base)


def test_store_keeps_novelty_embeddings_and_migrates_a_v1_store(tmp_path):
    import sqlite3

    from stages.online.store import ExperienceStore

    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.executescript("""
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        INSERT INTO meta VALUES ('schema_version', '1');
        CREATE TABLE experiences (id INTEGER PRIMARY KEY AUTOINCREMENT, encoder_version TEXT NOT NULL,
            layout BLOB NOT NULL, p_blocked REAL NOT NULL, correct INTEGER NOT NULL, strategy INTEGER NOT NULL,
            note TEXT NOT NULL DEFAULT '', created REAL NOT NULL);""")
    db.execute("INSERT INTO experiences (encoder_version, layout, p_blocked, correct, strategy, created) "
               "VALUES ('v', ?, 0.5, 1, 0, 0)", (np.ones(4, "<f4").tobytes(),))
    db.commit()
    db.close()
    store = ExperienceStore(path)                    # migrated: the old row is kept, without an embedding
    store.add_experience("v", np.ones(4), 0.2, False, 1, novelty=np.arange(3.0))
    got = store.experiences("v", 4, novelty_width=3)
    assert len(got.ids) == 2 and got.novelty.shape == (1, 3)
    np.testing.assert_array_equal(got.novelty[0], [0, 1, 2])
    with pytest.raises(ValueError, match="novelty embedding"):
        store.add_experience("v", np.ones(4), 0.2, False, 1, novelty=np.array([np.nan]))


def test_local_residual_sees_novelty_in_one_cell_that_a_frame_residual_dilutes():
    rng = np.random.default_rng(5)
    base = rng.normal(size=(400, 9 * 6))
    local = novelty.LocalResidual(9, n_components=2, seed=0).fit(base)
    typical = local.score(base[:50])
    one_cell = base[:50].copy()
    one_cell[:, 12:18] += 6.0                     # cell 2 only
    spread = base[:50] + 6.0 / 3.0                # the same total shift over all 9 cells
    assert local.score(one_cell).min() > np.quantile(typical, 0.99)
    assert local.score(one_cell).mean() > local.score(spread).mean()


def test_cell_reconstruction_losses_average_to_the_frame_loss_on_an_even_grid():
    from stages.encode import parce

    rng = np.random.default_rng(6)
    imgs = rng.integers(0, 255, (6, 64, 64, 3), dtype=np.uint8)
    ae = parce.train_autoencoder(imgs, epochs=1, seed=0, num_threads=1)
    cells = parce.cell_reconstruction_loss(ae, imgs, 2, 2, num_threads=1)
    assert cells.shape == (6, 4)
    np.testing.assert_allclose(cells.mean(axis=1), parce.reconstruction_loss(ae, imgs, num_threads=1), rtol=1e-6)


def test_baselines_fit_on_fit_rows_only():
    from stages.encode.baselines import score_baselines

    rng = np.random.default_rng(7)
    n, d = 240, 16
    feats = np.abs(rng.normal(size=(n, d))).astype(np.float32)
    p = rng.random(n)
    blocked = rng.random(n) < 0.5
    fit = np.zeros(n, bool)
    fit[:160] = True
    groups = np.arange(n) // 4
    head = (rng.normal(size=(2, d)), rng.normal(size=2))
    params = EncodeObstacleParams()
    params = dataclasses_replace(params, familiarity=dataclasses_replace(params.familiarity, knn_k=5, max_fit_rows=100))
    a, _ = score_baselines(feats, p, blocked, fit, groups, head, params, {})
    poisoned = feats.copy()
    poisoned[~fit] = poisoned[~fit] * 40 + 3                # every row no fit may read
    b, _ = score_baselines(poisoned, p, blocked, fit, groups, head, params, {})
    for name in a:
        np.testing.assert_allclose(a[name][fit], b[name][fit], rtol=1e-6, err_msg=name)


def test_colour_histograms_count_each_pixels_fine_hsv_bin():
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, size=(5, 8, 6, 3), dtype=np.uint8)
    bins = (45, 16, 16)
    hist = ood_scores.colour_histograms(images, bins, chunk_size=2)
    assert hist.shape == (5, 45 * 16 * 16)
    for i, im in enumerate(images):
        hsv = cv2.cvtColor(im, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(int)
        code = ((np.minimum(hsv[:, 0] * 45 // 180, 44) * 16 + hsv[:, 1] * 16 // 256) * 16 + hsv[:, 2] * 16 // 256)
        np.testing.assert_array_equal(hist[i].toarray().ravel(), np.bincount(code, minlength=45 * 16 * 16))
    with pytest.raises(ValueError, match="bins must be three ints"):
        ood_scores.colour_histograms(images, (45, 16))


def test_colour_rarity_is_numpys_inverted_cdf_quantile_of_pixel_surprisal():
    rng = np.random.default_rng(4)
    fit = rng.integers(0, 120, size=(40, 16, 16, 3), dtype=np.uint8)          # dark, dull colours only
    bins = (18, 8, 8)
    model = novelty.ColourRarity(quantile=0.99).fit(ood_scores.colour_histograms(fit, bins))
    probe = fit[:3].copy()
    probe[1, :3, :3] = (250, 10, 240)                # a few pixels of a colour no fit frame had
    scores = model.score(ood_scores.colour_histograms(probe, bins))
    for i, im in enumerate(probe):
        per_pixel = model.surprisal_[ood_scores.hsv_codes(im[None], bins)[0]]
        assert scores[i] == pytest.approx(np.quantile(per_pixel, 0.99, method="inverted_cdf"))
    assert scores[1] > scores[0] and scores[1] > scores[2]
    with pytest.raises(ValueError, match="another colour_bins"):
        model.score(ood_scores.colour_histograms(probe, (9, 8, 8)))


def test_colour_pair_histograms_count_right_and_lower_neighbours():
    rng = np.random.default_rng(5)
    images = rng.integers(0, 256, size=(3, 5, 4, 3), dtype=np.uint8)
    bins = (6, 2, 2)
    n = 24
    pairs = ood_scores.colour_pair_histograms(images, bins, chunk_size=2)
    assert pairs.shape == (3, n * n)
    for i, im in enumerate(images):
        c = ood_scores.hsv_codes(im[None], bins)[0].reshape(5, 4)
        expected = np.bincount(np.r_[(c[:, :-1] * n + c[:, 1:]).ravel(), (c[:-1, :] * n + c[1:, :]).ravel()],
                               minlength=n * n)
        np.testing.assert_array_equal(pairs[i].toarray().ravel(), expected)
        assert expected.sum() == 5 * 3 + 4 * 4          # every horizontal and vertical neighbour, once


def test_colour_pairs_see_a_new_arrangement_of_familiar_colours():
    # fit frames: red above blue. The probe turns a patch upside down: blue above red, colours every
    # fit frame had in their usual shares, but a pair no fit frame had
    fit = np.zeros((20, 16, 16, 3), np.uint8)
    fit[:, :8] = (220, 20, 20)
    fit[:, 8:] = (20, 20, 220)
    probe = fit[:2].copy()
    probe[1, 4:8, 4:8] = (20, 20, 220)
    probe[1, 8:12, 4:8] = (220, 20, 20)
    bins = (18, 4, 4)
    colour = novelty.ColourRarity(quantile=0.99).fit(ood_scores.colour_histograms(fit, bins))
    pairs = novelty.ColourRarity(quantile=0.99).fit(ood_scores.colour_pair_histograms(fit, bins))
    c = colour.score(ood_scores.colour_histograms(probe, bins))
    p = pairs.score(ood_scores.colour_pair_histograms(probe, bins))
    assert c[1] == pytest.approx(c[0])               # each colour alone: as common as ever
    assert p[1] > p[0] + 5                           # the pair: never seen (surprisal of the pseudo-count)


def test_colour_inputs_build_only_the_histograms_a_channel_reads():
    every = novelty.colour_inputs(NoveltyParams(colour_bins=(9, 8, 8), coarse_colour_bins=(6, 2, 2), texture_margin=7))
    assert every == {"colour_bins": (9, 8, 8), "colour_pair_bins": (6, 2, 2), "colour_texture": ((6, 2, 2), 7)}
    assert novelty.colour_inputs(NoveltyParams(channels=("image_stats", "colour_pairs"))) == {
        "colour_bins": None, "colour_pair_bins": (18, 4, 4), "colour_texture": None}
    model = novelty.NoveltyModel(grid=(3, 3), per_cell=4, orb_far=1.0, colour_far=1.0, channels=("colour_texture",))
    assert novelty.colour_inputs(model) == {"colour_bins": None, "colour_pair_bins": None, "colour_texture": ((18, 4, 4), 4)}


def test_uniform_lbp_codes_by_hand():
    grey = np.full((1, 5, 5), 100, np.uint8)
    grey[0, 1, 2] = 200                      # the upper neighbour of the centre is brighter
    grey[0, 2, 3] = 103                      # its right neighbour is brighter by less than the margin
    img = np.repeat(grey[..., None], 3, axis=3)
    codes = ood_scores.uniform_lbp(img, margin=4)
    assert codes.shape == (1, 3, 3)
    assert codes[0, 1, 1] == 1               # one neighbour set: a uniform pattern of one bit
    assert codes[0, 0, 0] == 1               # (1, 1) sees (1, 2) to its right
    assert codes[0, 2, 2] == 0               # (3, 3): nothing brighter around it
    assert ood_scores.uniform_lbp(img, margin=2)[0, 1, 1] == 9   # up and right set, not adjacent: non-uniform
    table = ood_scores.UNIFORM_LBP
    assert table[0] == 0 and table[255] == 8 and table[0b00000111] == 3 and table[0b00000101] == 9
    assert sorted(set(table)) == list(range(ood_scores.LBP_CODES))
    # rotation-invariant: every rotation of a pattern gets its code
    rotations = [((0b00011110 << k) | (0b00011110 >> (8 - k))) & 0xFF for k in range(8)]
    assert {int(table[r]) for r in rotations} == {4}


def test_colour_texture_sees_a_thin_line_of_a_familiar_colour():
    # fit frames: two flat fields, red and blue, meeting in one straight edge across the frame. The probe
    # draws a short thin red line in the blue field: red and blue as ever, but around the line's ends blue
    # pixels meet red in patterns that no fit frame's straight edge had
    fit = np.zeros((20, 16, 16, 3), np.uint8)
    fit[:, :8] = (220, 20, 20)
    fit[:, 8:] = (20, 20, 220)
    probe = fit[:2].copy()
    probe[1, 12, 2:14] = (220, 20, 20)
    bins = (18, 4, 4)
    hist = ood_scores.colour_texture_histograms(probe, bins, margin=4, chunk_size=1)
    assert hist.shape == (2, ood_scores.LBP_CODES * 18 * 4 * 4) and hist.sum() == 2 * 14 * 14
    colour = ood_scores.hsv_codes(probe[1:], bins).reshape(16, 16)[1:-1, 1:-1]
    expected = ood_scores.uniform_lbp(probe[1:], 4)[0] * (18 * 4 * 4) + colour
    np.testing.assert_array_equal(hist[1].toarray().ravel(), np.bincount(expected.ravel(), minlength=hist.shape[1]))
    model = novelty.ColourRarity(quantile=0.95).fit(ood_scores.colour_texture_histograms(fit, bins, margin=4))
    s = model.score(hist)
    assert s[1] > s[0] + 5


def test_select_channels_drops_an_early_pick_that_later_ones_make_redundant():
    # "a" is best alone (moderately novel on both out-of-distribution sets), "b" sees only the first
    # set and "c" only the second, each sharply: forward selection goes a, a+b, a+b+c; the floating
    # step then finds b+c better without "a" (one more channel of calibrate noise under min_p).
    rng = np.random.default_rng(5)
    n = 2000
    cal = {k: rng.random(n) for k in "abc"}
    strong, moderate = 0.01, 0.35       # the novel frames' p-values are uniform on (0, this)

    def shifted(scale):
        return {k: rng.random(n) * v for k, v in scale.items()}
    out = [shifted({"a": moderate, "b": strong, "c": 1.0}), shifted({"a": moderate, "b": 1.0, "c": strong})]
    m = novelty.NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1)
    chosen, rule, value, table = novelty.select_channels(m, cal, out, ("a", "b", "c"), ("min_p",), 1e-4, True)
    assert value == max(row["objective"] for row in table if row["channels"] == "+".join(chosen))
    tried = [row["channels"] for row in table]
    assert tried[:3] == ["a", "b", "c"] and "a+b+c" in tried        # a first, then all three
    assert set(chosen) == {"b", "c"}


def test_image_stats_channels_are_scikit_learn_pca_residuals_with_their_own_component_counts():
    from sklearn.decomposition import PCA

    rng = np.random.default_rng(7)
    fit, new = _inputs(300, rng), _inputs(40, rng, 0.5)
    m = novelty.NoveltyModel(grid=(3, 3), per_cell=131, orb_far=1, colour_far=1, image_stats_components=20,
                             image_stats_fine_components=120, seed=3)
    m.fit_channels(fit, ("image_stats", "image_stats_fine"))
    scores = m.channel_scores(new, ("image_stats", "image_stats_fine"))
    for name, k in (("image_stats", 20), ("image_stats_fine", 120)):
        pca = PCA(k, random_state=3).fit(fit.image_stats.astype(np.float64))
        f = new.image_stats.astype(np.float64)
        expected = ((f - pca.inverse_transform(pca.transform(f))) ** 2).sum(axis=1)
        np.testing.assert_allclose(scores[name], expected, rtol=1e-6)
    # more components reconstruct more of every frame: the fine residual is the smaller one
    assert (scores["image_stats_fine"] < scores["image_stats"]).all()
    # the ingest embedding keeps only the leading whitened components, however many the channel fits
    m120 = novelty.NoveltyModel(grid=(3, 3), per_cell=131, orb_far=1, colour_far=1, image_stats_components=120)
    m120.fit_channels(fit, ("image_stats",))
    assert m120.embed_width == novelty.EMBED_COMPONENTS == m120.embed(new).shape[1]


def test_novelty_fit_rows_are_a_seeded_sample_of_fit_frames_in_frame_order():
    from stages.encode import experience

    _, meta = _table(np.random.default_rng(8))
    params = EncodeObstacleParams(novelty=NoveltyParams(max_fit_rows=100))
    rows = experience.novelty_fit_rows(meta, params)
    assert set(meta["role"].to_numpy()[rows]) == {"fit"} and len(rows) == 100 and (np.diff(rows) > 0).all()
    np.testing.assert_array_equal(rows, experience.novelty_fit_rows(meta, params))
    other = experience.novelty_fit_rows(meta, dataclasses_replace(params, seed=params.seed + 1))
    assert not np.array_equal(rows, other)


def test_calibrate_folds_keep_each_path_whole_and_leave_other_roles_out():
    from stages.encode.experience import calibrate_folds

    _, meta = _table(np.random.default_rng(12))
    fold = calibrate_folds(meta, 5, seed=0)
    cal = meta["role"].to_numpy() == "calibrate"
    assert (fold[~cal] == -1).all() and set(fold[cal]) == set(range(5))
    per_path = pd.Series(fold[cal]).groupby(meta["path"].to_numpy()[cal]).nunique()
    assert (per_path == 1).all()                                   # a path never straddles two folds
    np.testing.assert_array_equal(fold, calibrate_folds(meta, 5, seed=0))
    assert set(calibrate_folds(meta, 0, seed=0)[cal]) == {0}        # 0 folds: the in-sample objective


def test_crossfit_p_values_never_count_a_frame_in_its_own_reference():
    from stages.encode.experience import calibrate_folds, crossfit_p_values

    rng = np.random.default_rng(13)
    _, meta = _table(rng)
    fold = calibrate_folds(meta, 4, seed=1)
    scores = {"a": rng.random(len(meta))}
    out = [meta["role"].to_numpy() == "shift"]
    m = novelty.NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1)
    p_cal, p_out = crossfit_p_values(m, scores, np.zeros(len(meta), np.int64), fold, out, 30)
    expected, expected_out = [], []
    for f in range(4):
        other = novelty.NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1)
        other.set_reference({"a": scores["a"][(fold >= 0) & (fold != f)]})
        expected.append(other.p_values({"a": scores["a"][fold == f]})["a"])
        expected_out.append(other.p_values({"a": scores["a"][out[0]]})["a"])
    in_frame_order = np.zeros(len(meta))
    for f in range(4):
        in_frame_order[fold == f] = expected[f]
    np.testing.assert_array_equal(p_cal["a"], in_frame_order[fold >= 0])
    np.testing.assert_array_equal(p_out[0]["a"], np.concatenate(expected_out))
    # the most novel calibrate frame lies beyond every frame of the other folds: the floor of their reference
    top = np.argmax(np.where(fold >= 0, scores["a"], -1))
    n_ref = ((fold >= 0) & (fold != fold[top])).sum()
    assert p_cal["a"][np.flatnonzero(fold >= 0).tolist().index(top)] == 1 / (1 + n_ref)


def test_a_model_saved_before_reference_regions_loads_with_one_pooled_reference(tmp_path):
    import joblib

    m = novelty.NoveltyModel(grid=(1, 1), per_cell=131, orb_far=1, colour_far=1, channels=("layout_kl",))
    m.set_reference({"layout_kl": np.array([1.0, 2.0, 3.0])})
    old = novelty.NoveltyModel.__new__(novelty.NoveltyModel)
    state = dict(m.__dict__)
    del state["regions"], state["region_scale"]           # what an earlier version pickled
    old.__dict__.update(state)
    joblib.dump({"format": novelty.NoveltyModel.FORMAT, "model": old}, tmp_path / "old.joblib")
    loaded = novelty.NoveltyModel.load(tmp_path / "old.joblib")
    assert loaded.regions is None and loaded.n_regions == 1
    x = novelty.NoveltyInputs(np.zeros((2, 131)), np.zeros((2, 7)), np.zeros((2, 2)), np.array([0.0, 9.0]), np.zeros(2))
    np.testing.assert_allclose(np.exp(loaded.familiarity(x)), [1.0, 1 / 4])
