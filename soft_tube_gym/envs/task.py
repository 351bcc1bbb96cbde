"""The tracking task's observation, reward and termination, as compiled kernels.

One scalar kernel (:func:`task_step`) computes everything a control step returns besides the
physics; the single environment calls it directly and the batched one loops it over its tubes
(:func:`task_step_batch`), so both compute exactly the same numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from gymnasium import spaces

from soft_tube_gym.physics import kernels as _physics_kernels
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics.kernels import strain_energy

invalidate_if_stale(__file__, [_physics_kernels.__file__, _physics_kernels._materials.__file__])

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
OBS_SIZE = len(OBS_NAMES)
OBS_LOW = np.array([0.0, 0.0, -500.0, -500.0, 0.0, -5.0, 0.0, -1.0, -1.0], dtype=np.float32)
OBS_HIGH = np.array([5.0, 5.0, 500.0, 500.0, 5.0, 5.0, 20.0, 1.0, 1.0], dtype=np.float32)
_LOW = OBS_LOW.astype(np.float64)
_HIGH = OBS_HIGH.astype(np.float64)
#: Bound of the error integral (stretch * s); it restarts at 0 when the target changes.
ERROR_INTEGRAL_LIMIT = 1.0
#: Stretches outside this range leave the modelled regime: the episode terminates.
STRETCH_LIMITS = (0.2, 5.0)
#: Termination codes of :func:`task_step` and their ``info["termination_reason"]``.
TERMINATION_REASONS = {
    1: "invalid_state: non-finite value or a stretch <= 0",
    2: f"stretch_out_of_range: a stretch left {STRETCH_LIMITS}",
}
_SMIN, _SMAX = STRETCH_LIMITS

_jit = nb.njit(cache=True, nogil=True, error_model="numpy")
#: inlined: a literal index would otherwise compile one copy per observation slot
_jit_inline = nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
#: the kernel modules this one calls (see :func:`chain`)
KERNEL_DEPENDS = (_physics_kernels,)


#: Bounds of a previewed target (the stretch bounds of :data:`OBS_NAMES`' ``target``).
PREVIEW_BOUNDS = (0.0, 5.0)


def observation_space(preview_steps: int = 0, supplied: bool = False) -> spaces.Box:
    """The observation's space: :data:`OBS_NAMES`, then with a valve (``supplied``) the
    chamber pressure as a fraction of the pressure range in ``[-1, 1]``, then
    ``preview_steps`` future targets."""
    extra = np.ones(int(supplied), np.float32)
    lo = np.concatenate([OBS_LOW, -extra, np.full(preview_steps, PREVIEW_BOUNDS[0], np.float32)])
    hi = np.concatenate([OBS_HIGH, extra, np.full(preview_steps, PREVIEW_BOUNDS[1], np.float32)])
    return spaces.Box(lo, hi, dtype=np.float32)


def pressure_to_action(pressure: Any, pressure_range: tuple[float, float]) -> Any:
    """The inverse of :func:`action_to_pressure`: Pa onto ``[-1, 1]`` (not clipped)."""
    lo, hi = pressure_range
    return (pressure - lo) / (hi - lo) * 2.0 - 1.0


def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def action_to_pressure(action: Any, pressure_range: tuple[float, float]) -> Any:
    """Map actions in ``[-1, 1]`` (a float or an array) linearly onto ``[p_min, p_max]`` Pa."""
    lo, hi = pressure_range
    return lo + (action + 1.0) * 0.5 * (hi - lo)


@_jit_inline
def _put(out: np.ndarray, j: int, x: float) -> None:
    """``out[j] = x`` with NaN -> 0 and clipping to the observation bounds (inf included)."""
    if math.isnan(x):
        x = 0.0
    out[j] = min(max(x, _LOW[j]), _HIGH[j])


@_jit
def observe(
    s0: float,
    s1: float,
    s2: float,
    s3: float,
    target: float,
    w: float,
    w_safe: float,
    last_action: float,
    error_integral: float,
    out: np.ndarray,
) -> None:
    """Write one observation (see :data:`OBS_NAMES`) into ``out`` (float32, length 9)."""
    _put(out, 0, s0)
    _put(out, 1, s1)
    _put(out, 2, s2)
    _put(out, 3, s3)
    _put(out, 4, target)
    _put(out, 5, target - s0)
    _put(out, 6, w / w_safe)
    _put(out, 7, last_action)
    _put(out, 8, error_integral)


#: The task's constants, one record per environment (:func:`task_record`): the target span
#: (stretch), the control period (s), the action-rate penalty (per unit of action change),
#: ``W_safe`` (J/m^3), whether the observation is a measurement (1.0) or the state (0.0), and
#: whether the error integral restarts when the target changes (1.0, piecewise-constant
#: targets) or runs over the episode (0.0, moving references, whose target changes at every
#: step). A record built once, so that :func:`task_step` reads them by name.
TASK_DTYPE = np.dtype(
    [("span", np.float64), ("period_s", np.float64), ("action_rate_penalty", np.float64),
     ("w_safe", np.float64), ("measured", np.float64), ("integral_restarts", np.float64)]
)  # fmt: skip


def task_record(
    span: float,
    period_s: float,
    action_rate_penalty: float,
    w_safe: float,
    measured: bool = False,
    integral_restarts: bool = True,
) -> np.ndarray:
    """The :data:`TASK_DTYPE` record (an array of one) of an environment's task constants.

    :param span: the targets' span ``lam_max - lam_min`` (stretch), which scales the reward.
    :param period_s: the control period in s.
    :param action_rate_penalty: the reward's cost per unit of ``|a - a_prev|``.
    :param w_safe: the critical strain energy in J/m^3 (the observation's ``W / W_safe``).
    :param measured: the observation is a measurement (noisy or delayed stretches): its
        error, ``W / W_safe`` and error integral are computed from the measured stretches, the
        energy with the nominal material (the plant's own is unknown to the policy). Without
        it they are the state's, exactly.
    :param integral_restarts: the error integral restarts at 0 when the target changes
        (piecewise-constant targets); otherwise it runs from the reset (a moving reference).
    """
    out = np.zeros(1, dtype=TASK_DTYPE)
    out[0] = (span, period_s, action_rate_penalty, w_safe, float(measured),
              float(integral_restarts))  # fmt: skip
    return out


@_jit
def observed_energy(
    p_obs: np.ndarray, task: np.ndarray, s: np.ndarray, m: np.ndarray, w: float
) -> tuple[float, float]:
    """The ``lam_t`` and ``W`` (J/m^3) an observation is computed from: the state's own
    (``w`` = the plant's ``W`` at ``s``) or, for a measured observation, the measured ``m``'s
    with the nominal model ``p_obs``."""
    if task[0].measured == 0.0:
        return s[0] if math.isfinite(s[0]) else 0.0, w
    w_obs = strain_energy(p_obs, m[0], m[1]) if m[0] > 0.0 and m[1] > 0.0 else math.inf
    return m[0] if math.isfinite(m[0]) else 0.0, w_obs if not math.isnan(w_obs) else math.inf


@_jit
def observe_reset(
    p: np.ndarray,
    p_obs: np.ndarray,
    task: np.ndarray,
    s: np.ndarray,
    m: np.ndarray,
    target: float,
    out: np.ndarray,
) -> float:
    """Write the observation after a reset into ``out`` (see :func:`task_step` for ``p``,
    ``p_obs``, ``task``, ``s`` and ``m``); returns the plant's ``W`` at ``s`` (J/m^3)."""
    w = strain_energy(p, s[0], s[1])
    _, w_obs = observed_energy(p_obs, task, s, m, w)
    observe(m[0], m[1], m[2], m[3], target, w_obs, task[0].w_safe, 0.0, 0.0, out)
    return w


@_jit
def task_step(
    p: np.ndarray,
    p_obs: np.ndarray,
    task: np.ndarray,
    s: np.ndarray,
    ok: bool,
    m: np.ndarray,
    target: float,
    previous_target: float,
    error_integral: float,
    action: float,
    previous_action: float,
    steps_left: int,
    out: np.ndarray,
) -> tuple[float, int, float, float]:
    """Reward, termination, error integral and observation after one control step.

    :param p: the packed tube parameters (for ``W``).
    :param p_obs: the packed parameters a measured observation computes its ``W`` with (the
        nominal tube's; unread unless ``task.measured``).
    :param task: the environment's :data:`TASK_DTYPE` record (an array of one).
    :param s: the state after the control step, ``(4,)``; ``ok``: whether every physics step
        of it was physically valid.
    :param m: the observed state, ``(4,)``: ``s`` itself, or (``task.measured``) the
        measurement (delayed and noisy stretches and rates).
    :param target: this step's target ``lam_t*``; ``previous_target``: the last step's.
    :param error_integral: ``int (lam_t* - lam_t) dt`` so far (stretch * s).
    :param action: this step's action in ``[-1, 1]``; ``previous_action``: the last one.
    :param steps_left: control steps the episode would still have had.
    :param out: the observation (float32, length 9), filled here.

    The values that change every step are scalars and the state an array, because numba
    takes floats and arrays across the Python boundary far faster than records or tuples.

    * termination code: 0 none, 1 invalid state (non-finite or a stretch <= 0), 2 a stretch
      outside :data:`STRETCH_LIMITS`;
    * reward: ``-min(|lam_t - lam_t*|, 5) / span - c |a - a_prev| / 2``, and on termination
      ``-steps_left`` (the worst in-range reward for each step the episode would still have
      had, so that ending early never pays);
    * error integral: ``int (lam_t* - lam_t) dt`` since the target last changed (since the
      reset if ``task.integral_restarts`` is 0), clipped to ``+-ERROR_INTEGRAL_LIMIT``.

    Returns ``(reward, code, error_integral, W at the end in J/m^3)``.
    """
    c = task[0]
    s0, s1, s2, s3 = s[0], s[1], s[2], s[3]
    finite = math.isfinite(s0) and math.isfinite(s1) and math.isfinite(s2)
    finite = finite and math.isfinite(s3)
    code = 0
    if not (ok and finite) or s0 <= 0.0 or s1 <= 0.0:
        code = 1
    elif s0 < _SMIN or s0 > _SMAX or s1 < _SMIN or s1 > _SMAX:
        code = 2
    w = strain_energy(p, s0, s1) if code != 1 else math.inf
    if math.isnan(w):
        w = math.inf
    lam, w_obs = observed_energy(p_obs, task, s, m, w)
    if target == previous_target or c.integral_restarts == 0.0:
        acc = error_integral + (target - lam) * c.period_s
    else:
        acc = 0.0
    acc = min(max(acc, -ERROR_INTEGRAL_LIMIT), ERROR_INTEGRAL_LIMIT)
    err = abs(s0 - target)
    if math.isnan(err):
        err = 5.0
    r = -min(err, 5.0) / c.span - c.action_rate_penalty * 0.5 * abs(action - previous_action)
    if code != 0:
        r -= max(steps_left, 0)
    observe(m[0], m[1], m[2], m[3], target, w_obs, c.w_safe, action, acc, out)
    return r, code, acc, w


@_jit
def task_step_batch(
    P: np.ndarray,
    p_obs: np.ndarray,
    task: np.ndarray,
    S: np.ndarray,
    ok: np.ndarray,
    M: np.ndarray,
    target: np.ndarray,
    previous_target: np.ndarray,
    error_integral: np.ndarray,
    action: np.ndarray,
    previous_action: np.ndarray,
    steps_left: np.ndarray,
    obs: np.ndarray,
    reward: np.ndarray,
    code: np.ndarray,
    w_end: np.ndarray,
) -> None:
    """:func:`task_step` for every tube (row ``i`` of each array; ``P`` of one row is shared;
    ``p_obs`` is one tube's packed parameters, shared): fills ``obs``, ``reward``, ``code``
    and ``w_end``, and updates ``error_integral`` in place. ``obs`` may have more columns than
    :data:`OBS_SIZE`: only the first ones are written."""
    shared = P.shape[0] == 1
    p = P[0]
    for i in range(S.shape[0]):
        if not shared:
            p = P[i]
        reward[i], code[i], error_integral[i], w_end[i] = task_step(
            p, p_obs, task, S[i], ok[i], M[i], target[i], previous_target[i], error_integral[i],
            action[i], previous_action[i], steps_left[i], obs[i],
        )  # fmt: skip


#: this module's kernels (and the physics kernels they call) for the material kinds of ``P``
#: ``chain(p).task_step(...)``
chain = _physics_kernels.chain_of(__name__)
