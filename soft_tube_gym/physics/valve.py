"""A pneumatic supply between the valve and the chamber: the chamber pressure as a state.

With a supply, the action commands a valve, and the tube is inflated by the chamber pressure
``p_c``, which follows the command ``u_v`` through a first-order lag with saturated flow
(docs/model.md section 13)::

    dp_c/dt = clip((u_v - p_c) / tau, -r, r)

``tau`` (s) is the lag's time constant and ``r`` (Pa/s) the largest rate of change that the
valve's flow allows (a valve choked at its sonic limit passes a bounded mass flow). With the
command held over a physics step the law has a closed-form solution (:func:`chamber_at`): a
ramp at ``r`` while ``|u_v - p_c| > r tau``, then an exponential approach. The tube's RK4
step (:func:`~soft_tube_gym.physics.kernels.rk4_varying`) reads the chamber pressure from it
at each stage's time, so the pressure is exact and the tube's error is RK4's.

Read top to bottom: :class:`Valve` (the validated parameters), the kernels
(:func:`chamber_at`, :func:`vent_integral`, :func:`supplied_step`,
:func:`hold_supplied`), and the entry points for Python callers (:func:`hold_supplied_state`,
:func:`supplied_rollout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba as nb
import numpy as np

from soft_tube_gym.physics import kernels as _physics_kernels
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics.kernels import (
    State,
    batched,
    chain_of,
    rk4_varying,
    state_ok,
    strain_energy,
)
from soft_tube_gym.physics.validation import from_mapping, real

invalidate_if_stale(__file__, [_physics_kernels.__file__, _physics_kernels._materials.__file__])

_jit = nb.njit(cache=True, nogil=True, error_model="numpy")
_jit_inline = nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
#: the kernel modules this one calls (see :func:`soft_tube_gym.physics.kernels.chain_of`)
KERNEL_DEPENDS = (_physics_kernels,)

#: The lag's default time constant, s: within the few tens of ms that lumped models of a
#: pneumatic soft actuator's valve and supply line give (a chosen value, not a fit to a valve).
DEFAULT_TIME_CONSTANT_S = 0.03
#: The default largest rate of change of the chamber pressure, Pa/s: the default pressure
#: range (10 kPa) in 0.1 s, so that large steps are flow-limited and small ones are a lag.
DEFAULT_FLOW_PA_S = 1.0e5


@dataclass(frozen=True)
class Valve:
    """The pneumatic supply's parameters.

    :param time_constant_s: the lag's time constant ``tau``, s (> 0).
    :param flow_pa_s: the largest rate of change of the chamber pressure ``r``, Pa/s (> 0,
        finite; a large value gives a plain first-order lag).
    """

    time_constant_s: float = DEFAULT_TIME_CONSTANT_S
    flow_pa_s: float = DEFAULT_FLOW_PA_S

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "flow_pa_s"):
            object.__setattr__(
                self, name, real(f"valve[{name!r}]", getattr(self, name), "positive")
            )

    @classmethod
    def from_value(cls, value: Any) -> Valve | None:
        """``None``, a :class:`Valve`, ``True`` (the defaults) or a mapping of its fields."""
        if value is None or value is False:
            return None
        if value is True:
            return cls()
        expected = "None, True or a mapping such as {'time_constant_s': 0.03, 'flow_pa_s': 1e5}"
        return from_mapping(cls, value, "valve", expected)

    def packed(self) -> np.ndarray:
        """``[tau, r]`` as the kernels read them."""
        return np.array([self.time_constant_s, self.flow_pa_s])

    def vent_integral(self, chamber_pa: float) -> float:
        """:func:`vent_integral` in Python: ``int |p_c| dt`` (Pa s) from ``chamber_pa`` with the
        valve venting (command 0) for ever."""
        return float(vent_integral(float(chamber_pa), self.time_constant_s, self.flow_pa_s))


class HeldSupplied(NamedTuple):
    """One control step of :func:`hold_supplied`: the tube's state, the chamber pressure (Pa)
    after it and its mean over the step (Pa), the largest ``W`` (J/m^3) over the physics steps'
    new states, the number of them with ``W > W_safe``, and ``ok`` (false at the first
    physically invalid state)."""

    state: State
    chamber: float
    chamber_mean: float
    w_max: float
    n_unsafe: int
    ok: bool


@_jit_inline
def chamber_at(pc: float, u: float, t: float, tau: float, r: float) -> float:
    """The chamber pressure (Pa) ``t`` s after ``pc`` (Pa) with the command ``u`` (Pa) held:
    the exact solution of ``dp/dt = clip((u - p)/tau, -r, r)``."""
    e = u - pc
    a = abs(e)
    knee = r * tau
    if a > knee:
        t_ramp = (a - knee) / r
        if t <= t_ramp:
            a_t = a - r * t
        else:
            a_t = knee * math.exp(-(t - t_ramp) / tau)
    else:
        a_t = a * math.exp(-t / tau)
    return u - a_t if e >= 0.0 else u + a_t


@_jit_inline
def vent_integral(pc: float, tau: float, r: float) -> float:
    """``int_0^inf |p_c(t)| dt`` (Pa s) from ``pc`` (Pa) with the valve venting (``u = 0``): a
    ramp at ``r`` down to ``r tau``, then an exponential of time constant ``tau``."""
    a = abs(pc)
    knee = r * tau
    if a > knee:
        return (a * a - knee * knee) / (2.0 * r) + knee * tau
    return a * tau


@_jit_inline
def supplied_step(
    p: np.ndarray, s: State, pc: float, u: float, dt: float, tau: float, r: float
) -> tuple[State, float]:
    """One physics step of ``dt`` (s) with the valve command ``u`` (Pa) held, from the tube's
    state ``s`` and the chamber pressure ``pc`` (Pa): ``(next state, next chamber pressure)``.

    Every caller (the plant, the shield's rollouts) steps through this function, so that a
    rollout reproduces the plant's steps exactly."""
    pm = chamber_at(pc, u, 0.5 * dt, tau, r)
    p1 = chamber_at(pc, u, dt, tau, r)
    return rk4_varying(p, s, pc, pm, p1, dt), p1


@_jit
def hold_supplied(
    p: np.ndarray,
    s: State,
    pc: float,
    u: float,
    dt: float,
    n: int,
    w_safe: float,
    tau: float,
    r: float,
) -> HeldSupplied:
    """``n`` physics steps with the valve command ``u`` (Pa) held: one control step of a tube
    with a supply, judged against ``w_safe`` (J/m^3). Stops at the first physically invalid
    state (``ok`` false), returning it."""
    w_max = -math.inf
    n_unsafe = 0
    total = 0.0
    for _ in range(n):
        s, pc = supplied_step(p, s, pc, u, dt, tau, r)
        total += pc
        if not state_ok(s):
            return HeldSupplied(s, pc, total / n, math.inf, n_unsafe + 1, False)
        w = strain_energy(p, s.lt, s.lz)
        w_max = max(w_max, w)
        if w > w_safe:
            n_unsafe += 1
    return HeldSupplied(s, pc, total / n, w_max, n_unsafe, True)


def _hold_supplied_batch(
    P: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    dt: float,
    n: int,
    w_safe: float,
    valve: np.ndarray,
    S_out: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`hold_supplied` for every row of ``S`` ``(N, 5)`` (the chamber pressure last)
    under the valve commands ``U`` ``(N,)`` (Pa). ``P`` is ``(N, P_SIZE)`` or ``(1, P_SIZE)``.
    Writes the next states to ``S_out`` ``(N, 5)`` and the rest to ``out``
    (:data:`SUPPLIED_DTYPE`)."""
    for i in nb.prange(S.shape[0]):
        p = P[0] if P.shape[0] == 1 else P[i]
        s = State(S[i, 0], S[i, 1], S[i, 2], S[i, 3])
        h = hold_supplied(p, s, S[i, 4], U[i], dt, n, w_safe, valve[0], valve[1])
        S_out[i, 0], S_out[i, 1], S_out[i, 2], S_out[i, 3] = h.state
        S_out[i, 4] = h.chamber
        out[i].chamber_mean = h.chamber_mean
        out[i].w_max = h.w_max
        out[i].n_unsafe = h.n_unsafe
        out[i].ok = h.ok


#: What :func:`hold_supplied_batch` writes per tube besides its state.
SUPPLIED_DTYPE = np.dtype(
    [("chamber_mean", np.float64), ("w_max", np.float64), ("n_unsafe", np.int64),
     ("ok", np.bool_)]
)  # fmt: skip
#: :func:`_hold_supplied_batch` on one thread, and on numba's threads.
hold_supplied_batch, hold_supplied_batch_parallel = batched(_hold_supplied_batch)


# --- entry points for Python callers ---------------------------------------------------------


@_jit
def hold_supplied_state(
    p: np.ndarray,
    s: np.ndarray,
    pc: float,
    u: float,
    dt: float,
    n: int,
    w_safe: float,
    valve: np.ndarray,
) -> tuple[float, float, float, float, float, float, float, int, bool]:
    """:func:`hold_supplied` from a state array ``s`` ``(4,)`` and ``valve = [tau, r]``,
    flattened: ``(lt, lz, dlt, dlz, chamber, chamber_mean, w_max, n_unsafe, ok)``."""
    h = hold_supplied(p, State(s[0], s[1], s[2], s[3]), pc, u, dt, n, w_safe, valve[0], valve[1])
    st = h.state
    return st.lt, st.lz, st.dlt, st.dlz, h.chamber, h.chamber_mean, h.w_max, h.n_unsafe, h.ok


@_jit
def supplied_rollout(
    p: np.ndarray, s0: np.ndarray, pc0: float, u_seq: np.ndarray, dt: float, valve: np.ndarray
) -> np.ndarray:
    """States ``(len(u_seq) + 1, 5)`` (the tube's four, then the chamber pressure in Pa) from
    ``s0`` and ``pc0`` under the valve commands ``u_seq`` (Pa), one per physics step."""
    traj = np.empty((u_seq.shape[0] + 1, 5))
    s = State(s0[0], s0[1], s0[2], s0[3])
    pc = pc0
    traj[0, 0], traj[0, 1], traj[0, 2], traj[0, 3] = s
    traj[0, 4] = pc
    for k in range(u_seq.shape[0]):
        s, pc = supplied_step(p, s, pc, u_seq[k], dt, valve[0], valve[1])
        traj[k + 1, 0], traj[k + 1, 1], traj[k + 1, 2], traj[k + 1, 3] = s
        traj[k + 1, 4] = pc
    return traj


#: this module's kernels for the material kinds of ``P``: ``chain(p).hold_supplied_state(...)``
chain = chain_of(__name__)
