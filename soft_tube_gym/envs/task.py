"""The tracking task's observation, reward and termination, on batches of states.

Shared by the single and the batched environment so both compute exactly the same numbers.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

#: Observation layout (all float32).
OBS_NAMES = (
    "lam_t",
    "lam_z",
    "dlam_t",
    "dlam_z",
    "target",
    "target_minus_lam_t",
    "W_over_W_safe",
    "last_action",
    "error_integral",
)
OBS_LOW = np.array([0.0, 0.0, -500.0, -500.0, 0.0, -5.0, 0.0, -1.0, -1.0], dtype=np.float32)
OBS_HIGH = np.array([5.0, 5.0, 500.0, 500.0, 5.0, 5.0, 20.0, 1.0, 1.0], dtype=np.float32)
#: Bound of the error integral (stretch * s); it restarts at 0 when the target changes.
ERROR_INTEGRAL_LIMIT = 1.0
#: Stretches outside this range leave the modelled regime: the episode terminates.
STRETCH_LIMITS = (0.2, 5.0)


def observation_space() -> spaces.Box:
    return spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)


def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def action_to_pressure(action: np.ndarray, pressure_range: tuple[float, float]) -> np.ndarray:
    """Map actions in ``[-1, 1]`` linearly onto ``[p_min, p_max]`` Pa."""
    lo, hi = pressure_range
    return lo + (np.asarray(action, dtype=np.float64) + 1.0) * 0.5 * (hi - lo)


def observe(
    states: np.ndarray,
    targets: np.ndarray,
    w: np.ndarray,
    w_safe: float,
    last_action: np.ndarray,
    error_integral: np.ndarray,
) -> np.ndarray:
    """Observations ``(N, 9)`` float32, clipped to the space's bounds."""
    obs = np.column_stack(
        [states, targets, targets - states[:, 0], w / w_safe, last_action, error_integral]
    )
    obs = np.nan_to_num(obs, nan=0.0, posinf=OBS_HIGH.max(), neginf=OBS_LOW.min())
    return np.clip(obs, OBS_LOW, OBS_HIGH).astype(np.float32)


def update_error_integral(
    integral: np.ndarray,
    lam_t: np.ndarray,
    target: np.ndarray,
    previous_target: np.ndarray,
    period_s: float,
) -> np.ndarray:
    """``int (lam_t* - lam_t) dt`` over the current target segment, clipped to the limit."""
    lam = np.nan_to_num(lam_t, nan=0.0, posinf=0.0, neginf=0.0)
    acc = np.where(target == previous_target, integral + (target - lam) * period_s, 0.0)
    return np.clip(acc, -ERROR_INTEGRAL_LIMIT, ERROR_INTEGRAL_LIMIT)


def reward(
    states: np.ndarray,
    targets: np.ndarray,
    target_span: float,
    action_change: np.ndarray | float = 0.0,
    action_rate_penalty: float = 0.0,
) -> np.ndarray:
    """``-|lam_t - lam_t*| / span - c |a - a_prev| / 2`` (dimensionless, <= 0).

    The error is taken at the end of the control step; ``span`` is the width of the target
    range, so the tracking term of a typical step lies in ``[-1, 0]``. The optional
    action-rate term (``c = action_rate_penalty``, default 0) discourages chattering.
    """
    err = np.abs(states[:, 0] - targets)
    track = -np.minimum(np.nan_to_num(err, nan=5.0), 5.0) / target_span
    return track - action_rate_penalty * 0.5 * np.abs(action_change)


def termination_penalty(steps_left: np.ndarray) -> np.ndarray:
    """Reward added on a terminating step: ``-steps_left``, the worst in-range reward (-1) for
    every control step the episode would still have had, so that ending early never pays."""
    return -np.maximum(np.asarray(steps_left, dtype=np.float64), 0.0)


def termination(states: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
    """Terminated flags and reasons: a non-finite or non-positive stretch, or leaving the
    modelled stretch range."""
    finite = np.all(np.isfinite(states), axis=1)
    lam = np.where(np.isfinite(states[:, :2]), states[:, :2], 0.0)
    in_range = np.all((lam >= STRETCH_LIMITS[0]) & (lam <= STRETCH_LIMITS[1]), axis=1)
    reasons: list[str | None] = []
    for i in range(states.shape[0]):
        if not (ok[i] and finite[i]):
            reasons.append("invalid_state: non-finite value or a stretch <= 0")
        elif not in_range[i]:
            reasons.append(f"stretch_out_of_range: a stretch left {STRETCH_LIMITS}")
        else:
            reasons.append(None)
    return ~(ok & finite & in_range), reasons
