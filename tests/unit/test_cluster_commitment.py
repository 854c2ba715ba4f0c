"""Commitment (Eq. 12–14): the vectorised entropies equal scipy.stats.entropy channel by channel."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import entropy

from stages.cluster.commitment import (compare_groups, length_controlled, horizon_entropies, horizon_starts, prepare_channels,
                                       volatility_curve)


def sparse_relu(rng, steps, channels):
    x = np.maximum(rng.normal(size=(steps, channels)), 0)
    x[:, : channels // 4] = 0                                 # silent channels
    x[rng.random((steps, channels)) < 0.5] = 0                # sparse firing
    return x


@pytest.mark.parametrize("steps,step", [(1, 20), (7, 3), (143, 20), (500, 20)])
def test_vectorised_entropy_equals_scipy_channel_by_channel(steps, step):
    rng = np.random.default_rng(steps)
    x = sparse_relu(rng, steps, 40)
    starts = horizon_starts(steps, step)
    H = horizon_entropies(x, starts)
    assert H.shape == (len(starts), 40)
    for i, t0 in enumerate(starts):
        for n in range(40):
            col = x[t0:, n]
            want = 0.0 if not col.any() else entropy(col)     # scipy: NaN on all-zero; defined as 0 here
            assert H[i, n] == pytest.approx(want, abs=1e-9)


def test_volatility_is_the_channel_sum_and_commitment_its_negative_max():
    rng = np.random.default_rng(0)
    x = sparse_relu(rng, 95, 12)
    v = volatility_curve(x, horizon_step=20)
    assert v.starts.tolist() == [0, 20, 40, 60, 80]
    want = [np.nansum([entropy(x[t0:, n]) if x[t0:, n].any() else 0 for n in range(12)]) for t0 in v.starts]
    np.testing.assert_allclose(v.volatility, want, atol=1e-9)
    assert v.commitment == pytest.approx(-max(want))
    assert v.peak_start == v.starts[int(np.argmax(want))]


def test_signed_channels_shift_or_abs_and_other_negatives_fail():
    rng = np.random.default_rng(1)
    x = np.c_[sparse_relu(rng, 30, 5), np.tanh(rng.normal(size=(30, 2)))]
    shifted = prepare_channels(x, signed=[5, 6], mode="shift", shift=1.0)
    np.testing.assert_allclose(shifted[:, 5:], x[:, 5:] + 1)
    absed = prepare_channels(x, signed=[5, 6], mode="abs")
    np.testing.assert_allclose(absed[:, 5:], np.abs(x[:, 5:]))
    v = volatility_curve(x, 10, signed=[5, 6])
    for t0, vol in zip(v.starts, v.volatility):
        want = sum(entropy(shifted[t0:, n]) if shifted[t0:, n].any() else 0 for n in range(7))
        assert vol == pytest.approx(want, abs=1e-9)
    with pytest.raises(ValueError, match="channel 5 is negative.*not listed as signed"):
        volatility_curve(x, 10, signed=[6])
    with pytest.raises(ValueError, match="after the shift"):
        prepare_channels(x - 1.5 * (np.arange(7) >= 5), signed=[5, 6], shift=1.0)


def test_mann_whitney_direction_p_values_and_effect_sizes():
    rng = np.random.default_rng(2)
    values = np.r_[rng.normal(1, 1, 200), rng.normal(0, 1, 200), rng.normal(1, 1, 3)]
    groups = np.array(["win"] * 200 + ["timeout_loss"] * 200 + ["max_dist_loss"] * 3)
    res = compare_groups(values, groups, [("win", "timeout_loss"), ("timeout_loss", "win"), ("win", "nope")])
    a = res["win_gt_timeout_loss"]
    assert a["p_value"] < 1e-6 and 0.7 < a["prob_superiority"] < 0.85
    assert a["rank_biserial"] == pytest.approx(2 * a["prob_superiority"] - 1)
    assert res["timeout_loss_gt_win"]["p_value"] > 0.99
    assert res["win_gt_nope"]["p_value"] is None and res["win_gt_nope"]["n_b"] == 0


def test_length_normalised_commitment_removes_the_constant_channel_log_length():
    """A constant non-zero channel scores log |τ| under Eq. 12: longer items look less committed for
    nothing. Divided by log |τ| it scores 1 whatever the length."""
    for steps in (10, 100, 400):
        curve = volatility_curve(np.ones((steps, 3)), horizon_step=5)
        assert curve.commitment == pytest.approx(-3 * np.log(steps))
        assert curve.normalised_commitment == pytest.approx(-3.0)
        assert curve.normalised_volatility[0] == pytest.approx(3.0)
    one = volatility_curve(np.ones((1, 2)))
    assert one.normalised_commitment == 0.0                          # |τ| = 1: log 1 = 0, defined as 0


def test_length_controlled_comparison_sees_through_a_pure_length_effect():
    """Constructed: the value depends on length only, and group a is short. The raw test says a > b;
    within length strata and at equal log length there is no difference."""
    rng = np.random.default_rng(0)
    n = 2000
    lengths = np.r_[rng.integers(20, 300, n // 2), rng.integers(100, 500, n // 2)]
    groups = np.array(["a"] * (n // 2) + ["b"] * (n // 2))
    values = -np.log(lengths) + 0.05 * rng.standard_normal(n)       # shorter → "more committed"
    raw = compare_groups(values, groups, [("a", "b")])["a_gt_b"]
    assert raw["p_value"] < 1e-20
    res = length_controlled(values, groups, lengths, "a", "b", strata=(0, 150, 300, 500))
    reg = res["regression_on_log_length"]
    assert abs(reg["coef_group"]) < 0.01 and reg["p_group"] > 0.01
    assert reg["coef_log_length"] == pytest.approx(-1.0, abs=0.02)
    # within the stratum where both groups' lengths are alike (uniform on 150–300) it finds nothing
    mid = res["strata"]["150-300"]
    assert mid["n_a"] > 100 and mid["n_b"] > 100
    assert mid["p_value"] > 0.01 and mid["prob_superiority"] == pytest.approx(0.5, abs=0.06)
    assert res["strata"]["300-500"]["n_a"] == 0 and res["strata"]["300-500"]["p_value"] is None


def test_length_controlled_keeps_a_real_group_effect():
    rng = np.random.default_rng(1)
    n = 1000
    lengths = rng.integers(20, 500, n)
    groups = np.where(rng.random(n) < 0.5, "a", "b")
    values = -np.log(lengths) + 0.5 * (groups == "a") + 0.1 * rng.standard_normal(n)
    res = length_controlled(values, groups, lengths, "a", "b", strata=(0, 250, 500))
    assert res["regression_on_log_length"]["coef_group"] == pytest.approx(0.5, abs=0.03)
    assert res["regression_on_log_length"]["p_group"] < 1e-20
    assert all(r["p_value"] < 1e-10 for r in res["strata"].values())
