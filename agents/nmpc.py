"""A tracking NMPC under the material-safety constraint: the optimal-tracking reference.

``python -m agents.nmpc --episodes N --json FILE [--horizon-s 0.1 0.2 ...] [--substeps 30]``

At every control step it solves, with CasADi and IPOPT (multiple shooting, one shooting
interval per control step),

    min   sum_{k=1..N} (lam_t,k - lam_t*)^2 + rho sum_{k=0..N-1} ((u_k - u_{k-1}) / span)^2
    s.t.  s_0 = the measured state,  s_{k+1} = F(s_k, u_k),
          W(s_k) <= W_safe (k = 1..N),  u_lo <= u_k <= u_hi,

and applies ``u_0``. ``F`` is one control period of the tube's dynamics
(:mod:`soft_tube_gym.physics.dynamics`, docs/model.md sections 3-4) integrated by RK4 in
``substeps`` steps; the strain energy ``W`` is the material's own
(:meth:`~soft_tube_gym.physics.materials.StrainEnergy.principal_energy`, evaluated on CasADi
symbols), and CasADi differentiates it into the elastic forces, so the model is the physics'
model, written once. The target is held over the horizon (the policy sees only the current
target, as the PID does). Each solve is warm-started from the previous one, shifted; IPOPT
uses a limited-memory (L-BFGS) Hessian, which on the default tube took a third of the time of
the exact one per control step with the same trajectory (measured: 29 against 87 ms at 10
steps ahead).

It is a policy like :class:`~agents.baselines.PIDPolicy`: evaluated by
:func:`agents.evaluate.evaluate` on the held-out targets, under the same shield, which keeps it
exactly safe between shooting nodes. A failed solve (IPOPT not converged) applies the
previous plan's next input and is counted (:attr:`NMPCPolicy.stats`); the shield stays the
safety net, so a failure never reaches the tube unshielded.

Requires the optional extra ``mpc`` (``pip install -e .[mpc]``: CasADi, which bundles IPOPT).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from soft_tube_gym.cli import parser
from soft_tube_gym.physics.params import TubeParams


def _casadi() -> Any:
    try:
        import casadi
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "agents.nmpc needs CasADi: pip install -e '.[mpc]' (or pip install casadi)"
        ) from e
    try:  # numpy calls on CasADi symbols (W's formulas) keep the symbolic type, silently
        casadi.GlobalOptions.setNumpyMode(-1)
    except AttributeError:  # pragma: no cover - older CasADi
        pass
    return casadi


@dataclass(frozen=True)
class NMPCConfig:
    """Settings of the tracking NMPC.

    :param horizon_steps: shooting intervals, one per control step (10: 0.1 s at 100 Hz).
    :param substeps: RK4 steps per control step inside the model; the step must be within
        RK4's stability limit for the tube (the default tube's fastest mode needs
        ``dt <= 4.3e-4 s``: at 0.01 s, ``substeps >= 24``).
    :param rate_weight: ``rho``, the weight of the pressure changes (in units of the pressure
        span) against the squared stretch error.
    :param max_iter: IPOPT's iteration limit per solve.
    :param tol: IPOPT's tolerance.
    """

    horizon_steps: int = 10
    substeps: int = 30
    rate_weight: float = 1e-4
    max_iter: int = 200
    tol: float = 1e-8

    def __post_init__(self) -> None:
        for name in ("horizon_steps", "substeps", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"NMPCConfig.{name} must be a positive integer, got {v!r}")
        for name in ("rate_weight", "tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"NMPCConfig.{name} must be a finite number, got {v!r}")
        if self.rate_weight < 0 or self.tol <= 0:
            raise ValueError(
                f"NMPCConfig needs rate_weight >= 0 and tol > 0, got {self.rate_weight!r}, "
                f"{self.tol!r}"
            )


def casadi_dynamics(params: TubeParams, ca: Any | None = None) -> Any:
    """``f(s, u)``: the state derivative (docs/model.md section 4) as a CasADi function, the
    elastic force differentiated by CasADi from the material's ``W``."""
    ca = ca or _casadi()
    s = ca.SX.sym("s", 4)
    u = ca.SX.sym("u")
    lt, lz, dlt, dlz = s[0], s[1], s[2], s[3]
    w = params.material.principal_energy(lt, lz, 1.0 / (lt * lz))
    gt, gz = ca.gradient(w, lt), ca.gradient(w, lz)
    at, az = params.geometry.projected_areas_m2
    mt, mz = params.mass_diag_kg_m
    ri, z, eta = params.geometry.inner_radius_m, params.geometry.length_m, params.damping_pa_s
    fxt = 2.0 * math.pi * ri * z * lt * lz
    fxz = math.pi * ri**2 * lt**2
    ddt = (fxt * u - eta * at * dlt - at * lt * gt) / mt
    ddz = (fxz * u - eta * az * dlz - az * lz * gz) / mz
    return ca.Function("f", [s, u], [ca.vertcat(dlt, dlz, ddt, ddz)])


def casadi_energy(params: TubeParams, ca: Any | None = None) -> Any:
    """``W(s)`` (J/m^3) as a CasADi function of the state."""
    ca = ca or _casadi()
    s = ca.SX.sym("s", 4)
    w = params.material.principal_energy(s[0], s[1], 1.0 / (s[0] * s[1]))
    return ca.Function("W", [s], [w])


def casadi_step(params: TubeParams, period_s: float, substeps: int, ca: Any | None = None) -> Any:
    """``F(s, u)``: one control period of ``substeps`` RK4 steps with ``u`` (Pa) held."""
    ca = ca or _casadi()
    f = casadi_dynamics(params, ca)
    s = ca.SX.sym("s", 4)
    u = ca.SX.sym("u")
    h = period_s / substeps
    x = s
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [s, u], [x])


@dataclass
class SolveStats:
    """What the solves did: count, failures (not converged), IPOPT iterations, wall time."""

    solves: int = 0
    failures: int = 0
    iterations: int = 0
    seconds: float = 0.0
    statuses: dict[str, int] = field(default_factory=dict)


class NMPCPolicy:
    """The tracking NMPC as a policy: ``obs -> action`` in ``[-1, 1]`` (see the module).

    :param params: the model's tube (the plant's nominal parameters).
    :param w_safe: the material-safety limit ``W_safe`` in J/m^3.
    :param pressure_range: the pressures of actions ``-1`` and ``+1`` (Pa); the NMPC's bounds.
    :param control_period_s: the control period (s): one shooting interval.
    :param config: horizon, model resolution and solver settings.
    """

    def __init__(
        self,
        params: TubeParams,
        w_safe: float,
        pressure_range: tuple[float, float] = (-2000.0, 8000.0),
        control_period_s: float = 0.01,
        config: NMPCConfig | None = None,
        extra_options: dict[str, Any] | None = None,
    ) -> None:
        ca = _casadi()
        self.config = config = config or NMPCConfig()
        self.lo, self.hi = (float(x) for x in pressure_range)
        if not (math.isfinite(w_safe) and w_safe > 0):
            raise ValueError(f"w_safe must be a finite number > 0 (J/m^3), got {w_safe!r}")
        if not self.hi > self.lo:
            raise ValueError(
                f"pressure_range must be (low, high) with high > low, got {pressure_range!r}"
            )
        self.w_safe = float(w_safe)
        self.period = float(control_period_s)
        n = config.horizon_steps
        span = self.hi - self.lo
        step = casadi_step(params, self.period, config.substeps, ca)
        energy = casadi_energy(params, ca)
        # decision variables: states S (4, n+1), inputs as fractions of the span V (n,)
        S = ca.SX.sym("S", 4, n + 1)
        V = ca.SX.sym("V", n)
        P = ca.SX.sym("P", 6)  # measured state (4), target, previous input fraction
        u = self.lo + span * V
        cost = 0
        g = [S[:, 0] - P[:4]]
        lbg, ubg = [0.0] * 4, [0.0] * 4
        v_prev = P[5]
        for k in range(n):
            g.append(step(S[:, k], u[k]) - S[:, k + 1])
            lbg += [0.0] * 4
            ubg += [0.0] * 4
            g.append(energy(S[:, k + 1]) / self.w_safe)
            lbg.append(-ca.inf)
            ubg.append(1.0)
            cost += (S[0, k + 1] - P[4]) ** 2 + config.rate_weight * (V[k] - v_prev) ** 2
            v_prev = V[k]
        z = ca.vertcat(ca.reshape(S, -1, 1), V)
        nlp = {"x": z, "f": cost, "g": ca.vertcat(*g), "p": P}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": config.max_iter,
            "ipopt.tol": config.tol,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
            "ipopt.hessian_approximation": "limited-memory",
            **(extra_options or {}),
        }
        self._solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self._n = n
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._lbx = np.concatenate([np.full(4 * (n + 1), -np.inf), np.zeros(n)])
        self._ubx = np.concatenate([np.full(4 * (n + 1), np.inf), np.ones(n)])
        self.stats = SolveStats()
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution (at the start of an episode)."""
        self._z: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._v_prev = math.nan
        self.last_plan: np.ndarray | None = None

    def _initial_guess(self, s0: np.ndarray) -> np.ndarray:
        n = self._n
        if self._z is None:
            v0 = 0.0 if math.isnan(self._v_prev) else self._v_prev
            return np.concatenate([np.tile(s0, n + 1), np.full(n, v0)])
        states = self._z[: 4 * (n + 1)].reshape(n + 1, 4)
        v = self._z[4 * (n + 1) :]
        shifted = np.vstack([s0, states[2:], states[-1:]])
        return np.concatenate([shifted.ravel(), v[1:], v[-1:]])

    def plan(self, state: np.ndarray, target: float) -> tuple[np.ndarray, bool]:
        """Solve from ``state`` toward ``target``; returns the planned pressures (Pa) and
        whether IPOPT converged."""
        s0 = np.asarray(state, dtype=float)[:4]
        v_prev = self._v_prev if not math.isnan(self._v_prev) else 0.0
        p = np.concatenate([s0, [float(target), v_prev]])
        kw: dict[str, Any] = {
            "x0": self._initial_guess(s0),
            "p": p,
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if self._lam_g is not None:
            kw["lam_x0"] = self._lam_x
            kw["lam_g0"] = self._lam_g
        t = time.perf_counter()
        sol = self._solver(**kw)
        self.stats.seconds += time.perf_counter() - t
        st = self._solver.stats()
        status = str(st.get("return_status", "unknown"))
        ok = bool(st.get("success", False))
        self.stats.solves += 1
        self.stats.iterations += int(st.get("iter_count", 0))
        self.stats.statuses[status] = self.stats.statuses.get(status, 0) + 1
        z = np.asarray(sol["x"]).ravel()
        if ok and np.all(np.isfinite(z)):
            self._z = z
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
        else:
            self.stats.failures += 1
            ok = False
            if self._z is not None:  # the previous plan, one step on
                v = self._z[4 * (self._n + 1) :]
                self._z = np.concatenate([self._z[: 4 * (self._n + 1)], v[1:], v[-1:]])
            self._lam_x = self._lam_g = None
        if self._z is None:  # no plan yet: hold the previous input (or the low end)
            plan = np.full(self._n, self.lo + (self.hi - self.lo) * v_prev)
        else:
            plan = self.lo + (self.hi - self.lo) * self._z[4 * (self._n + 1) :]
        self.last_plan = plan
        return plan, ok

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        plan, _ = self.plan(np.asarray(obs[:4], dtype=float), float(obs[4]))
        u = float(plan[0])
        self._v_prev = (u - self.lo) / (self.hi - self.lo)
        return np.array([2.0 * self._v_prev - 1.0], dtype=np.float32)


def evaluate_nmpc(
    horizons_s: list[float], episodes: int, substeps: int = 30, env_kwargs: dict | None = None
) -> dict[str, Any]:
    """The NMPC at each horizon and the tuned PID, on the first ``episodes`` held-out episodes
    under the default shield: :func:`agents.evaluate.evaluate`'s metrics, with the NMPC's
    solve time per control step (ms), IPOPT iterations per solve and failed solves."""
    from agents.evaluate import evaluate, make_eval_env
    from agents.tune_pid import tuned_pid
    from soft_tube_gym.envs.config import SoftTubeConfig

    config = SoftTubeConfig(**(env_kwargs or {}))
    probe = make_eval_env(True, env_kwargs).unwrapped
    period = config.control_period_s
    configs = []
    for h in horizons_s:
        n = round(h / period)
        if not (math.isfinite(h) and n >= 1 and abs(n * period - h) < 1e-9):
            raise ValueError(
                f"--horizon-s {h!r} must be a positive whole number of control periods ({period} s)"
            )
        configs.append(NMPCConfig(horizon_steps=n, substeps=substeps))
    pid = tuned_pid(config)
    t = time.perf_counter()
    m_pid, _ = evaluate(pid, True, episodes=episodes, env_kwargs=env_kwargs, reset_policy=pid.reset)
    rows: dict[str, Any] = {
        "pid": {
            **asdict(m_pid),
            "ms_per_control_step": 1e3 * (time.perf_counter() - t) / m_pid.control_steps,
        }
    }
    for h, cfg in zip(horizons_s, configs, strict=True):
        policy = NMPCPolicy(probe.nominal_params, probe.w_safe, probe.pressure_range, period, cfg)
        t = time.perf_counter()
        m, _ = evaluate(
            policy, True, episodes=episodes, env_kwargs=env_kwargs, reset_policy=policy.reset
        )
        wall = time.perf_counter() - t
        st = policy.stats
        rows[f"nmpc-{h:g}s"] = {
            **asdict(m),
            "horizon_s": h,
            "horizon_steps": cfg.horizon_steps,
            "substeps": cfg.substeps,
            "ms_per_control_step": 1e3 * wall / m.control_steps,
            "solve_ms_per_control_step": 1e3 * st.seconds / max(st.solves, 1),
            "ipopt_iterations_per_solve": st.iterations / max(st.solves, 1),
            "failed_solves": st.failures,
            "solver_statuses": st.statuses,
        }
    return {"episodes": episodes, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m agents.nmpc", __doc__)
    ap.add_argument("--episodes", type=int, default=5, help="held-out episodes (default 5)")
    ap.add_argument("--json", type=Path, required=True, help="write the metrics here")
    ap.add_argument(
        "--horizon-s", type=float, nargs="+", default=[0.1], help="horizons, s (default 0.1)"
    )
    ap.add_argument("--substeps", type=int, default=30, help="model RK4 steps per control step")
    args = ap.parse_args(argv)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        NMPCConfig(substeps=args.substeps)  # validated before any work
        _casadi()
        doc = evaluate_nmpc(args.horizon_s, args.episodes, args.substeps)
    except (ValueError, ImportError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    from agents.experiments import git_commit

    doc["command"] = " ".join(["python -m agents.nmpc", *(argv or sys.argv[1:])])
    doc["commit"] = git_commit()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1) + "\n")
    for name, r in doc["rows"].items():
        print(
            f"{name:12s} tracking RMSE {r['tracking_rmse']:.4f}, vs reachable "
            f"{r['reachable_rmse']:.4f}, unsafe physics steps {r['unsafe_physics_steps']}, "
            f"{r['ms_per_control_step']:.1f} ms per control step"
        )
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
