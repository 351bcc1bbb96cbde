"""soft_tube_gym.wrappers: the episode's cost, unsafe physics steps and interventions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import soft_tube_gym
from shields import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
from soft_tube_gym.wrappers import RecordEpisodeCost, VectorRecordEpisodeCost

ENV_ID = soft_tube_gym.ENV_ID


@pytest.mark.parametrize("shielded", [False, True])
def test_single_episode_cost_is_the_sum_over_the_episode(shielded: bool) -> None:
    """Summed by hand from the same steps' infos: cost, unsafe physics steps and, shielded,
    the intervention rate and mean |u_safe - u_nom|; outside RecordEpisodeStatistics the keys
    join its r, l, t (an unshielded max-pressure episode bursts: cost well above 1, where
    Monitor(info_keywords=('cost',)) would log the last step's 1.0)."""
    inner = gym.make(ENV_ID, episode_s=1.0)
    if shielded:
        inner = MaterialSafetyShield(inner)
    env = RecordEpisodeCost(gym.wrappers.RecordEpisodeStatistics(inner))
    env.reset(seed=0)
    rows = []
    while True:
        _, _, term, trunc, info = env.step(np.array([1.0], np.float32))
        rows.append(info)
        if term or trunc:
            break
    ep = info["episode"]
    assert {"r", "l", "t"} <= set(ep) and ep["l"] == len(rows)
    assert ep["cost"] == sum(r["cost"] for r in rows)
    assert ep["unsafe_physics_steps"] == sum(r["unsafe_physics_steps"] for r in rows)
    if shielded:
        assert ep["cost"] == 0.0
        assert ep["intervention_rate"] == pytest.approx(np.mean([r["intervention"] for r in rows]))
        assert ep["intervention_pa"] == pytest.approx(np.mean([r["intervention_pa"] for r in rows]))
        assert 0 < ep["intervention_rate"] < 1
    else:
        assert ep["cost"] > 1.0 and "intervention_rate" not in ep


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("shielded", [False, True])
def test_batched_episode_cost_equals_sync_vector_env_of_single(mode, shielded) -> None:
    """VectorRecordEpisodeCost on the batched tube equals SyncVectorEnv over single tubes each
    wrapped in RecordEpisodeCost: the same info['episode'] keys, masks and values at every
    step, through terminations, truncations and both autoreset modes (with SAME_STEP,
    SyncVectorEnv has them in final_info; the batched wrapper, like Gymnasium's vector
    RecordEpisodeStatistics, at the top level)."""
    num, episode_s = 3, 0.2

    def make():
        env = gym.make(ENV_ID, episode_s=episode_s)
        return RecordEpisodeCost(MaterialSafetyShield(env) if shielded else env)

    sync = SyncVectorEnv([make for _ in range(num)], autoreset_mode=mode)
    vec = SoftTubeVectorEnv(num_envs=num, episode_s=episode_s, autoreset_mode=mode)
    ours = VectorRecordEpisodeCost(VectorMaterialSafetyShield(vec) if shielded else vec)
    sync.reset(seed=1)
    ours.reset(seed=1)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(70):
        a = rng.uniform(-1, 1, (num, 1)).astype(np.float32)
        a[0] = 1.0  # tube 0 at maximum pressure: bursts when unshielded
        ref, got = sync.step(a)[4], ours.step(a)[4]
        if mode == AutoresetMode.SAME_STEP:  # SyncVectorEnv: the last step's info is final_info
            ref = ref.get("final_info", {})
        assert ("episode" in ref) == ("episode" in got)
        if "episode" not in ref:
            continue
        np.testing.assert_array_equal(got["_episode"], ref["_episode"])
        for key in ("cost", "unsafe_physics_steps", "intervention_rate", "intervention_pa"):
            assert (key in ref["episode"]) == (key in got["episode"]), key
            if key in ref["episode"]:
                np.testing.assert_array_equal(got["episode"][f"_{key}"], ref["episode"][f"_{key}"])
                np.testing.assert_allclose(got["episode"][key], ref["episode"][key], rtol=1e-9)
        ended += int(ref["_episode"].sum())
    assert ended >= 6


def test_batched_cost_joins_gymnasium_vector_episode_statistics() -> None:
    """Outside Gymnasium's vector RecordEpisodeStatistics (which refuses an existing
    info['episode']), the cost keys join its r, l, t under the same _episode mask."""
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    env = VectorRecordEpisodeCost(
        RecordEpisodeStatistics(SoftTubeVectorEnv(num_envs=2, episode_s=0.1))
    )
    env.reset(seed=0)
    for _ in range(10):
        info = env.step(np.ones((2, 1), np.float32))[4]
    assert {"r", "l", "t", "cost", "unsafe_physics_steps"} <= set(info["episode"])
    np.testing.assert_array_equal(info["_episode"], [True, True])
    np.testing.assert_array_equal(info["episode"]["l"], [10, 10])


def test_safety_gymnasium_step_api_and_its_converse() -> None:
    """ToSafetyGymnasium follows Safety-Gymnasium's documented contract: reset -> (obs, info),
    step -> (obs, reward, cost, terminated, truncated, info) with float reward and cost and
    bool flags, the cost the info's; FromSafetyGymnasium(ToSafetyGymnasium(env)) steps exactly
    as env does."""
    from soft_tube_gym.wrappers import FromSafetyGymnasium, ToSafetyGymnasium

    safe = ToSafetyGymnasium(gym.make(ENV_ID, episode_s=0.5))
    plain = gym.make(ENV_ID, episode_s=0.5)
    back = FromSafetyGymnasium(ToSafetyGymnasium(gym.make(ENV_ID, episode_s=0.5)))
    outs = [e.reset(seed=3) for e in (safe, plain, back)]
    for o, i in outs:
        np.testing.assert_array_equal(o, outs[1][0])
        assert isinstance(i, dict)
    total = 0.0
    for _ in range(50):
        a = np.array([1.0], np.float32)
        got = safe.step(a)
        ref = plain.step(a)
        rt = back.step(a)
        assert len(got) == 6
        obs, reward, cost, term, trunc, info = got
        assert type(reward) is float and type(cost) is float
        assert type(term) is bool and type(trunc) is bool
        assert cost == ref[4]["cost"] == info["cost"] and reward == ref[1]
        np.testing.assert_array_equal(obs, ref[0])
        for x, y in zip(rt[:4], ref[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        assert rt[4]["cost"] == ref[4]["cost"]
        total += cost
        if term or trunc:
            break
    assert total > 0  # the unshielded tube at maximum pressure pays a cost
    shielded = ToSafetyGymnasium(MaterialSafetyShield(gym.make(ENV_ID)), cost_key="intervention")
    shielded.reset(seed=0)
    costs = [shielded.step(np.array([1.0], np.float32))[2] for _ in range(20)]
    assert set(costs) == {0.0, 1.0}  # the intervention as the cost under the shield
    for wrapped, error, words in (
        (ToSafetyGymnasium(gym.make(ENV_ID), cost_key="intervention"), KeyError, "needs a shield"),
        (FromSafetyGymnasium(gym.make(ENV_ID)), ValueError, "returned 5 values"),
    ):
        wrapped.reset(seed=0)
        with pytest.raises(error, match=words):
            wrapped.step(np.zeros(1, np.float32))
