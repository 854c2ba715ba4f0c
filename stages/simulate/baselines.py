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


class InterceptPoint(_HeadingLaw):
    """Predicted-intercept-point guidance at top speed: aim where a straight run at vmax meets the
    estimated target on its straight line; where no such point exists (the target outruns the
    pursuer), aim at the target's point of closest approach to the pursuer."""

    def aim(self, obs: np.ndarray) -> np.ndarray:
        r, v, _, _ = _geometry(obs)
        V = self.game.pursuer_max_speed
        a = (v * v).sum(1) - V**2
        b = 2 * (r * v).sum(1)
        c = (r * r).sum(1)
        disc = b * b - 4 * a * c
        sq = np.sqrt(np.maximum(disc, 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            roots = np.stack([(-b - sq) / (2 * a), (-b + sq) / (2 * a)], -1)
            linear = np.where(b < 0, -c / b, np.nan)
        roots = np.where(np.abs(a)[:, None] < 1e-9, linear[:, None], roots)
        roots = np.where((disc >= 0)[:, None] & (roots > 0), roots, np.inf)
        t_hit = roots.min(1)
        vv = np.maximum((v * v).sum(1), 1e-12)
        t_closest = np.maximum(0.0, -(r * v).sum(1) / vv)
        t = np.where(np.isfinite(t_hit), t_hit, t_closest)
        aim = r + v * t[:, None]
        return np.arctan2(aim[:, 1], aim[:, 0])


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
    }
    return [makers[name]() for name in params.policies]

