"""Stable-Baselines3 agents that learn to track stretch targets under the shield, in three rooms:

- :mod:`agents.training`: a training run (``train.py`` is :mod:`agents.training.run`), its
  configuration, the algorithm factory and hyperparameters, callbacks, checkpoints and resume,
  the SB3 adapter of the batched environment, the residual action, PPO-Lagrangian, rl-zoo3's
  files and Ray sweeps;
- :mod:`agents.controllers`: the baselines that learn nothing (the PID with its static
  feedforward and tuned gains, maximum pressure) and the NMPC reference;
- :mod:`agents.evaluation`: held-out evaluation and its metrics, the error diagnosis, plots,
  videos, and the commands that record the repository's tables (experiments, the shield
  comparison).

Imports run one way: agents -> shields -> soft_tube_gym (environment -> physics); inside,
training and evaluation use the controllers' policies, which use neither; the rooms' commands
use each other (a run evaluates its agent, the evaluation loads saved runs, the PID's tuning
evaluates).
"""

from agents.training.vec_env import SB3VecEnvAdapter

__all__ = ["SB3VecEnvAdapter"]
