"""Residual actions: the agent's action is a bounded correction of the tuned PID's.

Residual policy learning (Silver et al. 2018, "Residual Policy Learning"; Johannink et al.
2019, "Residual Reinforcement Learning for Robot Control") lets an agent start from a working
controller and learn what it lacks. Here the agent's action ``a`` in ``[-1, 1]`` is added, times
``scale``, to the tuned PID's action (both on the environment's action scale, so ``scale = 0.05``,
the default, is a correction of at most ``0.05 * (8 - (-2)) / 2 = 0.25`` kPa on the default
range) and the sum,
clipped to ``[-1, 1]``, is what the wrapped environment (the shield, or the bare tube) receives:

    ``action_env = clip(pid(obs) + scale * a, -1, 1)``

The task is unchanged: the same observation, reward, targets, physics and safety filter; only
the agent's action parameterisation differs. The PID is
:class:`agents.controllers.baselines.PIDPolicy`
with the gains of ``agents/controllers/pid_gains.yml``
(:func:`agents.controllers.tune_pid.tuned_pid`), the baseline the
results compare against, evaluated on each observation the wrapped environment returns (its
state, the error integral with anti-wind-up, is reset with each tube's episode).

:class:`ResidualPID` wraps one environment, :class:`VectorResidualPID` the batched one; both
leave the observation, the reward and the info unchanged (the info's ``pressure_command`` is
the summed action's pressure, as the environment received it).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from agents.controllers.baselines import PIDPolicy

#: The default bound of the correction, as a fraction of the action range's half-width.
DEFAULT_SCALE = 0.05


def check_in(value: Any, name: str, low: float, high: float, meaning: str) -> float:
    """``value`` as a float in ``(low, high]``, or a ``ValueError`` naming it as ``name``
    and saying what it is (``meaning``)."""
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or not low < value <= high:
        raise ValueError(
            f"{name} must be a number in ({low:g}, {high:g}] ({meaning}), got {value!r}"
        )
    return float(value)


def check_scale(scale: Any, name: str = "residual_scale") -> float:
    """``scale`` as a float in ``(0, 2]`` (2 spans the whole action range), or a
    ``ValueError`` naming it as ``name``."""
    meaning = "the correction's bound as a fraction of the action range's half-width"
    return check_in(scale, name, 0, 2, meaning)


def _pid_for(env: gym.Env | VectorEnv) -> PIDPolicy:
    """The tuned PID for the environment's nominal tube, pressure range and control rate."""
    from agents.controllers.tune_pid import tuned_pid

    return tuned_pid(env.unwrapped.config)


def _action_box(k: int = 1) -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)


def _check_actions(actions: Any, n: int, k: int = 1, what: str = "residual") -> np.ndarray:
    """``actions`` of ``n`` tubes with ``k`` entries each as an ``(n, k)`` array clipped to
    ``[-1, 1]``: given as ``(n, k)``, or flat (``(n,)`` for one entry, ``(k,)`` for one
    tube); anything else, or a non-finite entry, is a ``ValueError``."""
    a = np.asarray(actions, dtype=np.float64)
    shapes = {(n, k), (n * k,)} if n == 1 or k == 1 else {(n, k)}
    if a.shape not in shapes or not np.all(np.isfinite(a)):
        allowed = " or ".join(str(s) for s in sorted(shapes, key=len, reverse=True))
        raise ValueError(
            f"{what} action must be {n * k} finite number(s) of shape {allowed}, got "
            f"{np.asarray(actions)!r}"
        )
    return np.clip(a.reshape(n, k), -1.0, 1.0)


class ResidualPID(gym.Wrapper):
    """The agent's action corrects the tuned PID's (see the module docstring).

    :param env: ``SoftTube-v0``, shielded or not.
    :param scale: the correction's bound as a fraction of the action range's half-width
        (``0.05``: at most 0.25 kPa on the default ``[-2, 8]`` kPa).
    :param pid: the base controller; default the tuned PID for the env's tube.
    """

    def __init__(self, env: gym.Env, scale: float = DEFAULT_SCALE, pid: PIDPolicy | None = None):
        super().__init__(env)
        self.scale = check_scale(scale, "scale")
        self.pid = pid if pid is not None else _pid_for(env)
        self.action_space = _action_box()
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.pid.reset()
        self._obs = np.asarray(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        summed = self._summed(self._check(action)).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(summed)
        self._obs = np.asarray(obs)
        return obs, reward, terminated, truncated, info

    def _check(self, action: Any) -> np.ndarray:
        """The agent's action, checked and clipped, shape ``(1, k)``."""
        return _check_actions(action, 1)

    def _summed(self, a: np.ndarray) -> np.ndarray:
        """The action the wrapped env receives, shape ``(1,)``, advancing the PID."""
        base = self.pid.step64(self._obs)
        return np.clip(base + self.scale * a[0], -1.0, 1.0)


class VectorResidualPID(gym.vector.VectorWrapper):
    """:class:`ResidualPID` for the batched ``SoftTubeVectorEnv`` (shielded or not): one PID
    law on the whole batch, each tube's integral reset with its episode.

    Takes the same options as :class:`ResidualPID`; the vector env's ``autoreset_mode`` must be
    ``SAME_STEP`` or ``NEXT_STEP``.
    """

    def __init__(
        self, env: VectorEnv, scale: float = DEFAULT_SCALE, pid: PIDPolicy | None = None
    ) -> None:
        super().__init__(env)
        self.scale = check_scale(scale, "scale")
        self.pid = pid if pid is not None else _pid_for(env)
        mode = env.metadata.get("autoreset_mode")
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(
                f"VectorResidualPID needs autoreset_mode SAME_STEP or NEXT_STEP, got {mode!r}"
            )
        self._next_step = mode == AutoresetMode.NEXT_STEP
        self.single_action_space = _action_box()
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, env.num_envs)
        self._obs: np.ndarray | None = None
        self._integral = np.zeros(env.num_envs)
        self._was_done = np.zeros(env.num_envs, dtype=bool)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = np.asarray(obs, dtype=np.float64)
        self._integral[:] = 0.0
        self._was_done[:] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        summed = self._summed(self._check(actions)).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(summed)
        self._obs = np.asarray(obs, dtype=np.float64)
        done = np.asarray(terminated) | np.asarray(truncated)
        # SAME_STEP: a finished tube's observation is already its next episode's first;
        # NEXT_STEP: the step after the end resets it (its action is ignored)
        self._integral[done | (self._was_done if self._next_step else False)] = 0.0
        self._was_done = done
        return obs, reward, terminated, truncated, info

    def _check(self, actions: Any) -> np.ndarray:
        """The agents' actions, checked and clipped, shape ``(n, k)``."""
        return _check_actions(actions, self.num_envs)

    def _summed(self, a: np.ndarray) -> np.ndarray:
        """The actions the wrapped env receives, shape ``(n, 1)``, advancing the PID."""
        base = self.pid.batch(self._obs, self._integral)
        return np.clip(base + self.scale * a, -1.0, 1.0)
