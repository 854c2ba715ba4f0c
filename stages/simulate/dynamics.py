"""Pursuit-game physics as pure, batched numpy functions (leading axis = game).

Legend: p pursuer position (m), h heading (rad), s speed (m/s), a acceleration action (m/s²),
φ heading-change action (rad), q target position, u target velocity, d separation (m),
r measured range (m), b measured bearing (rad), z converted Cartesian position measurement,
R its covariance.

The gymnasium env and the batched simulator both call these, so one set of dynamics exists.
"""
from __future__ import annotations

import functools

import numpy as np

from stages.params import GameParams
from stages.schemas import OUTCOME_NAMES

OUTCOMES = ("running", *OUTCOME_NAMES)
RUNNING, WIN, MAX_DIST_LOSS, TIMEOUT_LOSS = range(4)

# Columns of the per-game noise block: one row per step (row 0 feeds the first measurement).
NOISE_RANGE, NOISE_BEARING = 0, 1
NOISE_PURSUER = slice(2, 6)        # pursuer self-estimate: x, y, vx, vy
NOISE_TARGET = slice(6, 10)        # target process noise (standard normals, coloured by chol Q)
NOISE_COLUMNS = 10


def max_turn(game: GameParams) -> float:
    """The largest heading change in one step, ω·dt (rad)."""
    return float(np.deg2rad(game.turn_rate_deg) * game.dt)


def action_bounds(game: GameParams) -> tuple[np.ndarray, np.ndarray]:
    """Low and high of the 2-d action: acceleration (m/s²), heading change (rad)."""
    dphi = max_turn(game)
    return np.array([-game.max_accel, -dphi]), np.array([game.max_accel, dphi])


def check_actions(actions: np.ndarray, game: GameParams) -> np.ndarray:
    """Validate and clip actions to the action box.

    Finite values outside the box are clipped (the actuator saturates, as SB3 clips its own
    actions); NaN or infinite values raise ``ValueError``, since no physical command matches them.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape[-1] != 2:
        raise ValueError(f"action must have 2 components (acceleration, heading change), "
                         f"got shape {actions.shape}")
    if not np.all(np.isfinite(actions)):
        raise ValueError(f"action must be finite, got {actions[~np.isfinite(actions).all(-1)][:3]}")
    low, high = action_bounds(game)
    return np.clip(actions, low, high)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [−π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def step_pursuer(p: np.ndarray, h: np.ndarray, s: np.ndarray, actions: np.ndarray,
                 game: GameParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 7 as DESIGN.md reads it: rotate the heading by φ, change speed along it, move.

    The heading is kept as state so a pursuer at rest still has one to accelerate along.
    """
    h = wrap_angle(h + actions[:, 1])
    s = np.clip(s + actions[:, 0] * game.dt, 0.0, game.pursuer_max_speed)
    p = p + (s * game.dt)[:, None] * np.stack([np.cos(h), np.sin(h)], axis=-1)
    return p, h, s


def velocity(h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Velocity vectors from heading and speed."""
    return s[:, None] * np.stack([np.cos(h), np.sin(h)], axis=-1)


def transition_matrix(dt: float) -> np.ndarray:
    """F: constant-velocity model, state (x, y, vx, vy)."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    return F


def process_noise(dt: float, q: float) -> np.ndarray:
    """Q of Table 5 (white-acceleration model) times intensity q."""
    return q * np.array([
        [dt**3 / 3, 0, dt**2 / 2, 0],
        [0, dt**3 / 3, 0, dt**2 / 2],
        [dt**2 / 2, 0, dt, 0],
        [0, dt**2 / 2, 0, dt],
    ])


@functools.lru_cache(maxsize=8)
def _target_motion(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Fᵀ and Lᵀ with L Lᵀ = qQ, cached: they are fixed for a game."""
    return transition_matrix(dt).T, (np.linalg.cholesky(process_noise(dt, 1.0)) * np.sqrt(q)).T


def step_target(x: np.ndarray, noise: np.ndarray, game: GameParams) -> np.ndarray:
    """Target true state (x, y, vx, vy): constant velocity plus process noise w ~ N(0, qQ)."""
    Ft, Lt = _target_motion(game.dt, game.target_process_noise)
    return x @ Ft + noise @ Lt


def separation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """True pursuer–target distance."""
    return np.hypot(q[:, 0] - p[:, 0], q[:, 1] - p[:, 1])


def measure(p: np.ndarray, q: np.ndarray, noise: np.ndarray, game: GameParams) -> tuple[np.ndarray, np.ndarray]:
    """Noisy range and bearing from pursuer to target."""
    rel = q - p
    r = np.hypot(rel[:, 0], rel[:, 1]) + game.range_noise * noise[:, NOISE_RANGE]
    b = np.arctan2(rel[:, 1], rel[:, 0]) + np.deg2rad(game.azimuth_noise_deg) * noise[:, NOISE_BEARING]
    return r, b


def pursuer_estimate(p: np.ndarray, v: np.ndarray, noise: np.ndarray, game: GameParams) -> np.ndarray:
    """Pursuer self-estimate (x, y, vx, vy): truth plus fixed-covariance 'GPS' noise."""
    sigma = np.array([game.pursuer_pos_sigma] * 2 + [game.pursuer_vel_sigma] * 2)
    return np.concatenate([p, v], axis=-1) + noise[:, NOISE_PURSUER] * sigma


def propagate_pursuer_estimate(est: np.ndarray, game: GameParams) -> np.ndarray:
    """The pursuer's self-estimate (x, y, vx, vy) advanced one step at its estimated velocity: where
    it expects to be, known before this step's self-position noise is drawn."""
    return est[:, :2] + game.dt * est[:, 2:]


def convert_measurement(r: np.ndarray, b: np.ndarray, pursuer_pos_est: np.ndarray, game: GameParams,
                        predicted: np.ndarray | None = None, predicted_cov: np.ndarray | None = None,
                        line_of_sight_origin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Range/bearing → Cartesian target position z with covariance R.

    R is diag(σr², σ⊥²) rotated to the line of sight at angle β, so the uncertainty ellipse follows
    it (Figure 1), plus the pursuer's own position variance (z is placed from the pursuer's
    estimated position).

    ``game.measurement_covariance_at`` picks how:

    * ``predicted`` (default, consistent): ρ and β are the range and bearing of the filter's
      ``predicted`` target position from ``line_of_sight_origin`` (default: this step's pursuer
      estimate), so R does not depend on this step's noise (a short noisy range no longer shrinks
      the cross-range variance). The game passes the previous self-estimate advanced one step
      (``game.line_of_sight_from: propagated``): this step's estimate carries the same
      self-position error as z, and an R oriented by it is correlated with z's error, which
      biases the track along the line of sight (mean NEES 4.24 → 4.01 on 20,000 coasting games,
      ``python -m benchmarks.pursuit_checks nees``). σ⊥² = ρ²σθ² + σr²(σθ² + σ_turn²): the
      second-order terms that matter at short range, the range error times the bearing error and
      times the angle σ_turn by which the line of sight from the estimates differs from the true
      one (the origin's position σ and the prediction's cross-range σ from ``predicted_cov``,
      over ρ; capped at 1 rad). z keeps the signed range (no clip at 0, which biases short
      ranges) scaled by exp(σθ²/2) when ``game.unbiased_conversion`` (E[r·cos ε] = ρ·exp(−σθ²/2)
      otherwise: a bias along the line of sight that a filter with ~0 process noise accumulates).
      Without a prediction (the first measurement) ρ = |r|, β = b.
    * ``measured`` (the earlier form, overconfident): ρ = max(r, 0), β = b, σ⊥² = ρ²σθ², and z at
      the clipped range.
    """
    c, s = np.cos(b), np.sin(b)
    if game.measurement_covariance_at == "measured":
        r_pos = np.maximum(r, 0.0)
        z = pursuer_pos_est + r_pos[:, None] * np.stack([c, s], axis=-1)
        rho, cb, sb = r_pos, c, s
    else:
        sigma_b = np.deg2rad(game.azimuth_noise_deg)
        scale = np.exp(0.5 * sigma_b**2) if game.unbiased_conversion else 1.0
        z = pursuer_pos_est + (scale * r)[:, None] * np.stack([c, s], axis=-1)
        origin = pursuer_pos_est if line_of_sight_origin is None else line_of_sight_origin
        if predicted is None:
            rho, cb, sb = np.abs(r), c, s
        else:
            rel = predicted - origin
            rho = np.hypot(rel[:, 0], rel[:, 1])
            beta = np.arctan2(rel[:, 1], rel[:, 0])
            cb, sb = np.cos(beta), np.sin(beta)
    var_r = game.range_noise**2
    var_t = (rho * np.deg2rad(game.azimuth_noise_deg)) ** 2
    if game.measurement_covariance_at == "predicted":
        # Second-order terms that matter at short range: the range error times the bearing error,
        # and times the angle by which the pursuer's own position error turns the line of sight
        # (the filter only knows the line of sight from its estimated position).
        across = game.pursuer_pos_sigma**2
        if line_of_sight_origin is not None:    # advanced one step at a velocity known to σv
            across = across + (game.dt * game.pursuer_vel_sigma) ** 2
        if predicted_cov is not None:   # the prediction's own cross-range error turns it too
            across = across + (sb * sb * predicted_cov[:, 0, 0] + cb * cb * predicted_cov[:, 1, 1]
                               - 2 * sb * cb * predicted_cov[:, 0, 1])
        turn_var = np.minimum(across / np.maximum(rho, 1e-9) ** 2, 1.0)
        var_t = var_t + var_r * (np.deg2rad(game.azimuth_noise_deg) ** 2 + turn_var)
    R = np.empty((len(r), 2, 2))
    R[:, 0, 0] = var_r * cb * cb + var_t * sb * sb
    R[:, 1, 1] = var_r * sb * sb + var_t * cb * cb
    R[:, 0, 1] = R[:, 1, 0] = (var_r - var_t) * cb * sb
    R[:, 0, 0] += game.pursuer_pos_sigma**2
    R[:, 1, 1] += game.pursuer_pos_sigma**2
    return z, R


def outcome(d: np.ndarray, t: np.ndarray, game: GameParams) -> np.ndarray:
    """Outcome code after a step: capture first, then separation, then time-out."""
    out = np.full(d.shape, RUNNING, dtype=np.int8)
    out[t >= game.max_steps * game.dt - 1e-9] = TIMEOUT_LOSS
    out[d > game.max_separation] = MAX_DIST_LOSS
    out[d < game.capture_radius] = WIN
    return out


def reward(d_prev: np.ndarray, d: np.ndarray, t: np.ndarray, out: np.ndarray, game: GameParams) -> np.ndarray:
    """Per-step reward of ``game.reward``, plus the terminal task reward.

    Terminal task reward (Section 2.5): capture_bonus − t on a win, −loss_penalty on either loss.

    * ``seed``: −d each step (Eq. 8); the terminal reward replaces the step's.
    * ``closing``: d_prev − d, the distance closed this step; the terminal reward replaces it. This
      is *not* potential-based shaping: with Φ = −d, d_prev − d = [γΦ(s′) − Φ(s)] + (1 − γ)Φ(s′),
      i.e. exact shaping plus a per-step cost (1 − γ)·d, and the replaced terminal step drops the
      shaping's terminal term. It changes the task (mildly, towards "stay close"), so it carries
      no optimal-policy guarantee.
    * ``potential``: exact potential-based shaping (Ng et al. 1999) of the terminal task reward,
      F = γΦ(s′) − Φ(s) with Φ = −d and Φ = 0 at every terminal state: d_prev − γ·d each step,
      d_prev + the terminal task reward on the last one. Along any game the discounted shaping
      telescopes to d₀, the same for every policy, so the optimal policy of the task is kept.
      γ is ``game.shaping_gamma`` (training sets it to the learner's discount).
    """
    terminal = out != RUNNING
    task = np.where(out == WIN, game.capture_bonus - t, np.where(terminal, -game.loss_penalty, 0.0))
    if game.reward == "potential":
        shaping = np.where(terminal, d_prev, d_prev - game.shaping_gamma * d)
        return shaping + task
    r = -d if game.reward == "seed" else d_prev - d
    return np.where(terminal, task, r)


def initial_conditions(pursuer_pos: np.ndarray, target_pos: np.ndarray, target_heading: np.ndarray,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Initial distance, and angle of the pursuer→target vector relative to the target's heading.

    0 = chasing from behind, ±π = head-on, wrapped to [−π, π).
    """
    rel = target_pos - pursuer_pos
    dist = np.hypot(rel[:, 0], rel[:, 1])
    angle = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - target_heading)
    return dist, angle


def capture_bound(pursuer_pos: np.ndarray, target_pos: np.ndarray, target_vel: np.ndarray,
                  game: GameParams) -> np.ndarray:
    """Earliest t ≤ T (on the step grid) at which the target's straight-line position lies within
    vmax·t + ε of the pursuer's start; NaN where none does (the game is not capturable).

    An upper bound on any policy: perfect information, instant top speed, no turn limit.
    """
    t = np.arange(game.max_steps + 1) * game.dt
    rel = (target_pos - pursuer_pos)[:, None, :] + target_vel[:, None, :] * t[None, :, None]
    reach = np.hypot(rel[..., 0], rel[..., 1]) <= game.pursuer_max_speed * t + game.capture_radius
    first = np.argmax(reach, axis=1)
    return np.where(reach.any(axis=1), t[first], np.nan)
