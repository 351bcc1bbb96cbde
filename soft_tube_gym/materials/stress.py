"""Nominal stress of the homogeneous tension tests, derived once from ``W(I1, I2)``.

Each test stretches an incompressible block along direction 1 with stretch ``lam``:

============  ===================================  ==========================================
mode          principal stretches                  nominal stress ``P`` (Pa)
============  ===================================  ==========================================
uniaxial      ``lam, lam^-1/2, lam^-1/2``          ``2 (lam - lam^-2) (W1 + W2 / lam)``
equibiaxial   ``lam, lam, lam^-2``                 ``2 (lam - lam^-5) (W1 + lam^2 W2)``
pure_shear    ``lam, 1, lam^-1``                   ``2 (lam - lam^-3) (W1 + W2)``
============  ===================================  ==========================================

with ``W1 = dW/dI1`` and ``W2 = dW/dI2`` (Pa). Each follows from the incompressible Cauchy
stress difference ``sigma_i - sigma_j = 2 (lam_i^2 - lam_j^2) (W1 + lam_k^2 W2)`` with the
unloaded direction traction-free, and ``P = sigma_1 / lam``. Work conjugacy gives an
independent check that the tests use: along each path ``dW/dlam = P`` (uniaxial, pure shear)
and ``dW/dlam = 2 P`` (equibiaxial: two loaded directions).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
    return material.energy_invariants(*invariants(mode, lam))


def nominal_stress(material: StrainEnergy, mode: str, lam: ArrayLike) -> NDArray:
    """The nominal (first Piola-Kirchhoff) stress ``P`` (Pa) of ``mode`` at stretch ``lam``."""
    x = np.asarray(lam)
    w1, w2 = material.partials(*invariants(mode, x))[:2]
    if mode == "uniaxial":
        return 2 * (x - x**-2.0) * (w1 + w2 / x)
    if mode == "equibiaxial":
        return 2 * (x - x**-5.0) * (w1 + x**2 * w2)
    if mode == "pure_shear":
        return 2 * (x - x**-3.0) * (w1 + w2)
    raise ValueError(f"unknown mode {mode!r}; modes are {list(LOADED)}")
