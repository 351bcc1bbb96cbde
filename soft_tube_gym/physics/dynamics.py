"""Reference (NumPy) implementation of the tube's dynamics, docs/model.md sections 3-4.

State ``s = [lam_t, lam_z, dlam_t, dlam_z]`` (stretches, dimensionless; rates in 1/s), input
``u`` the gauge pressure in Pa. Every function broadcasts over leading axes, so it works on one
state ``(4,)`` and on a batch ``(N, 4)`` (``u`` a scalar or shape ``(N,)``); it also accepts
complex input, so derivatives can be checked by complex step.

    M lam'' + Fv(lam') + Fe(lam) = Fext(lam) u
    Fe   = A * lam * dW/dlam,          A = [Z t, 2 pi Rm t]          (N)
    Fv   = eta * A * lam'                                             (N)
    M    = diag(rho pi (Ro^4 - Ri^4) Z / (2 Ri), rho pi/3 (Ro^2 - Ri^2) Z^2)   (kg m)
    Fext = [2 pi Ri lam_t Z lam_z, pi Ri^2 lam_t^2]                   (m^2)

A damaged material (``params.damage``, the Mullins effect of
:mod:`soft_tube_gym.physics.damage`) multiplies ``Fe`` by the softening ``eta(W, W_max)``, where
``W_max`` (J/m^3) is the largest virgin energy reached before the step: the functions of the
elastic force take it as ``w_max`` (default 0, a virgin tube), and :func:`rk4_hold` advances
it after every step, as the compiled holds do. The damaged forms take real input only.

These functions are the readable reference; :mod:`soft_tube_gym.physics.kernels` holds the
compiled kernels used in hot loops, and the tests check that both agree.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from soft_tube_gym.physics.params import TubeParams


def radial_stretch(lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
    """Radial stretch from incompressibility, ``lam_r = 1 / (lam_t lam_z)``."""
    return 1.0 / (np.asarray(lam_t) * np.asarray(lam_z))


def mass_matrix(params: TubeParams) -> NDArray:
    """The constant, diagonal mass matrix ``M`` in kg*m, shape ``(2, 2)``."""
    return np.diag(params.mass_diag_kg_m)


def elastic_force(params: TubeParams, lam: ArrayLike, w_max: ArrayLike = 0.0) -> NDArray:
    """Elastic restoring force ``Fe_i = eta A_i lam_i dW/dlam_i`` in N, shape ``(..., 2)``;
    ``eta = 1`` without damage, else the softening after the history ``w_max`` (J/m^3)."""
    lam = np.asarray(lam)
    grad = params.material.gradient(lam[..., 0], lam[..., 1])
    force = np.asarray(params.geometry.projected_areas_m2) * lam * grad
    if params.damage is None:
        return force
    w0 = params.material.energy(lam[..., 0], lam[..., 1])
    return params.damage.softening(w0, w_max)[..., None] * force


def damping_force(params: TubeParams, dlam: ArrayLike) -> NDArray:
    """Viscous force ``Fv = eta [Z t dlam_t, 2 pi Rm t dlam_z]`` in N, shape ``(..., 2)``."""
    return params.damping_pa_s * np.asarray(params.geometry.projected_areas_m2) * np.asarray(dlam)


def pressure_force(params: TubeParams, lam: ArrayLike) -> NDArray:
    """Force per unit pressure ``Fext = [2 pi Ri lam_t Z lam_z, pi Ri^2 lam_t^2]`` in m^2."""
    lam = np.asarray(lam)
    ri, z = params.geometry.inner_radius_m, params.geometry.length_m
    lt, lz = lam[..., 0], lam[..., 1]
    return np.stack([2.0 * math.pi * ri * z * lt * lz, math.pi * ri**2 * lt**2], axis=-1)


def drift(params: TubeParams, s: ArrayLike, w_max: ArrayLike = 0.0) -> NDArray:
    """Drift ``f(s) = [lam', -M^-1 (Fv + Fe)]`` in SI units, shape ``(..., 4)`` (``w_max``:
    a damaged tube's history, J/m^3)."""
    s = np.asarray(s)
    lam, dlam = s[..., :2], s[..., 2:]
    acc = -(damping_force(params, dlam) + elastic_force(params, lam, w_max)) / np.asarray(
        params.mass_diag_kg_m
    )
    return np.concatenate([dlam, acc], axis=-1)


def input_vector(params: TubeParams, s: ArrayLike) -> NDArray:
    """Input vector ``g(s) = [0, 0, M^-1 Fext]`` in 1/(Pa s^2), shape ``(..., 4)``."""
    s = np.asarray(s)
    b = pressure_force(params, s[..., :2]) / np.asarray(params.mass_diag_kg_m)
    return np.concatenate([np.zeros_like(b), b], axis=-1)


def state_derivative(
    params: TubeParams, s: ArrayLike, u: ArrayLike, w_max: ArrayLike = 0.0
) -> NDArray:
    """``s' = f(s) + g(s) u`` with ``u`` in Pa (scalar or shape ``(...)``)."""
    u = np.asarray(u)
    return drift(params, s, w_max) + input_vector(params, s) * u[..., None]


def rk4_step(
    params: TubeParams, s: ArrayLike, u: ArrayLike, dt: float, w_max: ArrayLike = 0.0
) -> NDArray:
    """One classical RK4 step of length ``dt`` (s) with the pressure ``u`` (Pa) held constant
    (``w_max``: a damaged tube's history before the step, J/m^3, held over it)."""
    s = np.asarray(s)
    k1 = state_derivative(params, s, u, w_max)
    k2 = state_derivative(params, s + 0.5 * dt * k1, u, w_max)
    k3 = state_derivative(params, s + 0.5 * dt * k2, u, w_max)
    k4 = state_derivative(params, s + dt * k3, u, w_max)
    return s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_hold(
    params: TubeParams, s: ArrayLike, u: float, dt: float, n: int, w_max: float = 0.0
) -> tuple[NDArray, float]:
    """``n`` RK4 steps of one tube ``(4,)`` with ``u`` (Pa) held, a damaged tube's history
    ``w_max`` (J/m^3) growing after each step to the largest virgin ``W`` reached. Returns
    the state and the history after the hold."""
    s = np.asarray(s, dtype=float)
    for _ in range(n):
        s = rk4_step(params, s, u, dt, w_max)
        w_max = max(w_max, float(params.material.energy(s[0], s[1])))
    return s, w_max
