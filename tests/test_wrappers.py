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


def _full_pressure_episode(env: gym.Env, seed: int) -> list[dict]:
    """The infos of one episode at maximum pressure, from a reset with ``seed``."""
    env.reset(seed=seed)
    rows = []
    while True:
        _, _, term, trunc, info = env.step(np.array([1.0], np.float32))
        rows.append(info)
        if term or trunc:
            return rows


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
    rows = _full_pressure_episode(env, seed=0)
    ep = rows[-1]["episode"]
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
        (ToSafetyGymnasium(gym.make(ENV_ID), cost_key="intervention"), KeyError, "need a shield"),
        (FromSafetyGymnasium(gym.make(ENV_ID)), ValueError, "returned 5 values"),
    ):
        wrapped.reset(seed=0)
        with pytest.raises(error, match=words):
            wrapped.step(np.zeros(1, np.float32))


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(("shielded", "cost_key"), [(False, "cost"), (True, "intervention")])
def test_vector_safety_gymnasium_step_equals_the_single_one(mode, shielded, cost_key) -> None:
    """VectorToSafetyGymnasium on the batched tube gives, row by row, what ToSafetyGymnasium
    gives single tubes seeded alike and reset by hand as the autoreset mode says (NEXT_STEP:
    the step after an episode's end resets, reward and cost 0; SAME_STEP: the last step's
    values, then a reset): rewards, costs and flags, through bursts (unshielded, tube 0 at
    maximum pressure) and truncations."""
    from soft_tube_gym.wrappers import ToSafetyGymnasium, VectorToSafetyGymnasium

    num, episode_s = 3, 0.2

    def make() -> gym.Env:
        env = gym.make(ENV_ID, episode_s=episode_s)
        return ToSafetyGymnasium(MaterialSafetyShield(env) if shielded else env, cost_key)

    singles = [make() for _ in range(num)]
    vec = SoftTubeVectorEnv(num_envs=num, episode_s=episode_s, autoreset_mode=mode)
    ours = VectorToSafetyGymnasium(VectorMaterialSafetyShield(vec) if shielded else vec, cost_key)
    obs, _ = ours.reset(seed=1)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(env.reset(seed=1 + i)[0], obs[i])
    pending = [False] * num  # NEXT_STEP: the sub-env resets at its next step
    rng = np.random.default_rng(0)
    ends, total = 0, 0.0
    for _ in range(70):
        a = rng.uniform(-1, 1, (num, 1)).astype(np.float32)
        a[0] = 1.0
        got = ours.step(a)
        assert len(got) == 6
        obs, rewards, costs, term, trunc, _ = got
        assert costs.dtype == np.float64 and costs.shape == (num,)
        for i, env in enumerate(singles):
            if pending[i]:
                ref_obs, _ = env.reset()
                ref = (ref_obs, 0.0, 0.0, False, False)
                pending[i] = False
            else:
                o, r, c, te, tr, _ = env.step(a[i])
                ref = (o, r, c, te, tr)
                if te or tr:
                    ends += 1
                    if mode == AutoresetMode.SAME_STEP:
                        env.reset()  # the vector's obs is then the reset's: not compared
                    else:
                        pending[i] = True
            if not (mode == AutoresetMode.SAME_STEP and (term[i] or trunc[i])):
                np.testing.assert_array_equal(obs[i], ref[0])
            assert (rewards[i], costs[i], term[i], trunc[i]) == pytest.approx(ref[1:]), i
            total += costs[i]
    assert ends >= 6 and total > 0  # episodes ended, and the cost was paid (bursts or shield)


def test_safety_gymnasium_wrappers_refuse_the_other_form() -> None:
    """Each form names the other: a vector env given to ToSafetyGymnasium (the error a user met
    was Gymnasium's 'Expected env to be a gymnasium.Env') and the converse; a missing cost key
    is named."""
    from soft_tube_gym.wrappers import ToSafetyGymnasium, VectorToSafetyGymnasium

    with pytest.raises(TypeError, match="use VectorToSafetyGymnasium"):
        ToSafetyGymnasium(VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=2)))
    with pytest.raises(TypeError, match="use ToSafetyGymnasium"):
        VectorToSafetyGymnasium(gym.make(ENV_ID))
    env = VectorToSafetyGymnasium(SoftTubeVectorEnv(num_envs=2), cost_key="intervention")
    env.reset(seed=0)
    with pytest.raises(KeyError, match="'intervention_pa' need a shield"):
        env.step(np.zeros((2, 1), np.float32))


@pytest.mark.parametrize("shielded", [False, True])
def test_monitor_csv_records_the_episode_cost(shielded: bool, tmp_path) -> None:
    """The documented plain-Monitor route: Monitor(RecordEpisodeCost(env), info_keywords=...)
    writes the episode's cost and unsafe physics steps (and, shielded, its intervention) as
    monitor.csv columns, equal to the infos summed by hand; the unshielded full-pressure
    episode's cost is its summed cost, not the last step's 1.0."""
    import csv

    from stable_baselines3.common.monitor import Monitor

    from soft_tube_gym.wrappers import MONITOR_KEYWORDS, SHIELDED_MONITOR_KEYWORDS

    keys = SHIELDED_MONITOR_KEYWORDS if shielded else MONITOR_KEYWORDS
    inner = gym.make(ENV_ID, episode_s=0.5)
    env = RecordEpisodeCost(MaterialSafetyShield(inner) if shielded else inner)
    env = Monitor(env, str(tmp_path / "run"), info_keywords=keys)
    expected = []
    for seed in range(2):
        rows = _full_pressure_episode(env, seed)
        expected.append(
            {
                "episode_cost": sum(r["cost"] for r in rows),
                "episode_unsafe_physics_steps": sum(r["unsafe_physics_steps"] for r in rows),
                **(
                    {
                        "episode_intervention_rate": np.mean([r["intervention"] for r in rows]),
                        "episode_intervention_pa": np.mean([r["intervention_pa"] for r in rows]),
                    }
                    if shielded
                    else {}
                ),
            }
        )
    env.close()
    lines = (tmp_path / "run.monitor.csv").read_text().splitlines()[1:]  # after Monitor's #{...}
    reader = csv.DictReader(lines)
    table = list(reader)
    assert reader.fieldnames == ["r", "l", "t", *keys] and len(table) == 2
    for key in keys:
        got = [float(row[key]) for row in table]
        np.testing.assert_allclose(got, [e[key] for e in expected], rtol=1e-9, err_msg=key)
    costs = [float(row["episode_cost"]) for row in table]
    if shielded:
        assert costs == [0.0, 0.0] and all(float(r["episode_intervention_rate"]) > 0 for r in table)
    else:
        assert all(c > 1 for c in costs)


def test_a_six_value_env_is_refused_where_five_are_expected() -> None:
    """Wrapping in the wrong order fails when built, naming the order, not at the first step
    with an unpack error: the six-value wrappers go outermost."""
    from soft_tube_gym.cmdp import TorchCMDP
    from soft_tube_gym.wrappers import ToSafetyGymnasium, VectorToSafetyGymnasium

    six = ToSafetyGymnasium(gym.make(ENV_ID))
    vec_six = VectorToSafetyGymnasium(SoftTubeVectorEnv(num_envs=2))
    for make, words in (
        (lambda: ToSafetyGymnasium(six), "ToSafetyGymnasium already gives"),
        (lambda: RecordEpisodeCost(six), r"ToSafetyGymnasium\(RecordEpisodeCost\(env\)\)"),
        (lambda: RecordEpisodeCost(gym.wrappers.TimeLimit(six, 10)), "already gives"),
        (lambda: VectorToSafetyGymnasium(vec_six), "VectorToSafetyGymnasium already gives"),
        (lambda: VectorRecordEpisodeCost(vec_six), "apply it last"),
        (lambda: TorchCMDP(vec_six), r"TorchCMDP wraps .* five-value"),
    ):
        with pytest.raises(TypeError, match=words):
            make()


def test_a_missing_cost_key_names_the_keys_and_the_shield_only_when_it_matters() -> None:
    from soft_tube_gym.wrappers import ToSafetyGymnasium

    for key, shield_hint in (("csot", False), ("intervention_pa", True)):
        env = ToSafetyGymnasium(gym.make(ENV_ID), cost_key=key)
        env.reset(seed=0)
        with pytest.raises(KeyError) as caught:
            env.step(np.zeros(1, np.float32))
        message = str(caught.value)
        assert f"no {key!r}" in message and "'strain_energy'" in message
        assert ("need a shield" in message) == shield_hint


def test_vector_wrappers_pass_on_the_autoreset_mode() -> None:
    """Gymnasium's VectorWrapper does not pass autoreset_mode on (TorchRL's GymWrapper reads
    it): the shield, the episode-cost and the six-value wrappers do, in every mode."""
    from soft_tube_gym.wrappers import VectorToSafetyGymnasium

    for mode in AutoresetMode:
        vec = SoftTubeVectorEnv(num_envs=2, autoreset_mode=mode)
        env = VectorToSafetyGymnasium(VectorRecordEpisodeCost(VectorMaterialSafetyShield(vec)))
        assert env.autoreset_mode == env.env.autoreset_mode == vec.autoreset_mode == mode
