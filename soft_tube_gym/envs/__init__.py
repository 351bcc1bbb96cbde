"""Gymnasium environments of the soft tube (single and natively batched)."""

from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.envs.soft_tube import SoftTubeEnv, SubstepIntegrator, SubstepResult

__all__ = ["SoftTubeConfig", "SoftTubeEnv", "SubstepIntegrator", "SubstepResult"]
