"""Safe-RL wrappers: episode statistics of safety, and the Safety-Gymnasium step API.

:class:`ToSafetyGymnasium` gives the tube Safety-Gymnasium's six-value ``step`` (the cost
beside the reward), :class:`VectorToSafetyGymnasium` the same for a vector environment (arrays),
:class:`FromSafetyGymnasium` the converse. (safety-gymnasium 1.0.0 and
OmniSafe pin ``gymnasium==0.28.1``, so they cannot share an environment with this package:
these wrappers follow the documented API instead of importing it.)

Episode statistics: what Gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor`` leave
out.

Both record only ``r``, ``l`` and ``t``; ``Monitor(info_keywords=("cost",))`` logs the last
step's cost, not the episode's. :class:`RecordEpisodeCost` (one environment) and
:class:`VectorRecordEpisodeCost` (a vector environment) add to ``info["episode"]``, at the end
of each episode:

* ``cost``: the episode's summed ``info["cost"]`` (control steps with ``W > W_safe``);
* ``unsafe_physics_steps``: its summed ``info["unsafe_physics_steps"]``;
* when shielded (the info has ``intervention``): ``intervention_rate``, the fraction of its
  control steps at which the shield changed the pressure, and ``intervention_pa``, the mean
  ``|u_safe - u_nom|`` over them (Pa).

Apply them outermost, outside ``RecordEpisodeStatistics`` or ``Monitor`` (which replace or
refuse an existing ``info["episode"]``); the keys are then added to theirs.

At the same step they also put each value at the top level of the info as ``episode_KEY``
(``episode_cost``, ...; arrays with their ``_episode_KEY`` masks in the vector form), where
SB3's ``Monitor(info_keywords=...)`` reads it into ``monitor.csv``. For that route wrap the
other way round, ``Monitor(RecordEpisodeCost(env), info_keywords=MONITOR_KEYWORDS)``
(``SHIELDED_MONITOR_KEYWORDS`` under a shield): Monitor then writes a column per key.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode


class AutoresetModeOf:
    """For a vector wrapper: ``autoreset_mode``, the wrapped environment's, which Gymnasium's
    ``VectorWrapper`` does not pass on (TorchRL's ``GymWrapper`` reads it)."""

    env: gym.vector.VectorEnv

    @property
    def autoreset_mode(self) -> AutoresetMode | None:
        """The wrapped environment's autoreset mode (its attribute, else its metadata's)."""
        mode = getattr(self.env, "autoreset_mode", None)
        return mode if mode is not None else self.env.metadata.get("autoreset_mode")


def refuse_six_values(env: Any, wrapper: str) -> None:
    """Raise ``TypeError`` if ``env`` is, or wraps, a Safety-Gymnasium six-value step
    (:class:`ToSafetyGymnasium`, :class:`VectorToSafetyGymnasium`): ``wrapper`` expects
    Gymnasium's five values and would fail on its first step."""
    inner = env
    while inner is not None:
        if isinstance(inner, ToSafetyGymnasium | VectorToSafetyGymnasium):
            raise TypeError(
                f"{wrapper} wraps an environment with Gymnasium's five-value step; "
                f"{type(inner).__name__} already gives Safety-Gymnasium's six: apply it "
                f"last (outermost), e.g. {type(inner).__name__}({wrapper}(env))"
            )
        inner = getattr(inner, "env", None)


#: The keys added to ``info["episode"]``; the last two only under a shield.
EPISODE_COST_KEYS = ("cost", "unsafe_physics_steps", "intervention_rate", "intervention_pa")
#: ``Monitor(RecordEpisodeCost(env), info_keywords=MONITOR_KEYWORDS)``: the episode's cost and
#: unsafe physics steps as ``monitor.csv`` columns.
MONITOR_KEYWORDS = ("episode_cost", "episode_unsafe_physics_steps")
#: The same under a shield, with the episode's intervention rate and mean intervention (Pa).
SHIELDED_MONITOR_KEYWORDS = (
    *MONITOR_KEYWORDS,
    "episode_intervention_rate",
    "episode_intervention_pa",
)


class RecordEpisodeCost(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Add the episode's cost, unsafe physics steps and (shielded) intervention statistics to
    ``info["episode"]`` when it ends (see the module docstring).

    :param env: a ``SoftTube-v0`` (shielded or not) or any environment whose info has
        ``cost`` and, optionally, ``unsafe_physics_steps`` and ``intervention``.
    """

    def __init__(self, env: gym.Env) -> None:
        refuse_six_values(env, "RecordEpisodeCost")
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._clear()

    def _clear(self) -> None:
        self._cost = 0.0
        self._unsafe = 0
        self._steps = 0
        self._intervened = 0.0
        self._intervention_pa = 0.0
        self._shielded = False

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._clear()
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._cost += float(info.get("cost", 0.0))
        self._unsafe += int(info.get("unsafe_physics_steps", 0))
        self._steps += 1
        if "intervention" in info:
            self._shielded = True
            self._intervened += float(info["intervention"])
            self._intervention_pa += float(info["intervention_pa"])
        if terminated or truncated:
            episode = info.setdefault("episode", {})
            episode["cost"] = self._cost
            episode["unsafe_physics_steps"] = self._unsafe
            if self._shielded:
                episode["intervention_rate"] = self._intervened / self._steps
                episode["intervention_pa"] = self._intervention_pa / self._steps
            for key in EPISODE_COST_KEYS:  # for Monitor's info_keywords (module docstring)
                if key in episode:
                    info[f"episode_{key}"] = episode[key]
        return obs, reward, terminated, truncated, info


def _step_value(
    info: dict[str, Any], key: str, done: np.ndarray, stepped: np.ndarray, same_step: bool
) -> tuple[np.ndarray, np.ndarray]:
    """A vector step's ``info[key]`` per sub-environment, and where it exists.

    :param info: the vector step's info (entries masked by ``_key``, as Gymnasium lays them out).
    :param key: the entry to read.
    :param done: the sub-environments whose episode ended at this step.
    :param stepped: the sub-environments that stepped (with ``NEXT_STEP`` autoreset, not those
        that only reset); the others read 0 and do not exist.
    :param same_step: ``SAME_STEP`` autoreset: an ended episode's last step is read from
        ``info["final_info"]`` (its entry in ``info`` is its reset's).
    :return: the values (``float64``, 0 where absent) and the mask of where they exist.
    """
    n = done.shape[0]
    final = info.get("final_info", {}) if same_step else {}
    v = np.zeros(n, dtype=np.float64)
    has = np.zeros(n, dtype=np.bool_)
    for src, rows in ((info, ~done if final else stepped), (final, done)):
        if key in src:
            mask = np.asarray(src.get(f"_{key}", np.ones(n, bool))) & rows
            v[mask] = np.asarray(src[key], dtype=np.float64)[mask]
            has |= mask
    return v, has & stepped


class VectorRecordEpisodeCost(AutoresetModeOf, gym.vector.VectorWrapper):
    """:class:`RecordEpisodeCost` for a vector environment (``SoftTube-v0``'s batched form,
    shielded or not, or a ``SyncVectorEnv``): at the step where a sub-environment's episode
    ends, ``info["episode"]`` gets each key as an array with its mask ``_key``, and
    ``info["_episode"]`` marks the sub-environments that ended, as Gymnasium's vector
    ``RecordEpisodeStatistics`` lays out ``r``, ``l`` and ``t``.

    Follows the environment's autoreset mode: with ``NEXT_STEP`` the step after an episode's
    end is its reset and counts for nothing; with ``SAME_STEP`` an ended episode's last step
    is read from ``info["final_info"]``.
    """

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        refuse_six_values(env, "VectorRecordEpisodeCost")
        super().__init__(env)
        self._same_step = env.metadata.get("autoreset_mode") == AutoresetMode.SAME_STEP
        n = self.num_envs
        self._cost = np.zeros(n)
        self._unsafe = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._intervened = np.zeros(n)
        self._intervention_pa = np.zeros(n)
        self._shielded = np.zeros(n, dtype=np.bool_)
        self._was_done = np.zeros(n, dtype=np.bool_)

    def _clear(self, rows: np.ndarray) -> None:
        for acc in (self._cost, self._unsafe, self._steps, self._intervened, self._intervention_pa):
            acc[rows] = 0
        self._shielded[rows] = False

    def reset(self, *, seed: Any = None, options: dict | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        rows = (options or {}).get("reset_mask", np.ones(self.num_envs, dtype=np.bool_))
        self._clear(rows)
        self._was_done[rows] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        done = np.asarray(terminated) | np.asarray(truncated)
        # the sub-envs whose step this was (NEXT_STEP: not those that only reset)
        stepped = np.ones(self.num_envs, dtype=np.bool_)
        if not self._same_step:
            stepped = ~self._was_done
            self._was_done = done.copy()

        def value(key: str) -> tuple[np.ndarray, np.ndarray]:
            return _step_value(info, key, done, stepped, self._same_step)

        cost, has_cost = value("cost")
        unsafe, _ = value("unsafe_physics_steps")
        intervened, shielded = value("intervention")
        pa, _ = value("intervention_pa")
        self._cost[has_cost] += cost[has_cost]
        self._unsafe[stepped] += unsafe[stepped].astype(np.int64)
        self._steps[stepped] += 1
        self._intervened[shielded] += intervened[shielded]
        self._intervention_pa[shielded] += pa[shielded]
        self._shielded |= shielded
        if done.any():
            steps = np.maximum(self._steps, 1)
            values = {
                "cost": self._cost.copy(),
                "unsafe_physics_steps": self._unsafe.copy(),
                "intervention_rate": self._intervened / steps,
                "intervention_pa": self._intervention_pa / steps,
            }
            masks = {key: done.copy() for key in values}
            masks["intervention_rate"] = done & self._shielded
            masks["intervention_pa"] = done & self._shielded
            episode = info.setdefault("episode", {})
            for key, v in values.items():
                if masks[key].any():
                    episode[key] = np.where(masks[key], v, 0).astype(v.dtype)
                    episode[f"_{key}"] = masks[key]
                    info[f"episode_{key}"] = episode[key]  # as the single form's top level
                    info[f"_episode_{key}"] = masks[key]
            info["_episode"] = np.asarray(info.get("_episode", done)) | done
            self._clear(done)
        return obs, rewards, terminated, truncated, info


def _missing_cost(cost_key: str, info: dict[str, Any]) -> str:
    """The error for an info without the cost entry, naming what it has."""
    keys = sorted(k for k in info if not k.startswith("_"))
    hint = "; 'intervention' and 'intervention_pa' need a shield" if "interv" in cost_key else ""
    return f"the info has no {cost_key!r} to use as the cost (its keys: {keys}){hint}"


class ToSafetyGymnasium(gym.Wrapper):
    """Safety-Gymnasium's step API on the tube: ``step`` returns
    ``(obs, reward, cost, terminated, truncated, info)``, ``reset`` ``(obs, info)``, so that
    code written for Safety-Gymnasium / OmniSafe-style CMDPs runs on it.

    :param env: a Gymnasium environment whose info carries the cost (``SoftTube-v0``,
        shielded or not).
    :param cost_key: the info entry that is the cost: ``"cost"`` (default; ``W > W_safe`` in
        the control step, 0 by construction under the shield) or, under the shield,
        ``"intervention"`` (1.0 when the shield changed the pressure) or
        ``"intervention_pa"`` (Pa).
    """

    def __init__(self, env: gym.Env, cost_key: str = "cost") -> None:
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError(
                f"ToSafetyGymnasium wraps one environment; {type(env).__name__} is a vector "
                "environment: use VectorToSafetyGymnasium, which gives the same six values as "
                "arrays"
            )
        refuse_six_values(env, "ToSafetyGymnasium")
        super().__init__(env)
        self.cost_key = cost_key

    def step(self, action: Any) -> tuple[Any, float, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.cost_key not in info:
            raise KeyError(_missing_cost(self.cost_key, info))
        cost = float(info[self.cost_key])
        return obs, float(reward), cost, bool(terminated), bool(truncated), info


class VectorToSafetyGymnasium(AutoresetModeOf, gym.vector.VectorWrapper):
    """:class:`ToSafetyGymnasium` for a vector environment (``SoftTube-v0``'s batched form,
    shielded or not, or a ``SyncVectorEnv`` of tubes): ``step`` returns
    ``(obs, rewards, costs, terminated, truncated, info)``, ``costs`` a ``float64`` array of
    ``num_envs`` beside the rewards, ``reset`` ``(obs, info)``.

    Row ``i`` of ``costs`` is what :class:`ToSafetyGymnasium` gives sub-environment ``i``: its
    step's ``info[cost_key]``. With ``SAME_STEP`` autoreset an ended episode's last step is read
    from ``info["final_info"]`` (its reward is that step's too); with ``NEXT_STEP``, a step that
    only resets a sub-environment costs 0, as its reward is 0.

    :param env: a vector environment whose info carries the cost.
    :param cost_key: as for :class:`ToSafetyGymnasium`: ``"cost"``, or under the shield
        ``"intervention"`` or ``"intervention_pa"`` (Pa).
    """

    def __init__(self, env: gym.vector.VectorEnv, cost_key: str = "cost") -> None:
        if not isinstance(env, gym.vector.VectorEnv):
            raise TypeError(
                f"VectorToSafetyGymnasium wraps a vector environment; {type(env).__name__} is "
                "not one: use ToSafetyGymnasium"
            )
        refuse_six_values(env, "VectorToSafetyGymnasium")
        super().__init__(env)
        self.cost_key = cost_key
        self._same_step = env.metadata.get("autoreset_mode") == AutoresetMode.SAME_STEP
        self._was_done = np.zeros(self.num_envs, dtype=np.bool_)

    def reset(self, *, seed: Any = None, options: dict | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        rows = (options or {}).get("reset_mask", np.ones(self.num_envs, dtype=np.bool_))
        self._was_done[rows] = False
        return obs, info

    def step(  # type: ignore[override]
        self, actions: Any
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        stepped = np.ones(self.num_envs, dtype=np.bool_)
        if not self._same_step:
            stepped = ~self._was_done
            self._was_done = done.copy()
        costs, has = _step_value(info, self.cost_key, done, stepped, self._same_step)
        if stepped.any() and not has.any():
            raise KeyError(_missing_cost(self.cost_key, info))
        return obs, np.asarray(rewards), costs, terminated, truncated, info


class FromSafetyGymnasium(gym.Wrapper):
    """The converse of :class:`ToSafetyGymnasium`: an environment with Safety-Gymnasium's
    six-value ``step`` as a Gymnasium one, its cost in ``info["cost"]`` (the convention of
    ``SoftTube-v0``, which :class:`RecordEpisodeCost` reads)."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        if len(out) != 6:
            raise ValueError(
                "FromSafetyGymnasium wraps an env whose step returns (obs, reward, cost, "
                f"terminated, truncated, info); this one returned {len(out)} values"
            )
        obs, reward, cost, terminated, truncated, info = out
        return obs, reward, terminated, truncated, {**info, "cost": float(cost)}
