"""Stable-Baselines3 agents that learn to track stretch targets under the shield.

So far: :class:`~agents.vec_env.SB3VecEnvAdapter`, which lets SB3 train on the batched
environment. The algorithm factory, callbacks and baselines come with the agents issue.
Imports run one way: agents -> shields -> soft_tube_gym (environment -> physics).
"""

from agents.vec_env import SB3VecEnvAdapter

__all__ = ["SB3VecEnvAdapter"]
