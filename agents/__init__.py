"""Stable-Baselines3 agents that learn to track stretch targets under the shield.

Not yet implemented: see the agents issue. Imports run one way: agents -> shields ->
soft_tube_gym (environment -> physics).
"""

__all__: list[str] = []
