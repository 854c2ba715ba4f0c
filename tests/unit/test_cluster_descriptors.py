"""Strategy descriptors and label rules on synthetic straight, L-shaped, arc and race paths."""
from __future__ import annotations

import numpy as np
import pytest

from stages.cluster.pursuit.descriptors import DESCRIPTORS, suggest_label, trajectory_descriptors
from stages.params import DescriptorParams


def track_from_headings(headings_deg, speed=2.0, target_heading_deg=90.0, target_speed=3.0):
    """A pursuer track stepping at ``speed`` along the given per-step headings; a target on a fixed heading."""
    h = np.radians(np.asarray(headings_deg, float))
    px = np.r_[0.0, np.cumsum(speed * np.cos(h))]
    py = np.r_[0.0, np.cumsum(speed * np.sin(h))]
    n = px.size
    th = np.radians(target_heading_deg)
    return {"pursuer_x": px, "pursuer_y": py,
            "pursuer_vx": np.r_[speed * np.cos(h), speed * np.cos(h[-1])],
            "pursuer_vy": np.r_[speed * np.sin(h), speed * np.sin(h[-1])],
            "target_vx": np.full(n, target_speed * np.cos(th)), "target_vy": np.full(n, target_speed * np.sin(th))}


def test_straight_path_is_direct():
    d = trajectory_descriptors(track_from_headings(np.full(200, 30.0), target_heading_deg=120.0))
    assert set(d) == set(DESCRIPTORS)
    assert d["straightness"] == pytest.approx(1.0)
    assert d["total_turn_deg"] == pytest.approx(0.0, abs=1e-9)
    assert d["distance_travelled"] == pytest.approx(400.0)
    assert d["mean_speed"] == pytest.approx(2.0)
    assert d["approach_angle_deg"] == pytest.approx(90.0)
    assert d["parallel_share"] == 0.0
    assert suggest_label(d, win_share=1.0) == "direct"


def test_l_shaped_path():
    # 100 steps east, a 90° left turn at the turn rate (30°/step, 3 steps), 100 steps north
    headings = np.r_[np.zeros(100), [30.0, 60.0], np.full(100, 90.0)]
    d = trajectory_descriptors(track_from_headings(headings, target_heading_deg=180.0))
    assert d["max_turn_deg"] == pytest.approx(90.0)
    assert d["total_turn_deg"] == pytest.approx(90.0)
    assert 0.4 < d["max_turn_time"] < 0.6
    assert d["straightness"] == pytest.approx(np.sqrt(2) / 2, abs=0.02)
    assert d["approach_angle_deg"] == pytest.approx(90.0)
    assert suggest_label(d, win_share=1.0) == "L-shaped"


def test_arc_path_is_a_sweep():
    headings = np.linspace(0.0, 120.0, 300)                   # a steady 120° arc
    d = trajectory_descriptors(track_from_headings(headings, target_heading_deg=-90.0))
    assert d["total_turn_deg"] == pytest.approx(120.0, abs=0.5)
    assert d["max_turn_deg"] < 15.0                            # no single concentrated turn
    assert d["straightness"] == pytest.approx(2 * np.sin(np.radians(60)) / np.radians(120), abs=0.01)
    assert suggest_label(d, win_share=1.0) == "sweep"


def test_race_path_runs_parallel_then_turns_in_late():
    headings = np.r_[np.full(180, 2.0), np.linspace(2, 72, 10), np.full(3, 72.0)]
    d = trajectory_descriptors(track_from_headings(headings, target_heading_deg=0.0))
    assert d["parallel_share"] > 0.85 and d["total_turn_deg"] > 45
    assert d["max_turn_time"] > 0.9
    assert suggest_label(d, win_share=1.0) == "race"


def test_jagged_path_is_unsure_and_losses_are_no_capture():
    rng = np.random.default_rng(0)
    headings = np.cumsum(rng.choice([-30.0, 30.0], 200))       # zig-zag at the turn rate
    d = trajectory_descriptors(track_from_headings(headings, target_heading_deg=45.0))
    assert d["straightness"] < 0.5
    assert suggest_label(d, win_share=1.0) == "unsure"
    assert suggest_label(d, win_share=0.2) == "no capture"
    straight = trajectory_descriptors(track_from_headings(np.zeros(50)))
    assert suggest_label(straight, win_share=0.0, params=DescriptorParams(no_capture_win_share=0.5)) == "no capture"


def test_standing_still_and_short_tracks():
    still = track_from_headings(np.zeros(10), speed=0.0)
    d = trajectory_descriptors(still)
    assert d["straightness"] == 1.0 and d["distance_travelled"] == 0.0 and d["total_turn_deg"] == 0.0
    with pytest.raises(ValueError, match="≥ 2 positions"):
        trajectory_descriptors({k: v[:1] for k, v in still.items()})
