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
    """N independent Kalman filters with shared F, Q, H; arrays ``x`` (N, 4) and ``P`` (N, 4, 4).

    Written out for H = [I₂ 0] and the constant-velocity F, which avoids numpy's slow stacked
    4×4 matmuls: predict is two row/column shears, the update uses the closed-form 2×2 inverse
    and P ← P − K S Kᵀ (equal to filterpy's Joseph form for the optimal gain; symmetrised).
    """

    def __init__(self, x: np.ndarray, P: np.ndarray, game: GameParams):
        self.x = np.array(x, dtype=np.float64)
        self.P = np.array(P, dtype=np.float64)
        self.dt = game.dt
        self.Q = process_noise(game.dt, game.target_process_noise)

    def predict(self, idx: np.ndarray | slice = slice(None)) -> None:
        """x ← F x; P ← F P Fᵀ + Q for the games in ``idx`` (all by default)."""
        dt = self.dt
        x = self.x[idx]
        x[:, :2] += dt * x[:, 2:]
        P = self.P[idx]
        P[:, :2, :] += dt * P[:, 2:, :]          # F P
        P[:, :, :2] += dt * P[:, :, 2:]          # (F P) Fᵀ
        P += self.Q
        self.x[idx], self.P[idx] = x, P

    def update(self, z: np.ndarray, R: np.ndarray, idx: np.ndarray | slice = slice(None)) -> None:
        """Kalman update with position measurements z (n, 2) of covariance R (n, 2, 2)."""
        x, P = self.x[idx], self.P[idx]
        PH = P[:, :, :2]                          # P Hᵀ (n, 4, 2)
        s00 = P[:, 0, 0] + R[:, 0, 0]
        s01 = P[:, 0, 1] + R[:, 0, 1]
        s11 = P[:, 1, 1] + R[:, 1, 1]
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        K0 = PH[:, :, 0] * i00[:, None] + PH[:, :, 1] * i01[:, None]     # K = P Hᵀ S⁻¹
        K1 = PH[:, :, 0] * i01[:, None] + PH[:, :, 1] * i11[:, None]
        y = z - x[:, :2]
        x = x + K0 * y[:, 0:1] + K1 * y[:, 1:2]
        P = P - (K0[:, :, None] * PH[:, None, :, 0] + K1[:, :, None] * PH[:, None, :, 1])
        P = 0.5 * (P + P.transpose(0, 2, 1))
        self.x[idx], self.P[idx] = x, P

    def permute(self, perm: np.ndarray, n: int) -> None:
        """Reorder the first ``n`` filters by ``perm``."""
        self.x[:n] = self.x[:n][perm]
        self.P[:n] = self.P[:n][perm]


def covariance_tril(P: np.ndarray) -> np.ndarray:
    """The 10 lower-triangular entries of each 4×4 covariance (N, 10)."""
    return P[:, TRIL[0], TRIL[1]]


def covariance_from_tril(tril: np.ndarray) -> np.ndarray:
    """Each 4×4 covariance (N, 4, 4) from its 10 lower-triangular entries (N, 10): the inverse of
    :func:`covariance_tril`."""
    P = np.zeros((len(tril), 4, 4))
    P[:, TRIL[0], TRIL[1]] = tril
    return P + np.transpose(np.tril(P, -1), (0, 2, 1))      # the upper triangle from the lower
