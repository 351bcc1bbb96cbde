"""OmniSafe's CMDP conventions on the tube, without OmniSafe.

OmniSafe (and safety-gymnasium 1.0.0, which it builds on) pins ``gymnasium==0.28.1``, so it
cannot be installed beside this package (Gymnasium 1.x). Code written against its
``omnisafe.envs.core.CMDP`` interface can still run on the tube through :class:`TorchCMDP`,
which gives that interface from a vector environment (``SoftTube-v0``'s batched form, shielded
or not):

* ``step(action)`` takes a ``torch.Tensor`` of shape ``(num_envs, 1)`` and returns
  ``(obs, reward, cost, terminated, truncated, info)``, each a ``float32`` tensor (the flags
  too, as OmniSafe's own environments return them), the cost beside the reward;
* an ended episode resets in the same step: ``obs`` is the next episode's first observation
  and ``info["final_observation"]`` (a tensor, zeros where no episode ended, masked by
  ``info["_final_observation"]``) the ended one's last, as OmniSafe's auto-reset gives it;
* ``reset(seed=None, options=None)`` returns ``(obs, info)``; ``set_seed(seed)`` resets with
  that seed; ``sample_action()``, ``render()``, ``close()``, ``save()``;
* ``action_space`` and ``observation_space`` are one sub-environment's (``single_*``),
  ``num_envs``, ``metadata``, ``max_episode_steps``, and ``need_auto_reset_wrapper`` and
  ``need_time_limit_wrapper`` are both ``False`` (the tube resets and truncates itself).

The cost is :class:`~soft_tube_gym.wrappers.VectorToSafetyGymnasium`'s (``"cost"``, or under the
shield ``"intervention"`` or ``"intervention_pa"``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from soft_tube_gym.wrappers import VectorToSafetyGymnasium, refuse_six_values


class TorchCMDP:
    """OmniSafe's ``CMDP`` interface on a vector environment (see the module docstring).

    :param env: a vector environment made with ``autoreset_mode=AutoresetMode.SAME_STEP``
        (``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP)``): OmniSafe's convention is that an ended
        episode resets in the step that ends it.
    :param cost_key: the info entry that is the cost (:class:`ToSafetyGymnasium`'s).
    :param device: the torch device of the returned tensors (default CPU).
    """

    need_auto_reset_wrapper = False
    need_time_limit_wrapper = False

    def __init__(
        self, env: gym.vector.VectorEnv, cost_key: str = "cost", device: Any = "cpu"
    ) -> None:
        import torch  # here: the environment itself never needs torch

        if not isinstance(env, gym.vector.VectorEnv):
            raise TypeError(
                f"TorchCMDP wraps a vector environment; {type(env).__name__} is not one "
                "(gym.make_vec(..., vectorization_mode='vector_entry_point') makes the tube's)"
            )
        refuse_six_values(env, "TorchCMDP")  # it makes the six values itself
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"TorchCMDP needs autoreset_mode=AutoresetMode.SAME_STEP (OmniSafe resets an "
                f"ended episode in the step that ends it); this environment's is {mode}: make "
                "it with gym.make_vec(..., autoreset_mode=AutoresetMode.SAME_STEP)"
            )
        self._torch = torch
        self._env = VectorToSafetyGymnasium(env, cost_key)
        self._device = torch.device(device)
        self._num_envs = env.num_envs
        self._action_space = env.single_action_space
        self._observation_space = env.single_observation_space
        self._metadata = env.metadata

    @property
    def action_space(self) -> gym.Space:
        """One sub-environment's action space (OmniSafe's convention)."""
        return self._action_space

    @property
    def observation_space(self) -> gym.Space:
        """One sub-environment's observation space."""
        return self._observation_space

    @property
    def metadata(self) -> dict[str, Any]:
        return self._metadata

    @property
    def num_envs(self) -> int:
        return self._num_envs

    @property
    def max_episode_steps(self) -> int:
        """Control steps per episode (the tube's horizon)."""
        return int(self._env.unwrapped.max_episode_steps)  # type: ignore[attr-defined]

    def _tensor(self, x: Any) -> Any:
        return self._torch.as_tensor(np.asarray(x), dtype=self._torch.float32, device=self._device)

    def step(self, action: Any) -> tuple[Any, Any, Any, Any, Any, dict[str, Any]]:
        """One control step of every tube.

        :param action: a tensor (or array) of shape ``(num_envs, 1)`` in ``[-1, 1]``.
        :return: ``(obs, reward, cost, terminated, truncated, info)``, float32 tensors and the
            vector environment's info with ``final_observation`` as a tensor.
        """
        if hasattr(action, "detach"):
            action = action.detach().cpu().numpy()
        obs, reward, cost, terminated, truncated, info = self._env.step(action)
        if "final_obs" in info:
            done = np.asarray(info["_final_obs"], dtype=bool)
            shape = (self._num_envs, *(self._observation_space.shape or ()))
            final = np.zeros(shape, np.float32)
            for i in np.flatnonzero(done):
                final[i] = info["final_obs"][i]
            info["final_observation"] = self._tensor(final)
            info["_final_observation"] = done
        out = tuple(self._tensor(x) for x in (obs, reward, cost, terminated, truncated))
        return (*out, info)  # type: ignore[return-value]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every tube; returns ``(obs, info)``, ``obs`` a float32 tensor."""
        obs, info = self._env.reset(seed=seed, options=options)
        return self._tensor(obs), info

    def set_seed(self, seed: int) -> None:
        """Seed the environments' generators (a reset with ``seed``, as OmniSafe's own do)."""
        self.reset(seed=seed)

    def sample_action(self) -> Any:
        """Random actions for every tube, a ``(num_envs, 1)`` float32 tensor."""
        return self._tensor(self._env.action_space.sample())

    def render(self) -> Any:
        return self._env.render()

    def save(self) -> dict[str, Any]:
        """Nothing of the environment to save (OmniSafe saves normalisers here)."""
        return {}

    def close(self) -> None:
        self._env.close()
