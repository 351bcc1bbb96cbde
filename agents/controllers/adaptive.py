"""The plant estimate and the adaptive PID: a tube's stiffness and damping, identified online
from what a controller knows, and a PID whose gain follows them.

On a task that draws its plant (``SoftTubeUnknownPlant-v0``, ``SoftTubeTracking-v0``), the
retuned PID has one gain for every plant, while the gain oracle
(:mod:`agents.evaluation.gain_oracle`) shows that the best gain follows the damping. This
module is the classical answer, and the benchmark's ``pid_adaptive`` row: identify the plant,
then schedule the gain.

**The estimate.** Inertia aside (the tube's fast mode is about 1/6500 s, docs/model.md section
4), the equations of motion are ``F_ext(lam) p = F_e(lam) + eta A dlam/dt`` per direction, with
``F_e`` proportional to the shear modulus and the wall thickness (exactly so for Neo-Hookean)
and ``eta A`` to the damping and the thickness. Integrated over a window of ``window`` control
steps, and divided by the nominal ``eta_0 A_0``:

    sum_i F_ext(lam_i) p_i dt / (eta_0 A_0) = a * sum_i F_e0(lam_i) dt / (eta_0 A_0)
                                              + b * (lam_end - lam_start)

for both directions, with ``F_e0`` the nominal model's force, ``lam_i`` the midpoint of
control step ``i``, ``p_i`` the pressure the tube received over it, ``a`` the stiffness factor
(``t mu / (t_0 mu_0)`` for Neo-Hookean; on a softened tube it also takes the softening) and
``b`` the damping factor (``t eta / (t_0 eta_0)``). The integral form needs no rate:
differentiating measured stretches would amplify their noise. Each control step adds one
window's two equations to the normal equations of ``(a, b)``, which start from a weak prior at
the nominal plant (``a = b = 1``); the estimate is their solution.

What a controller knows is what it measured and what it applied:

* the **stretches** as measured (observation entries 0 and 1), ``obs_delay_steps`` control
  steps late: the estimate is of the plant up to that time, aligned with the pressures of the
  same steps;
* the **pressure the tube received**: without a valve, the pressure that the environment
  applied after the shield (``info["pressure_mean"]``, the mean over the control step; the
  controller's own command would not do, since the shield changes it where it binds, and
  measured that way the estimate is biased); with a valve, the measured chamber pressure
  (observation entry 9), which is as late as the stretches.

:class:`PlantEstimate` appends ``ln a`` and ``ln b`` to the observation of one environment, and
:class:`VectorPlantEstimate` to a batch; the two give the same numbers. :class:`AdaptivePID`
reads them and scales the retuned PID's proportional gain by
``2 ** clip(c0 + c1 ln b + c2 ln a, -2, 2)`` (:class:`GainSchedule`; within a factor 4 of the
tuned gain, the gain oracle's grid): ``c = (0, 0, 0)`` is the retuned PID itself.
:func:`tune_schedule` picks ``c`` on the task's tuning episodes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from agents.controllers.baselines import PIDPolicy
from soft_tube_gym.physics.dynamics import elastic_force, pressure_force
from soft_tube_gym.physics.params import TubeParams

#: Control steps per equation of the estimate (0.1 s at 100 Hz): long against the
#: measurement noise on a stretch difference, short against a target segment.
WINDOW = 10
#: The prior's weight in the normal equations (their units: stretch^2), about a tenth of one
#: window's: it holds the estimate at the nominal plant until the first window is in.
PRIOR = 1e-3
#: The estimate's bounds as factors on the nominal plant: ``ln a`` and ``ln b`` are clipped
#: to ``+-ln(20)``.
FACTOR_BOUND = 20.0
#: The adaptive PID's gain bound as a power of 2: within a factor 4 of the tuned gain.
LOG2_SPAN = 2.0


class PlantEstimator:
    """The stiffness and damping factors ``(a, b)`` of ``n`` tubes, by least squares on the
    integrated equations of motion (see the module docstring), one row per tube.

    :param n: tubes.
    :param nominal: the model whose forces the factors scale (the environment's
        ``nominal_params``).
    :param control_period_s: the control period, s.
    :param delay_steps: the measurement delay, control steps (the config's ``obs_delay_steps``).
    :param delayed_pressure: ``True`` when the pressure comes measured as late as the
        stretches (a valve's chamber pressure, a sample at the measurement's time); ``False``
        when it is the mean applied over the control step just taken.
    :param window: control steps per equation (:data:`WINDOW`).
    :param prior: the weight of the nominal prior ``a = b = 1`` (:data:`PRIOR`).
    """

    def __init__(
        self,
        n: int,
        nominal: TubeParams,
        control_period_s: float,
        delay_steps: int,
        delayed_pressure: bool = False,
        window: int = WINDOW,
        prior: float = PRIOR,
    ) -> None:
        for name, value, low in (("n", n, 1), ("delay_steps", delay_steps, 0),
                                 ("window", window, 1)):  # fmt: skip
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if not (isinstance(prior, int | float) and math.isfinite(prior) and prior > 0):
            raise ValueError(f"prior must be a finite weight > 0, got {prior!r}")
        if not (math.isfinite(control_period_s) and control_period_s > 0):
            raise ValueError(f"control_period_s must be > 0 s, got {control_period_s!r}")
        self.n, self.nominal, self.dt = int(n), nominal, float(control_period_s)
        self.delay, self.window, self.prior = int(delay_steps), int(window), float(prior)
        self.delayed_pressure = bool(delayed_pressure)
        # eta_0 A_0 (N s): each direction's equation in stretch units
        self._scale = nominal.damping_pa_s * np.asarray(nominal.geometry.projected_areas_m2)
        self._ring = self.window + self.delay + 2
        self._lam = np.zeros((self.n, self._ring, 2))  # measured stretches, by time step
        self._p = np.zeros((self.n, self._ring))  # each step's pressure, by true time
        self._k = np.zeros(self.n, dtype=np.int64)  # control steps since the reset
        self._gram = np.zeros((self.n, 2, 2))
        self._rhs = np.zeros((self.n, 2))
        self.reset(np.arange(self.n), np.ones((self.n, 2)), np.zeros(self.n))

    def reset(self, rows: np.ndarray, lam: np.ndarray, pressure_pa: np.ndarray) -> None:
        """Start ``rows`` again at the nominal plant, from their reset's measured stretches
        ``lam`` (``(len(rows), 2)``) and, with ``delayed_pressure``, measured pressures (Pa;
        otherwise unused)."""
        rows = np.asarray(rows)
        self._k[rows] = 0
        self._lam[rows, 0] = lam
        self._p[rows, 0] = pressure_pa
        self._gram[rows] = self.prior * np.eye(2)
        self._rhs[rows] = self.prior

    def update(self, lam: np.ndarray, pressure_pa: np.ndarray) -> np.ndarray:
        """Take one control step of every tube: its measured stretches ``lam`` (``(n, 2)``) and
        the pressure (Pa, ``(n,)``: the mean applied over the step, or with
        ``delayed_pressure`` the measured one); returns :meth:`estimate`."""
        rows = np.arange(self.n)
        self._k += 1
        k, ring, d, w = self._k, self._ring, self.delay, self.window
        self._lam[rows, k % ring] = lam
        if self.delayed_pressure:  # a sample at the measurement's time k - d
            self._p[rows, k % ring] = pressure_pa
        else:  # the mean over the step just taken, at true time k - 1
            self._p[rows, (k - 1) % ring] = pressure_pa
        ready = np.flatnonzero(k >= w + d)
        if ready.size:
            end = k[ready] - d  # the window's last true time
            steps = np.arange(w + 1)
            times = end[:, None] - w + steps[None, :]  # true times start .. end
            lam_w = self._lam[ready[:, None], (times + d) % ring]  # (m, w + 1, 2)
            mid = 0.5 * (lam_w[:, 1:] + lam_w[:, :-1])  # each step's midpoint, (m, w, 2)
            if self.delayed_pressure:
                p_s = self._p[ready[:, None], (times + d) % ring]
                p = 0.5 * (p_s[:, 1:] + p_s[:, :-1])
            else:
                p = self._p[ready[:, None], times[:, :-1] % ring]
            y = (pressure_force(self.nominal, mid) * p[..., None]).sum(axis=1)
            f = elastic_force(self.nominal, mid).sum(axis=1)
            y = y * self.dt / self._scale
            phi = np.stack([f * self.dt / self._scale, lam_w[:, -1] - lam_w[:, 0]], axis=-1)
            self._gram[ready] += np.einsum("mci,mcj->mij", phi, phi)
            self._rhs[ready] += np.einsum("mci,mc->mi", phi, y)
        return self.estimate()

    def estimate(self) -> np.ndarray:
        """Each tube's ``(a, b)``, shape ``(n, 2)``, clipped to
        ``[1/FACTOR_BOUND, FACTOR_BOUND]``."""
        x = np.linalg.solve(self._gram, self._rhs[..., None])[..., 0]
        return np.clip(x, 1.0 / FACTOR_BOUND, FACTOR_BOUND)


def _estimator_for(base: Any, n: int, window: int, prior: float) -> PlantEstimator:
    cfg = base.config
    return PlantEstimator(
        n, base.nominal_params, cfg.control_period_s, cfg.obs_delay_steps,
        delayed_pressure=cfg.valve is not None, window=window, prior=prior,
    )  # fmt: skip


def _extended(space: gym.spaces.Box) -> gym.spaces.Box:
    bound = math.log(FACTOR_BOUND)
    low = np.concatenate([space.low, np.full(2, -bound, dtype=np.float32)])
    high = np.concatenate([space.high, np.full(2, bound, dtype=np.float32)])
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def _pressures(base: Any, obs: np.ndarray, info_pressure: Any) -> np.ndarray:
    """What the estimate takes as the pressure: the applied mean, or with a valve the
    measured chamber pressure (observation entry 9, mapped back to Pa)."""
    cfg = base.config
    if cfg.valve is None:
        return np.asarray(info_pressure, dtype=np.float64)
    lo, hi = cfg.pressure_range_pa
    return lo + (np.asarray(obs[..., 9], dtype=np.float64) + 1.0) * 0.5 * (hi - lo)


def _refuse_twice(env: Any, cls: type) -> None:
    inner = env
    while inner is not None:
        if isinstance(inner, cls):
            raise ValueError(
                f"the environment is already wrapped in {cls.__name__}: its observation ends "
                "with the plant estimate once"
            )
        inner = getattr(inner, "env", None)


def _log_factors(x: np.ndarray) -> np.ndarray:
    return np.log(x).astype(np.float32)


class PlantEstimate(gym.Wrapper):
    """One environment whose observation ends with its plant estimate ``[ln a, ln b]``
    (see the module docstring): the stiffness and damping factors on the nominal tube, from
    the measured stretches and the pressure the tube received. Inside or outside the
    shield, it reads the same numbers (the pressure is the environment's report of what the
    tube received); an environment already wrapped in it is refused.

    :param env: a ``SoftTube-v0`` environment (wrapped or not).
    :param window: control steps per equation (:data:`WINDOW`).
    :param prior: the nominal prior's weight (:data:`PRIOR`).
    """

    def __init__(self, env: gym.Env, window: int = WINDOW, prior: float = PRIOR) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "nominal_params"):
            raise TypeError(f"PlantEstimate wraps a SoftTube-v0 environment, got {base!r}")
        _refuse_twice(env, PlantEstimate)
        self.estimator = _estimator_for(base, 1, window, prior)
        self.observation_space = _extended(env.observation_space)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        p = _pressures(self.env.unwrapped, obs[None], np.zeros(1))
        self.estimator.reset(np.array([0]), np.asarray(obs[None, :2], dtype=np.float64), p)
        return self._with(obs, self.estimator.estimate()[0]), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        p = _pressures(self.env.unwrapped, obs[None], np.array([info["pressure_mean"]]))
        x = self.estimator.update(np.asarray(obs[None, :2], dtype=np.float64), p)[0]
        return self._with(obs, x), reward, terminated, truncated, info

    @staticmethod
    def _with(obs: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, _log_factors(x)]).astype(np.float32)


class VectorPlantEstimate(gym.vector.VectorWrapper):
    """:class:`PlantEstimate` for a batch of tubes (``SoftTubeVectorEnv``, wrapped or not):
    each observation ends with its tube's ``[ln a, ln b]``, the same numbers as the single
    wrapper's on the same episode. The vector env's ``autoreset_mode`` must be ``SAME_STEP``
    (an episode's final observation, ``info["final_obs"]``, then ends with that episode's
    estimate) or ``NEXT_STEP``; a tube's next episode starts again from the nominal plant."""

    def __init__(self, env: Any, window: int = WINDOW, prior: float = PRIOR) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "nominal_params"):
            raise TypeError(f"VectorPlantEstimate wraps a SoftTubeVectorEnv, got {base!r}")
        _refuse_twice(env, VectorPlantEstimate)
        mode = getattr(env, "autoreset_mode", None) or env.metadata.get("autoreset_mode")
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(
                f"VectorPlantEstimate needs autoreset_mode SAME_STEP or NEXT_STEP, got {mode!r}"
            )
        self._next_step = mode == AutoresetMode.NEXT_STEP
        self._was_done = np.zeros(env.num_envs, dtype=bool)
        self.estimator = _estimator_for(base, env.num_envs, window, prior)
        self.single_observation_space = _extended(env.single_observation_space)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, env.num_envs
        )

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """The wrapped environment's autoreset mode."""
        return AutoresetMode.NEXT_STEP if self._next_step else AutoresetMode.SAME_STEP

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._restart(np.arange(self.num_envs), obs)
        self._was_done[:] = False
        return self._with(obs, self.estimator.estimate()), info

    def _restart(self, rows: np.ndarray, obs: np.ndarray) -> None:
        first = np.asarray(obs[rows], dtype=np.float64)
        p = _pressures(self.env.unwrapped, first, np.zeros(len(rows)))
        self.estimator.reset(rows, first[:, :2], p)

    def step(self, actions: Any) -> tuple[Any, ...]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        base = self.env.unwrapped
        done = np.asarray(terminated) | np.asarray(truncated)
        last = np.array(obs, dtype=np.float64)  # each tube's step: for an ended one, its final
        applied = np.array(info["pressure_mean"], dtype=np.float64)
        same_step_ends = np.flatnonzero(done) if not self._next_step else np.zeros(0, int)
        for i in same_step_ends:
            last[i] = info["final_obs"][i]
            applied[i] = info["final_info"]["pressure_mean"][i]
        x = self.estimator.update(last[:, :2], _pressures(base, last, applied))
        if same_step_ends.size:
            final = np.empty(self.num_envs, dtype=object)
            final[:] = list(info["final_obs"])
            for i in same_step_ends:
                final[i] = PlantEstimate._with(np.asarray(info["final_obs"][i]), x[i])
            info = {**info, "final_obs": final}
            self._restart(same_step_ends, obs)
        if self._next_step and self._was_done.any():  # these tubes were reset by this step
            self._restart(np.flatnonzero(self._was_done), obs)
        self._was_done = done if self._next_step else self._was_done
        return self._with(obs, self.estimator.estimate()), reward, terminated, truncated, info

    @staticmethod
    def _with(obs: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, _log_factors(x)], axis=1).astype(np.float32)


@dataclass(frozen=True)
class GainSchedule:
    """The adaptive PID's gain law: the retuned PID's ``kp`` times
    ``2 ** clip(c0 + c1 ln b + c2 ln a, -LOG2_SPAN, LOG2_SPAN)``, with ``(a, b)`` the plant
    estimate. ``GainSchedule()`` (all zero) is the retuned PID.

    :param c0: the log2 factor at the nominal plant.
    :param c1: log2 factor per unit ``ln b`` (the damping factor).
    :param c2: log2 factor per unit ``ln a`` (the stiffness factor).
    """

    c0: float = 0.0
    c1: float = 0.0
    c2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("c0", "c1", "c2"):
            value = getattr(self, name)
            finite = isinstance(value, int | float) and math.isfinite(value)
            if isinstance(value, bool) or not finite:
                raise ValueError(f"GainSchedule.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))

    def kp_scale(self, log_factors: np.ndarray) -> np.ndarray:
        """The gain factors for estimates ``[ln a, ln b]`` of shape ``(n, 2)``: shape ``(n,)``."""
        x = self.c0 + self.c1 * log_factors[:, 1] + self.c2 * log_factors[:, 0]
        return 2.0 ** np.clip(x, -LOG2_SPAN, LOG2_SPAN)


class AdaptivePID:
    """The retuned PID with its gain scheduled by the plant estimate: a policy for an
    environment wrapped in :class:`PlantEstimate` (``evaluate(..., policy_wrapper=
    PlantEstimate)``), which reads the estimate from the observation's last two entries and
    gives the rest to ``pid``.

    :param pid: the PID (the task's retuned one); its state is this policy's.
    :param schedule: the gain law (:class:`GainSchedule`).
    :param observation_size: the size of the observations it expects, the environment's own
        and the estimate's two entries (``config.preview_start + config.preview_steps + 2``);
        when given, another size is refused at every call (an environment not wrapped in
        :class:`PlantEstimate` would otherwise have its last two entries read as the
        estimate). ``None``: not checked.
    """

    def __init__(
        self, pid: PIDPolicy, schedule: GainSchedule, observation_size: int | None = None
    ) -> None:
        if not isinstance(pid, PIDPolicy):
            raise TypeError(f"pid must be a PIDPolicy, got {pid!r}")
        if not isinstance(schedule, GainSchedule):
            raise TypeError(f"schedule must be a GainSchedule, got {schedule!r}")
        if observation_size is not None and (
            isinstance(observation_size, bool)
            or not isinstance(observation_size, int)
            or observation_size < 11
        ):
            raise ValueError(
                f"observation_size must be an integer >= 11 (9 entries and the estimate's 2), "
                f"got {observation_size!r}"
            )
        self.pid, self.schedule = pid, schedule
        self.observation_size = observation_size

    def reset(self) -> None:
        self.pid.reset()

    def _check(self, obs: np.ndarray, ndim: int) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != ndim:
            what = "one observation, shape (k,)" if ndim == 1 else "a batch, shape (n, k)"
            hint = "; for a batch call batch(obs, integral)" if ndim == 1 else ""
            raise ValueError(f"AdaptivePID takes {what}, got shape {obs.shape}{hint}")
        size = self.observation_size
        if size is not None and obs.shape[-1] != size:
            raise ValueError(
                f"AdaptivePID expects observations of {size} entries, the last two the plant "
                f"estimate, got {obs.shape[-1]}: wrap the environment in PlantEstimate (once)"
            )
        return obs

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = self._check(obs, 1)
        scale = self.schedule.kp_scale(obs[None, -2:])
        return self.pid.step64(obs[:-2], kp_scale=scale).astype(np.float32)

    def batch(self, obs: np.ndarray, integral: np.ndarray) -> np.ndarray:
        """:meth:`__call__` on a batch (``obs`` of shape ``(n, ...)``, ``integral`` each
        tube's PID integral, updated in place), as :meth:`PIDPolicy.batch`."""
        obs = self._check(obs, 2)
        return self.pid.batch(obs[:, :-2], integral, self.schedule.kp_scale(obs[:, -2:]))


#: :func:`tune_schedule`'s search: ``c0`` and ``c1`` on a grid with ``c2 = 0``, then the
#: ``c2`` values here (the alternatives to 0) at the best pair. ``(0, 0, 0)``, the retuned
#: PID, is among the points.
SCHEDULE_GRID = {
    "c0": (0.0, 0.5, 1.0, 1.5),
    "c1": (0.0, 0.75, 1.5, 2.25),
    "c2": (-0.5, 0.5),
}


def tune_schedule(
    score: Any, grid: dict[str, Sequence[float]] | None = None
) -> tuple[GainSchedule, float, int]:
    """The :class:`GainSchedule` with the lowest ``score(schedule)`` (an RMSE, on the task's
    tuning episodes) over ``grid`` (:data:`SCHEDULE_GRID`): ``c0`` x ``c1`` with ``c2 = 0``,
    then each of ``grid["c2"]`` (the alternatives to 0) at the best pair. Returns it, its
    score and the points scored."""
    g = grid or SCHEDULE_GRID
    pairs = itertools.product(g["c0"], g["c1"])
    table = [(score(GainSchedule(c0, c1)), (c0, c1)) for c0, c1 in pairs]
    best, (c0, c1) = min(table)
    schedule = GainSchedule(c0, c1)
    for c2 in g["c2"]:
        candidate = GainSchedule(c0, c1, c2)
        value = score(candidate)
        if value < best:
            best, schedule = value, candidate
    return schedule, best, len(table) + len(g["c2"])
