"""Adapter from a Gymnasium ``VectorEnv`` (e.g. the batched ``SoftTube-v0``) to SB3's ``VecEnv``.

SB3 does not accept Gymnasium vector environments: it wants ``step_async``/``step_wait``,
``dones`` that merge termination and truncation, a list of per-env info dicts, automatic reset
within the same step, and the final observation in ``info["terminal_observation"]``. The
adapter runs the vector environment in ``AutoresetMode.SAME_STEP`` for exactly that.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env import VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

_PER_ENV_KEYS = (
    "cost",
    "h",
    "strain_energy",
    "strain_energy_max",
    "pressure",
    "pressure_mean",
    "pressure_command",
    "target",
    "tracking_error",
    "unsafe_physics_steps",
    "intervention",
    "intervention_pa",
    "time",
)


def _as_lists(src: dict[str, Any]) -> tuple[dict[str, list[Any]], dict[str, Any], Any]:
    """A vector info dict's per-environment entries as Python lists, converted once:
    ``(the _PER_ENV_KEYS entries, the other entries step_wait reads, the shield's entries or
    None)``. ``.tolist()`` gives the Python scalars ``.item()`` does."""
    values = {k: src[k].tolist() for k in _PER_ENV_KEYS if k in src}
    other = {
        k: src[k] for k in ("termination_reason", "_termination_reason", "_shield") if k in src
    }
    shield = src.get("shield")
    if shield is not None:
        shield = {k: v.tolist() for k, v in shield.items() if not k.startswith("_")}
    return values, other, shield


class SB3VecEnvAdapter(VecEnv):
    """Present a Gymnasium vector environment as an SB3 ``VecEnv``.

    :param env: a vector environment whose ``autoreset_mode`` is ``SAME_STEP``.
    """

    def __init__(self, env: VectorEnv) -> None:
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"SB3VecEnvAdapter needs autoreset_mode=SAME_STEP, got {mode!r}; create the env "
                "with gym.make_vec(..., vectorization_mode='vector_entry_point', "
                "autoreset_mode='SameStep') or "
                "SoftTubeVectorEnv(..., autoreset_mode=AutoresetMode.SAME_STEP)"
            )
        self.venv = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        dones = term | trunc
        infos: list[dict[str, Any]] = []
        final = info.get("final_info", {})
        # each array converted to Python values once per step, not once per entry (numpy
        # indexing and .item() per entry measured about a quarter of PPO's vector step)
        views = [_as_lists(info), _as_lists(final) if dones.any() else None]
        done_l, trunc_l, term_l = dones.tolist(), trunc.tolist(), term.tolist()
        for i in range(self.num_envs):
            # SB3 wants the info of the step taken: for an episode that just ended, that is in
            # final_info (the env's own entry is its reset's)
            values, other, shield = views[1] if done_l[i] else views[0]
            d: dict[str, Any] = {k: float(v[i]) for k, v in values.items()}
            if "termination_reason" in other and other["_termination_reason"][i]:
                d["termination_reason"] = other["termination_reason"][i]
            if shield is not None and other["_shield"][i]:
                d["shield"] = {k: v[i] for k, v in shield.items()}
            d["TimeLimit.truncated"] = bool(trunc_l[i] and not term_l[i])
            if done_l[i]:
                d["terminal_observation"] = info["final_obs"][i]
            infos.append(d)
        return obs, rew.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_state(self) -> dict[str, Any]:
        """The batched environment's full state (for exact resumption from a checkpoint)."""
        return self.venv.unwrapped.get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        self.venv.unwrapped.set_state(state)
        self._seed = None  # a restored env must not be reseeded by the next reset

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    #: Single-env attribute names and the batched env's per-tube arrays that hold them.
    _PER_TUBE = {"state": "states"}

    def _per_slot(self, value: Any, indices) -> list[Any]:
        """``value`` for each slot: row ``i`` of a per-tube array (first axis ``num_envs``),
        else the same (shared) value in every slot, as ``DummyVecEnv`` would list it."""
        idx = self._idx(indices)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == self.num_envs:
            return [value[i].copy() for i in idx]
        return [value for _ in idx]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute of each slot's tube (``state`` reads the batched ``states``)."""
        base = self.venv.unwrapped
        if attr_name == "target":
            return self._per_slot(base._current_targets().astype(np.float64), indices)
        return self._per_slot(getattr(base, self._PER_TUBE.get(attr_name, attr_name)), indices)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        """The method, run once on the batched env (one call serves every tube), its result
        listed per slot as :meth:`get_attr` lists values."""
        return self._per_slot(getattr(self.venv.unwrapped, method_name)(*args, **kwargs), indices)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """Whether the batched env's wrapper chain holds ``wrapper_class`` (the same answer
        for every slot: one chain serves them all)."""
        layer, found = self.venv, False
        while layer is not None and not found:
            found = isinstance(layer, wrapper_class)
            layer = getattr(layer, "env", None)
        return [found] * len(self._idx(indices))

    def _idx(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


class StatefulVecMonitor(VecMonitor):
    """SB3's ``VecMonitor`` (episode returns and lengths, for ``rollout/ep_rew_mean``) whose
    counters are part of :meth:`get_state`, so that a checkpoint resumes them exactly."""

    def get_state(self) -> dict[str, Any]:
        return {
            "env": self.venv.get_state(),
            "episode_returns": self.episode_returns.copy(),
            "episode_lengths": self.episode_lengths.copy(),
            "episode_count": self.episode_count,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.venv.set_state(state["env"])
        self.episode_returns = state["episode_returns"].copy()
        self.episode_lengths = state["episode_lengths"].copy()
        self.episode_count = state["episode_count"]
