"""A natively batched ``SoftTube-v0``: N tubes stepped by one compiled loop."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba as nb
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from soft_tube_gym.envs import task
from soft_tube_gym.envs.config import ShieldingProtocolMixin, SoftTubeConfig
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
    if S.shape[0] >= PK.PARALLEL_MIN_ROWS:
        PK.hold_batch_parallel(
            P, S, U, dt, n, w_safe, out, w_max, n_unsafe, ok, nb.get_num_threads()
        )
    else:
        PK.hold_batch(P, S, U, dt, n, w_safe, out, w_max, n_unsafe, ok)
    return out, w_max, n_unsafe, ok, U.copy(), U.copy(), {}


class SoftTubeVectorEnv(ShieldingProtocolMixin, VectorEnv):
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
        self._rows = np.arange(n)
        self._needs_reset = np.zeros(n, dtype=np.bool_)
        self._rngs = [np.random.default_rng() for _ in range(n)]
        self._integrator: BatchIntegrator = hold_batch_integrator

    # --- the shielding protocol, batched ------------------------------------------------------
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
        obs = np.empty((self.num_envs, task.OBS_SIZE), dtype=np.float32)
        for i in range(self.num_envs):
            self._reset_one(i)
            self._reset_obs(i, obs[i])
        zeros = np.zeros(self.num_envs)
        w = np.zeros(self.num_envs)
        info = self._info(
            w,
            w,
            np.ones(self.num_envs, bool),
            zeros,
            zeros,
            zeros,
            np.zeros(self.num_envs, np.int64),
            {},
            self._current_targets(),
        )
        info["unsafe_physics_steps"] = np.zeros(self.num_envs, dtype=np.int64)
        return obs, info

    def step(self, actions: Any):
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64).reshape(n, -1)
        if a.shape[1] != 1:
            raise ValueError(f"actions must have shape ({n}, 1), got {np.shape(actions)}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite, got a non-finite entry")
        a = np.clip(a[:, 0], -1.0, 1.0)
        cfg = self.config
        u_cmd = task.action_to_pressure(a, cfg.pressure_range_pa)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._needs_reset.copy()
        else:
            resetting = np.zeros(n, bool)
        out, w_max, n_unsafe, ok, u_last, u_mean, extras = self._integrator(
            self._P, self.states, u_cmd, cfg.physics_dt_s, cfg.substeps, cfg.w_safe_j_m3
        )
        self.states = np.where(resetting[:, None], self.states, out)
        self._k += 1
        last = self._targets.shape[1] - 1
        targets = self._targets[self._rows, np.minimum(self._k, last)]
        previous = self._targets[self._rows, np.minimum(self._k - 1, last)]
        obs = np.empty((n, task.OBS_SIZE), dtype=np.float32)
        rewards = np.empty(n)
        code = np.empty(n, dtype=np.int64)
        w_end = np.empty(n)
        task.task_step_batch(
            self._P,
            self.states,
            np.asarray(ok, dtype=np.bool_),
            targets,
            previous,
            self._err_int,
            a,
            self._last_action,
            cfg.target_span,
            cfg.control_period_s,
            cfg.action_rate_penalty,
            cfg.max_episode_steps - self._k,
            cfg.w_safe_j_m3,
            self._noise(~resetting),
            obs,
            rewards,
            code,
            w_end,
        )
        self._last_action = a
        terminated = code != 0
        truncated = (self._k >= self.max_episode_steps) & ~terminated
        info = self._info(w_end, w_max, ok, u_last, u_mean, u_cmd, code, extras, targets)
        info["unsafe_physics_steps"] = np.asarray(n_unsafe, dtype=np.int64)
        # NEXT_STEP: sub-envs that finished last step are reset now, their step discarded
        if resetting.any():
            for i in np.flatnonzero(resetting):
                self._reset_one(i)
                self._reset_obs(i, obs[i])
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
                self._reset_obs(i, obs[i])
        else:
            self._needs_reset = done
        return obs, rewards, terminated, truncated, info

    # --- checkpointing ----------------------------------------------------------------------------
    _STATE_FIELDS = ("states", "_P", "_targets", "_k", "_last_action", "_err_int", "_needs_reset")

    def get_state(self) -> dict[str, Any]:
        """Everything that determines the next steps: tubes, targets, counters, generators."""
        state = {name: np.copy(getattr(self, name)) for name in self._STATE_FIELDS}
        state["rngs"] = [rng.bit_generator.state for rng in self._rngs]
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state`'s result (same ``num_envs``)."""
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(
                f"state is for {len(state['rngs'])} tubes, this env has {self.num_envs}"
            )
        for name in self._STATE_FIELDS:
            setattr(self, name, np.copy(state[name]))
        for rng, rs in zip(self._rngs, state["rngs"], strict=True):
            rng.bit_generator.state = rs

    # --- helpers --------------------------------------------------------------------------------
    def _current_targets(self) -> np.ndarray:
        return self._targets[self._rows, np.minimum(self._k, self._targets.shape[1] - 1)]

    def _noise(self, which: np.ndarray) -> np.ndarray:
        """Observation noise ``(N, 4)``, drawn from each tube's generator where ``which``."""
        noise = np.zeros((self.num_envs, 4))
        std = self.config.obs_noise_std
        if std > 0:
            for i in np.flatnonzero(which):
                noise[i] = self._rngs[i].normal(0.0, std, size=4)
        return noise

    def _reset_obs(self, i: int, out: np.ndarray) -> None:
        """The observation of tube ``i`` at rest after its reset (as the single env's reset)."""
        nz = np.zeros(4)
        if self.config.obs_noise_std > 0:
            nz = self._rngs[i].normal(0.0, self.config.obs_noise_std, size=4)
        task.observe(
            1.0 + nz[0],
            1.0 + nz[1],
            nz[2],
            nz[3],
            float(self._targets[i, 0]),
            0.0,
            self.config.w_safe_j_m3,
            0.0,
            0.0,
            out,
        )

    def _info(self, w_end, w_max, ok, u_last, u_mean, u_cmd, code, extras, targets):
        w_safe = self.config.w_safe_j_m3
        info: dict[str, Any] = {
            "cost": np.where((w_max > w_safe) | ~np.asarray(ok, dtype=bool), 1.0, 0.0),
            "h": w_safe - w_end,
            "strain_energy": w_end,
            "pressure": np.asarray(u_last, dtype=np.float64),
            "pressure_mean": np.asarray(u_mean, dtype=np.float64),
            "pressure_command": np.asarray(u_cmd, dtype=np.float64),
            "target": targets,
            "tracking_error": self.states[:, 0] - targets,
        }
        reasons = np.full(self.num_envs, "", dtype=object)
        for i in np.flatnonzero(code):
            reasons[i] = task.TERMINATION_REASONS[int(code[i])]
        info["termination_reason"] = reasons
        info.update(extras)
        return info
