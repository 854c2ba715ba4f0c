"""scripts.mc_dropout_probe's passes and scripts.failure_signals' uncertainty signals, on constructed cases."""
import dataclasses

import numpy as np
import torch

from scripts.failure_signals import signals
from scripts.mc_dropout_probe import mc_passes
from stages.params import ObstacleTrainParams
from stages.train.classifier import build_model, predict_proba

SMALL = ObstacleTrainParams(channels=(8, 16, 16, 16, 16), hidden=64, dropout=0.5, threads=1, epochs=1)
IMAGES = torch.randint(0, 256, (6, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))


def test_without_dropout_every_pass_is_the_eval_forward():
    torch.manual_seed(0)
    model = build_model(64, dataclasses.replace(SMALL, dropout=0.0))
    mc = mc_passes(model.eval(), IMAGES, passes=4, seed=1, batch=4)     # two batches
    assert mc.shape == (4, 6)
    np.testing.assert_allclose(mc, np.repeat(predict_proba(model, IMAGES)[None], 4, axis=0), atol=1e-6)


def test_dropout_passes_differ_and_are_seeded():
    torch.manual_seed(0)
    model = build_model(64, SMALL)
    a, b = mc_passes(model.eval(), IMAGES, 5, seed=3), mc_passes(model, IMAGES, 5, seed=3)
    np.testing.assert_array_equal(a, b)
    assert (a.std(axis=0) > 0).all()
    assert not np.array_equal(a, mc_passes(model, IMAGES, 5, seed=4))


def test_a_frame_gets_the_same_passes_in_any_batch():
    """The masks are drawn once, so a frame's passes do not depend on the batch it is in."""
    torch.manual_seed(0)
    model = build_model(64, SMALL).eval()
    np.testing.assert_allclose(mc_passes(model, IMAGES, 5, seed=3, batch=6)[:, 4:],
                               mc_passes(model, IMAGES[4:], 5, seed=3), atol=1e-6)


def test_signals_match_their_formulas():
    p = np.array([0.9, 0.2, 0.5])
    mc = np.array([[0.1, 0.9], [0.2, 0.2], [0.5, 0.5]]).T      # (passes, frames)
    member = np.array([0.7, 0.6, 0.5])
    s = signals(p, mc, member)
    h = lambda q: -(q * np.log(q) + (1 - q) * np.log(1 - q))  # noqa: E731
    np.testing.assert_allclose(s["msp"], [0.9, 0.8, 0.5])
    np.testing.assert_allclose(s["mc_msp"], [0.5, 0.8, 0.5])
    np.testing.assert_allclose(s["mc_std"], [-0.4, 0.0, 0.0])
    # mutual information: entropy of the mean minus the mean entropy (0 where the passes agree)
    np.testing.assert_allclose(s["mc_mi"], [-(np.log(2) - h(0.1)), 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(s["pair_msp"], [0.8, 0.6, 0.5])
    np.testing.assert_allclose(s["pair_agreement"], [-0.2, -0.4, 0.0])
