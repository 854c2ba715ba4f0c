"""The supervisor's accounting on a hand-made batch (captures, distance, waits, declines, aborts)."""
from __future__ import annotations

import numpy as np
import pytest

from stages.predict.pursuit.supervisor import (WaitOutcomes, abort_tradeoff, oracle, saved_at_loss, supervise,
                                       tradeoff)

# 4 games × 3 decision times (t = 0, N, 2N).
# game 0: a sure win pursued at once; game 1: a loss now, a win after one wait;
# game 2: never winnable; game 3: ends (lost) during the first hold.
OUT = WaitOutcomes(
    win=np.array([[1, 1, 1], [0, 1, 0], [0, 0, 0], [0, 0, 0]], bool),
    distance=np.array([[100., 100, 100], [900, 300, 250], [1000, 700, 400], [500, 5, 5]]),
    hold_distance=np.array([[0., 2, 2], [0, 1, 1], [0, 3, 3], [0, 5, 5]]),
    ended_in_hold=np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 1, 1]], bool),
)
P = np.array([[0.9, 0.9, 0.9], [0.2, 0.8, 0.1], [0.1, 0.1, 0.1], [0.05, 0.0, 0.0]])


def test_supervise_pursues_waits_declines_and_respects_the_hold():
    r = supervise(OUT, P, 0.5)
    np.testing.assert_array_equal(r["pursued_at"], [0, 1, -1, -1])     # game 3 ended in the hold: not pursued
    np.testing.assert_array_equal(r["win"], [True, True, False, False])
    np.testing.assert_allclose(r["distance"], [100, 300, 3, 5])       # declined: the hold's distance


def test_tradeoff_against_always_pursuing():
    curve = tradeoff(OUT, P, np.array([0.0, 0.5, 0.95]))
    base = 100 + 900 + 1000 + 500
    # θ = 0: everyone pursued at once = the baseline itself
    assert curve["captures"][0] == 1 and curve["distance_saved_share"][0] == pytest.approx(0.0)
    # θ = 0.5: two captures (one gained by waiting), 408 of 2,500 m
    assert curve["captures"][1] == 2 and curve["captures_lost_share"][1] == pytest.approx(-1.0)
    assert curve["distance_saved_share"][1] == pytest.approx(1 - (100 + 300 + 3 + 5) / base)
    # θ = 0.95: nothing pursued
    assert curve["captures"][2] == 0 and curve["not_pursued"][2] == 4
    best = saved_at_loss(curve, 0.05)
    assert best["threshold"] == 0.5 and best["captures"] == 2


def test_oracle_pursues_only_what_it_is_told():
    o = oracle(OUT, np.array([True, False, False, False]))
    assert o["captures"] == 1 and o["captures_lost_share"] == 0.0
    assert o["distance_saved_share"] == pytest.approx(1 - 100 / 2500)


def test_abort_stops_hopeless_pursuits_at_the_first_low_check():
    win = np.array([True, False, False])
    distance = np.array([300.0, 800.0, 50.0])
    distance_at = np.array([[10.0, 30.0], [20.0, 60.0], [50.0, 50.0]])
    p_at = np.array([[0.9, 0.6], [0.4, 0.1], [np.nan, np.nan]])        # game 2 was over before the checks
    curve = abort_tradeoff(win, distance, distance_at, p_at, np.array([0.0, 0.5, 0.7]))
    np.testing.assert_array_equal(curve["aborted"], [0, 1, 2])
    assert curve["distance_saved_share"][1] == pytest.approx(1 - (300 + 20 + 50) / 1150)
    assert curve["captures_lost_share"][1] == 0.0
    assert curve["captures_lost_share"][2] == 1.0                        # the winner stopped at 0.6 < 0.7


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="must match"):
        supervise(OUT, P[:, :2], 0.5)
    with pytest.raises(ValueError, match="games, decision times"):
        WaitOutcomes(OUT.win[:, 0], OUT.distance, OUT.hold_distance, OUT.ended_in_hold)
