"""TorchRL reads the tube's cost and intervention from its info (the ``torchrl`` extra).

TorchRL's ``default_info_dict_reader`` needs every value it reads to have a ``dtype``: the
environment's top-level info numbers are NumPy scalars for this (``SoftTubeEnv``'s Info)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import require_extra

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield

torchrl = require_extra("torchrl", "torchrl")
torch = require_extra("torch", "torchrl")

KEYS = ["cost", "intervention", "intervention_pa", "unsafe_physics_steps"]


@pytest.mark.parametrize("shielded", [False, True])
def test_torchrl_rollout_reads_the_infos_cost(shielded: bool) -> None:
    """A TorchRL rollout through ``GymWrapper`` with ``default_info_dict_reader`` carries, step
    by step, the cost (and under the shield the intervention) that the same actions give the
    plain Gymnasium environment, to the episode's end; the unshielded tube at maximum pressure
    pays a cost and bursts, the shielded one intervenes instead."""
    from torchrl.envs import GymWrapper
    from torchrl.envs.gym_like import default_info_dict_reader

    def make() -> gym.Env:
        env = gym.make("soft_tube_gym/SoftTube-v0", episode_s=0.3)
        return MaterialSafetyShield(env) if shielded else env

    keys = KEYS if shielded else KEYS[:1] + KEYS[3:]
    env = GymWrapper(make())
    env.set_info_dict_reader(default_info_dict_reader(keys))
    env.set_seed(0)
    steps = 30

    def full_pressure(td):
        return td.set("action", torch.ones(1, dtype=torch.float32))

    td = env.rollout(steps, policy=full_pressure)  # to the episode's end: a burst unshielded
    plain = make()
    plain.reset(seed=0)
    ref = []
    for _ in range(steps):
        _, _, term, trunc, info = plain.step(np.ones(1, np.float32))
        ref.append(info)
        if term or trunc:
            break
    steps = len(ref)
    assert td.batch_size == torch.Size([steps])
    for key in keys:
        got = td.get(("next", key)).numpy().reshape(steps)
        np.testing.assert_allclose(got, [r[key] for r in ref], rtol=1e-6, err_msg=key)
    total = float(td.get(("next", "cost")).sum())
    if shielded:
        assert total == 0.0 and float(td.get(("next", "intervention")).sum()) > steps / 2
    else:
        assert total > 0.0
