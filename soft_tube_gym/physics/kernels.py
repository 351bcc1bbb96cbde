"""Compiled (numba) kernels of the tube's dynamics: the inner loop of everything.

Read top to bottom:

1. **Material**: :func:`energy_grad_hess` and :func:`energy_grad`, the strain energy ``W``
   (J/m^3) of each model and its derivatives in the stretches (docs/model.md section 2).
2. **One tube** (the model, written once, as Brax writes a single environment's ``step``):
   :class:`State`, :func:`acceleration` (section 4), :func:`rk4` (section 5) and :func:`hold`,
   one control step of ``n`` physics steps with the pressure held, returning a :class:`Held`.
3. **Many tubes**: :func:`hold_batch` and :func:`hold_batch_parallel` apply :func:`hold` to
   every row of an ``(N, 4)`` state array: one loop body (:func:`_hold_batch`), compiled by
   :func:`batched` for one thread and for numba's threads.
4. **Entry points for Python callers** (:func:`hold_state`, :func:`rk4_step`,
   :func:`rollout`): state arrays in, plain tuples or arrays out, because numba passes arrays
   and floats across the Python boundary far faster than named tuples.

Parameters travel as the packed vector of
:meth:`soft_tube_gym.physics.params.TubeParams.packed`, read through the ``P_*`` indices below
(``P`` of shape ``(N, P_SIZE)`` gives each tube its own row, ``(1, P_SIZE)`` one shared row).
The kernels implement exactly the arithmetic of :mod:`soft_tube_gym.physics.dynamics`; the
tests check the two against each other.
"""

from __future__ import annotations

import math
import sys
import types
from collections.abc import Callable
from typing import Any, NamedTuple

import numba as nb
import numpy as np

from soft_tube_gym.physics import materials as _materials
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics._specialize import specialize
from soft_tube_gym.physics.materials import (
    KIND_GENT,
    KIND_MOONEY_RIVLIN,
    KIND_NEO_HOOKEAN,
    KIND_OGDEN,
    MAX_OGDEN_TERMS,
    N_COEFFICIENTS,
)

# the material kind codes are frozen into the compiled code: a change to materials.py must
# drop this module's cache (numba only watches this file)
invalidate_if_stale(__file__, [_materials.__file__])

#: ``P_KIND``: the material's kind code; ``P_C0 ...``: its :data:`N_COEFFICIENTS` coefficients
#: (:attr:`~soft_tube_gym.physics.materials.StrainEnergy.coefficients`, zero-padded; ``P_C0`` and
#: ``P_C1`` are the two of the invariant models); then the tube's geometry, damping and masses;
#: then the Mullins softening (:mod:`soft_tube_gym.physics.damage`): ``P_DR = 1/r`` (0: no
#: damage), ``P_DM = m`` (J/m^3), ``P_DB = beta``, and its state ``P_WMAX``, the largest virgin
#: ``W`` reached before the hold (J/m^3), which a hold reads and its caller advances.
P_KIND, P_C0, P_C1 = 0, 1, 2
P_AT, P_AZ, P_MT, P_MZ, P_ETA, P_RI, P_Z, P_IMT, P_IMZ = range(
    1 + N_COEFFICIENTS, 10 + N_COEFFICIENTS
)
P_DR, P_DM, P_DB, P_WMAX = range(10 + N_COEFFICIENTS, 14 + N_COEFFICIENTS)
P_SIZE = 14 + N_COEFFICIENTS
if MAX_OGDEN_TERMS != 4:  # pragma: no cover - a guard for whoever changes the constant
    raise ImportError("kernels._ogden is unrolled over 4 Ogden terms; unroll it to the new count")

#: Which material branches the energy kernels compile: all four in this module's own functions,
#: the kinds of a run in a :func:`chain` (numba freezes a global's value into the machine code,
#: and prunes a branch on a false one before typing it).
_WITH_NEO_HOOKEAN = _WITH_MOONEY_RIVLIN = _WITH_GENT = _WITH_OGDEN = True
#: ``{flag: kind code}`` for :func:`soft_tube_gym.physics._specialize.specialize`
KIND_FLAGS = {
    "_WITH_NEO_HOOKEAN": KIND_NEO_HOOKEAN,
    "_WITH_MOONEY_RIVLIN": KIND_MOONEY_RIVLIN,
    "_WITH_GENT": KIND_GENT,
    "_WITH_OGDEN": KIND_OGDEN,
}

# error_model="numpy": IEEE division (inf/nan, detected downstream) without a zero check per
# division, which the default "python" model adds to every one.
_jit = nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
#: Small scalar kernels are inlined into their callers (no call or array refcount overhead).
_jit_inline = nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
_jit_parallel = nb.njit(cache=True, nogil=True, error_model="numpy", parallel=True)


@_jit_inline
def _i1_terms(a: float, b: float) -> tuple[float, float, float, float, float, float]:
    """``(1/a, 1/b, 1/(a b)^2, I1, dI1/da, dI1/db)`` with two divisions.

    Shared by :func:`energy_grad` and :func:`energy_grad_hess`, so that both give the same
    ``W`` to the last bit (the shield's ``h`` and the environment's safety check agree).
    """
    ia = 1.0 / a
    ib = 1.0 / b
    iab = ia * ib
    iab2 = iab * iab
    return ia, ib, iab2, a * a + b * b + iab2, 2.0 * a - 2.0 * iab2 * ia, 2.0 * b - 2.0 * iab2 * ib


@_jit_inline
def _i2_terms(a: float, b: float, ia: float, ib: float) -> tuple[float, float, float]:
    """``(I2, dI2/da, dI2/db)`` given ``1/a`` and ``1/b``."""
    ab = a * b
    return (
        ia * ia + ib * ib + ab * ab,
        -2.0 * ia * ia * ia + 2.0 * a * b * b,
        -2.0 * ib * ib * ib + 2.0 * a * a * b,
    )


@_jit_inline
def _ogden_term(
    m: float, al: float, a: float, b: float, ia: float, ib: float
) -> tuple[float, float, float, float, float, float]:
    """One Ogden term's ``(W, dW/dlam_t, dW/dlam_z, H_tt, H_tz, H_zz)``; 0 when ``m = 0``."""
    if m == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    pa = a**al
    pb = b**al
    pr = 1.0 / (pa * pb)
    return (
        m / al * (pa + pb + pr - 3.0),
        m * (pa - pr) * ia,
        m * (pb - pr) * ib,
        m * ((al - 1.0) * pa + (al + 1.0) * pr) * ia * ia,
        m * al * pr * ia * ib,
        m * ((al - 1.0) * pb + (al + 1.0) * pr) * ib * ib,
    )


@_jit_inline
def _ogden(
    c0: float,
    c1: float,
    c2: float,
    c3: float,
    c4: float,
    c5: float,
    c6: float,
    c7: float,
    a: float,
    b: float,
) -> tuple[float, float, float, float, float, float]:
    """Ogden's ``(W, dW/dlam_t, dW/dlam_z, H_tt, H_tz, H_zz)`` from the terms
    ``(mu_i, alpha_i) = (c_{2i}, c_{2i+1})``; a term with ``mu_i = 0`` is absent.

    Per term, with ``pa = a^alpha``, ``pb = b^alpha`` and ``pr = (a b)^-alpha``:
    ``dW/da = mu (pa - pr)/a``, ``d2W/da2 = mu ((alpha - 1) pa + (alpha + 1) pr)/a^2`` and
    ``d2W/da db = mu alpha pr/(a b)``. Unrolled over the terms and given scalars, not the
    parameter array: of the forms measured (a loop over the array, a separate compiled
    function), this one slows the other models' kernels least (the paper's shielded scenario,
    Neo-Hookean, takes about 73 ns per physics step against 62 ns with no Ogden branch).
    """
    ia = 1.0 / a
    ib = 1.0 / b
    t0 = _ogden_term(c0, c1, a, b, ia, ib)
    t1 = _ogden_term(c2, c3, a, b, ia, ib)
    t2 = _ogden_term(c4, c5, a, b, ia, ib)
    t3 = _ogden_term(c6, c7, a, b, ia, ib)
    return (
        t0[0] + t1[0] + t2[0] + t3[0],
        t0[1] + t1[1] + t2[1] + t3[1],
        t0[2] + t1[2] + t2[2] + t3[2],
        t0[3] + t1[3] + t2[3] + t3[3],
        t0[4] + t1[4] + t2[4] + t3[4],
        t0[5] + t1[5] + t2[5] + t3[5],
    )


@_jit_inline
def energy_grad_hess(
    p: np.ndarray, a: float, b: float
) -> tuple[float, float, float, float, float, float]:
    """``(W, dW/dlam_t, dW/dlam_z, H_tt, H_tz, H_zz)`` of the packed material ``p`` at
    ``(a, b)``."""
    kind = p[P_KIND]
    c0 = p[P_C0]
    c1 = p[P_C1]
    ia, ib, iab2, i1, d1t, d1z = _i1_terms(a, b)
    ia2 = ia * ia
    ib2 = ib * ib
    h1tt = 2.0 + 6.0 * iab2 * ia2
    h1tz = 4.0 * iab2 * ia * ib
    h1zz = 2.0 + 6.0 * iab2 * ib2
    if _WITH_MOONEY_RIVLIN and kind == KIND_MOONEY_RIVLIN:
        i2, d2t, d2z = _i2_terms(a, b, ia, ib)
        h2tt = 6.0 * ia2 * ia2 + 2.0 * b * b
        h2tz = 4.0 * a * b
        h2zz = 6.0 * ib2 * ib2 + 2.0 * a * a
        w = c0 * (i1 - 3.0) + c1 * (i2 - 3.0)
        return (
            w,
            c0 * d1t + c1 * d2t,
            c0 * d1z + c1 * d2z,
            c0 * h1tt + c1 * h2tt,
            c0 * h1tz + c1 * h2tz,
            c0 * h1zz + c1 * h2zz,
        )
    if _WITH_GENT and kind == KIND_GENT:
        room = 1.0 - (i1 - 3.0) / c1
        if room <= 0.0:
            return (math.inf, math.nan, math.nan, math.nan, math.nan, math.nan)
        w1 = 0.5 * c0 / room
        w11 = w1 / (c1 * room)
        return (
            -0.5 * c0 * c1 * math.log1p(-(i1 - 3.0) / c1),
            w1 * d1t,
            w1 * d1z,
            w1 * h1tt + w11 * d1t * d1t,
            w1 * h1tz + w11 * d1t * d1z,
            w1 * h1zz + w11 * d1z * d1z,
        )
    if _WITH_OGDEN and kind == KIND_OGDEN:
        return _ogden(c0, c1, p[P_C0 + 2], p[P_C0 + 3], p[P_C0 + 4], p[P_C0 + 5],
                      p[P_C0 + 6], p[P_C0 + 7], a, b)  # fmt: skip
    if _WITH_NEO_HOOKEAN and kind == KIND_NEO_HOOKEAN:
        w1 = 0.5 * c0
        return (w1 * (i1 - 3.0), w1 * d1t, w1 * d1z, w1 * h1tt, w1 * h1tz, w1 * h1zz)
    return (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)  # a kind not compiled


@_jit_inline
def energy_grad(p: np.ndarray, a: float, b: float) -> tuple[float, float, float]:
    """``(W, dW/dlam_t, dW/dlam_z)``: the part of :func:`energy_grad_hess` the dynamics need."""
    kind = p[P_KIND]
    c0 = p[P_C0]
    c1 = p[P_C1]
    ia, ib, iab2, i1, d1t, d1z = _i1_terms(a, b)
    if _WITH_MOONEY_RIVLIN and kind == KIND_MOONEY_RIVLIN:
        i2, d2t, d2z = _i2_terms(a, b, ia, ib)
        return (c0 * (i1 - 3.0) + c1 * (i2 - 3.0), c0 * d1t + c1 * d2t, c0 * d1z + c1 * d2z)
    if _WITH_GENT and kind == KIND_GENT:
        room = 1.0 - (i1 - 3.0) / c1
        if room <= 0.0:
            return (math.inf, math.nan, math.nan)
        w1 = 0.5 * c0 / room
        return (-0.5 * c0 * c1 * math.log1p(-(i1 - 3.0) / c1), w1 * d1t, w1 * d1z)
    if _WITH_OGDEN and kind == KIND_OGDEN:
        w, gt, gz, _, _, _ = _ogden(c0, c1, p[P_C0 + 2], p[P_C0 + 3], p[P_C0 + 4],
                                    p[P_C0 + 5], p[P_C0 + 6], p[P_C0 + 7], a, b)  # fmt: skip
        return w, gt, gz
    if _WITH_NEO_HOOKEAN and kind == KIND_NEO_HOOKEAN:
        w1 = 0.5 * c0
        return (w1 * (i1 - 3.0), w1 * d1t, w1 * d1z)
    return (math.nan, math.nan, math.nan)  # a kind not compiled in this chain


# --- one tube --------------------------------------------------------------------------------


class State(NamedTuple):
    """A tube's state: stretches (dimensionless) and their rates (1/s)."""

    lt: float
    lz: float
    dlt: float
    dlz: float


class Held(NamedTuple):
    """What :func:`hold` returns: the state after the hold, the largest ``W`` over its new
    states (J/m^3), how many of them had ``W > w_safe``, and whether every one was physically
    valid."""

    state: State
    w_max: float
    n_unsafe: int
    ok: bool


#: Per-tube results of the batched hold (:func:`hold_batch`), named like :class:`Held`'s fields.
HOLD_FIELDS = [("w_max", np.float64), ("n_unsafe", np.int64), ("ok", np.bool_)]
HOLD_DTYPE = np.dtype(HOLD_FIELDS)


@_jit
def strain_energy(p: np.ndarray, a: float, b: float) -> float:
    """``W`` in J/m^3 at stretches ``(a, b)`` for the packed parameters ``p``."""
    return energy_grad(p, a, b)[0]


@_jit_inline
def drift_and_gain(
    p: np.ndarray, s: State, gt: float, gz: float
) -> tuple[float, float, float, float]:
    """The tube's equations of motion in control-affine form, ``lam'' = f(s) + g(s) u``
    (docs/model.md section 4), written once for the physics and the shield's barriers.

    :param p: the packed parameters.
    :param s: the state.
    :param gt: ``dW/dlam_t`` at ``s`` (J/m^3), from :func:`energy_grad`.
    :param gz: ``dW/dlam_z`` at ``s`` (J/m^3).
    :return: ``(f_t, f_z, g_t, g_z)``: the drift ``f = -M^-1 (Fv + Fe)`` in 1/s^2 and the gain
        ``g = M^-1 Fext`` in 1/(s^2 Pa).
    """
    at = p[P_AT]
    az = p[P_AZ]
    eta = p[P_ETA]
    ri = p[P_RI]
    imt = p[P_IMT]  # inverse masses: multiplications instead of divisions
    imz = p[P_IMZ]
    f_t = -(eta * at * s.dlt + at * s.lt * gt) * imt
    f_z = -(eta * az * s.dlz + az * s.lz * gz) * imz
    g_t = 2.0 * math.pi * ri * p[P_Z] * s.lt * s.lz * imt
    g_z = math.pi * ri * ri * s.lt * s.lt * imz
    return f_t, f_z, g_t, g_z


@_jit_inline
def softening(p: np.ndarray, w: float) -> float:
    """The Mullins softening ``eta`` (dimensionless) at the virgin energy ``w`` (J/m^3):
    ``1 - (1/r) erf((W_max - w) / (m + beta W_max))`` with ``W_max`` the packed history's,
    or ``w`` where ``w`` exceeds it (on the virgin curve, ``eta = 1``); exactly 1 without
    damage (``P_DR = 0``). Every elastic stress of the softened material is ``eta`` times
    the virgin one (docs/model.md section 14)."""
    ir = p[P_DR]
    if ir == 0.0:
        return 1.0
    wm = max(p[P_WMAX], w)
    return 1.0 - ir * math.erf((wm - w) / (p[P_DM] + p[P_DB] * wm))


@_jit_inline
def pseudo_energy(p: np.ndarray, w: float) -> float:
    """Ogden and Roxburgh's pseudo-elastic energy ``eta W0 + phi(eta)`` (J/m^3) at the virgin
    energy ``w`` after the packed history (``w`` itself without damage): the potential of the
    softened elastic stress (``d/dW0`` of it is ``eta``), which lies between ``W0`` and
    ``W_max``. ``phi`` is written without ``erfinv``: ``erfinv(r (1 - eta))`` is the erf's own
    argument ``y`` (docs/model.md section 14)."""
    ir = p[P_DR]
    if ir == 0.0:
        return w
    wm = max(p[P_WMAX], w)
    scale = p[P_DM] + p[P_DB] * wm
    y = (wm - w) / scale
    e = 1.0 - ir * math.erf(y)
    return e * w + (1.0 - e) * wm - scale * ir * (1.0 - math.exp(-y * y)) / math.sqrt(math.pi)


@_jit_inline
def advance_history(p: np.ndarray, w: float) -> None:
    """Grow a damaged tube's history ``p[P_WMAX]`` to the virgin energy ``w`` (J/m^3) reached,
    in place; nothing without damage (``p`` is then never written)."""
    if p[P_DR] != 0.0 and w > p[P_WMAX]:
        p[P_WMAX] = w


@_jit_inline
def acceleration(p: np.ndarray, s: State, u: float) -> tuple[float, float]:
    """``lam'' = f(s) + g(s) u`` in 1/s^2 at the state ``s`` under ``u`` (Pa)
    (:func:`drift_and_gain`, with the elastic stress softened by :func:`softening`)."""
    w, gt, gz = energy_grad(p, s.lt, s.lz)
    e = softening(p, w)
    f_t, f_z, g_t, g_z = drift_and_gain(p, s, e * gt, e * gz)
    return f_t + g_t * u, f_z + g_z * u


@_jit_inline
def rk4_varying(p: np.ndarray, s: State, u0: float, um: float, u1: float, dt: float) -> State:
    """One classical RK4 step of ``dt`` (s) with the pressure ``u0`` at its start, ``um`` at
    its midpoint and ``u1`` at its end (Pa): a time-varying input, such as a valve's chamber
    (:mod:`soft_tube_gym.physics.valve`). Returns the next state."""
    lt, lz, dlt, dlz = s
    a1t, a1z = acceleration(p, s, u0)
    h = 0.5 * dt
    v2t = dlt + h * a1t
    v2z = dlz + h * a1z
    a2t, a2z = acceleration(p, State(lt + h * dlt, lz + h * dlz, v2t, v2z), um)
    v3t = dlt + h * a2t
    v3z = dlz + h * a2z
    a3t, a3z = acceleration(p, State(lt + h * v2t, lz + h * v2z, v3t, v3z), um)
    v4t = dlt + dt * a3t
    v4z = dlz + dt * a3z
    a4t, a4z = acceleration(p, State(lt + dt * v3t, lz + dt * v3z, v4t, v4z), u1)
    c = dt / 6.0
    return State(
        lt + c * (dlt + 2.0 * v2t + 2.0 * v3t + v4t),
        lz + c * (dlz + 2.0 * v2z + 2.0 * v3z + v4z),
        dlt + c * (a1t + 2.0 * a2t + 2.0 * a3t + a4t),
        dlz + c * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
    )


@_jit_inline
def rk4(p: np.ndarray, s: State, u: float, dt: float) -> State:
    """One classical RK4 step with ``u`` (Pa) held over ``dt`` (s); returns the next state."""
    return rk4_varying(p, s, u, u, u, dt)


@_jit_inline
def state_ok(s: State) -> bool:
    """Physically valid: every stretch (radial included) > 0 and every value finite."""
    if not (
        math.isfinite(s.lt)
        and math.isfinite(s.lz)
        and math.isfinite(s.dlt)
        and math.isfinite(s.dlz)
    ):
        return False
    return s.lt > 0.0 and s.lz > 0.0


@_jit
def hold(p: np.ndarray, s: State, u: float, dt: float, n: int, w_safe: float) -> Held:
    """``n`` RK4 steps of ``dt`` (s) with ``u`` (Pa) held: one control step of one tube,
    judged against ``w_safe`` (J/m^3).

    Stops at the first physically invalid state (``ok`` false), returning it. A damaged
    tube's history ``W_max`` (``p[P_WMAX]``) grows after every physics step to the largest
    ``W`` reached (in a copy: ``p`` is not changed; the caller advances its own from
    ``Held.w_max``).
    """
    if p[P_DR] != 0.0:
        p = p.copy()  # the running history of this hold
    w_max = -math.inf
    n_unsafe = 0
    for _ in range(n):
        s = rk4(p, s, u, dt)
        if not state_ok(s):
            return Held(s, math.inf, n_unsafe + 1, False)
        w = strain_energy(p, s.lt, s.lz)
        w_max = max(w_max, w)
        if w > w_safe:
            n_unsafe += 1
        advance_history(p, w)
    return Held(s, w_max, n_unsafe, True)


# --- many tubes: the one-tube functions, batched outside ---------------------------------------


def batched(body: Any) -> tuple[Any, Any]:
    """``body`` (a loop over tubes written with ``nb.prange``) compiled twice: for one thread
    (``prange`` runs as ``range``) and on numba's threads (``parallel=True``).

    The two are distinct function objects with distinct names (``name`` and
    ``name_parallel``): numba's on-disk cache is keyed on a function's qualified name and
    first line, so one function object compiled twice would share, and mix up, its entries.
    """

    def copy(suffix: str) -> Any:
        name = body.__name__ + suffix
        f = types.FunctionType(body.__code__, body.__globals__, name, body.__defaults__)
        f.__qualname__ = body.__qualname__ + suffix
        f.__doc__ = body.__doc__
        return f

    return _jit(copy("")), _jit_parallel(copy("_parallel"))


def _hold_batch(
    P: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    dt: float,
    n: int,
    w_safe: float,
    S_out: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`hold` for every row of ``S`` ``(N, 4)`` under ``U`` ``(N,)`` (Pa).

    ``P`` is ``(N, P_SIZE)`` (one row per tube) or ``(1, P_SIZE)`` (shared). Writes the next
    states to ``S_out`` ``(N, 4)`` and the rest of :class:`Held` to ``out`` (``HOLD_DTYPE``).
    """
    for i in nb.prange(S.shape[0]):
        p = P[0] if P.shape[0] == 1 else P[i]
        r = hold(p, State(S[i, 0], S[i, 1], S[i, 2], S[i, 3]), U[i], dt, n, w_safe)
        S_out[i, 0], S_out[i, 1], S_out[i, 2], S_out[i, 3] = r.state
        out[i].w_max = r.w_max
        out[i].n_unsafe = r.n_unsafe
        out[i].ok = r.ok


#: :func:`_hold_batch` on one thread, and on numba's threads (the same numbers, row for row).
hold_batch, hold_batch_parallel = batched(_hold_batch)

#: Batches at least this large use the parallel kernels (below it, thread start-up dominates).
PARALLEL_MIN_ROWS = 256


# --- entry points for Python callers (plain arguments: cheap to pass) -------------------------


@_jit
def hold_state(
    p: np.ndarray, s: np.ndarray, u: float, dt: float, n: int, w_safe: float
) -> tuple[float, float, float, float, float, int, bool]:
    """:func:`hold` from a state array ``s`` ``(4,)``, flattened for Python:
    ``(lt, lz, dlt, dlz, w_max, n_unsafe, ok)``."""
    r = hold(p, State(s[0], s[1], s[2], s[3]), u, dt, n, w_safe)
    return r.state.lt, r.state.lz, r.state.dlt, r.state.dlz, r.w_max, r.n_unsafe, r.ok


@_jit
def rk4_step(p: np.ndarray, s: np.ndarray, u: float, dt: float) -> np.ndarray:
    """:func:`rk4` on a state array ``(4,)``; returns a new array."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = rk4(p, State(s[0], s[1], s[2], s[3]), u, dt)
    return out


@_jit
def rollout(p: np.ndarray, s0: np.ndarray, u_seq: np.ndarray, dt: float) -> np.ndarray:
    """States ``(len(u_seq) + 1, 4)`` from ``s0`` under the held inputs ``u_seq`` (Pa), a
    damaged tube's history advancing after every step as in :func:`hold`."""
    if p[P_DR] != 0.0:
        p = p.copy()
    traj = np.empty((u_seq.shape[0] + 1, 4))
    s = State(s0[0], s0[1], s0[2], s0[3])
    traj[0, 0], traj[0, 1], traj[0, 2], traj[0, 3] = s
    for k in range(u_seq.shape[0]):
        s = rk4(p, s, u_seq[k], dt)
        traj[k + 1, 0], traj[k + 1, 1], traj[k + 1, 2], traj[k + 1, 3] = s
        if p[P_DR] != 0.0:
            advance_history(p, strain_energy(p, s.lt, s.lz))
    return traj


# --- one chain per set of material kinds --------------------------------------------------------


def kinds_of(*P: np.ndarray) -> frozenset[int]:
    """The material kind codes in packed parameter arrays (``(P_SIZE,)`` or ``(N, P_SIZE)``)."""
    kinds: set[int] = set()
    for p in P:
        column = np.asarray(p, dtype=np.float64).reshape(-1, P_SIZE)[:, P_KIND]
        lo, hi = column.min(), column.max()
        codes = [float(lo)] if lo == hi else np.unique(column).tolist()
        for c in codes:
            if c not in KIND_FLAGS.values():
                raise ValueError(f"unknown material kind code {c!r} in packed parameters")
            kinds.add(int(c))
    return frozenset(kinds)


def chain_of(module_name: str) -> Callable[..., Any]:
    """The ``chain(*P)`` function of a kernel module (this one, or a module that calls it and
    lists it in ``KERNEL_DEPENDS``): ``chain(*P)`` is that module's kernels, and those of the
    modules it depends on, compiled for the material kinds of the packed parameter arrays
    ``P`` only (see :mod:`soft_tube_gym.physics._specialize`). Memoised; a chain compiles
    nothing until one of its functions is first called.

    :param module_name: the kernel module's ``__name__`` (each module defines
        ``chain = chain_of(__name__)``).
    """

    def chain(*P: np.ndarray) -> Any:
        module = sys.modules[module_name]
        depends = getattr(module, "KERNEL_DEPENDS", ())
        return specialize(module, kinds_of(*P), KIND_FLAGS, depends)

    chain.__doc__ = (
        f"The kernels of :mod:`{module_name}` compiled for the material kinds of the packed "
        "parameters ``P`` only (plant and model): ``chain(p).hold_state(p, ...)``."
    )
    return chain


#: this module's kernels for the material kinds of ``P``: ``chain(p).hold_state(p, ...)``
chain = chain_of(__name__)
