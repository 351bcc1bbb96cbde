"""Nominal stress of the homogeneous tension tests, derived once from ``W``.

Each test stretches an incompressible block along direction 1 with stretch ``lam``; direction
3 is traction-free:

============  ===================================
mode          principal stretches ``l1, l2, l3``
============  ===================================
uniaxial      ``lam, lam^-1/2, lam^-1/2``
equibiaxial   ``lam, lam, lam^-2``
pure_shear    ``lam, 1, lam^-1``
============  ===================================

With ``tau_i = l_i dW/dl_i`` (Pa; :meth:`~soft_tube_gym.physics.materials.StrainEnergy.kirchhoff`,
``W`` taken as a function of three independent stretches) the incompressible Cauchy stress is
``sigma_i = tau_i - p``; the free direction fixes ``p = tau_3``, so the nominal (first
Piola-Kirchhoff) stress is

    ``P = (tau_1 - tau_3) / lam``

for every model and mode. For a model ``W(I1, I2)`` this is the familiar
``2 (l1^2 - l3^2) (W1 + l2^2 W2) / lam``: uniaxial ``2 (lam - lam^-2) (W1 + W2 / lam)``,
equibiaxial ``2 (lam - lam^-5) (W1 + lam^2 W2)``, pure shear ``2 (lam - lam^-3) (W1 + W2)``;
for Ogden, ``sum_i mu_i (l1^alpha_i - l3^alpha_i) / lam``. Work conjugacy gives an
independent check that the tests use: along each path ``dW/dlam = P`` (uniaxial, pure shear)
and ``dW/dlam = 2 P`` (equibiaxial: two loaded directions).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import StrainEnergy

#: How many directions each mode loads (the factor in ``dW/dlam = k P``).
LOADED = {"uniaxial": 1, "equibiaxial": 2, "pure_shear": 1}


def principal_stretches(mode: str, lam: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """The three principal stretches of ``mode`` at stretch ``lam``."""
    x = np.asarray(lam)
    if mode == "uniaxial":
        return x, x**-0.5, x**-0.5
    if mode == "equibiaxial":
        return x, x, x**-2.0
    if mode == "pure_shear":
        return x, np.ones_like(x), 1.0 / x
    raise ValueError(f"unknown mode {mode!r}; modes are {list(LOADED)}")


def invariants(mode: str, lam: ArrayLike) -> tuple[NDArray, NDArray]:
    """``(I1, I2)`` along the path of ``mode``."""
    l1, l2, l3 = principal_stretches(mode, lam)
    return l1**2 + l2**2 + l3**2, (l1 * l2) ** 2 + (l2 * l3) ** 2 + (l3 * l1) ** 2


def energy(material: StrainEnergy, mode: str, lam: ArrayLike) -> NDArray:
    """The strain energy ``W`` (J/m^3) along the path of ``mode``."""
    return material.principal_energy(*principal_stretches(mode, lam))


def nominal_stress(material: StrainEnergy, mode: str, lam: ArrayLike) -> NDArray:
    """The nominal (first Piola-Kirchhoff) stress ``P`` (Pa) of ``mode`` at stretch ``lam``."""
    x = np.asarray(lam)
    tau1, _, tau3 = material.kirchhoff(*principal_stretches(mode, x))
    return (tau1 - tau3) / x


def cyclic_stress(
    material: StrainEnergy,
    damage: MullinsDamage,
    mode: str,
    lam: ArrayLike,
    w_max_j_m3: float = 0.0,
) -> tuple[NDArray, NDArray]:
    """The nominal stress ``P`` (Pa) of a softening material along a path of stretches
    ``lam`` taken in order (loading, unloading, reloading), and the history ``W_max``
    (J/m^3) after each point: ``P = eta(W0, W_max) P0`` with ``P0`` the virgin
    :func:`nominal_stress` and ``W_max`` the largest virgin energy reached so far, starting
    from ``w_max_j_m3`` (docs/model.md section 14)."""
    x = np.asarray(lam, dtype=float)
    w0 = energy(material, mode, x)
    w_max = np.maximum.accumulate(np.maximum(w0, w_max_j_m3))
    return damage.softening(w0, w_max) * nominal_stress(material, mode, x), w_max
