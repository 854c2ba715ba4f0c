"""record_pursuit's captures over seeds: the two-way (seeds × stratified scenarios) bootstrap."""
from __future__ import annotations

import numpy as np
import pytest

from stages.params import RecordPursuitParams
from stages.record.results import seed_bootstrap

PARAMS = RecordPursuitParams(seed_variants=("full", "no_covariance"), bootstrap=400,
                             seed_differences=("full_minus_no_covariance", "full_minus_intercept"))


@pytest.fixture(scope="module")
def table():
    rng = np.random.default_rng(0)
    strata = rng.random(600) < 0.3                               # "capturable"
    p = np.where(strata, 0.8, 0.02)
    full = rng.random((5, 600)) < p
    return strata, {"full": full, "no_covariance": full.copy()}, {"intercept": rng.random(600) < p}


def test_point_estimates_and_per_seed_counts(table):
    strata, wins, base = table
    out = seed_bootstrap(wins, strata, PARAMS, [3, 4, 5, 6, 7], base)
    row = out["variants"]["full"]
    assert row["per_seed"] == {str(s): int(c) for s, c in zip([3, 4, 5, 6, 7], wins["full"].sum(1))}
    assert row["mean"] == pytest.approx(wins["full"].sum(1).mean())
    assert row["ci_low"] < row["mean"] < row["ci_high"]
    assert row["seeds_above"]["intercept"] == int((wins["full"].sum(1) > base["intercept"].sum()).sum())


def test_a_paired_difference_of_identical_runs_is_exactly_zero(table):
    strata, wins, base = table
    diff = seed_bootstrap(wins, strata, PARAMS, [3, 4, 5, 6, 7], base)["differences"]["full_minus_no_covariance"]
    assert diff["mean"] == diff["ci_low"] == diff["ci_high"] == 0.0


def test_draws_keep_each_stratum_whole(table):
    """With every seed and game a win inside the capturable stratum only, each draw counts exactly the
    bound: the stratified resampling keeps the number of capturable games fixed."""
    strata, _, _ = table
    wins = {"full": np.tile(strata, (5, 1)), "no_covariance": np.tile(strata, (5, 1))}
    row = seed_bootstrap(wins, strata, PARAMS, [0, 1, 2, 3, 4])["variants"]["full"]
    assert row["ci_low"] == row["ci_high"] == row["mean"] == strata.sum()


def test_same_params_same_intervals(table):
    strata, wins, base = table
    a = seed_bootstrap(wins, strata, PARAMS, [3, 4, 5, 6, 7], base)
    b = seed_bootstrap(wins, strata, PARAMS, [3, 4, 5, 6, 7], base)
    assert a == b
