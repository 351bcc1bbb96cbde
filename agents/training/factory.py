"""Algorithm factory: environments and SB3 models with this task's default hyperparameters."""

from __future__ import annotations

import copy
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from gymnasium.vector import AutoresetMode
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecEnv

from agents.controllers.baselines import PIDPolicy
from agents.training.cost_critic import PPOLagrangianCostCritic, PPOPIDLagrangian
from agents.training.keys import check_keys
from agents.training.lagrangian import PPOLagrangian
from agents.training.residual import VectorResidualPID
from agents.training.scheduled import DEFAULT_KP_SPAN, VectorScheduledPID
from agents.training.vec_env import SB3VecEnvAdapter, StatefulVecMonitor
from shields.wrapper import VectorMaterialSafetyShield
from soft_tube_gym.envs.vector import SoftTubeVectorEnv

ALGOS = ("ppo", "sac", "td3", "ppo-lag", "ppo-lag-critic", "ppo-pid-lag", "ppo-lstm")
#: The constrained algorithms: PPO on the bare tube with a Lagrange multiplier on the cost
#: (:mod:`agents.training.lagrangian`, :mod:`agents.training.cost_critic`).
CONSTRAINED = ("ppo-lag", "ppo-lag-critic", "ppo-pid-lag")
#: The algorithms that are PPO (on-policy, exploring through a Gaussian policy).
ON_POLICY = ("ppo", "ppo-lstm", *CONSTRAINED)
#: The algorithms whose policy carries a memory (an LSTM state) across an episode's steps:
#: evaluation must pass it on (:class:`agents.evaluation.evaluate.ModelPolicy` does).
RECURRENT = ("ppo-lstm",)
#: How results name each algorithm.
LABELS = {
    "ppo": "PPO",
    "sac": "SAC",
    "td3": "TD3",
    "ppo-lag": "PPO-Lagrangian",
    "ppo-lag-critic": "PPO-Lagrangian (cost critic)",
    "ppo-pid-lag": "PPO-PID-Lagrangian",
    "ppo-lstm": "RecurrentPPO (LSTM)",
}
#: The SB3 class of each algorithm.
CLASSES: dict[str, type[BaseAlgorithm]] = {
    "ppo": PPO,
    "sac": SAC,
    "td3": TD3,
    "ppo-lag": PPOLagrangian,
    "ppo-lag-critic": PPOLagrangianCostCritic,
    "ppo-pid-lag": PPOPIDLagrangian,
    "ppo-lstm": RecurrentPPO,
}


def load_hyperparams(algo: str, path: Path | None = None) -> dict[str, Any]:
    """The default hyperparameters of ``algo`` from ``agents/training/hyperparams.yml`` (or
    ``path``).

    Read with ``yaml.safe_load``: the file cannot run code.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if path is None:
        text = resources.files("agents.training").joinpath("hyperparams.yml").read_text()
    else:
        text = Path(path).read_text()
    table = yaml.safe_load(text) or {}
    if algo not in table:
        raise ValueError(f"hyperparameter file has no entry for {algo!r}")
    return copy.deepcopy(table[algo])


def make_vec_env(
    n_envs: int,
    shield: bool,
    env_kwargs: dict[str, Any] | None = None,
    shield_kwargs: dict[str, Any] | None = None,
    residual_scale: float | None = None,
    residual_pid: PIDPolicy | None = None,
    scheduled: bool = False,
    kp_span: float = DEFAULT_KP_SPAN,
) -> VecEnv:
    """``n_envs`` batched tubes (shielded or not) as an SB3 ``VecEnv``; with
    ``residual_scale``, the agent's action corrects a PID's
    (:class:`agents.training.residual.VectorResidualPID`, outside the shield):
    ``residual_pid``, by default the tuned PID of ``agents/controllers/pid_gains.yml``; with
    ``scheduled`` as well, it also sets that PID's gain and lookahead
    (:class:`agents.training.scheduled.VectorScheduledPID`, its gain span ``kp_span``)."""
    if scheduled and residual_scale is None:
        raise ValueError("scheduled needs residual_scale (the bound of its residual entry)")
    venv = SoftTubeVectorEnv(
        num_envs=n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **(env_kwargs or {})
    )
    if shield:
        venv = VectorMaterialSafetyShield(venv, **(shield_kwargs or {}))
    if residual_scale is not None:
        if scheduled:
            venv = VectorScheduledPID(venv, residual_scale, pid=residual_pid, kp_span=kp_span)
        else:
            venv = VectorResidualPID(venv, residual_scale, pid=residual_pid)
    # VecMonitor: SB3's episode returns and lengths (rollout/ep_rew_mean, ep_len_mean)
    return StatefulVecMonitor(SB3VecEnvAdapter(venv))


class _ExecutedActionMixin:
    """Store the action the shield executed in the replay buffer, not the policy's raw one.

    The executed action is the mean applied pressure over the control step mapped back onto
    ``[-1, 1]`` (the env's linear action map), from ``info["shield"]["u_safe_mean"]``.
    """

    pressure_range: tuple[float, float] = (-2000.0, 8000.0)

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        lo, hi = self.pressure_range
        executed = np.array(buffer_action, copy=True)
        for i, info in enumerate(infos):
            sh = info.get("shield")
            if sh is not None:
                executed[i, 0] = np.clip(2.0 * (sh["u_safe_mean"] - lo) / (hi - lo) - 1.0, -1, 1)
        super()._store_transition(replay_buffer, executed, new_obs, reward, dones, infos)  # type: ignore[misc]


class SACExecuted(_ExecutedActionMixin, SAC):
    """SAC storing the shield's executed action."""


class TD3Executed(_ExecutedActionMixin, TD3):
    """TD3 storing the shield's executed action."""


#: Constructor arguments of the constrained algorithms that train.py sets from the config.
SET_BY_CONFIG = {"cost_limit": "is the config's top-level cost_limit (--cost-limit)"}
#: The constrained algorithms' own constructor arguments.
_LAGRANGE_KEYS = (
    "lagrange_lr",
    "lagrange_init",
    "cost_key",
    "pid_kp",
    "pid_ki",
    "pid_kd",
    "pid_d_delay",
    "pid_delta_p_ema_alpha",
    "pid_delta_d_ema_alpha",
)
#: Keys of hyperparams.yml that are not SB3 constructor arguments.
EXTRA_KEYS = ("policy", "n_envs", "action_noise_std")
#: Constructor arguments that train.py sets itself, and where to set them instead.
SET_BY_TRAIN = {
    "seed": "use the config's seed",
    "tensorboard_log": "written to OUT/tb",
    "device": "always cpu",
    "verbose": "train.py prints its own progress",
}


#: Valid values of common hyperparameters: (test, what it must be).
_VALUES: dict[str, tuple[Any, str]] = {
    "gamma": (lambda v: _num(v) and 0 < v <= 1, "a number in (0, 1]"),
    "gae_lambda": (lambda v: _num(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "tau": (lambda v: _num(v) and 0 < v <= 1, "a number in (0, 1]"),
    "learning_rate": (lambda v: _num(v) and v > 0, "a number > 0"),
    "clip_range": (lambda v: _num(v) and v > 0, "a number > 0"),
    "action_noise_std": (lambda v: _num(v) and v >= 0, "a number >= 0"),
    "lagrange_lr": (lambda v: _num(v) and v > 0, "a number > 0"),
    "lagrange_init": (lambda v: _num(v) and v >= 0, "a number >= 0"),
    **{k: (lambda v: _num(v) and v >= 0, "a number >= 0") for k in ("pid_kp", "pid_ki", "pid_kd")},
    "pid_d_delay": (lambda v: _int(v) and v >= 1, "an integer >= 1"),
    **{
        k: (lambda v: _num(v) and 0 <= v < 1, "a number in [0, 1)")
        for k in ("pid_delta_p_ema_alpha", "pid_delta_d_ema_alpha")
    },
    "learning_starts": (lambda v: _int(v) and v >= 0, "an integer >= 0"),
    **{
        k: (lambda v: _int(v) and v >= 1, "an integer >= 1")
        for k in ("n_steps", "batch_size", "n_epochs", "buffer_size", "gradient_steps", "n_envs")
    },
}


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_hyperparams(algo: str, hyperparams: dict[str, Any]) -> None:
    """Refuse, before any work, a hyperparameter the algorithm does not take (a typo such as
    ``learning_rat``) or a bad value: a ``ConfigError`` (a ``ValueError``) naming the key, the
    closest valid one and all of them."""
    import inspect

    if algo not in CLASSES:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    params = set(inspect.signature(CLASSES[algo].__init__).parameters)
    if algo in CONSTRAINED:  # they pass PPO's own arguments on as **kwargs
        params |= set(inspect.signature(PPO.__init__).parameters)
    valid = {k for k in params if not k.startswith("_")} - {"self", "env", "kwargs"}
    valid = (valid - set(SET_BY_TRAIN) - set(SET_BY_CONFIG)) | set(EXTRA_KEYS)
    if algo in ON_POLICY:
        valid.discard("action_noise_std")  # PPO explores through its Gaussian policy
    hints = {k: f"is set by train.py ({why})" for k, why in SET_BY_TRAIN.items()}
    hints.update(SET_BY_CONFIG)
    for key in _LAGRANGE_KEYS:
        if key not in valid:
            takers = [
                a for a in CONSTRAINED if key in inspect.signature(CLASSES[a].__init__).parameters
            ]
            hints[key] = f"applies to {' and '.join(takers)} only (--algo {takers[0]})"
    check_keys(f"hyperparams of {algo}", hyperparams, valid, hints)
    for key in hyperparams:
        if key in _VALUES and not _VALUES[key][0](hyperparams[key]):
            raise ValueError(
                f"hyperparams.{key} must be {_VALUES[key][1]}, got {hyperparams[key]!r}"
            )


def make_model(
    algo: str,
    env: VecEnv,
    seed: int,
    hyperparams: dict[str, Any],
    tensorboard_log: str | None = None,
    store_executed_action: bool = False,
    pressure_range: tuple[float, float] = (-2000.0, 8000.0),
) -> BaseAlgorithm:
    """An SB3 model for ``algo`` with ``hyperparams`` (as loaded by :func:`load_hyperparams`),
    logging to TensorBoard in ``tensorboard_log``, or (``None``) writing no log anywhere."""
    hp = dict(hyperparams)
    hp.pop("n_envs", None)
    policy = hp.pop("policy", "MlpPolicy")
    noise_std = hp.pop("action_noise_std", None)
    if algo in ON_POLICY:
        if store_executed_action:
            raise ValueError(f"store_executed_action applies to sac and td3 only, not {algo}")
        cls: type[BaseAlgorithm] = CLASSES[algo]
    elif algo == "sac":
        cls = SACExecuted if store_executed_action else SAC
    elif algo == "td3":
        cls = TD3Executed if store_executed_action else TD3
    else:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if noise_std is not None:  # SAC or TD3 (check_hyperparams refuses it for PPO)
        if algo in ON_POLICY:
            raise ValueError(f"hyperparams: action_noise_std applies to sac and td3, not {algo}")
        hp["action_noise"] = NormalActionNoise(np.zeros(1), np.full(1, float(noise_std)))
    model = cls(
        policy, env, seed=seed, tensorboard_log=tensorboard_log, device="cpu", verbose=0, **hp
    )
    if tensorboard_log is None:
        # SB3's own logger would make an empty tempdir/SB3-<time> folder at every learn();
        # this one keeps what is recorded (callbacks read it) and writes nothing
        model.set_logger(Logger(folder=None, output_formats=[]))
    if store_executed_action:
        model.pressure_range = pressure_range  # type: ignore[attr-defined]
    return model


def load_model(
    algo: str,
    path: Path,
    env: VecEnv | None = None,
    store_executed_action: bool = False,
    pressure_range: tuple[float, float] = (-2000.0, 8000.0),
) -> BaseAlgorithm:
    """Load a saved model (a pickle-based SB3 zip: only from trusted sources).

    ``store_executed_action`` (SAC, TD3) loads the variant that stores the shield's executed
    action, as :func:`make_model` built it: a resumed run keeps the original's option.
    """
    classes = CLASSES
    if algo not in classes:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if store_executed_action:
        if algo in ON_POLICY:
            raise ValueError(f"store_executed_action applies to sac and td3 only, not {algo}")
        classes = {"sac": SACExecuted, "td3": TD3Executed}
    try:
        model = classes[algo].load(path, env=env, device="cpu")
    except (ValueError, RuntimeError, KeyError) as e:  # SB3's, for another class's zip
        raise ValueError(
            f"{path} does not load as {algo} ({type(e).__name__}: {str(e).splitlines()[0]}); "
            f"was it saved by another algorithm? A train.py run names its algo in the "
            f"config.yaml beside model.zip (one of {', '.join(ALGOS)})"
        ) from e
    if store_executed_action:
        model.pressure_range = pressure_range  # type: ignore[attr-defined]
    return model
