"""PPO-Lagrangian: PPO on the bare tube with the episode cost as a constraint.

The constrained problem (a CMDP) is ``max_pi J_R(pi)`` subject to ``J_C(pi) <= d``: ``J_R``
the expected return, ``J_C`` the expected episode cost (``info["cost"]`` summed over an
episode: the control steps in which ``W > W_safe`` at some physics step) and ``d`` the cost
limit (``cost_limit``, in the same unit). Its Lagrangian relaxation
``min_{lambda >= 0} max_pi J_R(pi) - lambda (J_C(pi) - d)`` is solved by alternating two steps:

1. **PPO on the penalised reward** for the current multiplier ``lambda``: every transition of
   a rollout gets ``r~ = (r - lambda c) / (1 + lambda)``.
2. **Projected gradient ascent in lambda** at the end of each rollout:
   ``lambda <- max(0, lambda + lagrange_lr (J^_C - d))``, with ``J^_C`` the mean cost of the
   episodes that ended during the rollout (``lambda`` is kept if none ended).

This is the reward-penalty form with one critic of RCPO (C. Tessler, D. J. Mankowitz,
S. Mannor, "Reward Constrained Policy Optimization", ICLR 2019), with the ``1 / (1 + lambda)``
scaling and the projected ascent of the PPO-Lagrangian baseline of A. Ray, J. Achiam,
D. Amodei, "Benchmarking Safe Exploration in Deep Reinforcement Learning" (OpenAI, 2019). It
differs from OmniSafe's ``PPOLag``, which learns a separate cost critic and steps ``lambda``
with Adam: that form, and the PID Lagrangian, are in :mod:`agents.training.cost_critic`.
The scaling keeps the penalised reward in the range of the reward and the cost (here both of
order 1 per control step) however large ``lambda`` grows.

SB3 logs ``lagrangian/multiplier`` and ``lagrangian/ep_cost`` (``J^_C``); the monitor inside
the penalty records the true reward (``rollout/ep_rew_mean``), and each step's ``info`` keeps
it as ``info["unpenalized_reward"]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper


class CostPenalty(VecEnvWrapper):
    """Replace each reward by ``(r - multiplier * cost) / (1 + multiplier)`` and collect the
    cost of every episode that ends.

    :param venv: the training environments; each step's ``info`` must hold ``cost_key``.
    :param cost_key: the ``info`` entry that is the per-step cost (``cost`` on the bare tube).
    """

    def __init__(self, venv: VecEnv, cost_key: str = "cost") -> None:
        super().__init__(venv)
        self.cost_key = cost_key
        #: the Lagrange multiplier in force (set by :class:`PPOLagrangian` before a rollout)
        self.multiplier = 0.0
        self._episode_cost = np.zeros(venv.num_envs)
        self._finished: list[float] = []
        #: while not None, each step's costs (one per env) are appended here, for a cost critic
        self.step_costs: list[np.ndarray] | None = None
        #: while recording: (step index, env index, terminal observation) of each truncation
        self.truncations: list[tuple[int, int, np.ndarray]] = []

    def reset(self) -> Any:
        self._episode_cost[:] = 0.0
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        try:
            costs = np.array([float(info[self.cost_key]) for info in infos])
        except KeyError:
            raise KeyError(
                f"the environment's info has no {self.cost_key!r} entry to constrain (its "
                f"keys: {sorted(infos[0])})"
            ) from None
        if not np.all(np.isfinite(costs)):
            raise ValueError(f"info[{self.cost_key!r}] is not finite: {costs}")
        lam = self.multiplier
        for info, r in zip(infos, rewards, strict=True):
            info["unpenalized_reward"] = float(r)
        self._episode_cost += costs
        if self.step_costs is not None:
            for i in np.flatnonzero(dones):  # the same test as SB3's value bootstrap
                info = infos[i]
                if info.get("terminal_observation") is not None and info.get(
                    "TimeLimit.truncated", False
                ):
                    self.truncations.append(
                        (len(self.step_costs), int(i), info["terminal_observation"])
                    )
            self.step_costs.append(costs)
        for i in np.flatnonzero(dones):
            self._finished.append(float(self._episode_cost[i]))
            self._episode_cost[i] = 0.0
        penalised = ((rewards - lam * costs) / (1.0 + lam)).astype(rewards.dtype)
        return obs, penalised, dones, infos

    def start_recording(self) -> None:
        """Record each step's costs and truncations from now on (until :meth:`stop_recording`)."""
        self.step_costs, self.truncations = [], []

    def stop_recording(self) -> tuple[np.ndarray, list[tuple[int, int, np.ndarray]]]:
        """The costs recorded, shape ``(steps, n_envs)``, and the truncations; stops recording."""
        costs = np.array(self.step_costs if self.step_costs else np.zeros((0, self.num_envs)))
        truncations, self.step_costs, self.truncations = self.truncations, None, []
        return costs.reshape(-1, self.num_envs), truncations

    def pop_episode_costs(self) -> list[float]:
        """The costs of the episodes that ended since the last call."""
        out, self._finished = self._finished, []
        return out

    def get_state(self) -> dict[str, Any]:
        """The wrapped env's state and this wrapper's episode sums (for exact resumption)."""
        return {
            "venv": self.venv.get_state(),
            "episode_cost": self._episode_cost.copy(),
            "finished": list(self._finished),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.venv.set_state(state["venv"])
        self._episode_cost = np.array(state["episode_cost"], dtype=float)
        self._finished = list(state["finished"])


#: How many of the last training episodes' costs a constrained model keeps (its run reports
#: their mean against the limit).
RECENT_EPISODES = 100


def _check(name: str, value: Any, low: float, strict: bool) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


class ConstrainedPPO(PPO):
    """PPO on the bare tube with a Lagrange multiplier on the episode cost: what every
    constrained variant shares (the :class:`CostPenalty` around the env, the cost limit, the
    multiplier and its logging). A subclass says how the multiplier moves
    (:meth:`_multiplier_step`) and how the rollout uses it (:meth:`collect_rollouts`).

    :param policy: as for PPO (``"MlpPolicy"``).
    :param env: the environment (a bare ``SoftTube-v0``: under the shield ``cost`` is 0).
    :param cost_limit: the budget ``d`` of the expected episode cost (in ``info[cost_key]``
        units summed over an episode: control steps with a violation for ``cost``).
    :param lagrange_init: the multiplier at the start of training.
    :param cost_key: the ``info`` entry that is the per-step cost.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        lagrange_init: float = 0.0,
        cost_key: str = "cost",
        **kwargs: Any,
    ) -> None:
        self.cost_limit = _check("cost_limit", cost_limit, 0.0, strict=False)
        self.lagrange_multiplier = _check("lagrange_init", lagrange_init, 0.0, strict=False)
        if not isinstance(cost_key, str) or not cost_key:
            raise ValueError(f"cost_key must be a non-empty string, got {cost_key!r}")
        self.cost_key = cost_key
        #: the summed ``info[cost_key]`` of the last :data:`RECENT_EPISODES` training episodes
        self.recent_episode_costs: list[float] = []
        super().__init__(policy, env, **kwargs)
        if self.env is not None:
            self.env = self._penalised(self.env)

    def _penalised(self, env: VecEnv) -> CostPenalty:
        return env if isinstance(env, CostPenalty) else CostPenalty(env, self.cost_key)

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        super().set_env(env, force_reset)
        self.env = self._penalised(self.env)

    def _multiplier_step(self, episode_cost: float) -> None:
        """Move :attr:`lagrange_multiplier` given the mean episode cost ``J^_C`` of a rollout."""
        raise NotImplementedError

    def update_multiplier(self, episode_costs: list[float]) -> float:
        """One step of the multiplier from the costs of the episodes of a rollout (kept if none
        ended); returns the multiplier.

        :param episode_costs: the summed cost of each episode that ended in the rollout.
        """
        if episode_costs:
            jc = float(np.mean(episode_costs))
            self.recent_episode_costs = [*self.recent_episode_costs, *episode_costs][
                -RECENT_EPISODES:
            ]
            self._multiplier_step(jc)
            self.logger.record("lagrangian/ep_cost", jc)
        self.logger.record("lagrangian/multiplier", self.lagrange_multiplier)
        return self.lagrange_multiplier


class PPOLagrangian(ConstrainedPPO):
    """PPO with a Lagrange multiplier on the episode cost and one critic (see the module
    docstring for the update rule and its references). Takes every
    :class:`~stable_baselines3.PPO` argument; ``policy``, ``env``, ``cost_limit``,
    ``lagrange_init`` and ``cost_key`` are :class:`ConstrainedPPO`'s.

    :param lagrange_lr: the step ``eta`` of the multiplier's ascent, per unit of episode cost.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        lagrange_lr: float = 0.01,
        lagrange_init: float = 0.0,
        cost_key: str = "cost",
        **kwargs: Any,
    ) -> None:
        self.lagrange_lr = _check("lagrange_lr", lagrange_lr, 0.0, strict=True)
        super().__init__(policy, env, cost_limit, lagrange_init, cost_key, **kwargs)

    def collect_rollouts(self, env: VecEnv, *args: Any, **kwargs: Any) -> bool:
        """Collect a rollout with the current multiplier, then take the multiplier's step from
        its episodes (logged with the rollout; the rollout's rewards keep the old multiplier,
        so the PPO update that follows is the one for the multiplier they were collected
        with)."""
        assert isinstance(env, CostPenalty), "PPOLagrangian trains through its CostPenalty"
        env.multiplier = self.lagrange_multiplier
        complete = super().collect_rollouts(env, *args, **kwargs)
        if complete:
            self.update_multiplier(env.pop_episode_costs())
        return complete

    def _multiplier_step(self, episode_cost: float) -> None:
        step = self.lagrange_lr * (episode_cost - self.cost_limit)
        self.lagrange_multiplier = max(0.0, self.lagrange_multiplier + step)
