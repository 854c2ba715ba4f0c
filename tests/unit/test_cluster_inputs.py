"""What the activations add over the inputs, on a constructed case where the answer is known:
one layer is a linear function of the inputs, another carries a signal the inputs do not have."""
from __future__ import annotations

import numpy as np
import pytest

from stages.cluster.inputs_vs_behaviours import linear_probe, outcome_gain, strategy_agreement

LAYERS = {"linear": slice(0, 8), "extra": slice(8, 12)}


def _constructed(n_items: int = 400, steps: int = 8, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n_items, steps, 4))                   # inputs per decision
    s = rng.standard_normal(n_items)                               # a per-item signal absent from the inputs
    W = rng.standard_normal((4, 8))
    linear = x @ W + 0.05 * rng.standard_normal((n_items, steps, 8))
    extra = s[:, None, None] + 0.1 * rng.standard_normal((n_items, steps, 4))
    acts = np.concatenate([linear, extra], axis=2)
    groups = np.repeat(np.arange(n_items), steps)
    return x, acts, s, groups


def test_probe_recovers_the_linear_layer_and_not_the_extra_signal():
    x, acts, _, groups = _constructed()
    res = linear_probe(x.reshape(-1, 4), acts.reshape(-1, 12), groups, LAYERS, folds=5)
    assert res["r2_by_layer"]["linear"] > 0.99            # noise 0.05 on unit-scale channels
    assert res["r2_by_layer"]["extra"] < 0.05             # s is independent of x
    assert 0.3 < res["r2"] < 0.9                          # between the two, variance-weighted
    assert res["items"] == 400 and res["folds"] == 5


def test_probe_ignores_silent_channels_and_checks_rows():
    x, acts, _, groups = _constructed(n_items=50)
    a = acts.reshape(-1, 12).copy()
    a[:, 11] = 0.0
    res = linear_probe(x.reshape(-1, 4), a, groups, LAYERS)
    assert res["silent_channels"] == 1 and res["r2_by_layer"]["extra"] is not None
    with pytest.raises(ValueError, match="differ in rows"):
        linear_probe(x.reshape(-1, 4)[:-1], a, groups, LAYERS)


def test_outcome_gain_is_positive_when_the_activations_carry_the_outcome():
    x, acts, s, _ = _constructed()
    outcome = np.where(s > 0, "win", "loss")
    res = outcome_gain(x.reshape(len(x), -1), acts.reshape(len(acts), -1), outcome, components=5)
    assert res["accuracy_inputs"] < 0.65                  # the inputs know nothing of s
    assert res["accuracy_inputs_and_activations"] > 0.9
    assert res["gain"] > 0.25 and res["gain_folds_positive"] == res["folds"]


def test_outcome_gain_is_nil_when_the_inputs_already_carry_it():
    x, acts, _, _ = _constructed(seed=1)
    outcome = np.where(x[:, :, 0].mean(axis=1) > 0, "win", "loss")
    res = outcome_gain(x.reshape(len(x), -1), acts.reshape(len(acts), -1), outcome, components=32)   # PCA keeps every input direction
    assert res["accuracy_inputs"] > 0.85
    assert abs(res["gain"]) < 0.05


def test_strategy_agreement_is_one_for_relabelled_and_near_zero_for_random():
    a = np.repeat([0, 1, 2], 50)
    assert strategy_agreement(a, (a + 1) % 3) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    assert abs(strategy_agreement(a, rng.integers(0, 3, a.size))) < 0.05
