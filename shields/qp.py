"""The safety QP ``min 1/2 |u - u_nom|^2`` s.t. the barrier rows and input bounds.

Two solvers give the same answer on feasible problems:

* :func:`project_closed_form`: with a single input the QP is a clip of ``u_nom`` to the interval
  the rows allow; exact, and the fast path (compiled in :func:`shields.kernels.project`).
* :class:`OSQPProjector`: OSQP, set up once and warm-started, updating only ``q``, the row
  coefficients and the bounds per call. Kept as the general solver and as the closed form's
  independent reference.

Infeasibility never raises: both return the bounded input that minimises the largest
violation, with ``Status.INFEASIBLE`` and the remaining ``slack`` (``max_i a_i u - b_i``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from shields import kernels as SK


class Status(IntEnum):
    """Outcome of one projection."""

    #: ``u_nom`` satisfied every row: applied unchanged.
    INACTIVE = SK.STATUS_INACTIVE
    #: ``u_nom`` was projected onto the safe interval.
    ACTIVE = SK.STATUS_ACTIVE
    #: The rows conflict with the bounds (or a row cannot be met): least-violation input.
    INFEASIBLE = SK.STATUS_INFEASIBLE
    #: The sampled-data check lowered the QP's input so the next RK4 state stays safe.
    SAMPLED_CORRECTED = SK.STATUS_SAMPLED_CORRECTED
    #: The sampled-data check could not find a bounded input keeping the next state safe.
    SAMPLED_FAILED = SK.STATUS_SAMPLED_FAILED


@dataclass(frozen=True)
class Projection:
    """Result of a projection: input ``u`` (Pa), status, and slack (row units, >= 0)."""

    u: float
    status: Status
    slack: float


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

    :param m: number of barrier rows.
    :param eps: OSQP's absolute and relative tolerance.
    """

    def __init__(self, m: int, eps: float = 1e-10) -> None:
        import osqp

        if m < 1:
            raise ValueError(f"OSQPProjector needs at least one row, got m={m!r}")
        self.m = m
        self._solver = osqp.OSQP()
        a_mat = sp.csc_matrix(np.ones((m + 1, 1)))
        self._l = np.full(m + 1, -np.inf)
        self._u = np.full(m + 1, np.inf)
        self._solver.setup(
            sp.csc_matrix([[1.0]]),
            np.zeros(1),
            a_mat,
            self._l,
            self._u,
            verbose=False,
            eps_abs=eps,
            eps_rel=eps,
            polishing=False,
            warm_starting=True,
            max_iter=20000,
        )

    def solve(
        self,
        a: ArrayLike,
        b: ArrayLike,
        u_nom: float,
        lo: float = -math.inf,
        hi: float = math.inf,
    ) -> Projection:
        """Solve for one state's rows; falls back to least violation when infeasible."""
        a, b = _as_rows(a, b)
        if a.shape[0] != self.m:
            raise ValueError(f"expected {self.m} rows, got {a.shape[0]}")
        if not lo <= hi:
            raise ValueError(f"input bounds must satisfy lo <= hi, got lo={lo!r}, hi={hi!r}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            # an invalid row is infeasible (see project_closed_form); OSQP would reject the data,
            # keep the previous problem and solve that one instead
            return project_closed_form(a, b, u_nom, lo, hi)
        ax = np.concatenate([a, [1.0]])
        self._u[: self.m] = b
        self._l[self.m] = lo
        self._u[self.m] = hi
        self._solver.update(q=np.array([-float(u_nom)]), Ax=ax, l=self._l, u=self._u)
        res = self._solver.solve()
        if res.info.status_val not in (1, 2):  # solved, solved inaccurate
            return project_closed_form(a, b, u_nom, lo, hi)
        u = float(res.x[0])
        slack = max(0.0, float(np.max(a * u - b)))
        status = Status.ACTIVE if abs(u - u_nom) > 1e-9 * (abs(u_nom) + 1.0) else Status.INACTIVE
        return Projection(u, status, slack)
