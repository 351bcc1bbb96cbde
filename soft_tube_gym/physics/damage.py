"""Stress softening after the first loading (the Mullins effect): Ogden and Roxburgh's
pseudo-elastic model on top of any strain energy (docs/model.md section 14).

A virgin elastomer loaded past a stretch it has seen before follows its virgin energy
``W0(lam)``; unloaded and reloaded below that point, it is softer. Ogden and Roxburgh (1999)
write the softened material as the pseudo-elastic energy

    W(lam, eta) = eta W0(lam) + phi(eta)                                    (J/m^3)

whose damage variable ``eta`` in ``(1 - 1/r, 1]`` is, at equilibrium (``dW/deta = 0``),

    eta = 1 - (1/r) erf((W_max - W0(lam)) / (m + beta W_max))

with ``W_max`` the largest virgin energy the material has reached so far: a state of the tube
that only grows. On the virgin curve (``W0 = W_max``) ``eta = 1`` and the material is the
virgin one; below it every stress is ``eta`` times the virgin stress, because ``dW/deta = 0``
makes ``dW/dlam = eta dW0/dlam``. ``phi`` is fixed by ``phi'(eta) = -W0(eta)`` (the
equilibrium condition solved for ``W0``) and ``phi(1) = 0``:

    phi(eta) = (1 - eta) W_max - (m + beta W_max) (1 - exp(-y^2)) / (r sqrt(pi)),
    y = erfinv(r (1 - eta)),

so ``phi(eta) = integral_eta^1 W0(s) ds >= 0``: the energy a cycle from the virgin curve at
``W_max`` back to the rest state dissipates (the area of its stress-stretch loop, tested).

Parameters (:class:`MullinsDamage`): ``r > 1`` (dimensionless: the softening at rest after any
loading is below ``1/r``), ``m > 0`` (J/m^3: how fast the softening grows as ``W0`` falls
below ``W_max``) and ``beta >= 0`` (dimensionless: ``m``'s growth with ``W_max``).

Functions here are the NumPy reference; :mod:`soft_tube_gym.physics.kernels` computes the same
``eta`` in the compiled dynamics, and the tests check the two against each other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from soft_tube_gym.physics.validation import from_mapping, real


def _history(w0: ArrayLike, w_max: ArrayLike) -> tuple[NDArray, NDArray]:
    """``(w0, max(w_max, w0))`` as arrays, the maximum taken on the real parts, so that a
    complex-step derivative passes through (the tests' derivatives, and RK4's stability
    check, differentiate the dynamics that way)."""
    w0 = np.asarray(w0)
    w_max = np.asarray(w_max)
    return w0, np.where(np.real(w_max) >= np.real(w0), w_max, w0)


@dataclass(frozen=True)
class MullinsDamage:
    """Ogden and Roxburgh's (1999) softening parameters (module docstring).

    :param r: ``r > 1`` (dimensionless): at rest, after any loading, the material keeps more
        than ``1 - 1/r`` of its virgin stiffness.
    :param m_j_m3: ``m > 0`` in J/m^3: the drop of ``W0`` below ``W_max`` over which the
        softening develops.
    :param beta: ``beta >= 0`` (dimensionless): ``m`` grows to ``m + beta W_max`` with the
        largest energy reached.

    The defaults are illustrative, not a fit: this project has no cyclic data of the paper's
    silicone (Ecoflex 00-50). They are the values of :data:`ILLUSTRATIVE` (see there).
    """

    r: float = 3.0
    m_j_m3: float = 2000.0
    beta: float = 0.1

    def __post_init__(self) -> None:
        r = real("MullinsDamage.r", self.r)
        if not r > 1.0:
            raise ValueError(
                f"MullinsDamage.r must be > 1 (the softened stiffness stays positive), got {r!r}"
            )
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "m_j_m3", real("MullinsDamage.m_j_m3", self.m_j_m3, "positive"))
        beta = real("MullinsDamage.beta", self.beta)
        if beta < 0.0:
            raise ValueError(f"MullinsDamage.beta must be >= 0, got {beta!r}")
        object.__setattr__(self, "beta", beta)

    @classmethod
    def of(cls, value: MullinsDamage | Mapping[str, Any]) -> MullinsDamage:
        """``value`` itself, or the parameters of a mapping ``{"r", "m_j_m3", "beta"}``
        (the environment's ``damage=`` keyword); a clear error for a wrong key or type."""
        expected = "None, a MullinsDamage or a mapping with the keys r, m_j_m3, beta"
        if not isinstance(value, MullinsDamage) and isinstance(value, Mapping):
            missing = [k for k in ("r", "m_j_m3", "beta") if k not in value]
            if missing:
                raise ValueError(
                    f"damage needs r, m_j_m3 and beta; {missing} missing (MullinsDamage() "
                    "gives the illustrative defaults, not a fit)"
                )
        return from_mapping(cls, value, "damage", expected)

    def packed(self) -> tuple[float, float, float]:
        """``(1/r, m, beta)``: the kernels' slots (``1/r = 0`` there means no damage)."""
        return (1.0 / self.r, self.m_j_m3, self.beta)

    def softening(self, w0: ArrayLike, w_max: ArrayLike) -> NDArray:
        """``eta`` (dimensionless, in ``(1 - 1/r, 1]``) at the virgin energy ``w0`` (J/m^3)
        after the largest virgin energy ``w_max`` (J/m^3); ``w_max`` below ``w0`` is taken as
        ``w0`` (the material is then on its virgin curve, ``eta = 1``)."""
        w0, wm = _history(w0, w_max)
        return 1.0 - special.erf((wm - w0) / (self.m_j_m3 + self.beta * wm)) / self.r

    def dissipation(self, eta: ArrayLike, w_max: ArrayLike) -> NDArray:
        """``phi(eta)`` in J/m^3 after the largest virgin energy ``w_max`` (J/m^3): the
        pseudo-energy's damage part, zero at ``eta = 1``; the energy a cycle from the virgin
        curve at ``w_max`` to the softening ``eta`` and back dissipates."""
        eta = np.asarray(eta)
        wm = np.asarray(w_max)
        y = special.erfinv(self.r * (1.0 - eta))
        scale = self.m_j_m3 + self.beta * wm
        return (1.0 - eta) * wm - scale * (1.0 - np.exp(-(y**2))) / (self.r * math.sqrt(math.pi))

    def energy(self, w0: ArrayLike, w_max: ArrayLike) -> NDArray:
        """The pseudo-elastic energy ``eta W0 + phi(eta)`` in J/m^3 at ``w0`` after ``w_max``."""
        w0, wm = _history(w0, w_max)
        eta = self.softening(w0, wm)
        return eta * w0 + self.dissipation(eta, wm)


#: The illustrative softening of the paper's silicone (:class:`MullinsDamage`'s defaults):
#: ``r = 3``, ``m = 2000 J/m^3``, ``beta = 0.1``. Chosen, not fitted (no cyclic data of this
#: silicone was available to the project): after the tube reached ``W_safe`` (7900 J/m^3) it
#: keeps 67 % of its virgin stiffness at rest, 68 % at half of ``W_safe`` and 88 % at
#: 7000 J/m^3, and the cycle dissipates 2109 J/m^3, 27 % of the work that loaded it.
ILLUSTRATIVE = MullinsDamage()
