"""A natively batched ``SoftTube-v0``: N tubes stepped by one compiled loop."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from soft_tube_gym.envs import task
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.envs.soft_tube import S0
from soft_tube_gym.physics import kernels as PK

#: ``fn(P (N,10), S (N,4), U (N,), dt, n, w_safe)``
#: ``-> (S', w_max, n_unsafe, ok, u_last, u_mean, extras)``
BatchIntegrator = Callable[..., tuple[Any, ...]]


def hold_batch_integrator(
    P: np.ndarray, S: np.ndarray, U: np.ndarray, dt: float, n: int, w_safe: float
) -> tuple[Any, ...]:
    """The default: each tube's commanded pressure held over all ``n`` physics steps."""
    out = np.empty_like(S)
    w_max = np.empty(S.shape[0])
    n_unsafe = np.empty(S.shape[0], dtype=np.int64)
    ok = np.empty(S.shape[0], dtype=np.bool_)
    PK.hold_batch(P, S, U, dt, n, w_safe, out, w_max, n_unsafe, ok)
    return out, w_max, n_unsafe, ok, U.copy(), U.copy(), {}


class SoftTubeVectorEnv(VectorEnv):
    """``num_envs`` tubes of :class:`~soft_tube_gym.envs.soft_tube.SoftTubeEnv`, batched.

    Equals ``num_envs`` single environments seeded ``seed + i``, step for step. The time limit
    (``max_episode_steps``, default from the config's ``episode_s``) is applied here, and
    finished sub-environments reset on the next step (``AutoresetMode.NEXT_STEP``) or in the
    same step (``SAME_STEP``, final observation in ``info["final_obs"]``).

    :param num_envs: number of tubes.
    :param max_episode_steps: truncation horizon in control steps.
    :param autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP``.
    :param kwargs: any :class:`~soft_tube_gym.envs.config.SoftTubeConfig` field.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(f"the batched environment does not render, got {render_mode!r}")
        self.config = SoftTubeConfig(**kwargs)
        self.num_envs = int(num_envs)
        self.max_episode_steps = (
            self.config.max_episode_steps if max_episode_steps is None else int(max_episode_steps)
        )
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space = task.observation_space()
        self.single_action_space = task.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self.states = np.tile(S0, (n, 1))
        self._P = np.tile(self.config.params.packed(), (n, 1))
        self._targets = np.ones((n, self.max_episode_steps + 1))
        self._k = np.zeros(n, dtype=np.int64)
        self._last_action = np.zeros(n)
        self._err_int = np.zeros(n)
        self._needs_reset = np.zeros(n, dtype=np.bool_)
        self._rngs = [np.random.default_rng() for _ in range(n)]
        self._integrator: BatchIntegrator = hold_batch_integrator

    # --- the shielding protocol, batched ------------------------------------------------------
    @property
    def nominal_params(self):
        return self.config.params

    @property
    def physics_dt(self) -> float:
        return self.config.physics_dt_s

    @property
    def substeps(self) -> int:
        return self.config.substeps

    @property
    def pressure_range(self) -> tuple[float, float]:
        return self.config.pressure_range_pa

    @property
    def w_safe(self) -> float:
        return self.config.w_safe_j_m3

    def set_batch_integrator(self, integrator: BatchIntegrator | None) -> None:
        self._integrator = hold_batch_integrator if integrator is None else integrator

    # --- API ------------------------------------------------------------------------------------
    def _reset_one(self, i: int) -> None:
        rng = self._rngs[i]
        targets = self.config.draw_targets(rng)
        self._targets[i] = (
            targets[: self.max_episode_steps + 1]
            if len(targets) > self.max_episode_steps
            else np.resize(targets, self.max_episode_steps + 1)
        )
        self._P[i] = self.config.draw_params(rng).packed()
        self.states[i] = S0
        self._k[i] = 0
        self._last_action[i] = 0.0
        self._err_int[i] = 0.0
        self._needs_reset[i] = False

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed list must have {self.num_envs} entries, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None or seed is None and self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(s)
        for i in range(self.num_envs):
            self._reset_one(i)
        w = self._energy(self.states)
        return self._observe(w), self._info(
            w,
            w,
            np.ones(self.num_envs, bool),
            np.zeros(self.num_envs),
            np.zeros(self.num_envs),
            np.zeros(self.num_envs),
            [None] * self.num_envs,
            {},
        )

    def step(self, actions: Any):
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        if a.shape[1] != 1:
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 1), got {np.shape(actions)}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite, got a non-finite entry")
        a = np.clip(a[:, 0], -1.0, 1.0)
        u_cmd = task.action_to_pressure(a, self.pressure_range)
        resetting = (
            self._needs_reset.copy()
            if self.autoreset_mode == AutoresetMode.NEXT_STEP
            else np.zeros(self.num_envs, bool)
        )
        out, w_max, n_unsafe, ok, u_last, u_mean, extras = self._integrator(
            self._P, self.states, u_cmd, self.physics_dt, self.substeps, self.w_safe
        )
        self.states = np.where(resetting[:, None], self.states, out)
        self._k += 1
        prev_action, self._last_action = self._last_action, a
        terminated, reasons = task.termination(self.states, ok)
        truncated = (self._k >= self.max_episode_steps) & ~terminated
        kk = np.minimum(self._k, self._targets.shape[1] - 1)
        rows = np.arange(self.num_envs)
        targets = self._targets[rows, kk]
        previous = self._targets[rows, np.minimum(self._k - 1, self._targets.shape[1] - 1)]
        self._err_int = task.update_error_integral(
            self._err_int, self.states[:, 0], targets, previous, self.config.control_period_s
        )
        rewards = task.reward(
            self.states, targets, self._span, a - prev_action, self.config.action_rate_penalty
        )
        rewards += np.where(
            terminated, task.termination_penalty(self.config.max_episode_steps - self._k), 0.0
        )
        w_end = self._energy(self.states)
        obs = self._observe(w_end)
        info = self._info(w_end, w_max, ok, u_last, u_mean, u_cmd, reasons, extras)
        info["unsafe_physics_steps"] = np.asarray(n_unsafe, dtype=np.int64)
        # NEXT_STEP: sub-envs that finished last step are reset now, their step discarded
        for i in np.flatnonzero(resetting):
            self._reset_one(i)
        if resetting.any():
            w0 = self._energy(self.states)
            obs[resetting] = self._observe(w0)[resetting]
            rewards[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
            info["cost"][resetting] = 0.0
            info["unsafe_physics_steps"][resetting] = 0
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            info["final_obs"] = np.where(done[:, None], obs, 0.0)
            info["final_info_mask"] = done.copy()
            for i in np.flatnonzero(done):
                self._reset_one(i)
            obs[done] = self._observe(self._energy(self.states))[done]
        else:
            self._needs_reset = done
        return obs, rewards, terminated, truncated, info

    # --- helpers --------------------------------------------------------------------------------
    @property
    def _span(self) -> float:
        lo, hi = self.config.target_range
        return hi - lo

    def _energy(self, S: np.ndarray) -> np.ndarray:
        return np.array(
            [
                PK.strain_energy(self._P[i], S[i, 0], S[i, 1])
                if np.all(np.isfinite(S[i])) and S[i, 0] > 0 and S[i, 1] > 0
                else np.inf
                for i in range(S.shape[0])
            ]
        )

    def _observe(self, w: np.ndarray) -> np.ndarray:
        s = self.states
        if self.config.obs_noise_std > 0:
            s = s + np.stack([r.normal(0.0, self.config.obs_noise_std, size=4) for r in self._rngs])
        kk = np.minimum(self._k, self._targets.shape[1] - 1)
        targets = self._targets[np.arange(self.num_envs), kk]
        return task.observe(s, targets, w, self.w_safe, self._last_action, self._err_int)

    def _info(self, w_end, w_max, ok, u_last, u_mean, u_cmd, reasons, extras) -> dict[str, Any]:
        kk = np.minimum(self._k, self._targets.shape[1] - 1)
        info: dict[str, Any] = {
            "cost": np.where((w_max > self.w_safe) | ~ok, 1.0, 0.0),
            "h": self.w_safe - w_end,
            "strain_energy": w_end,
            "pressure": np.asarray(u_last, dtype=np.float64),
            "pressure_mean": np.asarray(u_mean, dtype=np.float64),
            "pressure_command": np.asarray(u_cmd, dtype=np.float64),
            "target": self._targets[np.arange(self.num_envs), kk],
            "tracking_error": self.states[:, 0] - self._targets[np.arange(self.num_envs), kk],
            "termination_reason": np.array([r or "" for r in reasons], dtype=object),
        }
        info.update(extras)
        return info
