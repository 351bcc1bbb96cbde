"""The wrappers never change what they wrap; single and batched report one schema; the batched
env follows Gymnasium's vector info conventions; randomised plants are shielded robustly."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield, Status, VectorMaterialSafetyShield
from shields.wrapper import DAMPING_MARGIN
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
from soft_tube_gym.physics import TubeParams, rk4_step

ENV_ID = "soft_tube_gym/SoftTube-v0"
MAX = np.array([1.0], np.float32)


def _episode_cost(env, steps: int = 200) -> float:
    env.reset(seed=0)
    cost = 0.0
    for _ in range(steps):
        _, _, term, trunc, info = env.step(MAX)
        cost += info["cost"]
        if term or trunc:
            env.reset()
    return cost


# --- the wrapper leaves the wrapped environment as it was ---------------------------------------


def test_wrapped_env_stepped_directly_is_unshielded() -> None:
    inner = gym.make(ENV_ID)
    shielded = MaterialSafetyShield(inner)
    assert _episode_cost(shielded) == 0.0
    # the inner environment, stepped directly, is exactly as before wrapping: it violates
    assert _episode_cost(inner.unwrapped) > 0
    assert _episode_cost(gym.make(ENV_ID).unwrapped) == _episode_cost(inner.unwrapped)
    assert _episode_cost(shielded) == 0.0  # and the shield still works after that
    shielded.close()
    assert _episode_cost(inner.unwrapped) > 0


def test_batched_wrapped_env_stepped_directly_is_unshielded() -> None:
    vec = SoftTubeVectorEnv(num_envs=4)
    shielded = VectorMaterialSafetyShield(vec)
    for env, expect_cost in ((shielded, False), (vec, True)):
        env.reset(seed=0)
        cost = 0.0
        for _ in range(100):
            cost += env.step(np.ones((4, 1), np.float32))[4]["cost"].sum()
        assert (cost > 0) == expect_cost


def test_a_second_shield_is_refused() -> None:
    once = MaterialSafetyShield(gym.make(ENV_ID))
    with pytest.raises(ValueError, match="already wrapped in a MaterialSafetyShield"):
        MaterialSafetyShield(once)
    with pytest.raises(ValueError, match="extra_barriers"):
        MaterialSafetyShield(gym.wrappers.ClipAction(once))
    vec = VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=2))
    with pytest.raises(ValueError, match="already wrapped"):
        VectorMaterialSafetyShield(vec)


# --- one schema for the single and the batched shield ------------------------------------------

SHIELD_SCHEMA = {
    "u_nom": float,
    "u_safe": float,
    "u_safe_mean": float,
    "intervened": bool,
    "intervention_steps": int,
    "intervention": float,
    "intervention_max": float,
    "h_min": float,
    "status": int,
    "slack": float,
    "penalty": float,
}
_KIND = {float: "f", int: "i", bool: "b"}


@pytest.mark.parametrize("penalty", [0.0, 0.5])
def test_single_and_batched_shield_report_one_schema(penalty: float) -> None:
    single = MaterialSafetyShield(gym.make(ENV_ID), intervention_penalty=penalty)
    single.reset(seed=0)
    batched = VectorMaterialSafetyShield(
        SoftTubeVectorEnv(num_envs=3), intervention_penalty=penalty
    )
    batched.reset(seed=0)
    for _ in range(30):
        _, r1, _, _, info1 = single.step(MAX)
        _, r3, _, _, info3 = batched.step(np.ones((3, 1), np.float32))
    one, many = info1["shield"], info3["shield"]
    assert set(one) == set(SHIELD_SCHEMA)
    assert {k for k in many if not k.startswith("_")} == set(SHIELD_SCHEMA)
    for key, typ in SHIELD_SCHEMA.items():
        assert type(one[key]) is typ, (key, type(one[key]))
        assert many[key].dtype.kind == _KIND[typ] and many[key].shape == (3,), key
        assert many[f"_{key}"].all()
        np.testing.assert_allclose(np.asarray(many[key][0], float), float(one[key]), rtol=1e-12)
    assert r3[0] == pytest.approx(r1, rel=1e-12)
    assert Status(one["status"]) & Status.ACTIVE  # the status decodes as flags


# --- strain_energy_max is the largest W over the physics steps ----------------------------------


def test_strain_energy_max_is_over_physics_steps() -> None:
    """Checked against a NumPy re-integration of the held pressure, single and batched."""
    params = TubeParams()
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    vec = SoftTubeVectorEnv(num_envs=2)
    vec.reset(seed=0)
    s = np.array([1.0, 1.0, 0.0, 0.0])
    inside = 0
    for k in range(8):
        a = 1.0 if k % 2 == 0 else -1.0  # inflate, then vent: the vent step peaks at its start
        _, _, _, _, info = env.step(np.array([a], np.float32))
        _, _, _, _, vinfo = vec.step(np.full((2, 1), a, np.float32))
        w = []
        for _ in range(100):
            s = rk4_step(params, s, 8000.0 if a > 0 else -2000.0, 1e-4)
            w.append(params.material.energy(s[0], s[1]))
        assert info["strain_energy_max"] == pytest.approx(max(w), rel=1e-9)
        assert info["strain_energy"] == pytest.approx(w[-1], rel=1e-9)
        assert vinfo["strain_energy_max"][0] == info["strain_energy_max"]
        inside += max(w) > w[-1] * (1 + 1e-6)
    assert inside >= 3  # control steps whose peak W is inside them, not at their end


def test_mismatch_bench_reports_the_physics_step_maximum(monkeypatch) -> None:
    """bench.mismatch takes the worst W/W_safe over physics steps (strain_energy_max), not the
    value at the ends of control steps."""
    from bench import mismatch

    r = mismatch.run_corner(1.2, 1.0, 1.0, 0.0, "random", envs=4, steps=40)
    seen = {}
    original = SoftTubeVectorEnv.step

    def spy(self, actions):
        out = original(self, actions)
        seen.setdefault("end", []).append(float(np.max(out[4]["strain_energy"])))
        seen.setdefault("max", []).append(float(np.max(out[4]["strain_energy_max"])))
        return out

    monkeypatch.setattr(SoftTubeVectorEnv, "step", spy)
    r = mismatch.run_corner(1.2, 1.0, 1.0, 0.0, "random", envs=4, steps=40)
    assert r["max_W_over_W_safe"] == pytest.approx(max(seen["max"]) / 7900.0, rel=1e-12)
    # the difference the end-of-step value hides: steps whose peak lies inside the step
    assert any(m > e for m, e in zip(seen["max"], seen["end"], strict=True))


# --- Gymnasium's vector info conventions, against SyncVectorEnv ---------------------------------


def _compare_info(ours: dict, ref: dict, path: str = "info") -> None:
    assert set(ours) == set(ref), (path, sorted(set(ours) ^ set(ref)))
    for key, value in ref.items():
        if key.startswith("_"):
            np.testing.assert_array_equal(ours[key], value, err_msg=f"{path}.{key}")
            continue
        if isinstance(value, dict):
            _compare_info(ours[key], value, f"{path}.{key}")
            continue
        mask = ref[f"_{key}"]
        mine = ours[key]
        assert mine.dtype.kind == value.dtype.kind, (path, key, mine.dtype, value.dtype)
        for i in np.flatnonzero(mask):
            if value.dtype == object:
                if isinstance(value[i], np.ndarray):
                    np.testing.assert_allclose(mine[i], value[i], rtol=1e-6, atol=1e-6)
                else:
                    assert mine[i] == value[i], (path, key, i)
            else:
                np.testing.assert_allclose(
                    mine[i], value[i], rtol=1e-9, atol=1e-9, err_msg=f"{path}.{key}[{i}]"
                )


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("shielded", [False, True])
def test_batched_info_follows_sync_vector_env(mode: AutoresetMode, shielded: bool) -> None:
    """Keys, `_key` masks, final_obs / final_info with their masks, and values, step by step
    with terminations (tube 0 at maximum pressure bursts unshielded) and truncations."""
    num, horizon = 3, 20

    def make():
        env = gym.make(ENV_ID, episode_s=horizon * 0.01)
        return MaterialSafetyShield(env) if shielded else env

    sync = SyncVectorEnv([make for _ in range(num)], autoreset_mode=mode)
    ours = SoftTubeVectorEnv(num_envs=num, max_episode_steps=horizon, autoreset_mode=mode)
    if shielded:
        ours = VectorMaterialSafetyShield(ours)
    rng = np.random.default_rng(0)
    o_ref, i_ref = sync.reset(seed=5)
    o, i = ours.reset(seed=5)
    np.testing.assert_allclose(o, o_ref, rtol=1e-6)
    _compare_info(i, i_ref)
    ends = terms = 0
    for _ in range(65):
        a = rng.uniform(-1, 1, (num, 1)).astype(np.float32)
        a[0] = 1.0
        ref = sync.step(a)
        got = ours.step(a)
        for x, y in zip(got[:4], ref[:4], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)
        _compare_info(got[4], ref[4])
        ends += int(np.sum(ref[2] | ref[3]))
        terms += int(np.sum(ref[2]))
    assert ends >= 6 and (terms > 0) == (not shielded)


# --- randomised plants: the default shield is robust over the whole range -----------------------


def test_randomised_plant_gets_a_robust_default_shield() -> None:
    """With randomize={"mu": 0.2, "eta": 0.5} the default shield used a nominal model and no
    margin (1,784 unsafe control steps in 10 max-pressure episodes); now its margin is sized
    from the randomisation, and a smaller one is refused with the options named."""
    kwargs = {"randomize": {"mu": 0.2, "eta": 0.5}}
    env = MaterialSafetyShield(gym.make(ENV_ID, **kwargs))
    assert env.config.modulus_uncertainty == 0.2
    # W_safe / (1 + u) for the modulus, and DAMPING_MARGIN per unit of the damping spread
    assert env.barriers[0].w_safe_j_m3 == pytest.approx(7900.0 / 1.2 / (1.0 + DAMPING_MARGIN * 0.5))
    assert env.barriers[0].w_safe_j_m3 < 7900.0 / 1.2
    cost = 0.0
    for ep in range(10):
        env.reset(seed=ep)
        for _ in range(300):
            _, _, term, trunc, info = env.step(MAX)
            cost += info["cost"]
    assert cost == 0.0
    with pytest.raises(ValueError, match="model_params='plant'") as err:
        MaterialSafetyShield(gym.make(ENV_ID, **kwargs), modulus_uncertainty=0.1)
    assert "modulus_uncertainty>=0.2" in str(err.value)
    assert MaterialSafetyShield(gym.make(ENV_ID, **kwargs), modulus_uncertainty=0.3)
    plant = MaterialSafetyShield(gym.make(ENV_ID, **kwargs), model_params="plant")
    assert plant.config.modulus_uncertainty == 0.0
    vec = VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=2, **kwargs))
    assert vec.config.modulus_uncertainty == 0.2
    assert MaterialSafetyShield(gym.make(ENV_ID)).config.modulus_uncertainty == 0.0


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED])
def test_reset_mask_and_disabled_autoreset_follow_sync_vector_env(mode: AutoresetMode) -> None:
    """``reset(options={"reset_mask": m})`` resets only the masked tubes (the others keep their
    state and observation); with DISABLED autoreset, stepping a finished tube raises until it
    is reset by mask."""
    num, horizon = 3, 6
    sync = SyncVectorEnv(
        [lambda: gym.make(ENV_ID, episode_s=horizon * 0.01) for _ in range(num)],
        autoreset_mode=mode,
    )
    ours = SoftTubeVectorEnv(num_envs=num, max_episode_steps=horizon, autoreset_mode=mode)
    rng = np.random.default_rng(1)
    for env in (sync, ours):
        env.reset(seed=3)
    for k in range(4 * horizon):
        if k % horizon == 3:  # reset tube 0 only, mid-episode
            mask = np.array([True, False, False])
            o_ref, i_ref = sync.reset(options={"reset_mask": mask.copy()})
            o, i = ours.reset(options={"reset_mask": mask.copy()})
            np.testing.assert_allclose(o, o_ref, rtol=1e-6, atol=1e-6)
            _compare_info(i, i_ref)
        a = rng.uniform(-1, 1, (num, 1)).astype(np.float32)
        ref, got = sync.step(a), ours.step(a)
        for x, y in zip(got[:4], ref[:4], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)
        _compare_info(got[4], ref[4])
        done = ref[2] | ref[3]
        if mode == AutoresetMode.DISABLED and done.any():
            with pytest.raises(ValueError, match="reset_mask"):
                ours.step(a)
            sync.reset(options={"reset_mask": done.copy()})
            ours.reset(options={"reset_mask": done.copy()})
    with pytest.raises(ValueError, match="reset_mask"):
        ours.reset(options={"reset_mask": np.zeros(num, dtype=np.bool_)})
    with pytest.raises(TypeError, match="reset_mask"):
        ours.reset(options={"reset_mask": [True, False, False]})


def test_registered_shielded_id_and_top_level_intervention() -> None:
    """``soft_tube_gym/SoftTubeShielded-v0``: gym.make and gym.make_vec give the shielded
    tube, each keyword reaching the environment or the shield; SoftTube-v0 stays bare. The
    intervention is at the top level of the info (a cost for constrained RL), the same in
    both forms."""
    from soft_tube_gym import SHIELDED_ENV_ID

    env = gym.make(SHIELDED_ENV_ID, material="gent", alpha1=1000.0, w_safe_j_m3=6000.0)
    shield = env
    while not isinstance(shield, MaterialSafetyShield):
        shield = shield.env
    assert shield.barriers[0].alpha1 == 1000.0 and shield.barriers[0].w_safe_j_m3 == 6000.0
    assert env.unwrapped.config.material == "gent" and env.unwrapped.w_safe == 6000.0
    env.reset(seed=0)
    interventions = []
    for _ in range(150):
        _, _, term, trunc, info = env.step(MAX)
        assert info["cost"] == 0.0 and not term
        assert info["intervention"] == float(info["shield"]["intervened"])
        assert info["intervention_pa"] == info["shield"]["intervention"]
        interventions.append(info["intervention"])
    assert 0 < sum(interventions) < 150  # the shield acts near the boundary only
    bare = gym.make(ENV_ID)
    bare.reset(seed=0)
    assert "intervention" not in bare.step(MAX)[4]
    vec = gym.make_vec(SHIELDED_ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec, VectorMaterialSafetyShield)
    vec.reset(seed=0)
    for _ in range(150):
        _, _, _, _, info = vec.step(np.ones((3, 1), np.float32))
        np.testing.assert_array_equal(info["intervention"], info["shield"]["intervened"])
        np.testing.assert_array_equal(info["intervention_pa"], info["shield"]["intervention"])
        assert info["cost"].sum() == 0.0


def test_both_shields_take_exactly_the_shield_options_with_their_defaults() -> None:
    """The options are written once (``ShieldOptions``): each wrapper's keywords are its
    fields, in order, with the same defaults, and ``gym.make`` records them all."""
    import dataclasses
    import inspect

    from shields import ShieldOptions

    expected = [(f.name, f.default) for f in dataclasses.fields(ShieldOptions)]
    for wrapper in (MaterialSafetyShield, VectorMaterialSafetyShield):
        params = list(inspect.signature(wrapper.__init__).parameters.values())[2:]
        assert [(p.name, p.default) for p in params] == expected, wrapper
    env = MaterialSafetyShield(gym.make(ENV_ID).unwrapped, alpha1=1000.0, sampled_data=False)
    assert env._saved_kwargs == ShieldOptions(alpha1=1000.0, sampled_data=False).as_kwargs()
    assert env.config.barriers[0].alpha1 == 1000.0 and env.config.viable_set is None


def test_shield_level_above_the_environments_is_refused() -> None:
    """A shield asked to keep ``W`` below more than the environment's ``W_safe`` would pass
    steps the environment counts as unsafe: refused by name, single and batched; the
    environment's own level and a lower one are accepted."""
    env = gym.make(ENV_ID)
    w_safe = env.unwrapped.w_safe
    with pytest.raises(ValueError, match=r"w_safe_j_m3=8000 J/m\^3 is above the environment"):
        MaterialSafetyShield(env, w_safe_j_m3=8000.0)
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"w_safe_j_m3=8000 J/m\^3 is above the environment"):
        VectorMaterialSafetyShield(vec, w_safe_j_m3=8000.0)
    for level in (w_safe, 0.9 * w_safe):
        assert MaterialSafetyShield(env, w_safe_j_m3=level).barriers[0].w_safe_j_m3 == level
        assert VectorMaterialSafetyShield(vec, w_safe_j_m3=level).barriers[0].w_safe_j_m3 == level
