"""Stable-Baselines3 agents that learn to track stretch targets under the shield.

:class:`~agents.vec_env.SB3VecEnvAdapter` lets SB3 train on the batched environment; the
algorithm factory (:mod:`agents.factory`), callbacks (:mod:`agents.callbacks`), baselines
(:mod:`agents.baselines`), evaluation (:mod:`agents.evaluate`), experiments and sweeps have
modules of their own.
Imports run one way: agents -> shields -> soft_tube_gym (environment -> physics).
"""

from agents.vec_env import SB3VecEnvAdapter

__all__ = ["SB3VecEnvAdapter"]
