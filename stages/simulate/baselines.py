"""Classical pursuit laws on the Kalman estimate, behind the policy interface DDPG also fits.

A policy maps a batch of observations (N, obs_dim), physical units, to actions (N, 2):
acceleration (m/s²) and heading change (rad). Every baseline reads the ``full`` observation:
target estimate at 0–3, pursuer self-estimate at 14–17; the pursuer's heading is the direction
of its estimated velocity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.params import BaselineParams, GameParams
from stages.simulate.dynamics import max_turn, wrap_angle
from stages.simulate.games import OBS_LAYOUT, ObsKind
from stages.simulate.tracker import covariance_from_tril
from stages.simulate.play import Policy

_FULL = OBS_LAYOUT["full"]


def _geometry(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Relative target position r, target velocity v, pursuer velocity u, pursuer heading α."""
    target, pursuer = obs[:, _FULL.target], obs[:, _FULL.pursuer]
    r = target[:, :2] - pursuer[:, :2]
    v = target[:, 2:]
    u = pursuer[:, 2:]
    return r, v, u, np.arctan2(u[:, 1], u[:, 0])


@dataclass
class _HeadingLaw:
    """Turn toward an aim point at ≤ ω·dt per step, with a fixed acceleration."""

    name: str
    game: GameParams
    full_speed: bool
    obs_kind: ObsKind = "full"

    def aim(self, obs: np.ndarray) -> np.ndarray:
        """Desired heading (rad), per game."""
        raise NotImplementedError

    def turn(self, obs: np.ndarray) -> np.ndarray:
        """Heading change toward ``aim`` (unclipped)."""
        return wrap_angle(self.aim(obs) - _geometry(obs)[3])

    def act(self, obs: np.ndarray) -> np.ndarray:
        dphi_max = max_turn(self.game)
        phi = np.clip(self.turn(obs), -dphi_max, dphi_max)
        accel = np.full(len(obs), self.game.max_accel if self.full_speed else 0.0)
        return np.stack([accel, phi], axis=-1)


class BearingFollowing(_HeadingLaw):
    """Table 9: turn toward the estimated target; zero acceleration keeps the initial speed
    (``full_speed=False``, the seed's version), or accelerate to top speed (``full_speed=True``)."""

    def aim(self, obs: np.ndarray) -> np.ndarray:
        r = _geometry(obs)[0]
        return np.arctan2(r[:, 1], r[:, 0])


def intercept_time(r: np.ndarray, v: np.ndarray, speed: float, reach: float = 0.0) -> np.ndarray:
    """Per game, the earliest t > 0 at which a straight run at ``speed`` comes within ``reach`` of a
    target at relative position r moving at v: |r + v·t| = speed·t + reach; where no such t exists
    (the target outruns the pursuer), its time of closest approach to the pursuer's position."""
    a = (v * v).sum(1) - speed**2
    b = 2 * ((r * v).sum(1) - speed * reach)
    c = (r * r).sum(1) - reach**2
    disc = b * b - 4 * a * c
    sq = np.sqrt(np.maximum(disc, 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        roots = np.stack([(-b - sq) / (2 * a), (-b + sq) / (2 * a)], -1)
        linear = np.where(b < 0, -c / b, np.nan)
    roots = np.where(np.abs(a)[:, None] < 1e-9, linear[:, None], roots)
    roots = np.where((disc >= 0)[:, None] & (roots > 0), roots, np.inf)
    t_hit = roots.min(1)
    if reach > 0:
        t_hit = np.where(c <= 0, 0.0, t_hit)                  # already within reach: aim at it now
    return np.where(np.isfinite(t_hit), t_hit, closest_approach_time(r, v))


def closest_approach_time(r: np.ndarray, w: np.ndarray) -> np.ndarray:
    """When a point at relative position r moving at relative velocity w comes closest to the origin
    (t ≥ 0; over the last axis, any leading shape)."""
    return np.maximum(0.0, -(r * w).sum(-1) / np.maximum((w * w).sum(-1), 1e-12))


@dataclass
class InterceptPoint(_HeadingLaw):
    """Predicted-intercept-point guidance at top speed: aim where a straight run at vmax meets the
    estimated target on its straight line; where no such point exists (the target outruns the
    pursuer), aim at the target's point of closest approach to the pursuer.

    ``margin`` > 0 counts the capture radius (``intercept_radius``): aim at the target's position at
    the earliest t with |r + v·t| = vmax·t + R, R = ``margin`` × the capture radius; the plain law
    (0) spends the last R metres' time reaching the target's centre."""

    margin: float = 0.0

    def aim(self, obs: np.ndarray) -> np.ndarray:
        r, v, _, _ = _geometry(obs)
        t = intercept_time(r, v, self.game.pursuer_max_speed, self.margin * self.game.capture_radius)
        aim = r + v * t[:, None]
        return np.arctan2(aim[:, 1], aim[:, 0])


def sigma_points(x: np.ndarray, P: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Julier and Uhlmann's 2n + 1 sigma points of each N(x, P) and their weights: x, then
    x ± the columns of √((n + κ)·P) (Cholesky), weights κ/(n + κ) and 1/(2(n + κ)). Vectorised over
    games (filterpy's ``JulierSigmaPoints`` makes the same points one state at a time)."""
    n = x.shape[1]
    scaled = (n + kappa) * P
    try:
        root = np.linalg.cholesky(scaled + 1e-9 * np.eye(n))
    except np.linalg.LinAlgError:
        # a covariance that rounding left a hair short of positive definite: those games take the
        # symmetric root of its clipped eigen-decomposition (any root gives valid sigma points)
        root = np.empty_like(scaled)
        for i, m in enumerate(scaled):
            try:
                root[i] = np.linalg.cholesky(m + 1e-9 * np.eye(n))
            except np.linalg.LinAlgError:
                w, v = np.linalg.eigh(0.5 * (m + m.T))
                root[i] = v * np.sqrt(np.maximum(w, 0.0))
    cols = np.transpose(root, (0, 2, 1))                      # row i: the i-th column of the root
    points = np.concatenate([x[:, None], x[:, None] + cols, x[:, None] - cols], axis=1)
    weights = np.r_[kappa / (n + kappa), np.full(2 * n, 0.5 / (n + kappa))]
    return points, weights


@dataclass
class RobustIntercept(InterceptPoint):
    """Intercept guidance that hedges over the estimate's uncertainty. The candidate headings are the
    radius-aware intercept aims (:class:`InterceptPoint` with ``margin``) of the Kalman estimate and of
    each of its sigma points (:func:`sigma_points` of the target estimate and its covariance); the law
    takes the candidate under which the most sigma-point weight would be captured by a straight run at
    top speed (closest approach within the capture radius), the estimate's own aim on ties. Certainty
    equivalence aims at the mean target alone; a target whose velocity is still uncertain may be
    caught by a heading that covers more of what it could be doing."""

    margin: float = 0.9
    kappa: float = 1.0

    def aim(self, obs: np.ndarray) -> np.ndarray:
        n = len(obs)
        points, weights = sigma_points(obs[:, _FULL.target], covariance_from_tril(obs[:, _FULL.cov]), self.kappa)
        k = points.shape[1]
        hypotheses = np.repeat(obs, k, axis=0)
        hypotheses[:, _FULL.target] = points.reshape(-1, 4)
        candidates = np.c_[super().aim(obs), super().aim(hypotheses).reshape(n, k)]
        r = (points[..., :2] - obs[:, None, _FULL.pursuer][..., :2])[:, None]        # (n, 1, k, 2)
        heading = np.stack([np.cos(candidates), np.sin(candidates)], -1)              # (n, c, 2)
        w = points[:, None, :, 2:] - self.game.pursuer_max_speed * heading[:, :, None]   # (n, c, k, 2)
        closest = np.linalg.norm(r + w * closest_approach_time(r, w)[..., None], axis=-1)
        covered = (closest <= self.game.capture_radius) @ weights                     # (n, c)
        covered[:, 0] += 1e-9                                                         # ties: the estimate's own aim
        return candidates[np.arange(n), covered.argmax(1)]


@dataclass
class ProportionalNavigation(_HeadingLaw):
    """Proportional navigation at top speed: heading rate N·λ̇ (λ the line-of-sight angle); while
    the target is more than 90° off the nose it first turns toward it (PN alone cannot recover
    from pointing away)."""

    gain: float = 3.0

    def aim(self, obs: np.ndarray) -> np.ndarray:  # the line of sight
        r = _geometry(obs)[0]
        return np.arctan2(r[:, 1], r[:, 0])

    def turn(self, obs: np.ndarray) -> np.ndarray:
        r, v, u, heading = _geometry(obs)
        rel_v = v - u
        lam_dot = (r[:, 0] * rel_v[:, 1] - r[:, 1] * rel_v[:, 0]) / np.maximum((r * r).sum(1), 1e-9)
        off = wrap_angle(self.aim(obs) - heading)
        return np.where(np.abs(off) > np.pi / 2, off, self.gain * lam_dot * self.game.dt)


def make_baselines(params: BaselineParams, game: GameParams) -> list[Policy]:
    """The baselines named in ``params.policies``, in that order."""
    makers = {
        "bearing": lambda: BearingFollowing("bearing", game, full_speed=False),
        "bearing_full_speed": lambda: BearingFollowing("bearing_full_speed", game, full_speed=True),
        "intercept": lambda: InterceptPoint("intercept", game, full_speed=True),
        "pn": lambda: ProportionalNavigation("pn", game, full_speed=True, gain=params.pn_gain),
        "intercept_radius": lambda: InterceptPoint("intercept_radius", game, full_speed=True,
                                                   margin=params.capture_margin),
        "robust_intercept": lambda: RobustIntercept("robust_intercept", game, full_speed=True,
                                                    margin=params.capture_margin, kappa=params.sigma_kappa),
    }
    return [makers[name]() for name in params.policies]

