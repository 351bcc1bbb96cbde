"""Where the tube's static equilibrium meets ``W = W_safe``: the largest safely reachable
stretch, and the pressure it takes.

At rest under a pressure ``u`` the elastic and pressure forces balance in both directions,
``Fe(lam) = Fext(lam) u`` (``docs/model.md`` section 3). Eliminating ``u`` leaves one equation
in ``lam_z`` for each ``lam_t``; along that curve ``W`` grows with ``lam_t`` up to the limit
point, and the safe boundary is one root in ``lam_t``. A material's fitted ``W_safe`` is only
useful if ``pressure_range_pa`` reaches this pressure. The equilibrium itself is
:func:`soft_tube_gym.physics.statics.equilibrium`, the project's one statics solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.statics import equilibrium

__all__ = ["Reach", "equilibrium", "safe_reach"]


@dataclass(frozen=True)
class Reach:
    """The equilibrium on the safe boundary: stretches and pressure (Pa).

    ``limited`` is true when the equilibrium curve folds back (the limit point) before it
    reaches ``W_safe``: then ``lam_t`` is the limit point's and no pressure reaches ``W_safe``
    at rest. ``reached`` is false when neither happens up to the search's largest ``lam_t``
    (then ``lam_t`` and the pressure are that end's, a lower bound of the reach).
    """

    lam_t: float
    lam_z: float
    pressure_pa: float
    limited: bool
    reached: bool = True


def safe_reach(params: TubeParams, w_safe: float, lam_t_max: float = 10.0) -> Reach:
    """The equilibrium where ``W = W_safe`` (or the limit point, if that comes first), searched
    for ``1 < lam_t <= lam_t_max``."""

    guess = [1.0]

    def solve(lt: float) -> tuple[float, float]:
        lz, u = equilibrium(params, lt, guess[0])
        guess[0] = lz
        return lz, u

    def excess(lt: float) -> float:
        lz, _ = solve(lt)
        return float(params.material.energy(lt, lz)) - w_safe

    grid = np.linspace(1.0 + 1e-6, lam_t_max, 1 + int(round(40 * (lam_t_max - 1.0))))
    previous_u, previous_excess = -np.inf, excess(grid[0])
    for a, b in zip(grid[:-1], grid[1:], strict=True):
        try:
            lz_b, u = solve(b)
        except ValueError:
            u = -np.inf
        if u < previous_u:  # past the limit point: the pressure would fall
            lz, u_a = equilibrium(params, a)
            return Reach(float(a), lz, u_a, True)
        previous_u = u
        e_b = float(params.material.energy(b, lz_b)) - w_safe if np.isfinite(u) else np.inf
        if previous_excess <= 0 < e_b:
            lt = brentq(excess, a, b, xtol=1e-13)
            lz, u = equilibrium(params, lt)
            return Reach(float(lt), lz, u, False)
        previous_excess = e_b
    return Reach(float(grid[-1]), float(lz_b), float(u), False, reached=False)
