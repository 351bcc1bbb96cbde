"""The HOCBF-QP material-safety shield for the tube (physics-level API, no Gymnasium)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shields import kernels as SK
from shields.barriers import Barrier, MaterialBarrier
from shields.qp import OSQPProjector, Projection, Status, project_closed_form
from soft_tube_gym.physics import kernels as PK
from soft_tube_gym.physics.params import TubeParams

Solver = Literal["closed_form", "osqp"]


@dataclass(frozen=True)
class BarrierState:
    """Barrier quantities at one state, one entry per barrier.

    ``h`` (barrier units: J/m^3 for material), ``h_dot`` (per s), ``psi1 = h' + a1 h``, and the
    row ``a u <= b`` on the pressure ``u`` in Pa.
    """

    h: NDArray
    h_dot: NDArray
    psi1: NDArray
    a: NDArray
    b: NDArray


@dataclass(frozen=True)
class ShieldedRun:
    """An open-loop shielded run: states ``(n+1, 4)``, nominal and applied input ``(n,)`` (Pa),
    status codes and slack ``(n,)``, and the smallest barrier value ``h`` at each state."""

    states: NDArray
    u_nom: NDArray
    u_safe: NDArray
    status: NDArray
    slack: NDArray
    h: NDArray


class HOCBFShield:
    """Minimally change a nominal pressure so that the tube stays in every barrier's safe set.

    :param params: the tube model the shield uses (its own model of the plant).
    :param barriers: barriers enforced together, one QP row each (default: material safety
        with the paper's gains and ``W_safe``).
    :param u_min: lower pressure bound in Pa (default: none, as in the paper).
    :param u_max: upper pressure bound in Pa (default: none).
    :param dt: physics step in s over which the input is held.
    :param sampled_data: if true (default), check the next RK4 state and lower the input when the
        hold would let it leave ``C1 ∩ C2`` (see :func:`shields.kernels.sampled_correction`); if
        false, the plain continuous-time HOCBF-QP.
    :param solver: ``"closed_form"`` (default, exact and compiled) or ``"osqp"``.
    """

    def __init__(
        self,
        params: TubeParams,
        barriers: Sequence[Barrier] = (MaterialBarrier(),),
        u_min: float = -math.inf,
        u_max: float = math.inf,
        dt: float = 1e-4,
        sampled_data: bool = True,
        solver: Solver = "closed_form",
    ) -> None:
        if not isinstance(params, TubeParams):
            raise ValueError(f"params must be a TubeParams, got {params!r}")
        if len(barriers) == 0:
            raise ValueError("barriers must name at least one barrier, got none")
        u_min, u_max, dt = float(u_min), float(u_max), float(dt)
        if math.isnan(u_min) or math.isnan(u_max) or not u_min <= u_max:
            raise ValueError(f"need u_min <= u_max, got u_min={u_min!r}, u_max={u_max!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if solver not in ("closed_form", "osqp"):
            raise ValueError(f"solver must be 'closed_form' or 'osqp', got {solver!r}")
        self.params = params
        self.barriers = tuple(barriers)
        self.u_min, self.u_max, self.dt = u_min, u_max, dt
        self.sampled_data = bool(sampled_data)
        self.solver = solver
        self._p = params.packed()
        self._B = np.stack([b.packed() for b in self.barriers])
        self._a = np.empty(len(self.barriers))
        self._b = np.empty(len(self.barriers))
        self._osqp = OSQPProjector(len(self.barriers)) if solver == "osqp" else None

    @property
    def packed_barriers(self) -> NDArray:
        """The barrier array ``(m, B_SIZE)`` read by the compiled kernels."""
        return self._B

    def evaluate(self, s: ArrayLike) -> BarrierState:
        """Barrier values, rates, ``psi1`` and QP rows at the state ``s`` ``(4,)``."""
        lt, lz, dlt, dlz = (float(x) for x in np.asarray(s, dtype=np.float64).reshape(4))
        out = [SK.barrier_terms(self._p, self._B, j, lt, lz, dlt, dlz) for j in range(len(self._B))]
        h, hd, a, b, _ = (np.array(col) for col in zip(*out, strict=True))
        return BarrierState(h=h, h_dot=hd, psi1=hd + self._B[:, 3] * h, a=a, b=b)

    def psi2(self, s: ArrayLike, u: float) -> NDArray:
        """``psi2(s, u) = b - a u`` per barrier for the configured form (units of h / s^2)."""
        st = self.evaluate(s)
        return st.b - st.a * float(u)

    def project(self, s: ArrayLike, u_nom: float) -> Projection:
        """The safe input for state ``s`` (4,) and nominal pressure ``u_nom`` (Pa)."""
        s = np.asarray(s, dtype=np.float64).reshape(4)
        if not np.isfinite(u_nom):
            raise ValueError(f"u_nom must be a finite pressure in Pa, got {u_nom!r}")
        st = self.evaluate(s)
        if self._osqp is not None:
            res = self._osqp.solve(st.a, st.b, u_nom, self.u_min, self.u_max)
        else:
            res = project_closed_form(st.a, st.b, u_nom, self.u_min, self.u_max)
        if not self.sampled_data:
            return res
        u, ok = SK.sampled_correction(self._p, self._B, *s, res.u, self.u_min, self.u_max, self.dt)
        if not ok:
            return Projection(float(u), Status.SAMPLED_FAILED, res.slack)
        if u != res.u:
            return Projection(float(u), Status.SAMPLED_CORRECTED, res.slack)
        return res

    def step(self, s: ArrayLike, u_nom: float) -> tuple[NDArray, Projection]:
        """Project, then take one RK4 step of ``dt`` with the safe input held."""
        res = self.project(s, u_nom)
        return PK.rk4_step(self._p, np.asarray(s, dtype=np.float64), res.u, self.dt), res

    def run(self, s0: ArrayLike, u_nom: ArrayLike) -> ShieldedRun:
        """Shielded run from ``s0`` under the nominal sequence ``u_nom`` (Pa), compiled loop.

        Uses the closed-form projection (the OSQP solver gives the same inputs; see the tests).
        """
        u_nom = np.ascontiguousarray(u_nom, dtype=np.float64)
        if u_nom.ndim != 1 or not np.all(np.isfinite(u_nom)):
            raise ValueError("u_nom must be a 1-D sequence of finite pressures in Pa")
        s0 = np.ascontiguousarray(s0, dtype=np.float64).reshape(4)
        traj, us, st, sl, hs = SK.run_shielded(
            self._p, self._B, s0, u_nom, self.u_min, self.u_max, self.dt, self.sampled_data
        )
        return ShieldedRun(traj, u_nom, us, st, sl, hs)
