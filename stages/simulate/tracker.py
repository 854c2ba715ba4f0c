"""Kalman tracking of the target (Eq. 1–6): filterpy for one game, a batched twin for many.

Legend: x target state estimate (x, y, vx, vy), P its covariance, F transition, Q process noise,
H = [I₂ 0] position measurement matrix, z converted position measurement, R its covariance.

The env uses filterpy's ``KalmanFilter``. The batched simulator needs thousands of 4×4 filters per
step, which filterpy does one object at a time, so :class:`BatchTracker` writes the same
predict/update (Joseph-form covariance update, as filterpy) over a leading game axis; the tests hold
it to filterpy.
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from stages.params import GameParams
from stages.simulate.dynamics import process_noise, transition_matrix

H = np.hstack([np.eye(2), np.zeros((2, 2))])
TRIL = np.tril_indices(4)  # the 10 lower-triangular entries, row by row


def initial_track(z: np.ndarray, R: np.ndarray, game: GameParams) -> tuple[np.ndarray, np.ndarray]:
    """First measurement initialises the track: position z, velocity 0, P = blockdiag(R, σv² I)."""
    n = len(z)
    x = np.zeros((n, 4))
    x[:, :2] = z
    P = np.zeros((n, 4, 4))
    P[:, :2, :2] = R
    P[:, 2, 2] = P[:, 3, 3] = game.track_velocity_sigma**2
    return x, P


def make_filter(x0: np.ndarray, P0: np.ndarray, game: GameParams) -> KalmanFilter:
    """A filterpy KalmanFilter for one game, initialised from ``initial_track``."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = x0.reshape(4, 1).copy()
    kf.P = P0.copy()
    kf.F = transition_matrix(game.dt)
    kf.Q = process_noise(game.dt, game.target_process_noise)
    kf.H = H.copy()
    return kf


class BatchTracker:
    """N independent Kalman filters with shared F, Q, H; arrays ``x`` (N, 4) and ``P`` (N, 4, 4)."""

    def __init__(self, x: np.ndarray, P: np.ndarray, game: GameParams):
        self.x = np.array(x, dtype=np.float64)
        self.P = np.array(P, dtype=np.float64)
        self.F = transition_matrix(game.dt)
        self.Q = process_noise(game.dt, game.target_process_noise)

    def predict(self, mask: np.ndarray | None = None) -> None:
        """x ← F x; P ← F P Fᵀ + Q (for the games in ``mask``, all by default)."""
        idx = slice(None) if mask is None else mask
        self.x[idx] = self.x[idx] @ self.F.T
        self.P[idx] = self.F @ self.P[idx] @ self.F.T + self.Q

    def update(self, z: np.ndarray, R: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Kalman update with position measurements z (N, 2) of covariance R (N, 2, 2)."""
        idx = slice(None) if mask is None else mask
        x, P = self.x[idx], self.P[idx]
        y = z - x[:, :2]
        S = P[:, :2, :2] + R
        K = P[:, :, :2] @ np.linalg.inv(S)                       # P Hᵀ S⁻¹
        x = x + np.einsum("nij,nj->ni", K, y)
        I_KH = np.broadcast_to(np.eye(4), P.shape).copy()
        I_KH[:, :, :2] -= K
        P = I_KH @ P @ I_KH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
        self.x[idx], self.P[idx] = x, P


def covariance_tril(P: np.ndarray) -> np.ndarray:
    """The 10 lower-triangular entries of each 4×4 covariance (N, 10)."""
    return P[:, TRIL[0], TRIL[1]]
