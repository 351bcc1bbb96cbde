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
* :class:`Ogden` ``W = sum_i mu_i/alpha_i (l1^alpha_i + l2^alpha_i + l3^alpha_i - 3)`` with
  ``N <= MAX_OGDEN_TERMS`` terms, a function of the principal stretches rather than of
  ``(I1, I2)``; small-strain shear modulus ``mu = 1/2 sum_i mu_i alpha_i``. Every term must
  satisfy ``mu_i alpha_i > 0`` (Ogden's stability condition).

The first three are :class:`InvariantStrainEnergy` models (``W(I1, I2)``); every model also
gives ``W`` and the Kirchhoff stresses ``l_i dW/dl_i`` as functions of three principal
stretches (:meth:`StrainEnergy.principal_energy`, :meth:`StrainEnergy.kirchhoff`), from which
:mod:`soft_tube_gym.tensile.stress` derives the tension tests' stresses once for all models.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from soft_tube_gym.physics.validation import real

#: Kind codes shared with :mod:`soft_tube_gym.physics.kernels`.
KIND_NEO_HOOKEAN = 0
KIND_MOONEY_RIVLIN = 1
KIND_GENT = 2
KIND_OGDEN = 3

#: Most terms an :class:`Ogden` model may have (the compiled kernels reserve a slot per term).
MAX_OGDEN_TERMS = 4
#: Material coefficients in the packed parameter vector: ``2 * MAX_OGDEN_TERMS``.
N_COEFFICIENTS = 2 * MAX_OGDEN_TERMS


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
    """Interface of an incompressible, isotropic strain-energy model in J/m^3.

    A model gives ``W`` with its gradient and Hessian in the tube's ``(lam_t, lam_z)``
    (:meth:`derivatives`), and ``W`` and the Kirchhoff stresses of three principal stretches
    (:meth:`principal_energy`, :meth:`kirchhoff`) for the tension tests.
    """

    #: Kind code read by the compiled kernels.
    kind: ClassVar[int]

    @property
    @abstractmethod
    def coefficients(self) -> tuple[float, ...]:
        """The numbers the compiled kernels need for this model (at most
        :data:`N_COEFFICIENTS`; the packed vector pads the rest with zeros)."""

    @property
    @abstractmethod
    def shear_modulus_pa(self) -> float:
        """Small-strain shear modulus in Pa."""

    @abstractmethod
    def with_shear_modulus(self, mu_pa: float) -> StrainEnergy:
        """A copy whose small-strain shear modulus is ``mu_pa`` (other ratios kept)."""

    @abstractmethod
    def derivatives(self, lam_t: ArrayLike, lam_z: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """``(W, gradient, Hessian)`` at ``(lam_t, lam_z)``: J/m^3, Pa ``(..., 2)`` and Pa
        ``(..., 2, 2)``."""

    @abstractmethod
    def principal_energy(self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike) -> NDArray:
        """``W`` (J/m^3) at principal stretches with ``l1 l2 l3 = 1``."""

    @abstractmethod
    def kirchhoff(
        self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike
    ) -> tuple[NDArray, NDArray, NDArray]:
        """``l_i dW/dl_i`` (Pa) for ``i = 1, 2, 3``, ``W`` taken as a function of three
        independent stretches: the Kirchhoff stresses up to the common pressure."""

    def energy(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """Strain energy density ``W`` in J/m^3 at stretches ``(lam_t, lam_z)``."""
        a = np.asarray(lam_t)
        b = np.asarray(lam_z)
        return self.principal_energy(a, b, 1.0 / (a * b))

    def gradient(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """``[dW/dlam_t, dW/dlam_z]`` in Pa, shape ``(..., 2)``."""
        return self.derivatives(lam_t, lam_z)[1]

    def hessian(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        """Hessian of ``W`` in ``(lam_t, lam_z)`` in Pa, shape ``(..., 2, 2)``."""
        return self.derivatives(lam_t, lam_z)[2]


class InvariantStrainEnergy(StrainEnergy):
    """A model ``W(I1, I2)``: subclasses give ``W`` and its partial derivatives in the
    invariants; this class turns them into everything :class:`StrainEnergy` promises."""

    @abstractmethod
    def energy_invariants(self, i1: NDArray, i2: NDArray) -> NDArray:
        """``W(I1, I2)`` in J/m^3."""

    @abstractmethod
    def partials(self, i1: NDArray, i2: NDArray) -> tuple[NDArray, ...]:
        """``(W_1, W_2, W_11, W_12, W_22)``: partial derivatives in the invariants, Pa."""

    def energy(self, lam_t: ArrayLike, lam_z: ArrayLike) -> NDArray:
        i1, i2 = invariants(lam_t, lam_z)
        return self.energy_invariants(i1, i2)

    def principal_energy(self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike) -> NDArray:
        x, y, z = (np.asarray(v) ** 2 for v in (l1, l2, l3))
        return self.energy_invariants(x + y + z, x * y + y * z + z * x)

    def kirchhoff(
        self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike
    ) -> tuple[NDArray, NDArray, NDArray]:
        # l_i dI1/dl_i = 2 l_i^2 and l_i dI2/dl_i = 2 l_i^2 (l_j^2 + l_k^2)
        x, y, z = (np.asarray(v) ** 2 for v in (l1, l2, l3))
        w1, w2 = self.partials(x + y + z, x * y + y * z + z * x)[:2]
        return (
            2 * x * (w1 + w2 * (y + z)),
            2 * y * (w1 + w2 * (z + x)),
            2 * z * (w1 + w2 * (x + y)),
        )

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
class NeoHookean(InvariantStrainEnergy):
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
class MooneyRivlin(InvariantStrainEnergy):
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
class Gent(InvariantStrainEnergy):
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
        if not isinstance(x, np.ndarray | np.generic | float | complex):
            # a symbolic value (CasADi, for agents.controllers.nmpc): the formula, without the guard
            return -0.5 * self.mu_pa * self.jm * np.log1p(-x)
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


def _terms(name: str, value: Any) -> tuple[float, ...]:
    """One number per Ogden term from a sequence or 1-D array (a bare number: one term)."""
    if isinstance(value, str) or not (isinstance(value, Sequence) or np.ndim(value) == 1):
        value = (value,)
    value = list(value)
    if not 1 <= len(value) <= MAX_OGDEN_TERMS:
        raise ValueError(
            f"Ogden.{name} must have 1 to {MAX_OGDEN_TERMS} terms, got {len(value)}: {value!r}"
        )
    return tuple(real(f"Ogden.{name}[{i}]", v) for i, v in enumerate(value))


@dataclass(frozen=True)
class Ogden(StrainEnergy):
    """N-term Ogden solid, ``W = sum_i mu_i/alpha_i (l1^alpha_i + l2^alpha_i + l3^alpha_i - 3)``.

    In the tube's stretches ``l1, l2, l3 = lam_t, lam_z, 1/(lam_t lam_z)``. Small-strain shear
    modulus ``mu = 1/2 sum_i mu_i alpha_i`` (Ogden 1972, Proc. R. Soc. Lond. A 326, 565).

    :param mu_pa: the ``mu_i`` in Pa, one per term (1 to :data:`MAX_OGDEN_TERMS` terms).
    :param alpha: the exponents ``alpha_i`` (dimensionless, nonzero), as many as ``mu_pa``.
        Every term must satisfy ``mu_i alpha_i > 0``: Ogden's condition for a stable material
        (each term's shear modulus positive), which also makes ``W >= 0``.
    """

    mu_pa: tuple[float, ...]
    alpha: tuple[float, ...]
    kind: ClassVar[int] = KIND_OGDEN

    def __post_init__(self) -> None:
        mu = _terms("mu_pa", self.mu_pa)
        alpha = _terms("alpha", self.alpha)
        if len(mu) != len(alpha):
            raise ValueError(
                f"Ogden.mu_pa and Ogden.alpha must have as many terms, got {len(mu)} and "
                f"{len(alpha)}"
            )
        for i, (m, a) in enumerate(zip(mu, alpha, strict=True)):
            if not m * a > 0.0:
                raise ValueError(
                    f"Ogden term {i + 1} must satisfy mu_i alpha_i > 0 (stability), got "
                    f"mu_pa[{i}]={m!r}, alpha[{i}]={a!r}"
                )
        object.__setattr__(self, "mu_pa", mu)
        object.__setattr__(self, "alpha", alpha)

    @property
    def coefficients(self) -> tuple[float, ...]:
        """``(mu_1, alpha_1, mu_2, alpha_2, ...)``; the kernels stop at the first ``mu = 0``."""
        return tuple(x for pair in zip(self.mu_pa, self.alpha, strict=True) for x in pair)

    @property
    def shear_modulus_pa(self) -> float:
        return 0.5 * sum(m * a for m, a in zip(self.mu_pa, self.alpha, strict=True))

    def with_shear_modulus(self, mu_pa: float) -> Ogden:
        s = mu_pa / self.shear_modulus_pa
        return Ogden(mu_pa=tuple(m * s for m in self.mu_pa), alpha=self.alpha)

    def principal_energy(self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike) -> NDArray:
        x, y, z = (np.asarray(v) for v in (l1, l2, l3))
        # a sum of arrays is an array (the stubs' sum() allows its start, 0)
        return sum(  # type: ignore[return-value]
            m / a * (x**a + y**a + z**a - 3.0) for m, a in zip(self.mu_pa, self.alpha, strict=True)
        )

    def kirchhoff(
        self, l1: ArrayLike, l2: ArrayLike, l3: ArrayLike
    ) -> tuple[NDArray, NDArray, NDArray]:
        terms = list(zip(self.mu_pa, self.alpha, strict=True))
        return tuple(  # type: ignore[return-value]
            sum(m * np.asarray(v) ** a for m, a in terms) for v in (l1, l2, l3)
        )

    def derivatives(self, lam_t: ArrayLike, lam_z: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """``(W, gradient, Hessian)``; per term, with ``pa = a^alpha``, ``pb = b^alpha`` and
        ``pr = (a b)^-alpha``: ``dW/da = mu (pa - pr)/a``, ``d2W/da2 = mu ((alpha - 1) pa +
        (alpha + 1) pr)/a^2``, ``d2W/da db = mu alpha pr/(a b)`` (and ``b`` alike)."""
        a = np.asarray(lam_t)
        b = np.asarray(lam_z)
        w = gt = gz = htt = htz = hzz = np.zeros(np.broadcast(a, b).shape, dtype=(a * b).dtype)
        for m, al in zip(self.mu_pa, self.alpha, strict=True):
            pa = a**al
            pb = b**al
            pr = 1.0 / (pa * pb)
            w = w + m / al * (pa + pb + pr - 3.0)
            gt = gt + m * (pa - pr) / a
            gz = gz + m * (pb - pr) / b
            htt = htt + m * ((al - 1.0) * pa + (al + 1.0) * pr) / (a * a)
            htz = htz + m * al * pr / (a * b)
            hzz = hzz + m * ((al - 1.0) * pb + (al + 1.0) * pr) / (b * b)
        grad = np.stack([gt, gz], axis=-1)
        hess = np.stack([np.stack([htt, htz], -1), np.stack([htz, hzz], -1)], -2)
        return w, grad, hess


#: Ogden's three-term fit of Treloar's 1944 rubber (R. W. Ogden, Proc. R. Soc. Lond. A 326
#: (1972) 565-584): ``mu_i`` = 0.63, 0.0012, -0.01 MPa with ``alpha_i`` = 1.3, 5.0, -2.0
#: (shear modulus 0.4225 MPa).
OGDEN_1972 = Ogden(mu_pa=(630e3, 1.2e3, -10e3), alpha=(1.3, 5.0, -2.0))

MATERIALS: dict[str, type[StrainEnergy]] = {
    "neo_hookean": NeoHookean,
    "mooney_rivlin": MooneyRivlin,
    "gent": Gent,
    "ogden": Ogden,
}
