"""The HOCBF-QP material-safety shield for the tube (physics-level API, no Gymnasium)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shields import kernels as SK
from shields.barriers import Barrier, MaterialBarrier
from shields.qp import OSQPProjector, Projection, Status
from shields.viability import ViableSet, require_backup_in_bounds, viable_set
from soft_tube_gym.physics.params import TubeParams

Solver = Literal["closed_form", "osqp"]
#: The shield alone bounds the pressure to ``[-1, 2] x`` this pressure scale by default.
DEFAULT_BOUNDS_IN_PRESSURE_SCALES = (-1.0, 2.0)


def pressure_scale_pa(params: TubeParams) -> float:
    """The tube's pressure scale ``mu (Ro - Ri) / Ri`` in Pa (the thin-wall pressure at which
    the hoop stress equals ``mu``; 5.8 kPa for the paper's tube), which sizes the default input
    bounds (docs/model.md section 10)."""
    g = params.geometry
    return params.material.shear_modulus_pa * g.wall_thickness_m / g.inner_radius_m


def default_bounds_pa(params: TubeParams) -> tuple[float, float]:
    """The shield's default pressure bounds in Pa: ``[-1, 2] x`` :func:`pressure_scale_pa`
    (``[-5.82, 11.65]`` kPa for the paper's tube, wider than every input of its scenario)."""
    p = pressure_scale_pa(params)
    lo, hi = DEFAULT_BOUNDS_IN_PRESSURE_SCALES
    return lo * p, hi * p


def _require_stable_rk4(
    params: TubeParams, barriers: Sequence[Barrier], dt: float, u_max: float
) -> None:
    """Refuse a physics step at which RK4 is unstable on this tube (at rest, or on the safe
    set's boundary): the viable set's terminal set is kept only by a stable step."""
    from soft_tube_gym.physics.stability import check_rk4

    w_safe = min(
        (b.w_safe_j_m3 for b in barriers if isinstance(b, MaterialBarrier)), default=math.nan
    )
    high = u_max if math.isfinite(u_max) else 0.0
    check = check_rk4(params, dt, w_safe, high) if math.isfinite(w_safe) else None
    if check is None:
        check = check_rk4(params, dt, math.inf, high, [(np.array([1.0, 1.0, 0.0, 0.0]), 0.0)])
    if not check.stable:
        at, other = "", ""
        if check.where == "boundary":
            at = f", on the safe-set boundary W = W_safe = {w_safe:.6g} J/m^3"
            other = ", or a smaller W_safe (w_safe_j_m3), farther from the material's limit"
        raise ValueError(
            f"dt={dt!r} s is too long for RK4 on this tube: its fastest mode "
            f"({check.fastest_per_s:.4g} 1/s{at}) grows by {check.amplification:.4g} per step, "
            f"and the shield's viable set needs a stable step. Use dt <= "
            f"{check.stable_dt_s:.3g} s{other}"
        )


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
    status flags (:class:`~shields.qp.Status`, as int) and slack ``(n,)``, and the smallest
    barrier value ``h`` at each state ``(n+1,)`` (NaN at a state that is not physically
    valid, so that ``h.min()`` never hides one)."""

    states: NDArray
    u_nom: NDArray
    u_safe: NDArray
    status: NDArray
    slack: NDArray
    h: NDArray


class HOCBFShield:
    """Minimally change a nominal pressure so that the tube stays in every barrier's safe set.

    Each physics step: the QP (closed form or OSQP) projects the nominal pressure onto the
    HOCBF rows and the input bounds; if it changed the input while the state is deep inside
    the safe set (where the rows can demand what safety does not need: loss of control
    authority near rest, over-reaction with gains near ``1 / dt``), the nominal input is
    applied instead when its next state is deep inside too (``Status.FALLBACK_NOMINAL``; see
    :func:`shields.kernels.finish_step`); the sampled-data check then moves the input until
    the next RK4 state is in ``C1 ∩ C2``. Every step's
    :class:`~shields.qp.Status` flags say what happened; ``Status.SAMPLED_FAILED`` and
    ``Status.INVALID_STATE`` (:data:`shields.qp.FAILURE`) mark the steps at which the guarantee
    did not hold.

    **The guarantee.** With the sampled-data check on, from a state in the certified viable
    set (:attr:`viable_set`; :meth:`viability_margin` ``>= 0``: its zero-pressure backup
    rollout stays safe until the tube is where zero pressure keeps it safe for ever), every
    next state is in that set too, so ``h >= 0`` at every physics step, for any nominal input,
    material, damping, ``W_safe``, gains and bounds (which must contain 0 Pa, the backup):
    the backup pressure itself is always a viable choice, and the search only ever replaces
    it by another viable input. The property tests check it over random materials, damping,
    gains ``alpha1, alpha2`` from 1 to 1e5 1/s, ``W_safe``, bounds and adversarial inputs.
    From a state outside the set (a start there, or a plant unlike the model) a step that
    finds no viable input reports ``SAMPLED_FAILED``. The viable set's certificate rests on
    one numerical fact, tested but not proven: the terminal set ``V <= level`` is invariant
    under the RK4 map at zero pressure (docs/model.md section 9).

    :param params: the tube model the shield uses (its own model of the plant).
    :param barriers: barriers enforced together, one QP row each (default: material safety
        with the paper's gains and ``W_safe``).
    :param u_min: lower pressure bound in Pa (default: ``-1 x`` :func:`pressure_scale_pa`;
        pass ``-math.inf`` for none).
    :param u_max: upper pressure bound in Pa (default: ``2 x`` :func:`pressure_scale_pa`;
        pass ``math.inf`` for none).
    :param dt: physics step in s over which the input is held.
    :param sampled_data: if true (default), check the next RK4 state and move the input when
        the hold would let it leave ``C1 ∩ C2`` (see :func:`shields.kernels.sampled_correction`)
        or the certified viable set (:mod:`shields.viability`; the bounds must then contain
        0 Pa, the backup pressure); if false, the plain continuous-time HOCBF-QP (no
        guarantee between samples).
    :param solver: ``"closed_form"`` (default, exact and compiled) or ``"osqp"`` (every
        projection by OSQP, in a Python loop; the independent reference).
    """

    def __init__(
        self,
        params: TubeParams,
        barriers: Sequence[Barrier] = (MaterialBarrier(),),
        u_min: float | None = None,
        u_max: float | None = None,
        dt: float = 1e-4,
        sampled_data: bool = True,
        solver: Solver = "closed_form",
    ) -> None:
        if not isinstance(params, TubeParams):
            raise ValueError(f"params must be a TubeParams, got {params!r}")
        if len(barriers) == 0:
            raise ValueError("barriers must name at least one barrier, got none")
        d_lo, d_hi = default_bounds_pa(params)
        u_min = d_lo if u_min is None else float(u_min)
        u_max = d_hi if u_max is None else float(u_max)
        dt = float(dt)
        if math.isnan(u_min) or math.isnan(u_max) or not u_min <= u_max:
            raise ValueError(f"need u_min <= u_max, got u_min={u_min!r}, u_max={u_max!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if solver not in ("closed_form", "osqp"):
            raise ValueError(f"solver must be 'closed_form' or 'osqp', got {solver!r}")
        if sampled_data:
            require_backup_in_bounds(u_min, u_max, "the bounds (u_min, u_max)")
            _require_stable_rk4(params, barriers, dt, u_max)
        self.params = params
        self.barriers = tuple(barriers)
        self.u_min, self.u_max, self.dt = u_min, u_max, dt
        self.sampled_data = bool(sampled_data)
        self.solver = solver
        self._p = params.packed()
        self._B = np.stack([b.packed() for b in self.barriers])
        #: the shield's kernels, compiled for this material's kind only (on first use)
        self._k = SK.chain(self._p)
        self._osqp = OSQPProjector(len(self.barriers)) if solver == "osqp" else None
        #: the certified viable set (None without the sampled-data check, which checks it)
        self.viable_set: ViableSet | None = viable_set([params], self._B) if sampled_data else None
        self._bounds = self._bounds_record()

    def _bounds_record(self) -> NDArray:
        """The bounds, physics step, sampled-data switch and viable set as the kernels read
        them."""
        v = self.viable_set
        if v is None:
            return SK.bounds_record(self.u_min, self.u_max, self.dt, self.sampled_data)
        return SK.bounds_record(self.u_min, self.u_max, self.dt, True, v.level_j_m3, v.horizon_s)

    def viability_margin(self, s: ArrayLike) -> float:
        """The viability margin of the state ``s`` (4,): ``>= 0`` if it is in the certified
        viable set (the smallest barrier value along its zero-pressure backup rollout), negative
        or ``-inf`` if not. From a state with margin ``>= 0`` every shielded step is safe.
        Without the sampled-data check there is no viable set: raises ``ValueError``."""
        if self.viable_set is None:
            raise ValueError("viability_margin needs the sampled-data check (sampled_data=True)")
        s = np.ascontiguousarray(s, dtype=np.float64).reshape(4)
        b = SK._unpack(self._bounds[0])
        return float(self._k.backup_margin(self._p, self._B, SK.State(*s), b))

    @property
    def packed_barriers(self) -> NDArray:
        """The barrier array ``(m, B_SIZE)`` read by the compiled kernels."""
        return self._B

    def barrier_state(self, s: ArrayLike) -> BarrierState:
        """Barrier values, rates, ``psi1`` and QP rows at the state ``s`` ``(4,)``."""
        s = np.ascontiguousarray(s, dtype=np.float64).reshape(4)
        h, hd, a, b = self._k.barrier_table(self._p, self._B, s).T
        return BarrierState(h=h, h_dot=hd, psi1=hd + self._B[:, SK.B_ALPHA1] * h, a=a, b=b)

    def evaluate(self, s: ArrayLike) -> BarrierState:
        """Deprecated: :meth:`barrier_state` (renamed: ``evaluate`` is the agents' held-out
        evaluation, :func:`agents.evaluation.evaluate.evaluate`)."""
        warnings.warn(
            "HOCBFShield.evaluate is renamed barrier_state", DeprecationWarning, stacklevel=2
        )
        return self.barrier_state(s)

    def psi2(self, s: ArrayLike, u: float) -> NDArray:
        """``psi2(s, u) = b - a u`` per barrier for the configured form (units of h / s^2)."""
        st = self.barrier_state(s)
        return st.b - st.a * float(u)

    def step(self, s: ArrayLike, u_nom: float) -> tuple[NDArray, Projection]:
        """One shielded physics step: project ``u_nom`` (Pa) at the state ``s`` (4,), then
        take one RK4 step of ``dt`` with the safe input held. Returns the next state and the
        :class:`~shields.qp.Projection` (applied input, status flags, slack)."""
        s = np.ascontiguousarray(s, dtype=np.float64).reshape(4)
        u_nom = float(u_nom)
        if not math.isfinite(u_nom):
            raise ValueError(f"u_nom must be a finite pressure in Pa, got {u_nom!r}")
        solver_status = "closed_form"
        if self._osqp is not None:
            st = self.barrier_state(s)
            qp = self._osqp.solve(st.a, st.b, u_nom, self.u_min, self.u_max)
            solver_status = qp.solver_status
            *nxt, u, status, slack, _ = self._k.finish_step_rows(
                self._p, self._B, s, u_nom, qp.u, int(qp.status), qp.slack, self._bounds
            )
        else:
            *nxt, u, status, slack, _ = self._k.shield_step(
                self._p, self._B, s, u_nom, self._bounds
            )
        return np.array(nxt), Projection(float(u), Status(status), float(slack), solver_status)

    def project(self, s: ArrayLike, u_nom: float) -> Projection:
        """The safe input for state ``s`` (4,) and nominal pressure ``u_nom`` (Pa)."""
        return self.step(s, u_nom)[1]

    def run(self, s0: ArrayLike, u_nom: ArrayLike, w_max_j_m3: float = 0.0) -> ShieldedRun:
        """Shielded run from ``s0`` under the nominal sequence ``u_nom`` (Pa); a damaged tube
        (``params.damage``) starts with the history ``w_max_j_m3`` (J/m^3), which grows along
        the run.

        With the closed-form solver, one compiled loop; with ``solver="osqp"``, a Python loop
        of :meth:`step` in which OSQP solves every projection (not for a damaged tube).
        """
        u_nom = np.ascontiguousarray(u_nom, dtype=np.float64)
        if u_nom.ndim != 1 or not np.all(np.isfinite(u_nom)):
            raise ValueError("u_nom must be a 1-D sequence of finite pressures in Pa")
        s0 = np.ascontiguousarray(s0, dtype=np.float64).reshape(4)
        damaged = self.params.damage is not None
        if w_max_j_m3 != 0.0 and not damaged:
            raise ValueError("w_max_j_m3 is the history of a damaged tube: its params have none")
        if self._osqp is None:
            p = self.params.packed(w_max_j_m3) if damaged else self._p
            traj, us, st, sl, hs = self._k.run_shielded(p, self._B, s0, u_nom, self._bounds)
            return ShieldedRun(traj, u_nom, us, st, sl, hs)
        if damaged:
            raise ValueError(
                "solver='osqp' runs step by step with the tube's packed history fixed: use "
                "the closed-form solver for a damaged tube's run"
            )
        n = u_nom.shape[0]
        traj = np.empty((n + 1, 4))
        us, sl, hs = np.empty(n), np.empty(n), np.empty(n + 1)
        st = np.empty(n, dtype=np.int64)
        traj[0] = s0
        hs[0] = self.h_min(s0)
        for k in range(n):
            traj[k + 1], res = self.step(traj[k], u_nom[k])
            us[k], st[k], sl[k] = res.u, int(res.status), res.slack
            hs[k + 1] = self.h_min(traj[k + 1])
        return ShieldedRun(traj, u_nom, us, st, sl, hs)

    def h_min(self, s: ArrayLike) -> float:
        """The smallest barrier value at ``s``; NaN at a state that is not physically valid."""
        return float(self._k.h_min_at(self._p, self._B, np.ascontiguousarray(s, dtype=np.float64)))
