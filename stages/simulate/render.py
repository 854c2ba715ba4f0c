"""Pictures of a pursuit game in the style of the seed's Figure 2: true and estimated target with
its covariance ellipse, the pursuer, their tracks."""
from __future__ import annotations

from typing import Any, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

from stages.params import GameParams  # noqa: E402
from stages.simulate.tracker import covariance_from_tril  # noqa: E402


def position_covariance(cov_tril: np.ndarray) -> np.ndarray:
    """The 2×2 position block from the 10 lower-triangular covariance entries."""
    return covariance_from_tril(np.asarray(cov_tril, np.float64)[None])[0, :2, :2]


def covariance_ellipse(center: np.ndarray, P2: np.ndarray, n_sigma: float = 2.0, **kw: Any) -> Ellipse:
    """An ``n_sigma`` ellipse of a 2×2 covariance."""
    vals, vecs = np.linalg.eigh(P2)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    w, h = 2 * n_sigma * np.sqrt(np.maximum(vals[::-1], 0))
    return Ellipse(center, w, h, angle=angle, **kw)


def draw_game(ax: plt.Axes, track: Mapping[str, np.ndarray], game: GameParams, title: str = "") -> None:
    """Draw one game's tracks on ``ax``. ``track`` has per-step arrays pursuer_x/y, target_x/y,
    est_x/y and cov (steps, 10), as in the steps table."""
    px, py = np.asarray(track["pursuer_x"]), np.asarray(track["pursuer_y"])
    tx, ty = np.asarray(track["target_x"]), np.asarray(track["target_y"])
    ex, ey = np.asarray(track["est_x"]), np.asarray(track["est_y"])
    ax.plot(tx, ty, "k-", lw=1.2, label="target (true)")
    ax.plot(ex, ey, ".", color="m", ms=2, alpha=0.5, label="target (estimate)")
    ax.plot(px, py, "g-", lw=1.5, label="pursuer")
    ax.plot(px[0], py[0], "go", ms=5)
    ax.plot(tx[0], ty[0], "ko", ms=5)
    cov = np.asarray(track["cov"])[-1]
    ax.add_patch(covariance_ellipse((ex[-1], ey[-1]), position_covariance(cov), fill=False, ec="m", lw=1.2))
    ax.add_patch(Circle((tx[-1], ty[-1]), game.capture_radius, fill=False, ec="k", ls="--", lw=0.8))
    ax.add_patch(Circle((px[-1], py[-1]), 2 * game.pursuer_pos_sigma, color="c", alpha=0.4))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=8)


def figure_to_rgb(fig: plt.Figure) -> np.ndarray:
    """Rasterise a figure to an (H, W, 3) uint8 array and close it."""
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


def render_game(track: Mapping[str, np.ndarray], game: GameParams, outcome: str = "", size_px: int = 480) -> np.ndarray:
    """An RGB image of a game so far (the env's ``rgb_array`` render)."""
    fig, ax = plt.subplots(figsize=(size_px / 100, size_px / 100), dpi=100)
    step = int(np.asarray(track["step"])[-1]) if "step" in track else len(track["pursuer_x"]) - 1
    draw_game(ax, track, game, title=f"t = {step * game.dt:.0f} s  {outcome}")
    ax.legend(loc="upper right", fontsize=6)
    return figure_to_rgb(fig)
