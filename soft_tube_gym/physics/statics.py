"""The tube's static equilibrium: the stretches a constant pressure holds at rest.

At rest the elastic and pressure forces balance in both directions,
``Fe(lam) = Fext(lam) u`` (docs/model.md section 3): two equations in ``(lam_z, u)`` for a
given ``lam_t``. Eliminating ``u`` leaves one equation in ``lam_z``,
``Fe_t Fext_z - Fe_z Fext_t = 0``, solved here by ``brentq``; ``u = Fe_t / Fext_t`` follows.

This is the one solver of the statics: the PID's feedforward table
(:class:`agents.controllers.baselines.StaticInverse`) and a material's safe reach
(:func:`soft_tube_gym.tensile.equilibrium.safe_reach`) both call :func:`equilibrium`. It uses
the NumPy model (:mod:`soft_tube_gym.physics.dynamics`), not the kernels.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from soft_tube_gym.physics.dynamics import elastic_force, pressure_force
from soft_tube_gym.physics.params import TubeParams

#: The axial stretches searched for a root when no guess brackets one (dimensionless).
LAM_Z_SEARCH = (0.3, 3.0)
#: A guess brackets its search by this factor either side.
GUESS_FACTOR = 1.15


def axial_residual(params: TubeParams, lam_t: float, lam_z: float) -> float:
    """``Fe_t Fext_z - Fe_z Fext_t`` at ``(lam_t, lam_z)`` (N^2 m^2 per Pa; its sign is what
    matters): zero where one pressure balances both directions. Not finite beyond a
    limited-chain material's limit (Gent)."""
    lam = np.array([lam_t, lam_z])
    with np.errstate(all="ignore"):
        fe, fx = elastic_force(params, lam), pressure_force(params, lam)
        return float(fe[0] * fx[1] - fe[1] * fx[0])


def equilibrium(
    params: TubeParams, lam_t: float, guess: float | None = None
) -> tuple[float, float]:
    """``(lam_z, u)``: the static equilibrium at circumferential stretch ``lam_t``, its axial
    stretch and the pressure that holds it (Pa).

    :param params: the tube.
    :param lam_t: the circumferential stretch (dimensionless).
    :param guess: a nearby ``lam_z`` (the previous point of a curve), searched around first;
        without one (or if it brackets no root) the smallest root in :data:`LAM_Z_SEARCH`.
    :raises ValueError: if no ``lam_z`` in :data:`LAM_Z_SEARCH` balances the forces.
    """

    def axial(z: float) -> float:
        return axial_residual(params, lam_t, z)

    def solved(lo: float, hi: float) -> tuple[float, float]:
        lz = brentq(axial, lo, hi, xtol=1e-14)
        lam = np.array([lam_t, lz])
        return lz, float(elastic_force(params, lam)[0] / pressure_force(params, lam)[0])

    def bracketed(fa: float, fb: float) -> bool:
        return bool(np.isfinite(fa) and np.isfinite(fb) and fa * fb <= 0)

    if guess is not None:
        lo, hi = guess / GUESS_FACTOR, guess * GUESS_FACTOR
        if bracketed(axial(lo), axial(hi)):
            return solved(lo, hi)
    grid = np.linspace(*LAM_Z_SEARCH, 271)
    values = [axial(z) for z in grid]
    for lo, hi, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:], strict=True):
        if bracketed(fa, fb):
            return solved(lo, hi)
    raise ValueError(
        f"no static equilibrium found at lam_t = {lam_t}: no lam_z in {LAM_Z_SEARCH} balances "
        "the forces"
    )
