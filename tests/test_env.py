"""The Gymnasium environment, the shield wrapper and the batched environment."""

from __future__ import annotations

import pickle
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import soft_tube_gym  # noqa: F401  (registers the environment)
from shields import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.soft_tube import SoftTubeEnv
from soft_tube_gym.envs.vector import SoftTubeVectorEnv

ENV_ID = "soft_tube_gym/SoftTube-v0"


def _run(env: gym.Env, policy, steps: int, seed: int = 0) -> tuple[int, float, int]:
    """Run ``steps`` control steps (resetting as needed); physics steps, total cost, episodes."""
    env.reset(seed=seed)
    cost, episodes, rng = 0.0, 1, np.random.default_rng(seed)
    for k in range(steps):
        _, _, term, trunc, info = env.step(policy(k, rng))
        cost += info["cost"]
        # the cost flags a control step exactly when one of its physics steps was unsafe
        assert (info["cost"] > 0) == (info["unsafe_physics_steps"] > 0)
        if term or trunc:
            env.reset()
            episodes += 1
    return steps * env.unwrapped.substeps, cost, episodes


def test_registration_and_time_limit() -> None:
    """The horizon is the environment's own (episode_s): it truncates there, with or without
    a shield, and the registration adds no TimeLimit of another length."""
    env = gym.make("soft_tube_gym:soft_tube_gym/SoftTube-v0")
    assert env.spec.max_episode_steps is None and env.unwrapped.max_episode_steps == 300
    env.reset(seed=0)
    for _ in range(299):
        _, _, term, trunc, _ = env.step(np.array([-1.0], dtype=np.float32))
        assert not (term or trunc)
    assert env.step(np.array([-1.0], dtype=np.float32))[3]
    shielded = MaterialSafetyShield(gym.make(ENV_ID, episode_s=0.5))
    shielded.reset(seed=0)
    ends = [shielded.step(np.array([1.0], dtype=np.float32))[3] for _ in range(50)]
    assert ends == [False] * 49 + [True]


@pytest.mark.parametrize("episode_s", [0.3, 5.0])
def test_the_termination_penalty_counts_the_steps_to_the_horizon(episode_s: float) -> None:
    """A burst at step k costs -(horizon - k) on top of the step's reward, for the horizon
    episode_s gives (the registration's fixed 300 steps could disagree with it)."""
    env = gym.make(ENV_ID, episode_s=episode_s, pressure_range_pa=(0.0, 2.0e5))
    env.reset(seed=0)
    horizon = round(episode_s / 0.01)
    steps = 0
    for steps in range(1, horizon + 1):  # noqa: B007  (steps is read after the loop)
        _, r, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        if term or trunc:
            break
    assert term and not trunc, "the unshielded tube at 200 kPa must burst"
    # the step's own reward -min(|lam_t - lam_t*|, 5) / span (span 1), then -1 per step left
    step_reward = -min(abs(info["tracking_error"]), 5.0)
    assert r == pytest.approx(step_reward - (horizon - steps))


def test_env_signature_is_the_config() -> None:
    """SoftTubeEnv's keyword arguments are exactly SoftTubeConfig's fields, with the same
    defaults, and the docstring's Arguments section names each one."""
    import dataclasses
    import inspect

    from soft_tube_gym.envs.config import SoftTubeConfig

    sig = inspect.signature(SoftTubeEnv.__init__).parameters
    fields = [f for f in dataclasses.fields(SoftTubeConfig) if f.init]
    assert [p for p in sig if p not in ("self", "render_mode")] == [f.name for f in fields]
    doc = SoftTubeEnv.__doc__.split("## Arguments")[1].split("## Reset options")[0]
    for f in fields:
        assert sig[f.name].default == f.default, f.name
        assert sig[f.name].kind is inspect.Parameter.KEYWORD_ONLY, f.name
        assert f"* ``{f.name}``" in doc, f.name
    with pytest.raises(TypeError, match="w_safe"):
        SoftTubeEnv(w_safe=1.0)


def test_reset_options_set_the_targets_and_the_initial_state() -> None:
    """``reset(options=...)``: a given target sequence (the last value held) and initial state,
    the same plant as without options for the same seed; bad values are refused by name; the
    batched form takes the same options, for all tubes or one row per tube."""
    env = gym.make(ENV_ID, randomize={"mu": 0.2})
    s0 = [1.3, 0.98, 0.5, -0.1]
    obs, info = env.reset(seed=4, options={"targets": [1.2, 1.4], "state": s0})
    base = env.unwrapped
    np.testing.assert_allclose(base.state, s0)
    np.testing.assert_allclose(obs[:4], s0, rtol=1e-6)
    assert obs[4] == np.float32(1.2) and info["target"] == 1.2
    assert info["tracking_error"] == pytest.approx(1.3 - 1.2)
    assert info["strain_energy"] == pytest.approx(base.params.material.energy(1.3, 0.98))
    mu = base.params.material.shear_modulus_pa
    targets = [env.step(np.array([0.0], dtype=np.float32))[4]["target"] for _ in range(5)]
    assert targets == [1.4] * 5
    env.reset(seed=4)
    assert base.params.material.shear_modulus_pa == mu  # the same draws as with options
    np.testing.assert_allclose(base.state, [1.0, 1.0, 0.0, 0.0])
    for options, name in [
        ({"target": [1.2]}, "unknown keys ['target']"),
        ({"targets": []}, "1 to 301"),
        ({"targets": [1.2, np.nan]}, "finite"),
        ({"targets": np.ones(400)}, "1 to 301"),
        ({"state": [1.0, 1.0, 0.0]}, "lam_t, lam_z"),
        ({"state": [6.0, 1.0, 0.0, 0.0]}, "(0.2, 5.0)"),
        ({"state": [1.0, 1.0, np.inf, 0.0]}, "finite"),
    ]:
        with pytest.raises(ValueError, match=re.escape(name)):
            env.reset(options=options)
    vec = SoftTubeVectorEnv(num_envs=3)
    obs, info = vec.reset(seed=0, options={"state": s0, "targets": [[1.1], [1.2], [1.3]]})
    np.testing.assert_allclose(obs[:, :4], np.tile(s0, (3, 1)), rtol=1e-6)
    np.testing.assert_allclose(info["target"], [1.1, 1.2, 1.3])
    single = SoftTubeEnv()
    o1, i1 = single.reset(seed=1, options={"state": s0, "targets": [1.2]})
    o2, i2 = SoftTubeVectorEnv(num_envs=1).reset(seed=1, options={"state": s0, "targets": [1.2]})
    np.testing.assert_array_equal(o1, o2[0])
    for key, value in i1.items():
        np.testing.assert_allclose(i2[key][0], value, err_msg=key)
    with pytest.raises(ValueError, match="one row per tube"):
        vec.reset(options={"state": np.ones((2, 4))})
    with pytest.raises(ValueError, match="disagrees with episode_s"):
        SoftTubeVectorEnv(num_envs=2, max_episode_steps=50, episode_s=1.0)
    assert SoftTubeVectorEnv(num_envs=2, max_episode_steps=50).config.episode_s == 0.5


@pytest.mark.parametrize("shielded", [False, True])
def test_checkers_pass(shielded: bool) -> None:
    env = SoftTubeEnv()
    if shielded:
        env = MaterialSafetyShield(env)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)


def test_seeding_is_deterministic_and_env_pickles() -> None:
    a, b = gym.make(ENV_ID), gym.make(ENV_ID)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(20):
        ra = a.step(np.array([0.3], np.float32))
        rb = b.step(np.array([0.3], np.float32))
        np.testing.assert_array_equal(ra[0], rb[0])
    c = pickle.loads(pickle.dumps(MaterialSafetyShield(SoftTubeEnv())))
    c.reset(seed=1)
    _, _, _, _, info = c.step(np.array([1.0], np.float32))
    assert "shield" in info


def test_info_fields_and_pressure_mapping() -> None:
    env = SoftTubeEnv()
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["pressure"] == 8000.0 and info["pressure_command"] == 8000.0
    assert set(info) >= {"cost", "h", "strain_energy", "pressure", "target"}
    assert r <= 0
    _, _, _, _, info = env.step(np.array([-5.0], np.float32))  # finite: clipped
    assert info["pressure"] == -2000.0


@pytest.mark.parametrize("bad", [np.array([np.nan]), np.array([np.inf]), np.zeros(2), "x"])
def test_bad_actions_raise(bad) -> None:
    env = SoftTubeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"material": "rubber"}, "material"),
        ({"control_period_s": 0.01234}, "control_period_s"),
        ({"target_range": (2.0, 1.0)}, "target_range"),
        ({"pressure_range_pa": (0.0, float("nan"))}, "pressure_range_pa"),
        ({"randomize": {"mu": 1.5}}, "randomize"),
        ({"randomize": {"rho": 0.1}}, "randomize"),
        ({"obs_noise_std": -1.0}, "obs_noise_std"),
        ({"damping_pa_s": -1.0}, "damping_pa_s"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_bad_kwargs_raise(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        gym.make(ENV_ID, **kwargs)


def test_unshielded_max_pressure_leaves_safe_set() -> None:
    _, cost, _ = _run(gym.make(ENV_ID), lambda k, r: np.array([1.0], np.float32), 200)
    assert cost > 0


POLICIES = {
    "max_pressure": lambda k, r: np.array([1.0], np.float32),
    "bang_bang": lambda k, r: np.array([1.0 if (k // 25) % 2 == 0 else -1.0], np.float32),
    "random": lambda k, r: r.uniform(-1, 1, size=1).astype(np.float32),
}


@pytest.mark.parametrize("name", list(POLICIES))
def test_shield_keeps_cost_zero(name: str) -> None:
    env = MaterialSafetyShield(gym.make(ENV_ID))
    physics_steps, cost, _ = _run(env, POLICIES[name], 1000)
    assert physics_steps >= 100_000
    assert cost == 0.0


def test_shield_info_and_paper_form_option() -> None:
    env = MaterialSafetyShield(gym.make(ENV_ID), form="paper", sampled_data=False)
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([1.0], np.float32))
    sh = info["shield"]
    assert sh["intervened"] and sh["u_nom"] == 8000.0 and sh["u_safe"] < 8000.0
    assert {"h_min", "status", "slack", "intervention"} <= set(sh)


def test_refuses_never_feasible_bounds() -> None:
    with pytest.raises(ValueError, match="never be feasible"):
        MaterialSafetyShield(gym.make(ENV_ID), input_bounds=(5000.0, 8000.0))


def test_render_rgb_array() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0


def _single_reference(num: int, seed: int, actions: np.ndarray, shielded: bool, **kwargs):
    envs = [gym.make(ENV_ID, **kwargs) for _ in range(num)]
    if shielded:
        envs = [MaterialSafetyShield(e) for e in envs]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    done = np.zeros(num, bool)
    out = [obs]
    rews = []
    for a in actions:
        step_obs, step_rew = [], []
        for i, e in enumerate(envs):
            if done[i]:  # NEXT_STEP autoreset
                o, _ = e.reset()
                r, done[i] = 0.0, False
            else:
                o, r, te, tr, _ = e.step(a[i])
                done[i] = te or tr
            step_obs.append(o)
            step_rew.append(r)
        out.append(np.stack(step_obs))
        rews.append(step_rew)
    return np.stack(out), np.array(rews)


VARIANTS = {
    "default": {},
    "noise_penalty_randomised": {
        "obs_noise_std": 0.01,
        "action_rate_penalty": 0.2,
        "randomize": {"mu": 0.2, "eta": 0.3},
    },
    # the benchmark's tasks (soft_tube_gym.tasks): measured, delayed observations, factor
    # ranges, moving references and previews, the same in both forms
    **{name: dict(t.kwargs) for name, t in soft_tube_gym.TASKS.items() if t.kwargs},
}


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("shielded", [False, True])
def test_batched_equals_single(shielded: bool, variant: str) -> None:
    kwargs = VARIANTS[variant]
    num, seed = 4, 11
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(330, num, 1)).astype(np.float32)
    vec = gym.make_vec(ENV_ID, num_envs=num, vectorization_mode="vector_entry_point", **kwargs)
    if shielded:
        vec = VectorMaterialSafetyShield(vec)
    obs = [vec.reset(seed=seed)[0]]
    rews = []
    for a in actions:
        o, r, _, _, _ = vec.step(a)
        obs.append(o)
        rews.append(r)
    ref_obs, ref_rew = _single_reference(num, seed, actions, shielded, **kwargs)
    np.testing.assert_allclose(np.stack(obs), ref_obs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.array(rews), ref_rew, rtol=1e-9, atol=1e-9)


def test_make_vec_64_shielded_steps() -> None:
    vec = VectorMaterialSafetyShield(
        gym.make_vec(ENV_ID, num_envs=64, vectorization_mode="vector_entry_point")
    )
    vec.reset(seed=0)
    total = 0.0
    for _ in range(50):
        _, _, _, _, info = vec.step(np.ones((64, 1), np.float32))
        total += info["cost"].sum()
    assert total == 0.0
    assert info["shield"]["intervened"].all()


def test_sb3_adapter_trains_ppo() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

    from agents import SB3VecEnvAdapter

    vec = VectorMaterialSafetyShield(
        SoftTubeVectorEnv(num_envs=4, autoreset_mode=AutoresetMode.SAME_STEP)
    )
    venv = SB3VecEnvAdapter(vec)
    assert isinstance(venv, VecEnv)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 1)
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnvAdapter(SoftTubeVectorEnv(num_envs=2))


def test_sb3_adapter_infos_equal_a_per_entry_conversion() -> None:
    """step_wait converts each info array to Python values once per step; the infos must be
    what converting entry by entry gives (values and types), across episode ends."""
    from agents import SB3VecEnvAdapter
    from agents.training.vec_env import _PER_ENV_KEYS

    vec = VectorMaterialSafetyShield(
        SoftTubeVectorEnv(num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP, episode_s=0.05)
    )
    venv = SB3VecEnvAdapter(vec)
    venv.reset()
    seen = []
    step = vec.step
    vec.step = lambda a: seen.append(step(a)) or seen[-1]  # type: ignore[method-assign]
    ends = 0
    rng = np.random.default_rng(0)
    for _ in range(12):
        venv.step_async(rng.uniform(-1, 1, (3, 1)).astype(np.float32))
        _, _, dones, infos = venv.step_wait()
        _, _, term, trunc, info = seen[-1]
        for i in range(3):
            src = info["final_info"] if dones[i] else info
            ref = {k: float(src[k][i]) for k in _PER_ENV_KEYS if k in src}
            if "termination_reason" in src and src["_termination_reason"][i]:
                ref["termination_reason"] = src["termination_reason"][i]
            sh = src["shield"]
            ref["shield"] = {k: v[i].item() for k, v in sh.items() if not k.startswith("_")}
            ref["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            got = dict(infos[i])
            if dones[i]:
                np.testing.assert_array_equal(got.pop("terminal_observation"), info["final_obs"][i])
            assert got == ref
            assert [type(v) for v in got["shield"].values()] == [
                type(v) for v in ref["shield"].values()
            ]
        ends += int(dones.sum())
    assert ends >= 6  # the episodes of 5 steps ended, twice for each tube


def test_episode_gif(tmp_path) -> None:
    from PIL import Image

    from soft_tube_gym.envs.render import save_gif

    env = MaterialSafetyShield(gym.make(ENV_ID, render_mode="rgb_array"))
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(5):
        env.step(np.array([1.0], np.float32))
        frames.append(env.render())
    path = tmp_path / "episode.gif"
    save_gif(frames, str(path))
    with Image.open(path) as im:
        assert im.n_frames == 6


def test_termination_penalty_makes_bursting_not_pay() -> None:
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    steps = 0
    while steps < 300:
        _, r, term, trunc, info = env.step(np.array([1.0], np.float32))
        steps += 1
        if term:
            break
    assert term and "termination_reason" in info
    assert r <= -(300 - steps)


def test_parallel_batch_kernels_equal_serial() -> None:
    """The multi-threaded batch kernels (used from PARALLEL_MIN_ROWS rows) give the serial
    kernels' numbers exactly."""

    from shields import kernels as SK
    from soft_tube_gym.physics import kernels as PK
    from soft_tube_gym.physics.params import TubeParams

    rng = np.random.default_rng(3)
    n = PK.PARALLEL_MIN_ROWS + 37
    S = np.column_stack(
        [
            rng.uniform(1.0, 1.6, n),
            rng.uniform(0.9, 1.05, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, n),
        ]
    )
    U = rng.uniform(-2000, 8000, n)
    P = np.tile(TubeParams().packed(), (n, 1))
    P[:, PK.P_ETA] *= rng.uniform(0.5, 1.5, n)
    B = MaterialSafetyShield(SoftTubeEnv()).barriers[0].packed()[None, :]
    bounds = SK.bounds_record(-2000.0, 8000.0, 1e-4, True)
    outs = []
    pk, sk = PK.chain(P), SK.chain(P)
    for hold, shielded in (
        (pk.hold_batch, sk.shielded_hold_batch),
        (pk.hold_batch_parallel, sk.shielded_hold_batch_parallel),
    ):
        s_plain, plain = np.empty_like(S), np.empty(n, dtype=PK.HOLD_DTYPE)
        hold(P, S, U, 1e-4, 100, 7900.0, s_plain, plain)
        s_shield, shield = np.empty_like(S), np.empty(n, dtype=SK.BATCH_DTYPE)
        shielded(P, P[:1], B, S, U, bounds, 100, 7900.0, s_shield, shield)
        outs.append((s_plain, plain, s_shield, shield))
    for serial, par in zip(*outs, strict=True):
        np.testing.assert_array_equal(serial, par)
    assert np.any(outs[0][3]["intervened"])  # the shield acted
    for serial, parallel in (
        (pk.hold_batch, pk.hold_batch_parallel),
        (sk.shielded_hold_batch, sk.shielded_hold_batch_parallel),
        (PK.hold_batch, PK.hold_batch_parallel),
    ):  # one loop body, compiled twice (kernels.batched)
        assert serial.py_func.__code__ is parallel.py_func.__code__
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")


def test_matched_model_shield_under_randomised_plants() -> None:
    """With per-episode randomised mu and eta, a shield told to use the plant's parameters
    (model_params="plant") keeps cost at zero; the single and batched wrappers agree."""
    kwargs = {"randomize": {"mu": 0.2, "eta": 0.5}}
    env = MaterialSafetyShield(gym.make(ENV_ID, **kwargs), model_params="plant")
    _, cost, episodes = _run(env, POLICIES["max_pressure"], 1500)
    assert episodes >= 5 and cost == 0.0
    vec = VectorMaterialSafetyShield(
        gym.make_vec(ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", **kwargs),
        model_params="plant",
    )
    vec.reset(seed=0)
    total = 0.0
    for _ in range(600):
        _, _, _, _, info = vec.step(np.ones((8, 1), np.float32))
        total += info["cost"].sum()
    assert total == 0.0
    with pytest.raises(ValueError, match="model_params"):
        MaterialSafetyShield(gym.make(ENV_ID), model_params="nominal")


def test_make_without_importing_the_package_first() -> None:
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, sys\n"
        "assert 'soft_tube_gym' not in sys.modules\n"
        "env = gym.make('soft_tube_gym:soft_tube_gym/SoftTube-v0')\n"
        "print(env.spec.id, env.unwrapped.max_episode_steps)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["soft_tube_gym/SoftTube-v0", "300"]


def test_robust_modulus_margin_keeps_a_stiffer_plant_safe() -> None:
    """A plant 20 % stiffer than the shield's model leaves the safe set under the nominal
    shield; the robust option (modulus_uncertainty=0.2) keeps it inside."""
    from soft_tube_gym.physics.params import CALIBRATED_MU_PA, TubeParams

    stiff = {"material_params": {"mu_pa": 1.2 * CALIBRATED_MU_PA}}
    nominal = MaterialSafetyShield(gym.make(ENV_ID, **stiff), model_params=TubeParams())
    _, cost_nominal, _ = _run(nominal, POLICIES["max_pressure"], 300)
    robust = MaterialSafetyShield(
        gym.make(ENV_ID, **stiff), model_params=TubeParams(), modulus_uncertainty=0.2
    )
    _, cost_robust, _ = _run(robust, POLICIES["max_pressure"], 300)
    assert cost_nominal > 0 and cost_robust == 0.0
    with pytest.raises(ValueError, match="modulus_uncertainty"):
        MaterialSafetyShield(gym.make(ENV_ID), modulus_uncertainty=1.5)
