"""SB3 callbacks that record safety and tracking during training, and in evaluation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback


@dataclass
class TrainingHistory:
    """Per-episode and cumulative records of one training run (timesteps are control steps)."""

    episode_end_steps: list[int] = field(default_factory=list)
    episode_returns: list[float] = field(default_factory=list)
    episode_rmse: list[float] = field(default_factory=list)
    #: per episode: summed cost, and under the shield its intervention rate and mean Pa
    episode_costs: list[float] = field(default_factory=list)
    episode_intervention_rates: list[float] = field(default_factory=list)
    episode_intervention_pa: list[float] = field(default_factory=list)
    log_steps: list[int] = field(default_factory=list)
    cumulative_violation_steps: list[int] = field(default_factory=list)
    cumulative_unsafe_physics_steps: list[int] = field(default_factory=list)
    violation_steps: int = 0
    unsafe_physics_steps: int = 0
    intervention_steps: int = 0
    physics_steps: int = 0
    h_min: float = float("inf")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class SafetyMonitor(BaseCallback):
    """Counts violations (``info["cost"]``, unsafe physics steps), shield interventions and the
    smallest ``h``; logs them to TensorBoard under ``safety/``; keeps a :class:`TrainingHistory`.

    Also the episode cost, next to SB3's ``rollout/ep_rew_mean`` and over the same window (the
    model's last ``stats_window_size`` episodes): ``rollout/ep_cost_mean`` (summed
    ``info["cost"]`` per episode) and, under the shield, ``rollout/ep_intervention_rate_mean``
    and ``rollout/ep_intervention_pa_mean`` (from ``info["intervention"]`` and
    ``info["intervention_pa"]``). Works with any SB3 model on ``SoftTube-v0`` (shielded or not).

    :param substeps: physics steps per control step of the environment; ``None`` reads it
        from the training env's ``substeps`` attribute when training starts (as rl-zoo3 builds
        the callback from a name in its config, with no arguments).
    :param log_every: control steps (summed over environments) between history samples.
    """

    def __init__(
        self, substeps: int | None = None, log_every: int = 1000, verbose: int = 0
    ) -> None:
        super().__init__(verbose)
        self.substeps = substeps
        self.log_every = log_every
        self.history = TrainingHistory()
        self._ret: np.ndarray | None = None
        self._sq: np.ndarray | None = None
        self._len: np.ndarray | None = None
        self._ep: np.ndarray | None = None  # per env: cost, intervened steps, intervention Pa
        self._next_log = 0

    def _on_training_start(self) -> None:
        if self.substeps is None:
            self.substeps = int(self.training_env.get_attr("substeps", [0])[0])
        if self._ret is None:  # not restored from a checkpoint
            n = self.training_env.num_envs
            self._ret, self._sq, self._len = np.zeros(n), np.zeros(n), np.zeros(n)
            self._next_log = self.num_timesteps
        if self._ep is None:  # also for a checkpoint written before it existed
            self._ep = np.zeros((self.training_env.num_envs, 3))

    def get_state(self) -> dict:
        """The per-episode accumulators and history (for exact resumption)."""
        return {
            "history": self.history.as_dict(),
            "ret": self._ret,
            "sq": self._sq,
            "len": self._len,
            "ep": self._ep,
            "next_log": self._next_log,
        }

    def set_state(self, state: dict) -> None:
        self.history = TrainingHistory(**state["history"])
        self._ret, self._sq, self._len = state["ret"], state["sq"], state["len"]
        self._ep = state.get("ep")
        self._next_log = state["next_log"]

    def _on_step(self) -> bool:
        h = self.history
        infos = self.locals["infos"]
        rewards = self.locals["rewards"]
        dones = self.locals["dones"]
        for i, info in enumerate(infos):
            h.violation_steps += int(info.get("cost", 0.0) > 0)
            h.unsafe_physics_steps += int(info.get("unsafe_physics_steps", 0))
            h.physics_steps += self.substeps
            sh = info.get("shield")
            if sh is not None:
                h.intervention_steps += int(sh["intervention_steps"])
                h.h_min = min(h.h_min, float(sh["h_min"]))
            # the true reward (PPOLagrangian trains on a penalised one, and keeps this one)
            self._ret[i] += float(info.get("unpenalized_reward", rewards[i]))
            self._sq[i] += float(info.get("tracking_error", 0.0)) ** 2
            self._len[i] += 1
            ep = self._ep[i]
            ep[0] += float(info.get("cost", 0.0))
            ep[1] += float(info.get("intervention", 0.0))
            ep[2] += float(info.get("intervention_pa", 0.0))
            if dones[i]:
                h.episode_costs.append(float(ep[0]))
                if "intervention" in info:
                    h.episode_intervention_rates.append(float(ep[1] / self._len[i]))
                    h.episode_intervention_pa.append(float(ep[2] / self._len[i]))
                ep[:] = 0.0
                h.episode_end_steps.append(self.num_timesteps)
                h.episode_returns.append(float(self._ret[i]))
                h.episode_rmse.append(float(np.sqrt(self._sq[i] / max(self._len[i], 1))))
                self._ret[i] = self._sq[i] = self._len[i] = 0.0
        if self.num_timesteps >= self._next_log:
            self._next_log += self.log_every
            h.log_steps.append(self.num_timesteps)
            h.cumulative_violation_steps.append(h.violation_steps)
            h.cumulative_unsafe_physics_steps.append(h.unsafe_physics_steps)
        # recorded at every step (a few dict entries), so that whenever the algorithm writes
        # its log (PPO: each rollout; SAC, TD3: every log_interval episodes) the values are
        # the current ones, not those of an earlier history sample
        self.logger.record("safety/violation_steps", h.violation_steps)
        self.logger.record("safety/unsafe_physics_steps", h.unsafe_physics_steps)
        self.logger.record(
            "safety/intervention_rate", h.intervention_steps / max(h.physics_steps, 1)
        )
        if np.isfinite(h.h_min):
            self.logger.record("safety/h_min", h.h_min)
        if h.episode_rmse:
            self.logger.record("tracking/episode_rmse", float(np.mean(h.episode_rmse[-20:])))
        return True

    def _on_rollout_end(self) -> None:
        window = int(getattr(self.model, "_stats_window_size", 100))
        h = self.history
        for key, values in (
            ("rollout/ep_cost_mean", h.episode_costs),
            ("rollout/ep_intervention_rate_mean", h.episode_intervention_rates),
            ("rollout/ep_intervention_pa_mean", h.episode_intervention_pa),
        ):
            if values:
                self.logger.record(key, float(np.mean(values[-window:])))


class SafetyEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that also logs the evaluation's safety.

    It evaluates, saves the best model and logs ``eval/mean_reward`` and
    ``eval/mean_ep_length`` exactly as ``EvalCallback`` does (every keyword is its own), and at
    the same step adds, over the evaluation's ``n_eval_episodes`` episodes:

    * ``eval/mean_cost``: the mean over episodes of the summed ``info["cost"]`` (control steps
      with ``W > W_safe``);
    * ``eval/unsafe_physics_steps``: the summed ``info["unsafe_physics_steps"]`` of all of
      them (0 is the shield's guarantee);
    * ``eval/intervention_rate``: under a shield (the info has ``intervention``), the mean over
      episodes of the fraction of control steps at which the shield changed the pressure.

    With ``log_path`` its ``evaluations.npz`` also holds, per evaluation and episode, ``costs``,
    ``unsafe_physics_steps`` and (shielded) ``intervention_rates``. The lists
    ``evaluations_costs``, ``evaluations_unsafe`` and ``evaluations_intervention_rates`` keep them
    in memory.

    :param eval_env: the environment to evaluate on (wrap it in ``Monitor``, as SB3 asks).
    :param kwargs: ``EvalCallback``'s keywords (``n_eval_episodes``, ``eval_freq``,
        ``log_path``, ``best_model_save_path``, ``deterministic``, ...).
    """

    def __init__(self, eval_env: Any, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.evaluations_costs: list[list[float]] = []
        self.evaluations_unsafe: list[list[int]] = []
        self.evaluations_intervention_rates: list[list[float]] = []
        self._clear_evaluation()

    def _clear_evaluation(self) -> None:
        n = self.eval_env.num_envs
        self._acc = np.zeros((n, 4))  # per env: cost, unsafe physics steps, interventions, steps
        self._shielded = np.zeros(n, dtype=bool)
        self._costs: list[float] = []
        self._unsafe: list[int] = []
        self._rates: list[float] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        i, info = locals_["i"], locals_["info"]
        acc = self._acc[i]
        acc[0] += float(info.get("cost", 0.0))
        acc[1] += int(info.get("unsafe_physics_steps", 0))
        acc[3] += 1
        if "intervention" in info:
            self._shielded[i] = True
            acc[2] += float(info["intervention"])
        if not locals_["done"]:
            return
        # an episode evaluate_policy counts (with Monitor, the one whose info has "episode")
        if not locals_.get("is_monitor_wrapped", False) or "episode" in info:
            self._costs.append(float(acc[0]))
            self._unsafe.append(int(acc[1]))
            if self._shielded[i]:
                self._rates.append(float(acc[2] / acc[3]))
            # recorded after every episode, so that the values the logger holds when
            # EvalCallback dumps it are those of the whole evaluation
            self.logger.record("eval/mean_cost", float(np.mean(self._costs)))
            self.logger.record("eval/unsafe_physics_steps", int(np.sum(self._unsafe)))
            if self._rates:
                self.logger.record("eval/intervention_rate", float(np.mean(self._rates)))
        acc[:] = 0.0
        self._shielded[i] = False

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._clear_evaluation()
        continue_training = super()._on_step()
        if evaluating:
            self.evaluations_costs.append(self._costs)
            self.evaluations_unsafe.append(self._unsafe)
            self.evaluations_intervention_rates.append(self._rates)
            if self.log_path is not None:  # EvalCallback's file, with the safety beside it
                extra: dict[str, Any] = {}
                if self.evaluations_successes:
                    extra["successes"] = self.evaluations_successes
                if all(self.evaluations_intervention_rates):
                    extra["intervention_rates"] = self.evaluations_intervention_rates
                np.savez(
                    self.log_path,
                    timesteps=self.evaluations_timesteps,
                    results=self.evaluations_results,
                    ep_lengths=self.evaluations_length,
                    costs=self.evaluations_costs,
                    unsafe_physics_steps=self.evaluations_unsafe,
                    **extra,
                )
        return continue_training
