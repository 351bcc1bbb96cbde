"""soft_tube_gym.cmdp.TorchCMDP: OmniSafe's CMDP conventions on the batched tube."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

import soft_tube_gym
from soft_tube_gym.cmdp import TorchCMDP
from soft_tube_gym.wrappers import VectorToSafetyGymnasium


def _vec(shielded: bool, mode=AutoresetMode.SAME_STEP, num: int = 3) -> gym.vector.VectorEnv:
    env_id = soft_tube_gym.SHIELDED_ENV_ID if shielded else soft_tube_gym.ENV_ID
    return gym.make_vec(
        env_id, num_envs=num, vectorization_mode="vector_entry_point", episode_s=0.2,
        autoreset_mode=mode,
    )  # fmt: skip


@pytest.mark.parametrize(("shielded", "cost_key"), [(False, "cost"), (True, "intervention")])
def test_torch_cmdp_follows_omnisafes_step_contract(shielded: bool, cost_key: str) -> None:
    """Float32 tensors of num_envs rows for obs, reward, cost and both flags, equal to the
    six-value vector step of a like-seeded env; an ended episode's last observation in
    info['final_observation'] (zeros elsewhere) while obs is the next episode's first; the
    spaces are one tube's; the cost is paid (unshielded bursts at full pressure) or the shield
    acts."""
    cmdp = TorchCMDP(_vec(shielded), cost_key=cost_key)
    ref = VectorToSafetyGymnasium(_vec(shielded), cost_key=cost_key)
    assert cmdp.num_envs == 3 and cmdp.action_space.shape == (1,)
    assert cmdp.observation_space == ref.single_observation_space
    assert cmdp.max_episode_steps == 20
    assert not cmdp.need_auto_reset_wrapper and not cmdp.need_time_limit_wrapper
    obs, _ = cmdp.reset(seed=4)
    ref_obs, _ = ref.reset(seed=4)
    assert obs.dtype == torch.float32 and obs.shape == (3, *cmdp.observation_space.shape)
    np.testing.assert_array_equal(obs.numpy(), ref_obs)
    rng = np.random.default_rng(0)
    ends, total = 0, 0.0
    for _ in range(45):
        a = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        a[0] = 1.0
        got = cmdp.step(torch.as_tensor(a))
        want = ref.step(a)
        for x, y in zip(got[:5], want[:5], strict=True):
            assert isinstance(x, torch.Tensor) and x.dtype == torch.float32 and x.shape[0] == 3
            np.testing.assert_array_equal(x.numpy(), np.asarray(y, dtype=np.float32))
        info = got[5]
        done = want[3] | want[4]
        assert ("final_observation" in info) == bool(done.any())
        if done.any():
            final = info["final_observation"].numpy()
            np.testing.assert_array_equal(info["_final_observation"], done)
            for i in range(3):
                expect = want[5]["final_obs"][i] if done[i] else np.zeros(final.shape[1])
                np.testing.assert_array_equal(final[i], np.asarray(expect, np.float32))
            ends += int(done.sum())
        total += float(got[2].sum())
    assert ends >= 6 and total > 0
    assert cmdp.sample_action().shape == (3, 1) and cmdp.save() == {}
    cmdp.close()


def test_torch_cmdp_refuses_what_it_cannot_follow() -> None:
    """A single env and a NEXT_STEP vector env are refused, each naming what to do instead."""
    with pytest.raises(TypeError, match="vector_entry_point"):
        TorchCMDP(gym.make(soft_tube_gym.ENV_ID))
    with pytest.raises(ValueError, match="SAME_STEP"):
        TorchCMDP(_vec(False, AutoresetMode.NEXT_STEP))
