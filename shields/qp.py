"""The safety QP ``min 1/2 |u - u_nom|^2`` s.t. the barrier rows and input bounds.

Two solvers give the same answer on feasible problems:

* :func:`project_closed_form`: with a single input the QP is a clip of ``u_nom`` to the interval
  the rows allow; exact, and the fast path (compiled in :func:`shields.kernels.project`).
* :class:`OSQPProjector`: OSQP, set up once and warm-started, updating only ``q``, the row
  coefficients and the bounds per call. Kept as the general solver and as the closed form's
  independent reference: it never calls the closed form, and reports OSQP's own status.

Infeasibility never raises: both return the bounded input that minimises the largest
violation (measured in Pa along each row), with ``Status.INFEASIBLE`` and the remaining
``slack`` (``max_i a_i u - b_i``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from shields import kernels as SK


class Status(IntFlag):
    """Outcome of one shielded physics step, as flags (a step can carry several, and a control
    step reports the OR of its physics steps' flags: ``Status(info["shield"]["status"])``).

    ``INACTIVE`` (0) and ``ACTIVE`` come from the QP; the others add what happened after it.
    :data:`FAILURE` holds the flags under which the safety guarantee did not hold.
    """

    #: ``u_nom`` satisfied every row: applied unchanged.
    INACTIVE = SK.STATUS_INACTIVE
    #: ``u_nom`` was projected onto the safe interval.
    ACTIVE = SK.STATUS_ACTIVE
    #: The rows conflict with the bounds (or a row cannot be met): least-violation input; or
    #: no bounded input keeps the next state in C1 ∩ C2 (the viability check then decides).
    INFEASIBLE = SK.STATUS_INFEASIBLE
    #: The sampled-data check moved the QP's input so the next RK4 state stays in C1 ∩ C2.
    SAMPLED_CORRECTED = SK.STATUS_SAMPLED_CORRECTED
    #: No bounded input was found whose next state is in the certified viable set (only
    #: possible from a state outside it: a start there, or a plant unlike the model).
    SAMPLED_FAILED = SK.STATUS_SAMPLED_FAILED
    #: The next state is not physically valid (a stretch <= 0 or a non-finite value).
    INVALID_STATE = SK.STATUS_INVALID_STATE
    #: Deep inside the safe set the QP would have changed the input (e.g. loss of control
    #: authority near rest); the nominal input was applied, its next state checked to be deep
    #: inside too.
    FALLBACK_NOMINAL = SK.STATUS_FALLBACK_NOMINAL
    #: The viability check moved the input towards the backup (zero pressure): the candidate's
    #: next state would have left the certified viable set (docs/model.md section 9).
    BACKUP = SK.STATUS_BACKUP

    @classmethod
    def _missing_(cls, value: object) -> Status:
        # accept NumPy integers (the batched info and ShieldedRun.status hold int64)
        if isinstance(value, np.integer):
            return cls(int(value))
        return super()._missing_(value)


#: The flags that mean the safety guarantee did not hold at that step.
FAILURE = Status(SK.STATUS_FAILURE)


@dataclass(frozen=True)
class Projection:
    """Result of a projection: input ``u`` (Pa), status, slack (row units, >= 0), and the
    solver's own word: ``"closed_form"``, or OSQP's status (``"solved"``; ``"primal
    infeasible; least violation: solved"`` when the rows conflict; ``"...; rescaled cold restart:
    solved"`` when a warm-started solve stalled and a cold one solved it)."""

    u: float
    status: Status
    slack: float
    solver_status: str = "closed_form"


def _as_rows(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    a = np.atleast_1d(np.asarray(a, dtype=np.float64))
    b = np.atleast_1d(np.asarray(b, dtype=np.float64))
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"rows must be two 1-D arrays of one length, got {a.shape} and {b.shape}")
    return a, b


def project_closed_form(
    a: ArrayLike, b: ArrayLike, u_nom: float, lo: float = -math.inf, hi: float = math.inf
) -> Projection:
    """Exact solution of the single-input QP (see module docstring)."""
    a, b = _as_rows(a, b)
    if not lo <= hi:
        raise ValueError(f"input bounds must satisfy lo <= hi, got lo={lo!r}, hi={hi!r}")
    u, status, slack = SK.project(a, b, a.shape[0], float(u_nom), float(lo), float(hi))
    return Projection(float(u), Status(status), float(slack))


class OSQPProjector:
    """The same QP solved by OSQP, set up once for ``m`` rows and warm-started.

    Rows that no input can change (a non-finite entry, or a coefficient so small that
    ``b / a`` is not finite) are taken out of the problem and counted as violated when
    ``b < 0`` (or non-finite). When OSQP reports the rows primal infeasible, a second OSQP
    problem finds the least-violation input: ``min t`` over ``(u, t)`` subject to
    ``(a_i u - b_i) / |a_i| <= t`` and the bounds, with a small pull of ``u`` towards ``u_nom``.
    If OSQP solves neither, :class:`RuntimeError` says so; nothing is substituted.

    :param m: number of barrier rows.
    :param eps: OSQP's absolute and relative tolerance.
    """

    def __init__(self, m: int, eps: float = 1e-10) -> None:
        import osqp

        if m < 1:
            raise ValueError(f"OSQPProjector needs at least one row, got m={m!r}")
        self.m = m
        self._eps = eps
        self._osqp = osqp
        self._l = np.full(m + 1, -np.inf)
        self._u = np.full(m + 1, np.inf)
        self._solver = self._new_solver()

    def _new_solver(self):
        solver = self._osqp.OSQP()
        solver.setup(
            sp.csc_matrix([[1.0]]),
            np.zeros(1),
            sp.csc_matrix(np.ones((self.m + 1, 1))),
            np.full(self.m + 1, -np.inf),
            np.full(self.m + 1, np.inf),
            **self._settings(),
            # the projection re-estimates its step size rho every 25 iterations, a fixed
            # interval (its maintainers' advice for a solve that does not depend on the
            # machine's timing, osqp/osqp#378): with OSQP 1.1.3's own choice (50 here) the
            # projection onto u >= 2839.999 Pa with the rows -u <= -2838.87, -u <= 0 stalled
            # for 100,000 iterations; at 25 it converges in 150 (tests/test_qp.py keeps the
            # case). The least-violation problem keeps OSQP's choice, which solves its cases.
            adaptive_rho_interval=25,
        )
        return solver

    def _settings(self) -> dict:
        return {
            "verbose": False,
            "eps_abs": self._eps,
            "eps_rel": self._eps,
            "polishing": False,
            "warm_starting": True,
            "max_iter": 100000,
        }

    def _least_violation(
        self, a: np.ndarray, b: np.ndarray, live: np.ndarray, u_nom: float, lo: float, hi: float
    ) -> tuple[float, str]:
        """OSQP on ``min t + eps/2 (u - u_nom)^2 / s^2`` s.t. the normalised rows and bounds."""
        m = self.m
        scale = max(abs(u_nom), float(np.max(np.abs(b[live] / a[live]))), 1.0)
        # variables (u / scale, t / scale): rows (a_i/|a_i|) u - t <= b_i / |a_i|, bound row
        coef = np.where(live, np.sign(a), 0.0)
        rhs = np.where(live, b / np.where(live, np.abs(a), 1.0), np.inf) / scale
        A = sp.csc_matrix(
            np.column_stack([np.append(coef, 1.0), np.append(np.where(live, -1.0, 0.0), 0.0)])
        )
        lower = np.full(m + 1, -np.inf)
        upper = np.append(rhs, hi / scale)
        lower[m] = lo / scale
        reg = 1e-6
        P = sp.csc_matrix(np.diag([reg, 0.0]))
        q = np.array([-reg * u_nom / scale, 1.0])
        solver = self._osqp.OSQP()
        solver.setup(P, q, A, lower, upper, **self._settings())
        res = solver.solve(raise_error=False)
        status = str(res.info.status)
        if res.info.status_val not in (1, 2):
            raise RuntimeError(f"OSQP did not solve the least-violation problem: {status}")
        return float(res.x[0]) * scale, status

    def _solve_scaled(self, ax, rhs, u_nom: float, lo: float, hi: float, scale: float):
        """OSQP on the rows ``ax u <= rhs`` and the bounds, for ``u / scale``."""
        self._u[: self.m] = rhs / scale
        self._l[self.m] = lo / scale
        self._u[self.m] = hi / scale
        q = np.array([-u_nom / scale])
        self._solver.update(q=q, Ax=ax, l=self._l, u=self._u)
        return self._solver.solve(raise_error=False), scale

    def solve(
        self,
        a: ArrayLike,
        b: ArrayLike,
        u_nom: float,
        lo: float = -math.inf,
        hi: float = math.inf,
    ) -> Projection:
        """Solve for one state's rows (see the class docstring)."""
        a, b = _as_rows(a, b)
        if a.shape[0] != self.m:
            raise ValueError(f"expected {self.m} rows, got {a.shape[0]}")
        if not lo <= hi:
            raise ValueError(f"input bounds must satisfy lo <= hi, got lo={lo!r}, hi={hi!r}")
        u_nom = float(u_nom)
        if not math.isfinite(u_nom):
            raise ValueError(f"u_nom must be a finite pressure in Pa, got {u_nom!r}")
        finite = np.isfinite(a) & np.isfinite(b)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            live = finite & np.isfinite(b / np.where(a == 0.0, np.nan, a))
        dead_violation = 0.0
        if not finite.all():
            dead_violation = math.inf
        elif np.any(~live & (b < 0.0)):
            dead_violation = float(np.max(-b[~live & (b < 0.0)]))
        # rows no input can change are taken out (coefficient 0, no upper limit); the others
        # are scaled to unit coefficients (a_i u <= b_i as sign(a_i) u <= b_i / |a_i|), which
        # keeps OSQP well conditioned when coefficients span many decades
        # keeps OSQP well conditioned when coefficients span many decades
        norm = np.where(live, np.abs(a), 1.0)
        ax = np.append(np.where(live, np.sign(a), 0.0), 1.0)
        res, scale = self._solve_scaled(ax, np.where(live, b / norm, np.inf), u_nom, lo, hi, 1.0)
        solver_status = str(res.info.status)
        if res.info.status_val in (-3, 3):
            # a warm start from another problem can end in a false certificate of
            # infeasibility (a feasible interval 2e-3 Pa wide at -8165 Pa, solved after one
            # elsewhere: tests/test_qp.py): believe it only from a cold solve, in Pa
            self._solver = self._new_solver()
            res, scale = self._solve_scaled(
                ax, np.where(live, b / norm, np.inf), u_nom, lo, hi, 1.0
            )
            if res.info.status_val not in (-3, 3):
                solver_status = f"{solver_status}; cold restart: {res.info.status}"
        if res.info.status_val not in (1, 2, -3, 3):
            # a warm start from a very different problem can stall ADMM: solve again, cold,
            # for the input in units of the largest pressure in the problem
            self._solver = self._new_solver()
            finite_bounds = [abs(x) for x in (lo, hi) if math.isfinite(x)]
            res, scale = self._solve_scaled(
                ax,
                np.where(live, b / norm, np.inf),
                u_nom,
                lo,
                hi,
                max(1.0, abs(u_nom), *finite_bounds),
            )
            solver_status = f"{solver_status}; rescaled cold restart: {res.info.status}"
        if res.info.status_val in (1, 2):  # solved, solved inaccurate
            u = float(res.x[0]) * scale
            feasible = True
        elif res.info.status_val in (-3, 3):  # primal infeasible (inaccurate)
            u, lv_status = self._least_violation(a, b, live, u_nom, lo, hi)
            u = min(max(u, lo), hi)
            solver_status = f"{solver_status}; least violation: {lv_status}"
            feasible = False
        else:
            raise RuntimeError(f"OSQP did not solve the projection: {solver_status}")
        slack = dead_violation
        if live.any():
            slack = max(slack, float(np.max(a[live] * u - b[live])))
        if not feasible or dead_violation > 0.0:
            return Projection(u, Status.INFEASIBLE, max(slack, 0.0), solver_status)
        status = Status.ACTIVE if abs(u - u_nom) > 1e-9 * (abs(u_nom) + 1.0) else Status.INACTIVE
        return Projection(u, status, max(slack, 0.0), solver_status)
