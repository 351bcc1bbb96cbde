"""PPO-Lagrangian with a cost critic: the multiplier by Adam, or by a PID controller.

:class:`~agents.training.lagrangian.PPOLagrangian` penalises each reward by the cost and
has one critic, so the penalty reaches the policy only through the reward's value. The two
algorithms here learn a **second critic**, ``V_C(s)``, for the discounted cost. Each rollout
then goes through five steps:

1. The rollout is collected with the true reward. The :class:`CostPenalty` records each step's
   cost ``c`` and each truncation's terminal observation.
2. GAE(lambda) of the costs, :func:`cost_gae`, gives ``A_C`` and the cost returns. It uses the
   same ``gamma`` and ``gae_lambda`` as the reward's GAE, and bootstraps a truncated episode
   with ``gamma V_C(s_T)``, as SB3 does for the reward.
3. The multiplier takes its step from the rollout's mean episode cost ``J^_C`` (below).
4. PPO's clipped surrogate is applied to the combined advantage
   ``(A~_R - lambda A~_C) / (1 + lambda)`` (:func:`combined_advantage`). Here ``A~_R`` is
   ``A_R`` standardised over the rollout and ``A~_C`` is ``A_C`` centred. The reward critic
   learns the reward as in PPO.
5. ``V_C`` is fitted to the cost returns with its own Adam. It uses PPO's learning rate,
   epochs, batch size and gradient clip.

This is the two-critic form of OmniSafe's ``PPOLag`` and ``CPPOPID`` (J. Ji et al.,
"OmniSafe: An Infrastructure for Accelerating Safe Reinforcement Learning Research", JMLR
2024), including its advantage convention. The two algorithms differ only in the multiplier's
step:

- :class:`PPOLagrangianCostCritic` (``ppo-lag-critic``) does gradient descent with Adam on
  ``-lambda (J^_C - d)``, projected onto ``lambda >= 0``. OmniSafe's defaults are
  ``lagrange_lr = 0.035`` and ``lagrange_init = 0.001``.
- :class:`PPOPIDLagrangian` (``ppo-pid-lag``) uses the PID Lagrangian of A. Stooke,
  J. Achiam, P. Abbeel, "Responsive Safety in Reinforcement Learning by PID Lagrangian
  Methods", ICML 2020 (:func:`pid_step`). The integral is plain gradient ascent, the
  proportional term reacts at once, and the derivative term damps the overshoot that pure
  integral control gives.

Both save the cost critic, its optimiser and the multiplier's state in the model's zip, so a
loaded or resumed model goes on where it stopped. Beside PPO's keys, SB3 logs
``lagrangian/multiplier``, ``lagrangian/ep_cost`` and ``train/cost_value_loss``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.utils import update_learning_rate
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.nn import functional as F

from agents.training.lagrangian import ConstrainedPPO, CostPenalty, _check


def cost_gae(
    costs: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) of a rollout's costs, with SB3's ``RolloutBuffer`` conventions.

    :param costs: each step's cost, shape ``(steps, n_envs)`` (a truncated episode's last cost
        already holds its ``gamma V_C(s_T)`` bootstrap).
    :param values: ``V_C`` of each step's observation, shape ``(steps, n_envs)``.
    :param episode_starts: 1 where a step's observation starts an episode, else 0.
    :param last_values: ``V_C`` of the observation after the last step, shape ``(n_envs,)``.
    :param last_dones: whether the last step ended its episode, shape ``(n_envs,)``.
    :param gamma: the discount.
    :param gae_lambda: GAE's ``lambda``.
    :return: the advantages ``A_C`` and the lambda-returns ``A_C + V_C``, each
        ``(steps, n_envs)``.
    """
    steps = costs.shape[0]
    adv = np.zeros_like(costs, dtype=np.float64)
    last_gae = np.zeros(costs.shape[1])
    for t in reversed(range(steps)):
        if t == steps - 1:
            not_done = 1.0 - np.asarray(last_dones, dtype=np.float64)
            next_values = np.asarray(last_values, dtype=np.float64)
        else:
            not_done = 1.0 - episode_starts[t + 1]
            next_values = values[t + 1]
        delta = costs[t] + gamma * next_values * not_done - values[t]
        last_gae = delta + gamma * gae_lambda * not_done * last_gae
        adv[t] = last_gae
    return adv, adv + values


def combined_advantage(adv_r: np.ndarray, adv_c: np.ndarray, multiplier: float) -> np.ndarray:
    """OmniSafe's penalised advantage ``(A~_R - lambda A~_C) / (1 + lambda)``.

    ``A~_R`` is ``adv_r`` standardised over the rollout and ``A~_C`` is ``adv_c`` centred. The
    cost keeps its scale, so ``lambda`` weighs it against a reward advantage of unit spread.

    :param adv_r: the reward advantages.
    :param adv_c: the cost advantages, of the same shape.
    :param multiplier: the Lagrange multiplier ``lambda >= 0``.
    """
    a_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
    a_c = adv_c - adv_c.mean()
    return (a_r - multiplier * a_c) / (1.0 + multiplier)


def adam_step(state: dict[str, float], grad: float, lr: float) -> float:
    """One step of Adam (``betas = (0.9, 0.999)``, ``eps = 1e-8``, PyTorch's form) on a
    scalar; updates ``state`` (keys ``m``, ``v``, ``t``) and returns the change to subtract.

    :param state: the moments and the step count (start with zeros).
    :param grad: the gradient of the loss at the current value.
    :param lr: the learning rate.
    """
    b1, b2, eps = 0.9, 0.999, 1e-8
    state["t"] += 1
    state["m"] = b1 * state["m"] + (1 - b1) * grad
    state["v"] = b2 * state["v"] + (1 - b2) * grad * grad
    t = state["t"]
    denom = math.sqrt(state["v"]) / math.sqrt(1 - b2**t) + eps
    return lr / (1 - b1**t) * state["m"] / denom


def pid_step(
    state: dict[str, Any],
    episode_cost: float,
    cost_limit: float,
    kp: float,
    ki: float,
    kd: float,
    d_delay: int,
    alpha_p: float,
    alpha_d: float,
) -> float:
    """One step of the PID Lagrangian (Stooke et al. 2020, Algorithm 2, with OmniSafe's
    smoothing); updates ``state`` and returns the new multiplier.

    With the error ``e = J^_C - d``:

    - the integral ``I <- max(0, I + ki e)`` is the plain Lagrangian ascent;
    - the proportional term uses ``e`` smoothed by an exponential moving average
      (``p <- alpha_p p + (1 - alpha_p) e``);
    - the derivative term is the rise of the smoothed cost ``C`` over the last ``d_delay``
      updates, if positive: ``D = max(0, C - C_{-d_delay})``.

    The multiplier is ``lambda = max(0, kp p + I + kd D)``.

    :param state: ``integral``, ``delta_p``, ``cost_d`` and ``cost_ds`` (the last smoothed
        costs, oldest first). Start from :func:`pid_state`.
    :param episode_cost: the rollout's mean episode cost ``J^_C``.
    :param cost_limit: the limit ``d``.
    :param kp: the proportional gain.
    :param ki: the integral gain.
    :param kd: the derivative gain.
    :param d_delay: how many updates back the derivative looks.
    :param alpha_p: the smoothing of the proportional error.
    :param alpha_d: the smoothing of the cost.
    """
    e = float(episode_cost - cost_limit)
    state["integral"] = max(0.0, state["integral"] + ki * e)
    state["delta_p"] = alpha_p * state["delta_p"] + (1 - alpha_p) * e
    state["cost_d"] = alpha_d * state["cost_d"] + (1 - alpha_d) * float(episode_cost)
    derivative = max(0.0, state["cost_d"] - state["cost_ds"][0])
    state["cost_ds"] = [*state["cost_ds"], state["cost_d"]][-d_delay:]
    return max(0.0, kp * state["delta_p"] + state["integral"] + kd * derivative)


def pid_state(integral: float = 0.0) -> dict[str, Any]:
    """The PID Lagrangian's state before its first step: the integral starts at
    ``integral``, and the smoothed error and cost at 0."""
    return {"integral": float(integral), "delta_p": 0.0, "cost_d": 0.0, "cost_ds": [0.0]}


class _TwoCriticPPO(ConstrainedPPO):
    """What the two-critic variants share: the cost critic, its GAE and its fit. A subclass
    defines :meth:`_multiplier_step`."""

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float,
        lagrange_init: float,
        cost_key: str,
        **kwargs: Any,
    ) -> None:
        if kwargs.get("normalize_advantage", False):
            raise ValueError(
                f"{type(self).__name__} standardises the reward advantage over the rollout "
                "itself before it subtracts the cost's (OmniSafe's convention): "
                "normalize_advantage must be false"
            )
        kwargs["normalize_advantage"] = False
        self._cost_batch: tuple[np.ndarray, np.ndarray] | None = None
        super().__init__(policy, env, cost_limit, lagrange_init, cost_key, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.observation_space, spaces.Box):
            raise ValueError(
                f"{type(self).__name__}'s cost critic takes a Box observation, got "
                f"{self.observation_space}"
            )
        arch = getattr(self.policy, "net_arch", [64, 64])
        hidden = list(arch["vf"] if isinstance(arch, dict) else arch)
        activation = getattr(self.policy, "activation_fn", nn.Tanh)
        n_in = int(np.prod(self.observation_space.shape))
        #: ``V_C``: the same layers as the reward critic, its own parameters
        self.cost_critic = nn.Sequential(*create_mlp(n_in, 1, hidden, activation)).to(self.device)
        self.cost_critic_optimizer = th.optim.Adam(
            self.cost_critic.parameters(), lr=self.lr_schedule(1.0), eps=1e-5
        )

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_critic_optimizer"], variables

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_cost_batch"]

    def cost_values(self, obs: np.ndarray) -> np.ndarray:
        """``V_C`` of a batch of observations (shape ``(n, *obs_shape)``), as float64."""
        x = th.as_tensor(np.asarray(obs, dtype=np.float32).reshape(len(obs), -1))
        with th.no_grad():
            return self.cost_critic(x.to(self.device)).cpu().numpy()[:, 0].astype(np.float64)

    def collect_rollouts(
        self, env: VecEnv, callback: Any, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Collect a rollout with the true reward and its costs; then step the multiplier and
        put the combined advantage into ``rollout_buffer`` for PPO's update."""
        assert isinstance(env, CostPenalty), f"{type(self).__name__} trains through CostPenalty"
        env.multiplier = 0.0  # the reward is left as it is: the cost enters the advantage
        env.start_recording()
        try:
            complete = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        finally:
            costs, truncations = env.stop_recording()
        if complete:
            self.update_multiplier(env.pop_episode_costs())
            self._cost_advantage(rollout_buffer, costs, truncations)
        return complete

    def _cost_advantage(
        self,
        buf: RolloutBuffer,
        costs: np.ndarray,
        truncations: list[tuple[int, int, np.ndarray]],
    ) -> None:
        steps, n_envs = buf.rewards.shape
        if costs.shape != (steps, n_envs):
            raise RuntimeError(
                f"recorded costs {costs.shape} do not match the rollout's {(steps, n_envs)}"
            )
        obs = buf.observations.reshape(steps * n_envs, -1)
        values = self.cost_values(obs).reshape(steps, n_envs)
        costs = costs.astype(np.float64)
        if truncations:  # bootstrap as SB3 does for the reward: c_T + gamma V_C(s_T)
            terminal = self.cost_values(np.stack([o for *_, o in truncations]))
            for (t, i, _), v in zip(truncations, terminal, strict=True):
                costs[t, i] += self.gamma * v
        last = self.cost_values(np.asarray(self._last_obs))
        adv_c, ret_c = cost_gae(
            costs,
            values,
            buf.episode_starts,
            last,
            self._last_episode_starts,
            self.gamma,
            self.gae_lambda,
        )
        buf.advantages[:] = combined_advantage(buf.advantages, adv_c, self.lagrange_multiplier)
        self._cost_batch = (obs.astype(np.float32), ret_c.reshape(-1).astype(np.float32))

    def train(self) -> None:
        """PPO's update on the combined advantage, then the cost critic's fit."""
        super().train()
        self._fit_cost_critic()

    def _fit_cost_critic(self) -> None:
        if self._cost_batch is None:
            return
        obs, target = (th.as_tensor(a, device=self.device) for a in self._cost_batch)
        update_learning_rate(
            self.cost_critic_optimizer, self.lr_schedule(self._current_progress_remaining)
        )
        losses = []
        for _ in range(self.n_epochs):
            for idx in th.randperm(len(obs)).split(self.batch_size):
                loss = F.mse_loss(self.cost_critic(obs[idx])[:, 0], target[idx])
                self.cost_critic_optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), self.max_grad_norm)
                self.cost_critic_optimizer.step()
                losses.append(loss.item())
        self._cost_batch = None
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))


class PPOLagrangianCostCritic(_TwoCriticPPO):
    """PPO-Lagrangian with a cost critic, its multiplier stepped by Adam (OmniSafe's
    ``PPOLag``; see the module docstring). Takes every :class:`~stable_baselines3.PPO`
    argument except ``normalize_advantage``: the reward advantage is standardised over each
    rollout. ``policy``, ``env``, ``cost_limit`` and ``cost_key`` are
    :class:`~agents.training.lagrangian.ConstrainedPPO`'s.

    :param lagrange_lr: Adam's learning rate on the multiplier (OmniSafe's 0.035).
    :param lagrange_init: the multiplier at the start of training (OmniSafe's 0.001).
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        lagrange_lr: float = 0.035,
        lagrange_init: float = 0.001,
        cost_key: str = "cost",
        **kwargs: Any,
    ) -> None:
        self.lagrange_lr = _check("lagrange_lr", lagrange_lr, 0.0, strict=True)
        #: Adam's moments on the multiplier (saved with the model)
        self.lagrange_state: dict[str, Any] = {"m": 0.0, "v": 0.0, "t": 0}
        super().__init__(policy, env, cost_limit, lagrange_init, cost_key, **kwargs)

    def _multiplier_step(self, episode_cost: float) -> None:
        grad = -(episode_cost - self.cost_limit)  # of the loss -lambda (J_C - d)
        change = adam_step(self.lagrange_state, grad, self.lagrange_lr)
        self.lagrange_multiplier = max(0.0, self.lagrange_multiplier - change)


class PPOPIDLagrangian(_TwoCriticPPO):
    """PPO with a cost critic and the PID Lagrangian multiplier of Stooke, Achiam and Abbeel
    (2020), as OmniSafe's ``CPPOPID`` (see :func:`pid_step`). The defaults are OmniSafe's.
    Takes every :class:`~stable_baselines3.PPO` argument except ``normalize_advantage``;
    ``policy``, ``env``, ``cost_limit`` and ``cost_key`` are
    :class:`~agents.training.lagrangian.ConstrainedPPO`'s.

    :param pid_kp: the proportional gain, per unit of episode cost.
    :param pid_ki: the integral gain, per unit of episode cost and update.
    :param pid_kd: the derivative gain, per unit of episode cost.
    :param pid_d_delay: how many updates back the derivative looks (an integer >= 1).
    :param pid_delta_p_ema_alpha: the smoothing of the proportional error, in ``[0, 1)``.
    :param pid_delta_d_ema_alpha: the smoothing of the cost for the derivative, in ``[0, 1)``.
    :param lagrange_init: the integral, and so the multiplier, at the start of training.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        pid_kp: float = 0.1,
        pid_ki: float = 0.01,
        pid_kd: float = 0.01,
        pid_d_delay: int = 10,
        pid_delta_p_ema_alpha: float = 0.95,
        pid_delta_d_ema_alpha: float = 0.95,
        lagrange_init: float = 0.001,
        cost_key: str = "cost",
        **kwargs: Any,
    ) -> None:
        self.pid_kp = _check("pid_kp", pid_kp, 0.0, strict=False)
        self.pid_ki = _check("pid_ki", pid_ki, 0.0, strict=False)
        self.pid_kd = _check("pid_kd", pid_kd, 0.0, strict=False)
        if not isinstance(pid_d_delay, int) or isinstance(pid_d_delay, bool) or pid_d_delay < 1:
            raise ValueError(f"pid_d_delay must be an integer >= 1, got {pid_d_delay!r}")
        self.pid_d_delay = pid_d_delay
        for name, a in (
            ("pid_delta_p_ema_alpha", pid_delta_p_ema_alpha),
            ("pid_delta_d_ema_alpha", pid_delta_d_ema_alpha),
        ):
            if _check(name, a, 0.0, strict=False) >= 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {a!r}")
        self.pid_delta_p_ema_alpha = float(pid_delta_p_ema_alpha)
        self.pid_delta_d_ema_alpha = float(pid_delta_d_ema_alpha)
        #: the PID's integral, smoothed error and cost history (saved with the model)
        self.lagrange_state = pid_state(_check("lagrange_init", lagrange_init, 0.0, strict=False))
        super().__init__(policy, env, cost_limit, lagrange_init, cost_key, **kwargs)

    def _multiplier_step(self, episode_cost: float) -> None:
        self.lagrange_multiplier = pid_step(
            self.lagrange_state,
            episode_cost,
            self.cost_limit,
            self.pid_kp,
            self.pid_ki,
            self.pid_kd,
            self.pid_d_delay,
            self.pid_delta_p_ema_alpha,
            self.pid_delta_d_ema_alpha,
        )
