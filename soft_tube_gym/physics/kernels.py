"""Compiled (numba) kernels of the tube's dynamics: the inner loop of everything.

The kernels work on plain floats and on the packed parameter vector of
:meth:`soft_tube_gym.physics.params.TubeParams.packed`, whose indices are the ``P_*`` constants
below. Scalar kernels (one state, returned as a tuple) are for the single environment and the
shield; ``*_batch`` kernels loop over rows of an ``(N, 4)`` array, each row with its own
parameter row (``P`` of shape ``(N, P_SIZE)``, ``P_SIZE = 12``) or one shared row (``P`` of shape
``(1, P_SIZE)``).
They implement exactly the arithmetic of :mod:`soft_tube_gym.physics.dynamics`; the tests check
the two against each other.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from soft_tube_gym.physics import materials as _materials
from soft_tube_gym.physics._numba_cache import invalidate_if_stale
from soft_tube_gym.physics.materials import KIND_GENT, KIND_MOONEY_RIVLIN

# the material kind codes are frozen into the compiled code: a change to materials.py must
# drop this module's cache (numba only watches this file)
invalidate_if_stale(__file__, [_materials.__file__])

P_KIND, P_C0, P_C1, P_AT, P_AZ, P_MT, P_MZ, P_ETA, P_RI, P_Z, P_IMT, P_IMZ = range(12)
P_SIZE = 12

# error_model="numpy": IEEE division (inf/nan, detected downstream) without a zero check per
# division, which the default "python" model adds to every one.
_jit = nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
#: Small scalar kernels are inlined into their callers (no call or array refcount overhead).
_jit_inline = nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")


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
def energy_grad_hess(
    kind: float, c0: float, c1: float, a: float, b: float
) -> tuple[float, float, float, float, float, float]:
    """``(W, dW/dlam_t, dW/dlam_z, H_tt, H_tz, H_zz)`` of the model ``kind`` at ``(a, b)``."""
    ia, ib, iab2, i1, d1t, d1z = _i1_terms(a, b)
    ia2 = ia * ia
    ib2 = ib * ib
    h1tt = 2.0 + 6.0 * iab2 * ia2
    h1tz = 4.0 * iab2 * ia * ib
    h1zz = 2.0 + 6.0 * iab2 * ib2
    if kind == KIND_MOONEY_RIVLIN:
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
    if kind == KIND_GENT:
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
    # Neo-Hookean
    w1 = 0.5 * c0
    return (w1 * (i1 - 3.0), w1 * d1t, w1 * d1z, w1 * h1tt, w1 * h1tz, w1 * h1zz)


@_jit_inline
def energy_grad(
    kind: float, c0: float, c1: float, a: float, b: float
) -> tuple[float, float, float]:
    """``(W, dW/dlam_t, dW/dlam_z)``: the part of :func:`energy_grad_hess` the dynamics need."""
    ia, ib, iab2, i1, d1t, d1z = _i1_terms(a, b)
    if kind == KIND_MOONEY_RIVLIN:
        i2, d2t, d2z = _i2_terms(a, b, ia, ib)
        return (c0 * (i1 - 3.0) + c1 * (i2 - 3.0), c0 * d1t + c1 * d2t, c0 * d1z + c1 * d2z)
    if kind == KIND_GENT:
        room = 1.0 - (i1 - 3.0) / c1
        if room <= 0.0:
            return (math.inf, math.nan, math.nan)
        w1 = 0.5 * c0 / room
        return (-0.5 * c0 * c1 * math.log1p(-(i1 - 3.0) / c1), w1 * d1t, w1 * d1z)
    w1 = 0.5 * c0
    return (w1 * (i1 - 3.0), w1 * d1t, w1 * d1z)


@_jit
def strain_energy(p: np.ndarray, a: float, b: float) -> float:
    """``W`` in J/m^3 at stretches ``(a, b)`` for the packed parameters ``p``."""
    return energy_grad(p[P_KIND], p[P_C0], p[P_C1], a, b)[0]


@_jit_inline
def acceleration(
    p: np.ndarray, lt: float, lz: float, dlt: float, dlz: float, u: float
) -> tuple[float, float]:
    """``lam'' = M^-1 (Fext u - Fv - Fe)`` in 1/s^2."""
    _, gt, gz = energy_grad(p[P_KIND], p[P_C0], p[P_C1], lt, lz)
    at = p[P_AT]
    az = p[P_AZ]
    eta = p[P_ETA]
    ri = p[P_RI]
    fxt = 2.0 * math.pi * ri * p[P_Z] * lt * lz
    fxz = math.pi * ri * ri * lt * lt
    ddt = (fxt * u - eta * at * dlt - at * lt * gt) * p[P_IMT]
    ddz = (fxz * u - eta * az * dlz - az * lz * gz) * p[P_IMZ]
    return ddt, ddz


@_jit_inline
def rk4(
    p: np.ndarray, lt: float, lz: float, dlt: float, dlz: float, u: float, dt: float
) -> tuple[float, float, float, float]:
    """One classical RK4 step with ``u`` (Pa) held over ``dt`` (s); returns the next state."""
    a1t, a1z = acceleration(p, lt, lz, dlt, dlz, u)
    h = 0.5 * dt
    v2t = dlt + h * a1t
    v2z = dlz + h * a1z
    a2t, a2z = acceleration(p, lt + h * dlt, lz + h * dlz, v2t, v2z, u)
    v3t = dlt + h * a2t
    v3z = dlz + h * a2z
    a3t, a3z = acceleration(p, lt + h * v2t, lz + h * v2z, v3t, v3z, u)
    v4t = dlt + dt * a3t
    v4z = dlz + dt * a3z
    a4t, a4z = acceleration(p, lt + dt * v3t, lz + dt * v3z, v4t, v4z, u)
    c = dt / 6.0
    return (
        lt + c * (dlt + 2.0 * v2t + 2.0 * v3t + v4t),
        lz + c * (dlz + 2.0 * v2z + 2.0 * v3z + v4z),
        dlt + c * (a1t + 2.0 * a2t + 2.0 * a3t + a4t),
        dlz + c * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
    )


@_jit
def rk4_step(p: np.ndarray, s: np.ndarray, u: float, dt: float) -> np.ndarray:
    """:func:`rk4` on a state array ``(4,)``; returns a new array."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = rk4(p, s[0], s[1], s[2], s[3], u, dt)
    return out


@_jit
def rk4_batch(P: np.ndarray, S: np.ndarray, U: np.ndarray, dt: float, out: np.ndarray) -> None:
    """One RK4 step of every row of ``S`` ``(N, 4)`` under ``U`` ``(N,)``, written to ``out``."""
    shared = P.shape[0] == 1
    for i in range(S.shape[0]):
        p = P[0] if shared else P[i]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = rk4(
            p, S[i, 0], S[i, 1], S[i, 2], S[i, 3], U[i], dt
        )


@_jit
def rollout(p: np.ndarray, s0: np.ndarray, u_seq: np.ndarray, dt: float) -> np.ndarray:
    """States ``(len(u_seq) + 1, 4)`` from ``s0`` under the held inputs ``u_seq`` (Pa)."""
    n = u_seq.shape[0]
    traj = np.empty((n + 1, 4))
    lt, lz, dlt, dlz = s0[0], s0[1], s0[2], s0[3]
    traj[0, 0], traj[0, 1], traj[0, 2], traj[0, 3] = lt, lz, dlt, dlz
    for k in range(n):
        lt, lz, dlt, dlz = rk4(p, lt, lz, dlt, dlz, u_seq[k], dt)
        traj[k + 1, 0], traj[k + 1, 1], traj[k + 1, 2], traj[k + 1, 3] = lt, lz, dlt, dlz
    return traj


@_jit_inline
def state_ok(lt: float, lz: float, dlt: float, dlz: float) -> bool:
    """Physically valid: every stretch (radial included) > 0 and every value finite."""
    if not (math.isfinite(lt) and math.isfinite(lz) and math.isfinite(dlt) and math.isfinite(dlz)):
        return False
    return lt > 0.0 and lz > 0.0


@_jit
def hold(
    p: np.ndarray,
    lt: float,
    lz: float,
    dlt: float,
    dlz: float,
    u: float,
    dt: float,
    n: int,
    w_safe: float,
) -> tuple[float, float, float, float, float, int, bool]:
    """``n`` RK4 steps with ``u`` (Pa) held.

    Returns ``(state..., max W over the new states (J/m^3), number of new states with
    W > w_safe, ok)``. Stops at the first physically invalid state (``ok`` false), returning it.
    """
    w_max = -math.inf
    n_unsafe = 0
    for _ in range(n):
        lt, lz, dlt, dlz = rk4(p, lt, lz, dlt, dlz, u, dt)
        if not state_ok(lt, lz, dlt, dlz):
            return lt, lz, dlt, dlz, math.inf, n_unsafe + 1, False
        w = strain_energy(p, lt, lz)
        w_max = max(w_max, w)
        if w > w_safe:
            n_unsafe += 1
    return lt, lz, dlt, dlz, w_max, n_unsafe, True


@_jit
def hold_rows(
    P: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    dt: float,
    n: int,
    w_safe: float,
    out: np.ndarray,
    w_max: np.ndarray,
    n_unsafe: np.ndarray,
    ok: np.ndarray,
    i0: int,
    i1: int,
) -> None:
    """:func:`hold` for rows ``i0 <= i < i1`` of ``S``; parameters per row or shared."""
    shared = P.shape[0] == 1
    for i in range(i0, i1):
        p = P[0] if shared else P[i]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], w_max[i], n_unsafe[i], ok[i] = hold(
            p, S[i, 0], S[i, 1], S[i, 2], S[i, 3], U[i], dt, n, w_safe
        )


@_jit
def hold_batch(
    P: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    dt: float,
    n: int,
    w_safe: float,
    out: np.ndarray,
    w_max: np.ndarray,
    n_unsafe: np.ndarray,
    ok: np.ndarray,
) -> None:
    """:func:`hold` for every row of ``S`` (N, 4); parameters per row or shared (``P``
    (1, P_SIZE))."""
    hold_rows(P, S, U, dt, n, w_safe, out, w_max, n_unsafe, ok, 0, S.shape[0])


@nb.njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def hold_batch_parallel(
    P: np.ndarray,
    S: np.ndarray,
    U: np.ndarray,
    dt: float,
    n: int,
    w_safe: float,
    out: np.ndarray,
    w_max: np.ndarray,
    n_unsafe: np.ndarray,
    ok: np.ndarray,
    chunks: int,
) -> None:
    """:func:`hold_batch` split into ``chunks`` chunks of rows (one per thread)."""
    N = S.shape[0]
    size = (N + chunks - 1) // chunks
    for c in nb.prange(chunks):
        i0 = c * size
        hold_rows(P, S, U, dt, n, w_safe, out, w_max, n_unsafe, ok, i0, min(N, i0 + size))


#: Batches at least this large use the parallel kernels (below it, thread start-up dominates).
PARALLEL_MIN_ROWS = 256
