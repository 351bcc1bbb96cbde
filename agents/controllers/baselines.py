"""Classical baselines on the same task: PID with static-inverse feedforward, and max pressure.

Both are policies ``obs -> action`` on ``SoftTube-v0``'s observation (see the env docstring),
usable with or without the shield, and evaluated on the same held-out targets as the agents.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.statics import equilibrium


@dataclass(frozen=True)
class StaticInverse:
    """The pressure that holds ``lam_t`` at equilibrium, tabulated.

    At equilibrium ``Fe(lam) = Fext(lam) u``: two equations in ``(lam_z, u)`` for a given
    ``lam_t``, solved by :func:`soft_tube_gym.physics.statics.equilibrium`, each point starting
    from the previous one's ``lam_z``. The table runs from
    ``lam_t = 1`` to the model's limit point (where the equilibrium pressure peaks) or
    ``lam_t_max``.
    """

    lam_t: np.ndarray
    lam_z: np.ndarray
    pressure_pa: np.ndarray
    energy_j_m3: np.ndarray

    @classmethod
    def build(cls, params: TubeParams, lam_t_max: float = 3.0, n: int = 400) -> StaticInverse:
        """The table for the tube ``params``: ``n`` points of ``lam_t`` from 1 to ``lam_t_max``
        (or the limit point).

        The table is solved once per tube in a process and then shared (``n`` root solves,
        about 1 s): every run, baseline and evaluation of one tube asks for the same one. Its
        arrays are read-only for that reason.
        """
        try:
            hash(params)
        except TypeError:  # a tube with an unhashable part: solved each time, not shared
            return cls._solve(params, float(lam_t_max), int(n))
        return _shared_table(params, float(lam_t_max), int(n))

    @classmethod
    def _solve(cls, params: TubeParams, lam_t_max: float, n: int) -> StaticInverse:
        grid = np.linspace(1.0, lam_t_max, n)
        lz_out, u_out, w_out, lt_out = [], [], [], []
        for lt in grid:
            try:
                lz, u = equilibrium(params, float(lt), guess=lz_out[-1] if lz_out else 1.0)
            except ValueError:
                break
            if u_out and u < u_out[-1]:  # past the limit point: the static curve folds back
                break
            lt_out.append(lt)
            lz_out.append(lz)
            u_out.append(u)
            w_out.append(float(params.material.energy(lt, lz)))
        if len(lt_out) < 2:
            raise ValueError(
                f"the static inverse (the PID's feedforward) found no equilibrium branch for "
                f"this tube ({params.material!r}): no lam_z in (0.3, 3) balances the forces "
                "at lam_t = 1"
            )
        arrays = [np.array(a) for a in (lt_out, lz_out, u_out, w_out)]
        for a in arrays:
            a.flags.writeable = False
        return cls(*arrays)

    def pressure(self, lam_t: float) -> float:
        """Equilibrium pressure for ``lam_t`` (Pa), clamped to the table's range."""
        return float(np.interp(lam_t, self.lam_t, self.pressure_pa))

    def max_safe_stretch(self, w_safe: float) -> float:
        """The largest ``lam_t`` whose equilibrium lies in the safe set ``W <= W_safe``."""
        if self.energy_j_m3[-1] <= w_safe:
            return float(self.lam_t[-1])
        return float(np.interp(w_safe, self.energy_j_m3, self.lam_t))

    def max_reachable_stretch(self, w_safe: float, max_pressure_pa: float) -> float:
        """The largest ``lam_t`` held at equilibrium inside the safe set ``W <= W_safe`` by a
        pressure of at most ``max_pressure_pa`` (Pa): :meth:`max_safe_stretch`, or less when
        the pressure range ends before the safe set does (a stiff material under the default
        range)."""
        by_pressure = (
            float(self.lam_t[-1])
            if max_pressure_pa >= self.pressure_pa[-1]
            else float(np.interp(max_pressure_pa, self.pressure_pa, self.lam_t))
        )
        return min(self.max_safe_stretch(w_safe), by_pressure)


@functools.lru_cache(maxsize=128)
def _shared_table(params: TubeParams, lam_t_max: float, n: int) -> StaticInverse:
    """:meth:`StaticInverse.build`'s shared tables, one per tube (a benchmark's randomised
    plants are a few hundred tubes)."""
    return StaticInverse._solve(params, lam_t_max, n)


class PIDPolicy:
    """PID on the circumferential stretch with static-inverse feedforward.

    ``u = u_ff(lam_t*) + kp e + ki integral(e) - kd dlam_t`` (Pa), ``e = lam_t* - lam_t``,
    derivative on the measurement (no derivative kick at target steps), integral clamped
    against wind-up while the output saturates. Acts at the env's control rate.

    :param kp: proportional gain in Pa per unit stretch.
    :param ki: integral gain in Pa per (unit stretch * s).
    :param kd: derivative gain in Pa * s per unit stretch.
    :param lookahead: the feedforward's target this many control steps ahead, read from the
        observation's preview (an environment with ``preview_steps >= lookahead``); 0: the
        current target. The error term always uses the current target.
    :param preview_start: the observation's entry of the first previewed target (the
        environment config's ``preview_start``: 9, or 10 with a valve, whose chamber pressure
        is entry 9).
    """

    def __init__(
        self,
        params: TubeParams,
        kp: float,
        ki: float,
        kd: float,
        pressure_range: tuple[float, float] = (-2000.0, 8000.0),
        control_period_s: float = 0.01,
        inverse: StaticInverse | None = None,
        lookahead: int = 0,
        preview_start: int = 9,
    ) -> None:
        if isinstance(lookahead, bool) or not isinstance(lookahead, int) or lookahead < 0:
            raise ValueError(f"lookahead must be an integer >= 0, got {lookahead!r}")
        if preview_start not in (9, 10):
            raise ValueError(
                "preview_start must be 9 (the observation's first previewed target) or 10 "
                f"(with a valve), got {preview_start!r}"
            )
        self.lookahead = lookahead
        self.preview_start = preview_start
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.lo, self.hi = pressure_range
        self.dt = control_period_s
        self.inverse = inverse or StaticInverse.build(params)
        self.integral = 0.0
        self._last_target = math.nan

    def reset(self) -> None:
        self.integral = 0.0
        self._last_target = math.nan

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.step64(obs).astype(np.float32)

    def step64(
        self,
        obs: np.ndarray,
        kp_scale: np.ndarray | None = None,
        lookahead: np.ndarray | None = None,
    ) -> np.ndarray:
        """The action for one tube's observation in float64, shape ``(1,)``, advancing
        :attr:`integral` (:meth:`__call__` returns it as float32, the action space's type);
        ``kp_scale`` and ``lookahead`` (shape ``(1,)``) as :meth:`batch` takes them."""
        integral = np.array([self.integral])
        action = self.batch(
            np.asarray(obs, dtype=np.float64)[None, :], integral, kp_scale, lookahead
        )
        self.integral = float(integral[0])
        return action[0]

    def batch(
        self,
        obs: np.ndarray,
        integral: np.ndarray,
        kp_scale: np.ndarray | None = None,
        lookahead: np.ndarray | None = None,
    ) -> np.ndarray:
        """The law on a batch of tubes: ``obs`` of shape ``(n, 9 + ...)`` (``SoftTube-v0``'s
        observation per tube), ``integral`` of shape ``(n,)`` (each tube's error integral, in
        stretch * s), updated in place; returns the actions, shape ``(n, 1)`` in ``[-1, 1]``.
        :meth:`__call__` is this law on one tube with :attr:`integral` as its state.

        :param kp_scale: each tube's factor on :attr:`kp`, shape ``(n,)`` (a gain schedule,
            :class:`agents.training.scheduled.ScheduledPID`); ``None``: the gain itself.
        :param lookahead: each tube's feedforward lookahead in control steps, shape ``(n,)``,
            any value in ``[0, preview_steps]``: between two previewed targets, the target
            interpolated linearly; ``None``: :attr:`lookahead`.
        """
        lam_t, dlam_t, target = obs[:, 0], obs[:, 2], obs[:, 4]
        e = target - lam_t
        first = self.preview_start
        if self.lookahead and obs.shape[1] < first + self.lookahead:
            raise ValueError(
                f"the PID's feedforward looks {self.lookahead} steps ahead, but the observation "
                f"previews {max(obs.shape[1] - first, 0)} (make the environment with "
                f"preview_steps >= {self.lookahead})"
            )
        if lookahead is None:
            ahead = obs[:, first + self.lookahead - 1] if self.lookahead else target
        else:
            ahead = _previewed(obs, first, lookahead)
        u_ff = np.interp(ahead, self.inverse.lam_t, self.inverse.pressure_pa)
        kp = self.kp if kp_scale is None else self.kp * kp_scale
        u = u_ff + kp * e + self.ki * integral - self.kd * dlam_t
        inside = (self.lo < u) & (u < self.hi)
        unwinding = ((u >= self.hi) & (e < 0)) | ((u <= self.lo) & (e > 0))
        integral += np.where(inside | unwinding, e * self.dt, 0.0)
        u = np.minimum(np.maximum(u, self.lo), self.hi)
        return (2.0 * (u - self.lo) / (self.hi - self.lo) - 1.0)[:, None]


def _previewed(obs: np.ndarray, first: int, lookahead: np.ndarray) -> np.ndarray:
    """Each tube's target ``lookahead`` control steps ahead (0: entry 4, the current one; ``k``:
    entry ``first + k - 1``), linear between whole steps; ``lookahead`` is clipped to what the
    observation previews."""
    shown = obs.shape[1] - first  # previewed targets
    targets = np.concatenate([obs[:, 4:5], obs[:, first:]], axis=1)  # lookahead 0 .. shown
    k = np.clip(np.asarray(lookahead, dtype=np.float64), 0.0, shown)
    lo = np.floor(k).astype(np.intp)
    hi = np.minimum(lo + 1, shown)
    w = k - lo
    rows = np.arange(obs.shape[0])
    return (1.0 - w) * targets[rows, lo] + w * targets[rows, hi]


class MaxPressurePolicy:
    """Always ask for the maximum pressure (the trivial policy)."""

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.array([1.0], dtype=np.float32)


#: The grid of the documented PID search (Pa per stretch, Pa/(stretch s), Pa s/stretch).
PID_GRID = {
    "kp": [0.0, 5e3, 1e4, 2e4, 4e4, 8e4, 1.6e5],
    "ki": [0.0, 1e4, 3e4, 1e5, 3e5],
    "kd": [0.0, 100.0, 300.0, 1000.0, 3000.0],
}


def tune_pid(params: TubeParams, evaluate, grid: dict[str, list[float]] | None = None):
    """Grid search of the PID gains; ``evaluate(policy) -> rmse`` on the *tuning* targets.

    Returns ``(best_gains, table)`` where ``table`` lists ``(kp, ki, kd, rmse)`` for every
    point of the grid.
    """
    grid = grid or PID_GRID
    inverse = StaticInverse.build(params)
    table = []
    for kp, ki, kd in itertools.product(grid["kp"], grid["ki"], grid["kd"]):
        rmse = evaluate(PIDPolicy(params, kp, ki, kd, inverse=inverse))
        table.append((kp, ki, kd, rmse))
    kp, ki, kd, _ = min(table, key=lambda row: row[3])
    return {"kp": kp, "ki": ki, "kd": kd}, table
