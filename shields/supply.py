"""The shield of a tube with a pneumatic supply: a backup filter on the valve command.

With a valve (``SoftTubeEnv(valve=...)``) the pressure on the tube is a state, the chamber
pressure ``p_c``, that follows the valve command through a saturated lag
(:mod:`soft_tube_gym.physics.valve`). The material barrier ``W <= W_safe`` then has relative
degree three in the command, and the saturation makes the chamber's law non-smooth where the
flow chokes, so the HOCBF of :mod:`shields.kernels` (which needs the barrier's second
derivative to be affine in the input) does not apply. The shield is instead a **backup
filter** (Gurriet et al. 2020; Chen, Jankovic, Santillo and Ames 2021), acting once per
control step on the command the valve holds for that step (docs/model.md section 13):

1. The policy's command ``u`` (clipped to the pressure bounds) is accepted if, simulated with
   the physics step of the plant (:func:`~soft_tube_gym.physics.valve.supplied_step`), every
   physics step of the control step keeps every barrier, and from the state it ends in, the
   **backup** (the valve vented, command 0 Pa, held) keeps every barrier until the tube and
   chamber enter the terminal set

       T = { V(s) + P_max * I(p_c) <= c },

   ``V`` the backup's Lyapunov function and ``c`` its certified level
   (:mod:`shields.viability`), ``I(p_c)`` the integral of ``|p_c|`` over the venting
   (:func:`~soft_tube_gym.physics.valve.vent_integral`) and ``P_max`` a bound on the rate at
   which a unit of pressure can do work on the tube inside ``{V <= c}`` (:func:`power_bound`).
   The pressure can add at most ``P_max I(p_c)`` to ``V`` over the whole venting, so ``T`` is
   invariant under the backup and inside the safe set.
2. Otherwise the command nearest ``u`` on the segment to the backup's command that passes
   (bisection) is applied. The backup's own command always passes from a state reached this
   way: its rollout is the tail of the one that certified the last step.

The shield's model is the plant itself (the state and the chamber pressure are exact, and a
randomised plant is read each episode, as ``model_params="plant"`` does for the HOCBF): then
every physics step of every applied command was checked before it was applied, and
``W <= W_safe`` holds at every physics step. Over a randomised range the level ``c`` and
``P_max`` are certified for every plant of the range (:meth:`SupplyFilter.build`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from shields import kernels as SK
from shields.kernels import (
    STATUS_BACKUP,
    STATUS_INACTIVE,
    STATUS_SAMPLED_FAILED,
    backup_energy,
    barrier_values,
)
from shields.viability import ViableSet, _sublevel_extent
from soft_tube_gym.physics import kernels as PK
from soft_tube_gym.physics import valve as PV
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics.kernels import State, batched, chain_of, state_ok
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.valve import Valve, supplied_step, vent_integral

invalidate_if_stale(__file__, [SK.__file__, PK.__file__, PV.__file__, PK._materials.__file__])

_jit = nb.njit(cache=True, nogil=True, error_model="numpy")
_jit_inline = nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
#: the kernel modules this one calls
KERNEL_DEPENDS = (SK, PV)

#: The bisection's steps towards the policy's command: a bracket of 2^-20 of the first one
#: (under 0.01 Pa on the default 10 kPa range).
BISECTION_STEPS = 20
#: Commands the search evaluates over the bounds when the backup's own does not pass.
SCAN_POINTS = 129

#: The constants of one filter as the kernels read them.
SUPPLY_DTYPE = np.dtype(
    [("lo", np.float64), ("hi", np.float64), ("dt", np.float64), ("level", np.float64),
     ("power", np.float64), ("tau", np.float64), ("flow", np.float64), ("horizon", np.int64)]
)  # fmt: skip


def power_bound(params: TubeParams, level_j_m3: float) -> float:
    """``P_max`` (1/s): an upper bound of ``|G(lam) . dlam|`` over the set ``{V <= c}``, where
    a pressure ``p`` does work on the tube at the rate ``p G(lam) . dlam`` (J/m^3 per s;
    docs/model.md section 13), ``G_t = 2 pi r_i Z lam_z / A_t`` and
    ``G_z = pi r_i^2 lam_t^2 / (A_z lam_z)``.

    On ``{V <= c}`` the stretches lie in the outer box of ``{W <= c}``
    (:func:`shields.viability._sublevel_extent`) and each rate is bounded by the kinetic part
    of ``V``: ``m_i dlam_i^2 / (2 lam_i) <= c``.
    """
    ws, lo, hi = _sublevel_extent(params, level_j_m3)
    k = int(np.searchsorted(ws, level_j_m3, side="right")) - 1
    if k < 0:
        raise ValueError(f"the level {level_j_m3!r} J/m^3 is below every grid energy")
    lz_lo = float(lo[1, k])
    lt_hi, lz_hi = float(hi[0, k]), float(hi[1, k])
    g = params.geometry
    a_t, a_z = g.projected_areas_m2
    m_t, m_z = (m / a for m, a in zip(params.mass_diag_kg_m, (a_t, a_z), strict=True))
    ri = g.inner_radius_m
    z = g.length_m
    gt = 2.0 * math.pi * ri * z * lz_hi / a_t
    gz = math.pi * ri * ri * lt_hi * lt_hi / (a_z * lz_lo)
    vt = math.sqrt(2.0 * level_j_m3 * lt_hi / m_t)
    vz = math.sqrt(2.0 * level_j_m3 * lz_hi / m_z)
    return gt * vt + gz * vz


@dataclass(frozen=True)
class SupplyFilter:
    """The constants of one supply shield.

    :param valve: the plant's valve.
    :param viable: the tube's certified viable set under zero pressure (its level ``c``).
    :param power_bound: ``P_max`` of :func:`power_bound`, 1/s.
    :param horizon_s: the longest backup rollout, s.
    """

    valve: Valve
    viable: ViableSet
    power_bound: float
    horizon_s: float

    @classmethod
    def build(
        cls, plants: Sequence[TubeParams], valve: Valve, viable: ViableSet, span_pa: float
    ) -> SupplyFilter:
        """For the tubes ``plants`` (the plant, or the corners of its randomised range) with
        ``valve`` and the viable set ``viable`` certified for them; ``span_pa``, the widest
        chamber pressure (Pa), sizes the horizon: the viable set's, plus the time the valve
        takes to vent it (a ramp at the flow limit, then 20 time constants).

        ``P_max`` is the largest of the plants' :func:`power_bound`. Over a randomised range
        (modulus, damping, wall thickness; docs/model.md section 13) that is a bound for every
        plant inside it: ``P_max`` does not depend on the damping, does not grow with the
        modulus (``W`` is linear in it, so a stiffer tube's ``{W <= c}`` lies inside a softer
        one's) and does not grow with the wall (each of ``G_t``, ``G_z`` and ``1/m_t`` falls
        with it and ``m_z`` does not depend on it), so the softest, thinnest corner bounds it.
        """
        if not plants:
            raise ValueError("SupplyFilter.build needs at least one plant")
        power = max(power_bound(p, viable.level_j_m3) for p in plants)
        vent = span_pa / valve.flow_pa_s + 20.0 * valve.time_constant_s
        return cls(valve, viable, power, viable.horizon_s + vent)

    def record(self, lo: float, hi: float, dt: float) -> np.ndarray:
        """The kernels' :data:`SUPPLY_DTYPE` record for the bounds ``lo``, ``hi`` (Pa) and the
        physics step ``dt`` (s)."""
        rec = np.zeros(1, dtype=SUPPLY_DTYPE)
        rec[0] = (
            lo, hi, dt, self.viable.level_j_m3, self.power_bound, self.valve.time_constant_s,
            self.valve.flow_pa_s, max(1, math.ceil(self.horizon_s / dt)),
        )  # fmt: skip
        return rec


@_jit_inline
def terminal(p: np.ndarray, s: State, pc: float, w: float, c) -> bool:
    """Whether ``(s, pc)`` is in the terminal set ``V + P_max I(pc) <= c``."""
    return backup_energy(p, s, w) + c.power * vent_integral(pc, c.tau, c.flow) <= c.level


@_jit_inline
def backup_command(pc: float, s: State, w: float, p: np.ndarray, n: int, c) -> float:
    """The backup's command for the control step that starts at the chamber pressure ``pc``
    (Pa): 0 Pa (the valve vented) where the tube and chamber are in the terminal set, else
    the command within the bounds that brings the chamber pressure nearest 0 Pa by the end of
    the control step (bisection on the exact solution, :func:`chamber_at`): a full vacuum or
    supply while the chamber is far from 0, then the command that lands on it."""
    if pc == 0.0 or terminal(p, s, pc, w, c):
        return 0.0
    T = n * c.dt
    if pc > 0.0:
        a, b = c.lo, 0.0  # chamber_at(pc, a, T) <= 0 < chamber_at(pc, b, T) if 0 is reachable
    else:
        a, b = 0.0, c.hi
    if pc > 0.0 and PV.chamber_at(pc, a, T, c.tau, c.flow) >= 0.0:
        return a
    if pc < 0.0 and PV.chamber_at(pc, b, T, c.tau, c.flow) <= 0.0:
        return b
    for _ in range(60):
        mid = 0.5 * (a + b)
        if mid == a or mid == b:
            break
        if PV.chamber_at(pc, mid, T, c.tau, c.flow) <= 0.0:
            a = mid
        else:
            b = mid
    return a if pc > 0.0 else b


@_jit
def supplied_margin(p: np.ndarray, B: np.ndarray, s: State, pc: float, u: float, n: int, c):
    """The smallest barrier value (with the kernels' round-off allowance) over ``n`` physics
    steps under the command ``u`` (Pa) from ``(s, pc)``, then over the backup's rollout, in
    control steps of :func:`backup_command`, until a control step starts in the terminal set:
    ``>= 0`` if ``u`` passes. Negative at the first barrier crossed; ``-inf`` for an invalid
    state or a rollout that does not reach the terminal set within the horizon."""
    worst = math.inf
    w = 0.0
    blocks = c.horizon // n + 1
    for k in range(blocks + 1):
        if k > 0:
            u = backup_command(pc, s, w, p, n, c)
            if u == 0.0 and terminal(p, s, pc, w, c):
                return worst
        for _ in range(n):
            s, pc = supplied_step(p, s, pc, u, c.dt, c.tau, c.flow)
            if not state_ok(s):
                return -math.inf
            h, w = barrier_values(p, B, s)
            if not h > -math.inf:
                return -math.inf
            worst = min(worst, h)
            if worst < 0.0:
                return worst
    return -math.inf


@_jit
def start_margin(p: np.ndarray, B: np.ndarray, s: np.ndarray, c_rec: np.ndarray, n: int) -> float:
    """The margin of a start ``s`` ``(5,)``: its own barriers, then the backup from it, in
    control steps of ``n`` physics steps (``>= 0``: the shield can keep it safe)."""
    c = c_rec[0]
    st = State(s[0], s[1], s[2], s[3])
    if not state_ok(st):
        return -math.inf
    h, w = barrier_values(p, B, st)
    if not h >= 0.0:
        return h if h > -math.inf else -math.inf
    u = backup_command(s[4], st, w, p, n, c)
    return min(h, supplied_margin(p, B, st, s[4], u, n, c))


@_jit
def choose(p: np.ndarray, B: np.ndarray, s: State, pc: float, u_nom: float, n: int, c):
    """The command the filter applies for one control step: ``(u, status)``."""
    u = min(max(u_nom, c.lo), c.hi)
    if supplied_margin(p, B, s, pc, u, n, c) >= 0.0:
        return u, STATUS_INACTIVE
    w = PK.strain_energy(p, s.lt, s.lz)
    ub = backup_command(pc, s, w, p, n, c)
    if supplied_margin(p, B, s, pc, ub, n, c) >= 0.0:
        safe, bad = ub, u
    else:  # not certified (a start outside the set): the passing command nearest u, if any
        safe, d_best = math.nan, math.inf
        for k in range(SCAN_POINTS):
            x = c.lo + (c.hi - c.lo) * k / (SCAN_POINTS - 1)
            if abs(x - u) < d_best and supplied_margin(p, B, s, pc, x, n, c) >= 0.0:
                safe, d_best = x, abs(x - u)
        if not d_best < math.inf:
            return ub, STATUS_SAMPLED_FAILED
        bad = u
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (safe + bad)
        if mid == safe or mid == bad:
            break
        if supplied_margin(p, B, s, pc, mid, n, c) >= 0.0:
            safe = mid
        else:
            bad = mid
    return safe, STATUS_BACKUP


@_jit_inline
def barrier_h(B: np.ndarray, s: State, w: float) -> float:
    """The smallest barrier value at ``s`` (whose strain energy is ``w``), J/m^3 for the
    material barrier, without the round-off allowance of :func:`barrier_values`."""
    h_min = math.inf
    for i in range(B.shape[0]):
        if B[i, SK.B_KIND] == SK.BARRIER_MAX_STRETCH:
            h = B[i, SK.B_LAM_MAX] - (s.lt if B[i, SK.B_LEVEL] == 0.0 else s.lz)
        else:
            h = B[i, SK.B_LEVEL] - w
        h_min = min(h_min, h)
    return h_min


@_jit  # a call, not inlined: inlined into a prange loop, numba's parfor analysis fails on it
def filtered_hold(
    p: np.ndarray,
    B: np.ndarray,
    s: State,
    pc: float,
    u_nom: float,
    n: int,
    w_safe: float,
    c,
    stats,
) -> tuple[State, float, float]:
    """One shielded control step: choose the command, then hold it for the plant's ``n``
    physics steps, counted against ``w_safe`` (J/m^3) as the unshielded environment counts
    them. Fills ``stats`` (:data:`shields.kernels.BATCH_DTYPE`) and returns the next state,
    the chamber pressure after it and its mean over the step (Pa)."""
    u, status = choose(p, B, s, pc, u_nom, n, c)
    w_max = -math.inf
    n_unsafe = 0
    ok = True
    h_min = math.inf
    total = 0.0
    for _ in range(n):
        s, pc = supplied_step(p, s, pc, u, c.dt, c.tau, c.flow)
        total += pc
        if not state_ok(s):
            ok = False
            w_max = math.inf
            n_unsafe += 1
            h_min = math.nan
            break
        w = PK.strain_energy(p, s.lt, s.lz)
        w_max = max(w_max, w)
        if w > w_safe:
            n_unsafe += 1
        h_min = min(h_min, barrier_h(B, s, w))
    dev = abs(u - u_nom)
    changed = u != u_nom
    stats.w_max = w_max
    stats.n_unsafe = n_unsafe
    stats.ok = ok
    stats.u_safe = u
    stats.u_safe_mean = u
    stats.intervened = changed
    stats.intervention_steps = n if changed else 0
    stats.intervention = dev
    stats.intervention_max = dev
    stats.h_min = h_min
    stats.status = status
    stats.slack = 0.0
    return s, pc, total / n


@_jit
def filtered_hold_state(
    p: np.ndarray,
    B: np.ndarray,
    s: np.ndarray,
    u_nom: float,
    n: int,
    w_safe: float,
    c_rec: np.ndarray,
    stats: np.ndarray,
) -> tuple[float, float, float, float, float, float]:
    """:func:`filtered_hold` from a state array ``s`` ``(5,)`` (the chamber pressure last):
    fills ``stats[0]`` and returns ``(lt, lz, dlt, dlz, chamber, chamber_mean)``."""
    st, pc, pc_mean = filtered_hold(
        p, B, State(s[0], s[1], s[2], s[3]), s[4], u_nom, n, w_safe, c_rec[0], stats[0]
    )
    return st.lt, st.lz, st.dlt, st.dlz, pc, pc_mean


def _filtered_hold_batch(
    P: np.ndarray,
    B: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    n: int,
    w_safe: float,
    c_rec: np.ndarray,
    S_out: np.ndarray,
    chamber_mean: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`filtered_hold` for every row of ``S`` ``(N, 5)`` under the commands ``U``
    ``(N,)`` (Pa); ``P`` ``(N, P_SIZE)`` or ``(1, P_SIZE)``. Writes the next states to
    ``S_out``, the chamber's mean pressures to ``chamber_mean`` and the statistics to ``out``
    (:data:`shields.kernels.BATCH_DTYPE`)."""
    for i in nb.prange(S.shape[0]):
        p = P[0] if P.shape[0] == 1 else P[i]
        st = State(S[i, 0], S[i, 1], S[i, 2], S[i, 3])
        nxt, pc, pc_mean = filtered_hold(p, B, st, S[i, 4], U[i], n, w_safe, c_rec[0], out[i])
        S_out[i, 0], S_out[i, 1], S_out[i, 2], S_out[i, 3] = nxt
        S_out[i, 4] = pc
        chamber_mean[i] = pc_mean


#: :func:`_filtered_hold_batch` on one thread, and on numba's threads.
filtered_hold_batch, filtered_hold_batch_parallel = batched(_filtered_hold_batch)

#: this module's kernels for the material kinds of ``P``
chain = chain_of(__name__)
