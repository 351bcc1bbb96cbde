"""Is RK4 at a given step stable for this tube? The fastest linearised modes against RK4's
stability region.

RK4 applied to ``s' = J s`` multiplies a mode of eigenvalue ``z / dt`` by
``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`` per step; it is stable where ``|R(z)| <= 1`` (on the
negative real axis down to ``z = -2.785``). A stiffer material or a smaller damping moves the
tube's eigenvalues out, so a ``dt`` that suits the paper's silicone can blow up for a stiff
rubber. :func:`check_rk4` linearises the dynamics (complex-step Jacobian of
:func:`soft_tube_gym.physics.dynamics.state_derivative`) at rest and at points of the safe-set
boundary ``W = W_safe`` (at zero and at the highest pressure), and reports the largest ``|R|``
with the step that would keep every one of those modes inside the region. Modes that grow
in the physics itself (``Re > 0``: the inflation instability near the limit point) are left
out: they grow in any integrator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from soft_tube_gym.physics.dynamics import state_derivative
from soft_tube_gym.physics.params import TubeParams


def rk4_amplification(z: NDArray | complex) -> NDArray:
    """RK4's amplification factor ``R(z)`` of one step for ``z = dt * eigenvalue``."""
    z = np.asarray(z)
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


def jacobian(params: TubeParams, s: NDArray, u: float) -> NDArray:
    """``d s' / d s`` (4 x 4, 1/s) at state ``s`` and pressure ``u`` (Pa), by complex step."""
    h = 1e-30
    out = np.empty((4, 4))
    for j in range(4):
        x = np.asarray(s, dtype=complex).copy()
        x[j] += 1j * h
        out[:, j] = np.imag(state_derivative(params, x, u)) / h
    return out


def boundary_states(params: TubeParams, w_safe: float, n: int = 5) -> list[NDArray]:
    """Points of ``W = W_safe`` at rest velocity, for axial stretches around 1."""
    from scipy.optimize import brentq

    material = params.material
    points = []
    for lz in np.linspace(0.8, 1.2, n):
        f = lambda lt, lz=lz: float(material.energy(lt, lz)) - w_safe  # noqa: E731
        if f(1.0) < 0 and f(6.0) > 0:
            points.append(np.array([brentq(f, 1.0, 6.0), lz, 0.0, 0.0]))
    return points


@dataclass(frozen=True)
class Rk4Check:
    """The worst mode over the checked states.

    :param amplification: the largest ``|R(dt * eigenvalue)|`` (stable if ``<= 1``).
    :param fastest_per_s: the largest eigenvalue modulus, 1/s.
    :param stable_dt_s: the largest step (s) that keeps every checked mode stable.
    :param where: which state has the worst mode: ``"rest"``, ``"boundary"`` (on ``W =
        W_safe``: a ``W_safe`` near a material's limit, where it stiffens) or ``"given"``
        (one of the caller's ``points``).
    """

    amplification: float
    fastest_per_s: float
    stable_dt_s: float
    where: str = "rest"

    @property
    def stable(self) -> bool:
        return self.amplification <= 1.0 + 1e-9


def check_rk4(
    params: TubeParams,
    dt: float,
    w_safe: float,
    pressure_high_pa: float,
    points: list[tuple[NDArray, float]] | None = None,
) -> Rk4Check:
    """RK4 at step ``dt`` (s) on the tube's modes at rest and on the safe-set boundary, each at
    zero and at the highest pressure (Pa); ``points``: other ``(state, pressure)`` pairs."""
    given = points is not None
    if points is None:
        states = [np.array([1.0, 1.0, 0.0, 0.0]), *boundary_states(params, w_safe)]
        points = [(s, u) for s in states for u in (0.0, pressure_high_pa)]
    eig = [np.linalg.eigvals(jacobian(params, s, u)) for s, u in points]
    origin = np.concatenate([np.full(len(e), k) for k, e in enumerate(eig)])
    lam = np.concatenate(eig)
    # a mode that grows in the physics itself (an inflation instability, Re > 0) grows in any
    # integrator: only the decaying and oscillating ones say whether dt is small enough
    decaying = lam.real <= 1e-9 * np.abs(lam).max()
    lam, origin = lam[decaying], origin[decaying]
    if lam.size == 0:  # every mode grows in the physics: no step limit to report
        return Rk4Check(0.0, 0.0, float("inf"))
    growth = np.abs(rk4_amplification(dt * lam))
    amp = float(np.max(growth))
    worst = int(origin[int(np.argmax(growth))])
    where = "given" if given else ("rest" if worst < 2 else "boundary")  # rest: points 0, 1
    # the largest stable step: bisection on the step scale (|R| is not monotone in general,
    # but along each ray from 0 it first stays below 1 and then leaves)
    lo, hi = 0.0, dt
    while np.max(np.abs(rk4_amplification(hi * lam))) <= 1.0 + 1e-9:
        lo, hi = hi, hi * 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.max(np.abs(rk4_amplification(mid * lam))) <= 1.0 + 1e-9:
            lo = mid
        else:
            hi = mid
    return Rk4Check(amp, float(np.max(np.abs(lam))), lo, where)
