"""Incompressible, isotropic strain-energy models in the tube's stretch coordinates.

The state uses the circumferential and axial stretches ``(lam_t, lam_z)``; the radial stretch
follows from incompressibility, ``lam_r = 1 / (lam_t lam_z)``. Each model is a function
``W(I1, I2)`` of the invariants

    I1 = lam_t^2 + lam_z^2 + lam_t^-2 lam_z^-2
    I2 = lam_t^-2 + lam_z^-2 + lam_t^2 lam_z^2

and this module gives ``W`` (J/m^3 = Pa), its gradient (Pa) and Hessian (Pa) in
``(lam_t, lam_z)`` by the chain rule through the invariants. All functions broadcast over
leading axes and accept complex input (for complex-step tests).

The elastic force of the tube uses the paper's area projection for every model,
``Fe_i = A_i lam_i dW/dlam_i`` with ``A = [Z t, 2 pi Rm t]`` (N); for Neo-Hookean this is exactly
``mu [Z t (lam_t^2 - lam_r^2), 2 pi Rm t (lam_z^2 - lam_r^2)]`` (docs/model.md section 3).

Models
------
* :class:`NeoHookean` ``W = mu/2 (I1 - 3)``: the paper's model.
* :class:`MooneyRivlin` ``W = C1 (I1 - 3) + C2 (I2 - 3)``; small-strain shear modulus
  ``mu = 2 (C1 + C2)``.
* :class:`Gent` ``W = -mu Jm/2 ln(1 - (I1 - 3)/Jm)``; ``W -> inf`` as ``I1 - 3 -> Jm`` (the
  limiting chain extensibility, which models the approach to failure). Beyond the limit ``W`` is
  ``inf`` and its derivatives ``nan``: such a state is physically invalid.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from soft_tube_gym.physics.validation import real

#: Kind codes shared with :mod:`soft_tube_gym.physics.kernels`.
KIND_NEO_HOOKEAN = 0
KIND_MOONEY_RIVLIN = 1
KIND_GENT = 2


def invariants(lam_t: ArrayLike, lam_z: ArrayLike) -> tuple[NDArray, NDArray]:
    """Invariants ``(I1, I2)`` of the incompressible stretch state (dimensionless)."""
    a = np.asarray(lam_t)
    b = np.asarray(lam_z)
    ab2 = (a * b) ** 2
    return a * a + b * b + 1.0 / ab2, 1.0 / (a * a) + 1.0 / (b * b) + ab2


def _invariant_derivatives(a: NDArray, b: NDArray) -> tuple[NDArray, ...]:
    """Gradients (..., 2) and Hessians (..., 2, 2) of I1 and I2 in (lam_t, lam_z)."""
    dI1 = np.stack([2 * a - 2 / (a**3 * b**2), 2 * b - 2 / (a**2 * b**3)], axis=-1)
    dI2 = np.stack([-2 / a**3 + 2 * a * b**2, -2 / b**3 + 2 * a**2 * b], axis=-1)
    h1_tt = 2 + 6 / (a**4 * b**2)
    h1_tz = 4 / (a**3 * b**3)
    h1_zz = 2 + 6 / (a**2 * b**4)
    h2_tt = 6 / a**4 + 2 * b**2
    h2_tz = 4 * a * b
    h2_zz = 6 / b**4 + 2 * a**2
    d2I1 = np.stack([np.stack([h1_tt, h1_tz], -1), np.stack([h1_tz, h1_zz], -1)], -2)
    d2I2 = np.stack([np.stack([h2_tt, h2_tz], -1), np.stack([h2_tz, h2_zz], -1)], -2)
    return dI1, dI2, d2I1, d2I2


class StrainEnergy(ABC):
    """Interface of an incompressible strain-energy model ``W(I1, I2)`` in J/m^3.

    Subclasses give ``W`` and its partial derivatives in the invariants; this class turns them
    into ``W``, gradient and Hessian in ``(lam_t, lam_z)``.
    """

    #: Kind code read by the compiled kernels.
    kind: ClassVar[int]

    @property
    @abstractmethod
    def coefficients(self) -> tuple[float, float]:
        """The two numbers the compiled kernels need for this model."""

    @property
    @abstractmethod
    def shear_modulus_pa(self) -> float:
        """Small-strain shear modulus in Pa."""

    @abstractmethod
    def energy_invariants(self, i1: NDArray, i2: NDArray) -> NDArray:
        """``W(I1, I2)`` in J/m^3."""

    @abstractmethod
    def partials(self, i1: NDArray, i2: NDArray) -> tuple[NDArray, ...]:
        """``(W_1, W_2, W_11, W_12, W_22)``: partial derivatives in the invariants, Pa."""

    @abstractmethod
    def with_shear_modulus(self, mu_pa: float) -> StrainEnergy:
        """A copy whose small-strain shear modulus is ``mu_pa`` (other ratios kept)."""

    def energy(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """Strain energy density ``W`` in J/m^3 at stretches ``(lam_t, lam_z)``."""
        i1, i2 = invariants(lam_t, lam_z)
        return self.energy_invariants(i1, i2)

    def gradient(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """``[dW/dlam_t, dW/dlam_z]`` in Pa, shape ``(..., 2)``."""
        return self.derivatives(lam_t, lam_z)[1]

    def hessian(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """Hessian of ``W`` in ``(lam_t, lam_z)`` in Pa, shape ``(..., 2, 2)``."""
        return self.derivatives(lam_t, lam_z)[2]

    def derivatives(self, lam_t: ArrayLike, lam_z: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """``(W, gradient, Hessian)`` at once, sharing the invariant computations."""
        a = np.asarray(lam_t)
        b = np.asarray(lam_z)
        i1, i2 = invariants(a, b)
        w1, w2, w11, w12, w22 = (np.asarray(x) for x in self.partials(i1, i2))
        dI1, dI2, d2I1, d2I2 = _invariant_derivatives(a, b)
        grad = w1[..., None] * dI1 + w2[..., None] * dI2
        outer = lambda u, v: u[..., :, None] * v[..., None, :]  # noqa: E731
        hess = (
            w1[..., None, None] * d2I1
            + w2[..., None, None] * d2I2
            + w11[..., None, None] * outer(dI1, dI1)
            + w22[..., None, None] * outer(dI2, dI2)
            + w12[..., None, None] * (outer(dI1, dI2) + outer(dI2, dI1))
        )
        return self.energy_invariants(i1, i2), grad, hess


@dataclass(frozen=True)
class NeoHookean(StrainEnergy):
    """Incompressible Neo-Hookean solid, ``W = mu/2 (I1 - 3)`` (the paper's model).

    :param mu_pa: shear modulus in Pa.
    """

    mu_pa: float
    kind: ClassVar[int] = KIND_NEO_HOOKEAN

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_pa", real("NeoHookean.mu_pa", self.mu_pa, "positive"))

    @property
    def coefficients(self) -> tuple[float, float]:
        return (self.mu_pa, 0.0)

    @property
    def shear_modulus_pa(self) -> float:
        return self.mu_pa

    def energy_invariants(self, i1: NDArray, i2: NDArray) -> NDArray:
        return 0.5 * self.mu_pa * (i1 - 3.0)

    def partials(self, i1: NDArray, i2: NDArray) -> tuple[NDArray, ...]:
        z = np.zeros_like(i1)
        return (z + 0.5 * self.mu_pa, z, z, z, z)

    def with_shear_modulus(self, mu_pa: float) -> NeoHookean:
        return NeoHookean(mu_pa=mu_pa)


@dataclass(frozen=True)
class MooneyRivlin(StrainEnergy):
    """Two-term Mooney-Rivlin solid, ``W = C1 (I1 - 3) + C2 (I2 - 3)``.

    :param c1_pa: first coefficient in Pa (> 0).
    :param c2_pa: second coefficient in Pa (>= 0); ``c2_pa = 0`` is Neo-Hookean with
        ``mu = 2 c1_pa``.
    """

    c1_pa: float
    c2_pa: float
    kind: ClassVar[int] = KIND_MOONEY_RIVLIN

    def __post_init__(self) -> None:
        object.__setattr__(self, "c1_pa", real("MooneyRivlin.c1_pa", self.c1_pa, "positive"))
        object.__setattr__(self, "c2_pa", real("MooneyRivlin.c2_pa", self.c2_pa, "non_negative"))

    @property
    def coefficients(self) -> tuple[float, float]:
        return (self.c1_pa, self.c2_pa)

    @property
    def shear_modulus_pa(self) -> float:
        return 2.0 * (self.c1_pa + self.c2_pa)

    def energy_invariants(self, i1: NDArray, i2: NDArray) -> NDArray:
        return self.c1_pa * (i1 - 3.0) + self.c2_pa * (i2 - 3.0)

    def partials(self, i1: NDArray, i2: NDArray) -> tuple[NDArray, ...]:
        z = np.zeros_like(i1)
        return (z + self.c1_pa, z + self.c2_pa, z, z, z)

    def with_shear_modulus(self, mu_pa: float) -> MooneyRivlin:
        s = mu_pa / self.shear_modulus_pa
        return MooneyRivlin(c1_pa=self.c1_pa * s, c2_pa=self.c2_pa * s)


@dataclass(frozen=True)
class Gent(StrainEnergy):
    """Gent solid, ``W = -mu Jm/2 ln(1 - (I1 - 3)/Jm)``.

    :param mu_pa: small-strain shear modulus in Pa.
    :param jm: limiting value of ``I1 - 3`` (dimensionless, > 0); ``Jm -> inf`` recovers
        Neo-Hookean. States with ``I1 - 3 >= Jm`` are outside the model (``W = inf``).
    """

    mu_pa: float
    jm: float
    kind: ClassVar[int] = KIND_GENT

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_pa", real("Gent.mu_pa", self.mu_pa, "positive"))
        object.__setattr__(self, "jm", real("Gent.jm", self.jm, "positive"))

    @property
    def coefficients(self) -> tuple[float, float]:
        return (self.mu_pa, self.jm)

    @property
    def shear_modulus_pa(self) -> float:
        return self.mu_pa

    def _room(self, i1: NDArray) -> NDArray:
        return 1.0 - (i1 - 3.0) / self.jm

    def energy_invariants(self, i1: NDArray, i2: NDArray) -> NDArray:
        x = (i1 - 3.0) / self.jm
        ok = np.real(x) < 1.0
        safe_x = np.where(ok, x, 0.0)
        return np.where(ok, -0.5 * self.mu_pa * self.jm * np.log1p(-safe_x), np.inf)

    def partials(self, i1: NDArray, i2: NDArray) -> tuple[NDArray, ...]:
        room = self._room(i1)
        ok = np.real(room) > 0
        safe_room = np.where(ok, room, 1.0)
        w1 = np.where(ok, 0.5 * self.mu_pa / safe_room, np.nan)
        w11 = np.where(ok, 0.5 * self.mu_pa / (self.jm * safe_room**2), np.nan)
        z = np.zeros_like(w1)
        return (w1, z, w11, z, z)

    def with_shear_modulus(self, mu_pa: float) -> Gent:
        return Gent(mu_pa=mu_pa, jm=self.jm)


MATERIALS: dict[str, type[StrainEnergy]] = {
    "neo_hookean": NeoHookean,
    "mooney_rivlin": MooneyRivlin,
    "gent": Gent,
}
