"""Compiled kernels of the HOCBF-QP shield (numba).

Read top to bottom:

1. **Barriers**: :func:`barrier_terms` turns one barrier at a state into its value ``h``, its
   rate ``h'`` and one linear row ``a u <= b`` on the pressure ``u`` (Pa), from
   ``psi2 = h'' + (a1 + a2) h' + a1 a2 h >= 0`` (docs/model.md section 6);
   :func:`margin_rows` does it for every barrier.
2. **The QP**: :func:`project`, its closed-form solution.
3. **The sampled-data check** (docs/model.md section 7): :func:`next_margin` judges the next
   RK4 state, :func:`sampled_correction` moves the input until that state is safe.
4. **One shielded physics step**: :func:`finish_step` (everything after the QP) and
   :func:`step_once` (QP, then :func:`finish_step`).
5. **One control step of one tube**: :func:`shielded_hold`, ``n`` shielded physics steps,
   with the control step's statistics as a :data:`STATS_DTYPE` record.
6. **Many tubes**: :func:`shielded_hold_batch` and :func:`shielded_hold_batch_parallel`
   apply :func:`shielded_hold` to every row: one loop body (:func:`_shielded_hold_batch`),
   compiled by :func:`soft_tube_gym.physics.kernels.batched` for one thread and for numba's
   threads.
7. **Entry points for :class:`shields.shield.HOCBFShield`**: :func:`shield_step`,
   :func:`finish_step_rows` and :func:`run_shielded`.

A set of barriers is a float array ``B`` of shape ``(m, B_SIZE)``, one row per barrier, read
through the ``B_*`` column indices:

============  ==================================================================================
column        meaning
============  ==================================================================================
``B_KIND``    ``BARRIER_MATERIAL`` (``h = W_safe - W``) or ``BARRIER_MAX_STRETCH``
              (``h = lam_max - lam_i``)
``B_LEVEL``   material: ``W_safe`` in J/m^3; max stretch: the index ``i`` (0 = lam_t, 1 = lam_z)
``B_LAM_MAX`` max stretch: ``lam_max`` (dimensionless); unused for material
``B_ALPHA1``  ``alpha1`` in 1/s
``B_ALPHA2``  ``alpha2`` in 1/s
``B_FORM``    ``FORM_CORRECT`` or ``FORM_PAPER`` (the paper's printed constraint, missing the
              ``alpha1 h'`` term of ``psi1'``)
============  ==================================================================================
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from soft_tube_gym.physics import kernels as _physics_kernels
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics.kernels import (
    P_AT,
    P_AZ,
    P_DR,
    P_MT,
    P_MZ,
    P_WMAX,
    State,
    advance_history,
    batched,
    drift_and_gain,
    energy_grad,
    energy_grad_hess,
    pseudo_energy,
    rk4,
    softening,
    state_ok,
)

BARRIER_MATERIAL = 0
BARRIER_MAX_STRETCH = 1
FORM_CORRECT = 0
FORM_PAPER = 1
B_KIND, B_LEVEL, B_LAM_MAX, B_ALPHA1, B_ALPHA2, B_FORM = range(6)
B_SIZE = 6

#: Status flags of one shielded physics step (see :class:`shields.qp.Status`). They are bits:
#: a step can be, say, ``ACTIVE | SAMPLED_CORRECTED``, and a control step reports the OR of its
#: physics steps' flags, so that no status is ever lost.
STATUS_INACTIVE = 0
STATUS_ACTIVE = 1
STATUS_INFEASIBLE = 2
STATUS_SAMPLED_CORRECTED = 4
STATUS_SAMPLED_FAILED = 8
STATUS_INVALID_STATE = 16
STATUS_FALLBACK_NOMINAL = 32
#: The viability check moved the input towards the backup pressure: the candidate's next state
#: was in no certified viable set (its zero-pressure future leaves the safe set).
STATUS_BACKUP = 64
#: The flags that mean the safety guarantee did not hold at that step.
STATUS_FAILURE = STATUS_SAMPLED_FAILED | STATUS_INVALID_STATE
#: A state is "deep inside" when every barrier's margin ``min(h, psi1 / alpha1)`` is at least
#: this fraction of that barrier's ``h`` at rest (see :func:`deep_inside`).
DEEP_INSIDE_FRACTION = 0.5

#: The statistics of one shielded control step, one record per tube, named as the keys of
#: ``info["shield"]`` (:class:`shields.wrapper.MaterialSafetyShield`) that they become.
STATS_FIELDS = [
    ("u_safe", np.float64),  # the last physics step's applied pressure, Pa
    ("u_safe_mean", np.float64),  # mean applied pressure, Pa
    ("intervened", np.bool_),  # the shield changed the pressure at some physics step
    ("intervention_steps", np.int64),  # physics steps at which it did
    ("intervention", np.float64),  # mean |u_safe - u_nom|, Pa
    ("intervention_max", np.float64),  # largest |u_safe - u_nom|, Pa
    ("h_min", np.float64),  # smallest barrier h at the steps' states (J/m^3 if material)
    ("status", np.int64),  # the OR of the physics steps' status flags
    ("slack", np.float64),  # largest QP slack
]
STATS_DTYPE = np.dtype(STATS_FIELDS)
#: Per-tube results of the batched kernels: :data:`STATS_DTYPE` and those of
#: :data:`soft_tube_gym.physics.kernels.HOLD_DTYPE`.
BATCH_DTYPE = np.dtype(_physics_kernels.HOLD_FIELDS + STATS_FIELDS)

invalidate_if_stale(__file__, [_physics_kernels.__file__, _physics_kernels._materials.__file__])
#: the kernel modules this one calls (see :func:`chain`)
KERNEL_DEPENDS = (_physics_kernels,)

_jit = nb.njit(cache=True, nogil=True, error_model="numpy")
_jit_inline = nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")


class Bounds(NamedTuple):
    """What a shielded physics step needs besides the state: the pressure bounds ``lo``,
    ``hi`` (Pa), the physics step ``dt`` (s), whether the sampled-data check runs, and the
    viable set it certifies (:mod:`shields.viability`): the terminal level ``level`` of the
    backup energy ``V`` (J/m^3; ``inf`` turns the viability check off) and the backup
    rollout's horizon in physics steps."""

    lo: float
    hi: float
    dt: float
    sampled: bool
    level: float
    horizon: int


#: :class:`Bounds` as a one-record array, the form in which Python passes them (numba passes
#: arrays across the Python boundary far faster than named tuples); see :func:`bounds_record`.
BOUNDS_DTYPE = np.dtype(
    [
        ("lo", np.float64),
        ("hi", np.float64),
        ("dt", np.float64),
        ("sampled", np.bool_),
        ("level", np.float64),
        ("horizon", np.int64),
    ]
)


def bounds_record(
    lo: float,
    hi: float,
    dt: float,
    sampled: bool,
    level: float = math.inf,
    horizon_s: float = 0.0,
) -> np.ndarray:
    """The :data:`BOUNDS_DTYPE` array ``(1,)`` of pressure bounds (Pa), physics step (s),
    sampled-data switch and viable set (terminal level of ``V`` in J/m^3, backup horizon in
    s; see :class:`shields.viability.ViableSet`), for :func:`shielded_hold_state` and the
    batch kernels. The defaults (``level = inf``) turn the viability check off."""
    rec = np.zeros(1, dtype=BOUNDS_DTYPE)
    horizon = max(1, math.ceil(horizon_s / dt)) if math.isfinite(level) else 0
    rec[0] = (lo, hi, dt, sampled, level, horizon)
    return rec


class Rows(NamedTuple):
    """The QP's rows ``a[i] u <= b[i]``, one per barrier, at one state (work arrays)."""

    a: np.ndarray
    b: np.ndarray


class Margins(NamedTuple):
    """The barriers at one state: the smallest ``h``, the smallest sampled-data margin
    ``min(h, psi1 / alpha1)``, and the strain energy ``W`` (J/m^3)."""

    h_min: float
    margin: float
    w: float


class QPResult(NamedTuple):
    """The QP's answer: the input ``u`` (Pa), its status flag and the largest row slack."""

    u: float
    status: int
    slack: float


class Step(NamedTuple):
    """One shielded physics step: the next state, the applied input and its flags, and the
    barriers at the next state (whose rows were written to the ``rows_next`` work arrays)."""

    state: State
    u: float
    status: int
    slack: float
    next: Margins


# --- 1. barriers -------------------------------------------------------------------------------


@_jit_inline
def barrier_terms(
    p: np.ndarray, B: np.ndarray, j: int, s: State
) -> tuple[float, float, float, float, float]:
    """``(h, h', a, b, W)`` of barrier ``j`` at the state ``s``: its value, rate, row
    ``a u <= b``, and the strain energy ``W`` (J/m^3) at the state (the same for every
    barrier)."""
    lt, lz, dlt, dlz = s
    a1 = B[j, B_ALPHA1]
    a2 = B[j, B_ALPHA2]
    if B[j, B_KIND] == BARRIER_MAX_STRETCH:
        w, gt, gz = energy_grad(p, lt, lz)
        e = softening(p, w)  # a damaged tube's elastic stress (1 without damage)
        f_t, f_z, g_t, g_z = drift_and_gain(p, s, e * gt, e * gz)
        if B[j, B_LEVEL] == 0.0:
            lam, dlam, f, g = lt, dlt, f_t, g_t
        else:
            lam, dlam, f, g = lz, dlz, f_z, g_z
        h = B[j, B_LAM_MAX] - lam
        hd = -dlam
        # h'' = -lam'' = -f - g u
        lf2 = -f
        lglf = -g
    else:
        w, gt, gz, htt, htz, hzz = energy_grad_hess(p, lt, lz)
        # the barrier is on the virgin W; the drift has the (damaged) tube's softened stress
        e = softening(p, w)
        f_t, f_z, g_t, g_z = drift_and_gain(p, s, e * gt, e * gz)
        h = B[j, B_LEVEL] - w
        hd = -(gt * dlt + gz * dlz)
        # h'' = -(lam' H lam' + grad W . lam''), lam'' = f + g u
        quad = dlt * (htt * dlt + htz * dlz) + dlz * (htz * dlt + hzz * dlz)
        lf2 = -quad - (gt * f_t + gz * f_z)
        lglf = -(gt * g_t + gz * g_z)
    # psi2 = lf2 + lglf u + K >= 0   <=>   (-lglf) u <= lf2 + K
    if B[j, B_FORM] == FORM_PAPER:
        k = a2 * (hd + a1 * h)
    else:
        k = (a1 + a2) * hd + a1 * a2 * h
    return h, hd, -lglf, lf2 + k, w


@_jit_inline
def barrier_margin(h: float, hd: float, a1: float) -> float:
    """``min(h, psi1 / alpha1) = min(h, h + h' / alpha1)``, or ``-inf`` if either is NaN.

    Written out because ``min()`` drops a NaN (``min(5.0, nan)`` is ``5.0``): a NaN is a
    failure, never a margin.
    """
    if math.isnan(h) or math.isnan(hd):
        return -math.inf
    return min(h, h + hd / a1)


@_jit_inline
def margin_rows(p: np.ndarray, B: np.ndarray, s: State, rows: Rows) -> Margins:
    """Write every barrier's row at the state ``s`` into ``rows``; return its :class:`Margins`.

    One evaluation serves twice: as the sampled-data margin of a candidate next state and, once
    that state is taken, as the QP rows of the following physics step. At a state that is not
    physically valid (see :func:`next_margin`), or where a barrier or its rate is not finite,
    ``h_min`` is NaN and the margin ``-inf`` (every step from such a state is then flagged
    ``INVALID_STATE`` when its own next state is invalid too, as it normally is).
    """
    h_min = math.inf
    worst = math.inf
    w = math.nan
    # not finite if a state entry or any h' is not, or any h is NaN (min() would drop a NaN)
    probe = s.lt + s.lz + s.dlt + s.dlz
    for i in range(B.shape[0]):
        h, hd, ai, bi, w = barrier_terms(p, B, i, s)
        rows.a[i] = ai
        rows.b[i] = bi
        probe += hd + (0.0 * h)
        h_min = min(h_min, h)
        worst = min(worst, h, h + hd / B[i, B_ALPHA1])
    if not (math.isfinite(probe) and s.lt > 0.0 and s.lz > 0.0):
        return Margins(math.nan, -math.inf, w)
    if not math.isfinite(worst):
        worst = -math.inf
    return Margins(h_min, worst, w)


@_jit_inline
def rest_value(B: np.ndarray, i: int) -> float:
    """Barrier ``i``'s ``h`` at rest (``lam = 1``, where every strain energy here is 0)."""
    if B[i, B_KIND] == BARRIER_MAX_STRETCH:
        return B[i, B_LAM_MAX] - 1.0
    return B[i, B_LEVEL]


# --- 2. the QP -----------------------------------------------------------------------------------


@_jit_inline
def project(a: np.ndarray, b: np.ndarray, m: int, u_nom: float, lo: float, hi: float) -> QPResult:
    """Closed-form solution of ``min 1/2 (u - u_nom)^2`` s.t. ``a_i u <= b_i``, ``lo <= u <= hi``.

    When the rows and bounds conflict, or a row's coefficient vanishes with a negative
    right-hand side, the returned ``u`` is the bounded input that minimises the largest
    violation (measured in Pa along each row), the status is ``STATUS_INFEASIBLE`` and
    ``slack`` is the largest remaining violation ``max(a_i u - b_i)``. A NaN ``u_nom`` never
    reaches the plant: it is replaced by zero pressure (clipped to the bounds), projected as
    usual, and reported ``STATUS_INFEASIBLE`` with infinite slack.
    """
    nan_input = math.isnan(u_nom)
    if nan_input:
        u_nom = min(max(0.0, lo), hi)
    low = -math.inf
    up = math.inf
    dead = 0.0  # violation of rows whose coefficient vanished: u cannot change it
    for i in range(m):
        ai = a[i]
        bi = b[i]
        if not (math.isfinite(ai) and math.isfinite(bi)):
            dead = math.inf  # a non-finite row (invalid state): never passes silently
            continue
        c = bi / ai if ai != 0.0 else math.nan
        if not math.isfinite(c):  # the coefficient vanished: u cannot change this row
            if bi < 0.0:
                dead = max(dead, -bi)
            continue
        if ai > 0.0:
            up = min(up, c)
        else:
            low = max(low, c)
    feasible = dead == 0.0
    if low > up:  # rows conflict with each other: split the difference
        feasible = False
        u = 0.5 * (low + up)
    else:
        u = min(max(u_nom, low), up)
    if u < lo or u > hi:
        # clipping to the bounds keeps every row only if the two intervals meet
        if max(low, lo) > min(up, hi):
            feasible = False
        u = min(max(u, lo), hi)
    if nan_input:
        feasible = False
        dead = math.inf
    slack = dead
    for i in range(m):
        if math.isfinite(a[i]) and math.isfinite(b[i]):
            slack = max(slack, a[i] * u - b[i])
    if not feasible:
        return QPResult(u, STATUS_INFEASIBLE, slack)
    if u != u_nom:
        return QPResult(u, STATUS_ACTIVE, 0.0)
    return QPResult(u, STATUS_INACTIVE, 0.0)


# --- 3. the sampled-data check ---------------------------------------------------------------


@_jit
def next_margin(p: np.ndarray, B: np.ndarray, s: State, u: float, dt: float) -> float:
    """Smallest of ``h`` and ``psi1 / alpha1`` over all barriers at the next RK4 state.

    ``-inf`` when that state is not physically valid (a stretch ``<= 0`` or a non-finite value:
    the strain energy depends on squares of the stretches, so a step across ``lam = 0`` lands
    on a mirror state with finite ``W`` that must never count as safe) or any margin is NaN.
    """
    nxt = rk4(p, s, u, dt)
    if not state_ok(nxt):
        return -math.inf
    worst = math.inf
    for i in range(B.shape[0]):
        h, hd, _, _, _ = barrier_terms(p, B, i, nxt)
        worst = min(worst, barrier_margin(h, hd, B[i, B_ALPHA1]))
    if not math.isfinite(worst):
        return -math.inf
    return worst


@_jit
def _shrink_to_boundary(
    p: np.ndarray,
    B: np.ndarray,
    s: State,
    safe: tuple[float, float],
    bad: tuple[float, float],
    bounds: Bounds,
    viability: bool,
    inward: float,
    tol_margin: float,
    tol_u: float,
    iterations: int,
) -> float:
    """Shrink the bracket between ``safe = (u, margin >= 0)`` and ``bad = (u, margin < 0)``
    towards the boundary: secant steps from the safe end (aimed ``inward`` of the way, slightly
    inside the safe side), bisection as the safeguard. The one search of both corrections: the
    margin is the next state's (:func:`next_margin`) or, with ``viability``, its viability
    (:func:`input_viability`). Stops when a safe input's margin is at most ``tol_margin``, the
    bracket is at most ``tol_u`` (Pa) wide, or after ``iterations``. Returns a safe input (the
    safe end is only ever replaced by a safe one)."""
    safe_u, safe_m = safe
    bad_u, bad_m = bad
    for _ in range(iterations):
        if abs(bad_u - safe_u) <= tol_u:
            break
        cand = math.nan
        if math.isfinite(bad_m) and safe_m - bad_m > 0.0:
            cand = safe_u + (bad_u - safe_u) * safe_m / (safe_m - bad_m)
            cand = safe_u + inward * (cand - safe_u)
        if not (min(safe_u, bad_u) < cand < max(safe_u, bad_u)):
            cand = 0.5 * (safe_u + bad_u)
        if viability:
            mc = input_viability(p, B, s, cand, bounds)
        else:
            mc = next_margin(p, B, s, cand, bounds.dt)
        if mc >= 0.0:
            safe_u, safe_m = cand, mc
            if mc <= tol_margin:
                break
        else:
            bad_u, bad_m = cand, mc
    return safe_u


@_jit_inline
def _bisect_to_boundary(
    p: np.ndarray,
    B: np.ndarray,
    s: State,
    safe: tuple[float, float],
    bad: tuple[float, float],
    bounds: Bounds,
    scale: float,
) -> float:
    """The sampled-data correction's :func:`_shrink_to_boundary`: to within ~1e-3 J/m^3 of the
    next state's boundary, or a bracket of ``1e-12 scale`` (Pa)."""
    tol_margin = 1e-7 * (abs(B[0, B_LEVEL]) + 1.0)
    return _shrink_to_boundary(
        p, B, s, safe, bad, bounds, False, 0.999999, tol_margin, 1e-12 * scale, 60
    )


@_jit
def _scan_correction(
    p: np.ndarray, B: np.ndarray, s: State, u: float, m0: float, bounds: Bounds
) -> tuple[float, bool]:
    """The robust search, used when the fast one of :func:`sampled_correction` fails.

    Evaluates the next-state margin at offsets ``u -+ d`` growing geometrically (ratio 2, from
    ``1e-6 max(|u|, 1 kPa)`` up to the bounds, or to ``1e3 max(|u|, 1 kPa)`` without bounds)
    and at the anchors ``0 Pa``, ``lo`` and ``hi`` (clipped to the bounds), so that a safe
    window far from ``u`` (a huge nominal pressure) is not stepped over. The safe candidate
    nearest ``u`` is refined towards ``u`` by bisection against the nearest unsafe point
    between them. Returns ``(u, ok)``; without any safe candidate, the one with the largest
    margin and ``False``.
    """
    lo, hi, dt = bounds.lo, bounds.hi, bounds.dt
    scale = max(abs(u), 1000.0)
    reach_dn = u - lo if math.isfinite(lo) else 1e3 * scale
    reach_up = hi - u if math.isfinite(hi) else 1e3 * scale
    best_u, best_m = u, m0
    near_u, near_m, near_d = math.nan, -math.inf, math.inf
    d = 1e-6 * scale
    for _ in range(80):
        for sign in (-1.0, 1.0):
            reach = reach_dn if sign < 0.0 else reach_up
            if reach <= 0.0:
                continue
            c = u + sign * min(d, reach)
            mc = next_margin(p, B, s, c, dt)
            if mc > best_m:
                best_u, best_m = c, mc
            if mc >= 0.0 and abs(c - u) < near_d:
                near_u, near_m, near_d = c, mc, abs(c - u)
        if near_d < math.inf or d >= max(reach_dn, reach_up):
            break
        d *= 2.0
    if not near_d < math.inf:
        for c in (0.0, lo, hi):
            c = min(max(c, lo), hi)
            if not math.isfinite(c):
                continue
            mc = next_margin(p, B, s, c, dt)
            if mc > best_m:
                best_u, best_m = c, mc
            if mc >= 0.0 and abs(c - u) < near_d:
                near_u, near_m, near_d = c, mc, abs(c - u)
    if not near_d < math.inf:
        return min(max(best_u, lo), hi), False
    # bisect [safe candidate, u] (far from affine here: secant steps would creep) down to
    # 1e-3 of the pressure scale, then let the secant polish the last digits
    safe_u, safe_m, bad_u, bad_m = near_u, near_m, u, m0
    for _ in range(200):
        if abs(bad_u - safe_u) <= 1e-3 * max(abs(safe_u), 1000.0):
            break
        mid = 0.5 * (safe_u + bad_u)
        mm = next_margin(p, B, s, mid, dt)
        if mm >= 0.0:
            safe_u, safe_m = mid, mm
        else:
            bad_u, bad_m = mid, mm
    safe_u = _bisect_to_boundary(p, B, s, (safe_u, safe_m), (bad_u, bad_m), bounds, scale)
    return min(max(safe_u, lo), hi), True


@_jit
def sampled_correction(
    p: np.ndarray, B: np.ndarray, s: State, u: float, bounds: Bounds
) -> tuple[float, bool]:
    """Move ``u`` (one-dimensional search) until the next RK4 state is in ``C1 ∩ C2``.

    The QP enforces the continuous-time condition at the sample; with the input held over
    ``dt`` the next state can still leave ``C1 ∩ C2`` by ``O(dt^3)``. The next state is
    nearly affine in ``u``, so a secant iteration on ``margin(u)`` (see :func:`next_margin`),
    safeguarded by bisection, finds the input nearest the QP's answer whose next state is
    safe. The search goes towards the side on which the margin grows: lower pressure on the
    stretched side of the safe set, higher pressure on the compressed side (``lam < 1``, where
    ``W`` grows as the pressure falls). If that fast search finds no safe input (the margin is
    far from affine, e.g. for nominal pressures of MPa), :func:`_scan_correction` searches
    both sides robustly. Returns ``(u, ok)``; ``ok`` is false when no admissible input keeps
    the next state safe (then the admissible input with the largest margin found is returned).
    """
    lo, hi, dt = bounds.lo, bounds.hi, bounds.dt
    m0 = next_margin(p, B, s, u, dt)
    if m0 >= 0.0:
        return u, True
    scale = max(abs(u), 1.0)
    step = 1e-3 * max(abs(u), 1000.0)
    # the side on which the margin grows (lower pressure unless raising it helps more)
    m_dn = next_margin(p, B, s, max(u - step, lo), dt) if u > lo else -math.inf
    m_up = next_margin(p, B, s, min(u + step, hi), dt) if u < hi else -math.inf
    sign = -1.0 if m_dn >= m_up else 1.0
    # the margin is nearly affine in u: jump to 1.5x the linear estimate of its root first
    gain = ((m_dn if sign < 0.0 else m_up) - m0) / step
    if gain > 0.0 and math.isfinite(gain):
        step = max(step, 1.5 * (-m0) / gain)
    # then expand towards that side until the next state is safe (or the bound is hit)
    lower = u
    m_low = m0
    for _ in range(40):
        lower = min(max(u + sign * step, lo), hi)
        m_low = next_margin(p, B, s, lower, dt)
        if m_low >= 0.0 or lower <= lo or lower >= hi:
            break
        step *= 4.0
    if not m_low >= 0.0:
        return _scan_correction(p, B, s, u, m0, bounds)
    # bracket [lower (safe), u (unsafe)]
    safe_u = _bisect_to_boundary(p, B, s, (lower, m_low), (u, m0), bounds, scale)
    return min(max(safe_u, lo), hi), True


# --- 3b. the viability check: a safe set that the bounded actuator can hold ------------------


@_jit_inline
def backup_pressure(bounds: Bounds) -> float:
    """The backup input: zero pressure (Pa), which the wrappers and :class:`HOCBFShield`
    require inside the bounds (clipped here only so that a record built by hand stays
    admissible)."""
    return min(max(0.0, bounds.lo), bounds.hi)


@_jit_inline
def backup_energy(p: np.ndarray, s: State, w: float) -> float:
    """The backup's Lyapunov function ``V = W + sum_i m_i dlam_i^2 / (2 lam_i)`` (J/m^3) at the
    state ``s`` whose strain energy is ``w``, with ``m_i = M_i / A_i`` (kg/m); under zero
    pressure ``V`` does not grow where every ``dlam_i > -2 eta lam_i / m_i`` (docs/model.md
    section 9). For a damaged tube ``W`` is the pseudo-elastic energy
    (:func:`~soft_tube_gym.physics.kernels.pseudo_energy`), the softened stress's potential,
    which is at least the virgin ``w`` (section 14)."""
    kin_t = p[P_MT] / p[P_AT] * s.dlt * s.dlt / s.lt
    kin_z = p[P_MZ] / p[P_AZ] * s.dlz * s.dlz / s.lz
    return pseudo_energy(p, w) + 0.5 * (kin_t + kin_z)


@_jit_inline
def in_terminal(p: np.ndarray, s: State, w: float, level: float) -> bool:
    """Whether the state ``s`` (virgin energy ``w``, J/m^3) is in the backup's terminal set,
    where zero pressure keeps the tube safe for ever: ``V <= level`` (:func:`backup_energy`).

    A damaged tube's ``V`` holds the pseudo-energy, which at rest is ``phi > 0``: with a
    history far past ``W_safe`` it exceeds every level, and no rollout would ever end. With a
    history at or above the level, the energy above rest, ``V' = V - W_p(rest)``, is used as
    well: it does not grow under zero pressure while the history does not, it bounds the
    virgin energy as ``eta_s(rest) W0 <= V'``, and so ``V' <= eta_s(rest) level`` keeps
    ``W0 <= level <= W_max``: the history never grows there, and the set is kept
    (docs/model.md section 14)."""
    v = backup_energy(p, s, w)
    if v <= level:
        return True
    if p[P_DR] == 0.0 or p[P_WMAX] < level:
        return False
    return v - pseudo_energy(p, 0.0) <= softening(p, 0.0) * level


#: The viability check's allowance for round-off, as a fraction of each barrier's value at
#: rest: a state counts as viable only with ``h >= VIABILITY_ROUNDOFF * h_rest`` along its
#: rollout, so that another correct evaluation of ``W`` (NumPy's, say, which differs from the
#: kernels' in the last digits) never finds it over the limit.
VIABILITY_ROUNDOFF = 1e-9


@_jit_inline
def barrier_values(p: np.ndarray, B: np.ndarray, s: State) -> tuple[float, float]:
    """``(smallest h over the barriers, W)`` at the state ``s``, without rates or rows, each
    ``h`` less its round-off allowance (:data:`VIABILITY_ROUNDOFF`); the smallest ``h`` is NaN
    if any barrier's is."""
    w = energy_grad(p, s.lt, s.lz)[0]
    h_min = math.inf
    for i in range(B.shape[0]):
        if B[i, B_KIND] == BARRIER_MAX_STRETCH:
            lam = s.lt if B[i, B_LEVEL] == 0.0 else s.lz
            h = B[i, B_LAM_MAX] - lam - VIABILITY_ROUNDOFF * (B[i, B_LAM_MAX] - 1.0)
        else:
            h = B[i, B_LEVEL] * (1.0 - VIABILITY_ROUNDOFF) - w
        if math.isnan(h):
            return math.nan, w
        h_min = min(h_min, h)
    return h_min, w


@_jit
def backup_margin(p: np.ndarray, B: np.ndarray, s: State, bounds: Bounds) -> float:
    """The viability margin of the state ``s``: the smallest barrier value along the backup
    rollout from ``s`` (zero pressure held, the same RK4 step as the plant's), from ``s`` up to
    the first state of the terminal set ``V <= bounds.level`` (:func:`in_terminal`).

    ``>= 0``: ``s`` is in the certified viable set (every state of the rollout is safe, and
    it ends where the backup keeps the tube safe for ever). Negative: the rollout leaves the
    safe set (the value is its deepest point, for the search; the rollout stops once past
    it). ``-inf``: a state of the rollout is not physically valid, or the terminal set is not
    reached within ``bounds.horizon`` physics steps.
    """
    u_b = backup_pressure(bounds)
    level = bounds.level
    worst = math.inf
    damaged = p[P_DR] != 0.0
    if damaged:
        p = p.copy()  # the rollout's own history: it grows along the rollout as the plant's
    for _ in range(bounds.horizon + 1):
        if not state_ok(s):
            return -math.inf
        h, w = barrier_values(p, B, s)
        if not h > -math.inf:  # NaN or -inf: not a margin
            return -math.inf
        if h < worst:
            worst = h
        elif worst < 0.0:
            return worst  # past the deepest point of the violation
        if damaged:
            advance_history(p, w)
        if in_terminal(p, s, w, level):
            return worst
        s = rk4(p, s, u_b, bounds.dt)
    return -math.inf


@_jit
def input_viability(p: np.ndarray, B: np.ndarray, s: State, u: float, bounds: Bounds) -> float:
    """:func:`backup_margin` of the next state from ``s`` under the input ``u`` (Pa)."""
    return backup_margin(p, B, rk4(p, s, u, bounds.dt), bounds)


@_jit_inline
def _refine_viable(
    p: np.ndarray,
    B: np.ndarray,
    s: State,
    safe: tuple[float, float],
    bad: tuple[float, float],
    bounds: Bounds,
) -> float:
    """The viability correction's :func:`_shrink_to_boundary`: to within ``1e-6`` of the
    smallest barrier value at rest, or a bracket of ``1e-9`` of the inputs' scale (Pa);
    returns a viable input."""
    tol_margin = math.inf
    for i in range(B.shape[0]):
        tol_margin = min(tol_margin, 1e-6 * abs(rest_value(B, i)))
    scale = max(abs(safe[0]), abs(bad[0]), 1000.0)
    return _shrink_to_boundary(
        p, B, s, safe, bad, bounds, True, 0.999, tol_margin, 1e-9 * scale, 40
    )


@_jit
def _scan_viable(
    p: np.ndarray, B: np.ndarray, s: State, u: float, m_u: float, bounds: Bounds
) -> tuple[float, bool]:
    """Search the whole admissible range for a viable input when the backup's own is not (the
    state is outside the certified set: a start outside it, or a plant unlike the model).

    Evaluates 257 evenly spaced inputs over finite bounds (with infinite ones, offsets from
    ``u`` and from 0 growing geometrically up to 1e9 Pa), takes the viable one nearest ``u``
    and refines it towards ``u``. Returns ``(u, ok)``; with no viable input, the one of largest
    viability margin and ``False``.
    """
    lo, hi = bounds.lo, bounds.hi
    best_u, best_m = u, m_u
    near_u, near_m, near_d = math.nan, -math.inf, math.inf
    n = 257
    for k in range(2 * n):
        if math.isfinite(lo) and math.isfinite(hi):
            if k >= n:
                break
            c = lo + (hi - lo) * k / (n - 1)
        else:
            mag = 1e-3 * 2.0 ** (k // 4)  # up to ~1e35: cut at 1e9 Pa below
            if mag > 1e9:
                break
            c = (u if k % 2 == 0 else 0.0) + (mag if (k // 2) % 2 == 0 else -mag)
            c = min(max(c, lo), hi)
        mc = input_viability(p, B, s, c, bounds)
        if mc > best_m:
            best_u, best_m = c, mc
        if mc >= 0.0 and abs(c - u) < near_d:
            near_u, near_m, near_d = c, mc, abs(c - u)
    if not near_d < math.inf:
        return best_u, False
    return _refine_viable(p, B, s, (near_u, near_m), (u, m_u), bounds), True


@_jit
def backup_correction(
    p: np.ndarray, B: np.ndarray, s: State, u: float, m_u: float, bounds: Bounds
) -> tuple[float, bool]:
    """Move ``u`` (Pa), whose next state has viability margin ``m_u < 0``, to a viable input.

    If the state ``s`` is itself in the certified viable set, the backup input (zero
    pressure) is viable, exactly: its next state is the second state of the rollout that
    certified ``s``. The search then brackets between the two and returns the viable input
    it converged to nearest ``u`` along that bracket, always ``ok``. Otherwise
    :func:`_scan_viable` searches the whole range. Returns ``(u, ok)``.
    """
    ub = backup_pressure(bounds)
    mb = input_viability(p, B, s, ub, bounds)
    if mb >= 0.0:
        return _refine_viable(p, B, s, (ub, mb), (u, m_u), bounds), True
    return _scan_viable(p, B, s, u, m_u, bounds)


# --- 4. one shielded physics step ------------------------------------------------------------


@_jit
def deep_inside(p: np.ndarray, B: np.ndarray, s: State) -> bool:
    """Whether every barrier's margin ``min(h, psi1 / alpha1)`` at the state is at least
    :data:`DEEP_INSIDE_FRACTION` of its ``h`` at rest (``[1, 1, 0, 0]``, which must be > 0)."""
    if not state_ok(s):
        return False
    for i in range(B.shape[0]):
        h, hd, _, _, _ = barrier_terms(p, B, i, s)
        h0 = rest_value(B, i)
        if not (h0 > 0.0 and barrier_margin(h, hd, B[i, B_ALPHA1]) >= DEEP_INSIDE_FRACTION * h0):
            return False
    return True


@_jit_inline
def maybe_deep_inside(B: np.ndarray, margin: float) -> bool:
    """A cheap necessary condition of :func:`deep_inside` from the smallest margin over the
    barriers (known from the rows' evaluation): it must reach the fraction of the smallest
    ``h`` at rest."""
    h0 = math.inf
    for i in range(B.shape[0]):
        h0 = min(h0, rest_value(B, i))
    return h0 > 0.0 and margin >= DEEP_INSIDE_FRACTION * h0


@_jit
def nominal_fallback(
    p: np.ndarray, B: np.ndarray, s: State, un: float, dt: float
) -> tuple[bool, float]:
    """Whether the state and the next state under the (clipped) nominal input ``un`` are both
    :func:`deep_inside`, and the rows' violation at ``un`` (``max(a_i un - b_i, 0)``, the
    rows recomputed here). Out of line, and given no row arrays: it runs rarely, and either
    would slow every shielded step (measured: about 25 %)."""
    if not deep_inside(p, B, s):
        return False, 0.0
    if not deep_inside(p, B, rk4(p, s, un, dt)):
        return False, 0.0
    slack = 0.0
    for i in range(B.shape[0]):
        _, _, ai, bi, _ = barrier_terms(p, B, i, s)
        slack = max(slack, ai * un - bi)
    return True, slack


@_jit
def step_and_rows(
    p_step: np.ndarray, p_rows: np.ndarray, B: np.ndarray, s: State, u: float, dt: float, rows: Rows
) -> tuple[State, Margins]:
    """One RK4 step with ``p_step``, then :func:`margin_rows` there with ``p_rows``; out of
    line, for the paths of :func:`finish_step` that run rarely (inlined, every copy would
    slow the common path)."""
    nxt = rk4(p_step, s, u, dt)
    return nxt, margin_rows(p_rows, B, nxt, rows)


@_jit_inline
def finish_step(
    p_plant: np.ndarray,
    p_model: np.ndarray,
    same_model: bool,
    B: np.ndarray,
    s: State,
    margin: float,
    u_nom: float,
    qp: QPResult,
    bounds: Bounds,
    rows_next: Rows,
) -> Step:
    """Everything of a shielded physics step from the state ``s`` after the QP answered
    ``qp``; ``margin`` is the state's ``min(h, psi1 / alpha1)`` (from :func:`margin_rows`).

    1. Deep inside the safe set (with ``bounds.sampled``): if the QP changed the nominal input
       (beyond clipping it to the bounds) while the state is :func:`deep_inside`, the nominal
       input, clipped, is applied instead when its next state is deep inside too
       (``FALLBACK_NOMINAL``; ``slack`` is the rows' violation there). The HOCBF rows are
       sufficient conditions, and far from the boundary they can demand what safety does not
       need: near rest the input's effect on ``h''`` vanishes with ``dW/dlam`` (loss of
       control authority: with small gains the rows ask for unbounded pressures), and with
       gains near ``1 / dt`` the sampled QP over-reacts to the rate terms and can launch the
       tube towards the boundary. Both leave the next state in ``C1 ∩ C2``, so the
       sampled-data guarantee is unchanged; near the boundary (where the paper's shield
       acts: margins below 2 % of ``W_safe``) the QP is untouched.
    2. Integrates the shield's model one RK4 step and evaluates the barriers at that next
       state (filling ``rows_next``); only if the sampled-data margin there is negative runs
       :func:`sampled_correction`.
    3. With a plant different from the model, integrates the plant with the chosen input.
    4. Flags ``INVALID_STATE`` if the next state is not physically valid.

    When the plant is the model (``same_model``), the model's next state is the plant's, so
    each physics step costs one RK4 step and one barrier evaluation. The returned
    :class:`Step`'s ``next.w`` is the model's ``W`` at the next state.
    """
    u, status, slack = qp
    dt = bounds.dt
    un = min(max(u_nom, bounds.lo), bounds.hi)
    if (
        bounds.sampled
        and status != STATUS_INACTIVE
        and u != un
        and maybe_deep_inside(B, margin)
        and not math.isnan(u_nom)
    ):
        applies, fallback_slack = nominal_fallback(p_model, B, s, un, dt)
        if applies:
            u = un
            status = STATUS_FALLBACK_NOMINAL
            slack = fallback_slack
    nxt = rk4(p_model, s, u, dt)
    there = margin_rows(p_model, B, nxt, rows_next)
    if bounds.sampled and there.margin < 0.0:
        uc, ok = sampled_correction(p_model, B, s, u, bounds)
        if not ok:
            # no bounded input keeps C1 ∩ C2: the QP's input stays, and the viability check
            # below decides (the largest-margin input the search found can lie far away)
            status |= STATUS_INFEASIBLE
        elif uc != u:
            status |= STATUS_SAMPLED_CORRECTED
            u = uc
            nxt, there = step_and_rows(p_model, p_model, B, s, u, dt, rows_next)
    if bounds.sampled and not (
        there.h_min >= 0.0 and in_terminal(p_model, nxt, there.w, bounds.level)
    ):
        vm = backup_margin(p_model, B, nxt, bounds)
        if not vm >= 0.0:
            uc, ok = backup_correction(p_model, B, s, u, vm, bounds)
            if not ok:
                status |= STATUS_SAMPLED_FAILED
            if uc != u:
                status |= STATUS_BACKUP
                u = uc
                nxt, there = step_and_rows(p_model, p_model, B, s, u, dt, rows_next)
    if not same_model:
        nxt, there = step_and_rows(p_plant, p_model, B, s, u, dt, rows_next)
    if math.isnan(there.h_min):  # margin_rows: the next state is not physically valid
        status |= STATUS_INVALID_STATE
    return Step(nxt, u, status, slack, there)


@_jit_inline
def step_once(
    p_plant: np.ndarray,
    p_model: np.ndarray,
    same_model: bool,
    B: np.ndarray,
    s: State,
    here: Rows,
    margin: float,
    u_nom: float,
    bounds: Bounds,
    rows_next: Rows,
) -> Step:
    """One shielded physics step from the state ``s``, given its rows ``here`` and its margin:
    the closed-form projection of ``u_nom``, then :func:`finish_step`."""
    qp = project(here.a, here.b, B.shape[0], u_nom, bounds.lo, bounds.hi)
    return finish_step(p_plant, p_model, same_model, B, s, margin, u_nom, qp, bounds, rows_next)


# --- 5. one control step of one tube ---------------------------------------------------------


@_jit
def shielded_hold(
    p_plant: np.ndarray,
    p_model: np.ndarray,
    B: np.ndarray,
    s: State,
    u_nom: float,
    bounds: Bounds,
    n: int,
    w_safe: float,
    work: np.ndarray,
    stats,
) -> tuple[State, float, int, bool]:
    """``n`` physics steps of the plant, the pressure projected by the shield at every one.

    The shield's rows use ``p_model`` (its model of the plant); the plant is integrated with
    ``p_plant``. A damaged model's history ``p_model[P_WMAX]`` is advanced in place to the
    largest model ``W`` at the hold's states (the shield sees them: the history is the
    shield's own state, and when the model is the plant's own vector, the value its caller
    advances the plant's to). Returns ``(state, max plant W over the new states (J/m^3),
    number of new states with plant W > w_safe, ok)`` like
    :func:`soft_tube_gym.physics.kernels.hold`, and
    fills the :data:`STATS_DTYPE` fields of the :data:`BATCH_DTYPE` record ``stats`` (the one
    record type of both forms: each would compile its own copy of this function). ``work``
    ``(4, len(B))`` holds the QP rows at the current and the next state (given, not allocated
    here: an allocation per call costs about 4 % of a batched control step).
    """
    # True unless the arrays differ; typed bool from the start (a literal True would compile a
    # second step_once and finish_step)
    same = p_plant.shape[0] == p_model.shape[0]
    for i in range(p_plant.shape[0]):
        if p_plant[i] != p_model[i]:
            same = False
    # a damaged tube's history grows after every physics step: the plant's in a copy (its
    # caller advances its own from the returned w_max), the model's written back to p_model
    model_row = p_model
    damaged_plant = p_plant[P_DR] != 0.0
    damaged_model = p_model[P_DR] != 0.0
    if damaged_plant:
        p_plant = p_plant.copy()
    if damaged_model:
        p_model = p_model.copy()
    here = Rows(work[0], work[1])
    there = Rows(work[2], work[3])
    w_max = -math.inf
    n_unsafe = 0
    u_sum = 0.0
    dev_sum = 0.0
    dev = 0.0
    n_act = 0
    flags = 0
    slack_max = 0.0
    h_min, margin, _ = margin_rows(p_model, B, s, here)
    u = u_nom
    k_done = 0
    valid = True
    for _ in range(n):
        r = step_once(p_plant, p_model, same, B, s, here, margin, u_nom, bounds, there)
        here, there = there, here  # the next state's rows are the next step's QP rows
        s, u, margin = r.state, r.u, r.next.margin
        d = abs(u - u_nom)
        if d > 0.0:
            n_act += 1
            dev = max(dev, d)
        dev_sum += d
        flags |= r.status
        slack_max = max(slack_max, r.slack)
        u_sum += u
        k_done += 1
        valid = state_ok(s)
        if not valid:
            w_max = math.inf
            n_unsafe += 1
            break
        h = r.next.h_min
        if not h >= h_min:  # NaN-safe: a NaN h is kept, never dropped by min()
            h_min = h if not math.isnan(h_min) else h_min
        # with a matched model, the barrier evaluation already gave the plant's W
        w = r.next.w if same else energy_grad(p_plant, s.lt, s.lz)[0]
        w_max = max(w_max, w)
        if w > w_safe:
            n_unsafe += 1
        if damaged_plant:
            advance_history(p_plant, w)
        if damaged_model:
            advance_history(p_model, r.next.w)  # the model's W at the new state
    if damaged_model:
        model_row[P_WMAX] = p_model[P_WMAX]
    stats.u_safe = u
    stats.u_safe_mean = u_sum / k_done
    stats.intervened = n_act > 0
    stats.intervention_steps = n_act
    stats.intervention = dev_sum / k_done
    stats.intervention_max = dev
    stats.h_min = h_min
    stats.status = flags
    stats.slack = slack_max
    return s, w_max, n_unsafe, valid


# --- 6. many tubes: the one-tube control step, batched outside -------------------------------


@_jit_inline
def _unpack(rec) -> Bounds:
    """A :data:`BOUNDS_DTYPE` record as :class:`Bounds`."""
    return Bounds(rec.lo, rec.hi, rec.dt, rec.sampled, rec.level, rec.horizon)


def _shielded_hold_batch(
    P_plant: np.ndarray,
    P_model: np.ndarray,
    B: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    bounds: np.ndarray,
    n: int,
    w_safe: float,
    S_out: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`shielded_hold` for every row of ``S`` ``(N, 4)`` under the nominal pressures
    ``U`` ``(N,)`` (Pa).

    ``P_plant``, ``P_model``: ``(1, P_SIZE)`` (shared) or ``(N, P_SIZE)`` (one row per tube);
    ``bounds``: a :func:`bounds_record`. Writes the next states to ``S_out`` and the rest to
    ``out`` (:data:`BATCH_DTYPE`, ``(N,)``).
    """
    b = _unpack(bounds[0])
    work = np.empty((S.shape[0], 4, B.shape[0]))  # each tube's QP rows
    for i in nb.prange(S.shape[0]):
        s, out[i].w_max, out[i].n_unsafe, out[i].ok = shielded_hold(
            P_plant[0] if P_plant.shape[0] == 1 else P_plant[i],
            P_model[0] if P_model.shape[0] == 1 else P_model[i],
            B,
            State(S[i, 0], S[i, 1], S[i, 2], S[i, 3]),
            U[i],
            b,
            n,
            w_safe,
            work[i],
            out[i],
        )
        S_out[i, 0], S_out[i, 1], S_out[i, 2], S_out[i, 3] = s


#: :func:`_shielded_hold_batch` on one thread, and on numba's threads (the same numbers).
shielded_hold_batch, shielded_hold_batch_parallel = batched(_shielded_hold_batch)


# --- 7. entry points for Python callers --------------------------------------------------------


@_jit
def shielded_hold_state(
    p_plant: np.ndarray,
    p_model: np.ndarray,
    B: np.ndarray,
    s: np.ndarray,
    u_nom: float,
    bounds: np.ndarray,
    n: int,
    w_safe: float,
    work: np.ndarray,
    stats: np.ndarray,
) -> tuple[float, float, float, float, float, int, bool]:
    """:func:`shielded_hold` from a state array ``s`` ``(4,)``, for the single environment's
    wrapper: fills ``stats[0]`` (:data:`BATCH_DTYPE`, its statistics) and returns, flattened,
    ``(lt, lz, dlt, dlz, w_max, n_unsafe, ok)``. ``work``: ``(4, len(B))``."""
    nxt, w_max, n_unsafe, ok = shielded_hold(
        p_plant, p_model, B, State(s[0], s[1], s[2], s[3]), u_nom, _unpack(bounds[0]), n, w_safe,
        work, stats[0],
    )  # fmt: skip
    return nxt.lt, nxt.lz, nxt.dlt, nxt.dlz, w_max, n_unsafe, ok


@_jit
def barrier_table(p: np.ndarray, B: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(m, 4)``: each barrier's ``h``, ``h'``, ``a`` and ``b`` at the state array ``s``."""
    st = State(s[0], s[1], s[2], s[3])
    out = np.empty((B.shape[0], 4))
    for j in range(B.shape[0]):
        out[j, 0], out[j, 1], out[j, 2], out[j, 3], _ = barrier_terms(p, B, j, st)
    return out


@_jit
def h_min_at(p: np.ndarray, B: np.ndarray, s: np.ndarray) -> float:
    """The smallest barrier value at the state array ``s``; NaN where it is not valid."""
    m = B.shape[0]
    return margin_rows(p, B, State(s[0], s[1], s[2], s[3]), Rows(np.empty(m), np.empty(m))).h_min


@_jit
def finish_step_rows(
    p: np.ndarray,
    B: np.ndarray,
    s: np.ndarray,
    u_nom: float,
    qp_u: float,
    qp_status: int,
    qp_slack: float,
    bounds: np.ndarray,
) -> tuple[float, float, float, float, float, int, float, float]:
    """:func:`finish_step` from the state array ``s`` with the plant equal to the model, for a
    projection computed outside (the OSQP solver). Returns
    ``(next state..., u, status, slack, min h at the next state)``."""
    m = B.shape[0]
    st = State(s[0], s[1], s[2], s[3])
    margin = margin_rows(p, B, st, Rows(np.empty(m), np.empty(m))).margin
    qp = QPResult(qp_u, qp_status, qp_slack)
    same_model = m >= 0  # True, typed bool: a literal True would compile finish_step twice
    r = finish_step(
        p,
        p,
        same_model,
        B,
        st,
        margin,
        u_nom,
        qp,
        _unpack(bounds[0]),
        Rows(np.empty(m), np.empty(m)),
    )
    return r.state.lt, r.state.lz, r.state.dlt, r.state.dlz, r.u, r.status, r.slack, r.next.h_min


@_jit
def shield_step(
    p: np.ndarray, B: np.ndarray, s: np.ndarray, u_nom: float, bounds: np.ndarray
) -> tuple[float, float, float, float, float, int, float, float]:
    """One shielded physics step from the state array ``s`` with the closed-form projection
    (the plant is the model); returns what :func:`finish_step_rows` does."""
    m = B.shape[0]
    rows = Rows(np.empty(m), np.empty(m))
    margin_rows(p, B, State(s[0], s[1], s[2], s[3]), rows)
    b = bounds[0]
    qp = project(rows.a, rows.b, m, u_nom, b.lo, b.hi)
    return finish_step_rows(p, B, s, u_nom, qp.u, qp.status, qp.slack, bounds)


@_jit
def run_shielded(
    p: np.ndarray, B: np.ndarray, s0: np.ndarray, u_nom: np.ndarray, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shielded open-loop run: states ``(n+1, 4)``, applied ``u`` ``(n,)``, status, slack, ``h``.

    ``h`` has ``n + 1`` entries (the smallest barrier value at each state; NaN at a state that
    is not physically valid). A damaged tube's history (``p[P_WMAX]`` at the start) grows
    after every step, in a copy.
    """
    if p[P_DR] != 0.0:
        p = p.copy()
    n = u_nom.shape[0]
    m = B.shape[0]
    lims = _unpack(bounds[0])
    here = Rows(np.empty(m), np.empty(m))
    there = Rows(np.empty(m), np.empty(m))
    traj = np.empty((n + 1, 4))
    us = np.empty(n)
    st = np.empty(n, dtype=np.int64)
    sl = np.empty(n)
    hs = np.empty(n + 1)
    s = State(s0[0], s0[1], s0[2], s0[3])
    traj[0, 0], traj[0, 1], traj[0, 2], traj[0, 3] = s
    hs[0], margin, _ = margin_rows(p, B, s, here)
    same_model = m >= 0  # True, typed bool: a literal True would compile step_once twice
    for k in range(n):
        r = step_once(p, p, same_model, B, s, here, margin, u_nom[k], lims, there)
        here, there = there, here
        s, margin = r.state, r.next.margin
        traj[k + 1, 0], traj[k + 1, 1], traj[k + 1, 2], traj[k + 1, 3] = s
        us[k] = r.u
        st[k] = r.status
        sl[k] = r.slack
        hs[k + 1] = r.next.h_min
        advance_history(p, r.next.w)
    return traj, us, st, sl, hs


#: this module's kernels (and the physics kernels they call) for the material kinds of ``P``
#: (plant and model): ``chain(p_plant, p_model).run_shielded(...)``
chain = _physics_kernels.chain_of(__name__)
