"""Barrier functions of relative degree two for the tube, as HOCBF constraint rows.

For a barrier ``h(s)`` whose second derivative contains the pressure ``u`` (Pa), the HOCBF of
docs/model.md section 6 with linear class-K functions ``alpha_i(x) = a_i x`` is

    psi0 = h
    psi1 = h' + a1 h
    psi2 = h'' + (a1 + a2) h' + a1 a2 h >= 0        (the correct form, the default)

and ``psi2 >= 0`` is one linear row ``a u <= b``. The paper's printed constraint (its eq.
"QPMain") uses ``a2 (h' + a1 h)`` in place of ``(a1 + a2) h' + a1 a2 h``: it omits the ``a1 h'``
term of ``psi1'``. It is kept as ``form="paper"`` so the difference can be shown; it does not
render the safe set invariant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from shields import kernels as SK
from soft_tube_gym.physics.validation import real

Form = Literal["correct", "paper"]
_FORMS: dict[str, int] = {"correct": SK.FORM_CORRECT, "paper": SK.FORM_PAPER}
_STRETCH_INDEX: dict[str, int] = {"lam_t": 0, "lam_z": 1}


def _form(owner: str, form: str) -> str:
    if form not in _FORMS:
        raise ValueError(f"{owner}.form must be one of {sorted(_FORMS)}, got {form!r}")
    return form


@dataclass(frozen=True)
class MaterialBarrier:
    """Material safety: ``h = W_safe - W(lam)`` (J/m^3), any strain-energy model.

    :param w_safe_j_m3: critical strain energy ``W_safe`` in J/m^3 (paper: 7.9 kJ/m^3, the
        Neo-Hookean energy at a uniaxial stretch of 2).
    :param alpha1: gain of the first class-K function in 1/s (paper: 2500).
    :param alpha2: gain of the second class-K function in 1/s (paper: 2500).
    :param form: ``"correct"`` (default) or ``"paper"`` (the literal printed constraint).
    """

    w_safe_j_m3: float = 7900.0
    alpha1: float = 2500.0
    alpha2: float = 2500.0
    form: Form = "correct"

    def __post_init__(self) -> None:
        for name in ("w_safe_j_m3", "alpha1", "alpha2"):
            object.__setattr__(
                self, name, real(f"MaterialBarrier.{name}", getattr(self, name), "positive")
            )
        _form("MaterialBarrier", self.form)

    def packed(self) -> np.ndarray:
        """The row of the barrier array read by :mod:`shields.kernels`."""
        return np.array(
            [
                SK.BARRIER_MATERIAL,
                self.w_safe_j_m3,
                0.0,
                self.alpha1,
                self.alpha2,
                _FORMS[self.form],
            ],
            dtype=np.float64,
        )


@dataclass(frozen=True)
class MaxStretchBarrier:
    """A kinematic limit: ``h = lam_max - lam_i`` for ``lam_i`` in ``{lam_t, lam_z}``.

    :param stretch: ``"lam_t"`` (circumferential) or ``"lam_z"`` (axial).
    :param max_stretch: the largest admissible stretch (dimensionless, > 0).
    :param alpha1: first gain in 1/s.
    :param alpha2: second gain in 1/s.
    :param form: ``"correct"`` or ``"paper"``.
    """

    stretch: Literal["lam_t", "lam_z"]
    max_stretch: float
    alpha1: float = 2500.0
    alpha2: float = 2500.0
    form: Form = "correct"

    def __post_init__(self) -> None:
        if self.stretch not in _STRETCH_INDEX:
            raise ValueError(
                f"MaxStretchBarrier.stretch must be 'lam_t' or 'lam_z', got {self.stretch!r}"
            )
        for name in ("max_stretch", "alpha1", "alpha2"):
            object.__setattr__(
                self, name, real(f"MaxStretchBarrier.{name}", getattr(self, name), "positive")
            )
        _form("MaxStretchBarrier", self.form)

    def packed(self) -> np.ndarray:
        """The row of the barrier array read by :mod:`shields.kernels`."""
        return np.array(
            [
                SK.BARRIER_MAX_STRETCH,
                _STRETCH_INDEX[self.stretch],
                self.max_stretch,
                self.alpha1,
                self.alpha2,
                _FORMS[self.form],
            ],
            dtype=np.float64,
        )


Barrier = MaterialBarrier | MaxStretchBarrier
