"""The plant estimate and the adaptive PID (agents/controllers/adaptive.py): the estimate
against each episode's drawn plant, the single and batched wrappers against each other, the
adaptive PID against the PID it schedules, and the benchmark's batched score against the
plain evaluation."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import batched_observations, single_with_autoreset
from gymnasium.vector import AutoresetMode

from agents.controllers.adaptive import (
    SCHEDULE_GRID,
    AdaptivePID,
    GainSchedule,
    PlantEstimate,
    PlantEstimator,
    VectorPlantEstimate,
    tune_schedule,
)
from agents.controllers.baselines import PIDPolicy
from shields.wrapper import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.envs.vector import SoftTubeVectorEnv

#: a plant drawn over wide ranges, on moving targets (the estimate needs the tube to move)
PLANTS = {"randomize": {"mu": 0.3, "eta": (0.3, 3.0), "thickness": 0.15}, "reference": "moving"}
GAINS = {"kp": 2e4, "ki": 3e4, "kd": 100.0}


def _pid(cfg: SoftTubeConfig) -> PIDPolicy:
    return PIDPolicy(cfg.params, **GAINS, pressure_range=cfg.pressure_range_pa,
                     preview_start=cfg.preview_start)  # fmt: skip


def _true_factors(env: gym.Env) -> np.ndarray:
    """The episode's drawn plant as the estimate's factors: ``t mu / (t0 mu0)`` and
    ``t eta / (t0 eta0)``, read from the environment (what the estimate never sees)."""
    base = env.unwrapped
    p, nom = base.params, base.nominal_params
    t = p.geometry.wall_thickness_m / nom.geometry.wall_thickness_m
    return np.array(
        [t * p.material.mu_pa / nom.material.mu_pa, t * p.damping_pa_s / nom.damping_pa_s]
    )


def _estimate_after(kwargs: dict, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The estimate after ``steps`` control steps of the PID under the shield, and the truth."""
    env = PlantEstimate(MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **kwargs)))
    pid = _pid(env.unwrapped.config)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs, *_ = env.step(pid(obs[:-2]))
    return np.exp(obs[-2:].astype(np.float64)), _true_factors(env)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_estimate_finds_the_drawn_plant_from_exact_measurements(seed: int) -> None:
    """Without noise and delay, after 1 s the estimate is each episode's drawn stiffness and
    damping factors (modulus x[0.7, 1.3], damping x[0.3, 3], wall +-15 %) to 3 %: what is
    left is the inertia and the thickness's effect on the mean radius, which the model
    leaves out. The plants drawn are far from nominal, so a stuck estimate fails."""
    got, true = _estimate_after(PLANTS, seed, 100)
    assert np.all(np.abs(got / true - 1) < 0.03), (got, true)
    assert np.any(np.abs(true - 1) > 0.1)


@pytest.mark.parametrize("delay", [1, 3])
def test_the_estimate_aligns_late_noisy_measurements_with_their_pressures(delay: int) -> None:
    """With the benchmark's noise (0.005 on the stretches) and a delay of 1 or 3 control
    steps, the estimate after a 3 s episode is within 2 % of the plant (measured: 1.2 % at
    worst over 5 seeds). Stretches paired with the pressures of one step off (the delay not
    accounted for) miss by 3 to 10 % on these seeds, 9 to 28 % with three."""
    kwargs = {**PLANTS, "obs_noise_std": 0.005, "obs_delay_steps": delay}
    for seed in (3, 4):
        got, true = _estimate_after(kwargs, seed, 299)
        assert np.all(np.abs(got / true - 1) < 0.02), (seed, got, true)


def test_with_a_valve_the_estimate_reads_the_measured_chamber_pressure() -> None:
    """SoftTubePneumatic-v0: the pressure is the chamber's, measured three control steps late
    (observation entry 9, as late as the stretches) with doubled stretch noise; the estimate
    after an episode is within 5 % of the plant (samples at the control steps stand for the
    chamber's path between them, which biases the damping a little low; measured 0.5 % and
    1.9 % on these seeds)."""
    from soft_tube_gym.tasks import task_kwargs

    kwargs = task_kwargs("SoftTubePneumatic-v0")
    for seed in (0, 1):
        got, true = _estimate_after(kwargs, seed, 299)
        assert np.all(np.abs(got / true - 1) < 0.05), (seed, got, true)
        assert np.any(np.abs(true - 1) > 0.1)


def test_the_estimate_starts_at_the_nominal_plant_and_stays_there_until_a_window_is_in() -> None:
    """Before the first window of measurements (10 control steps plus the delay), the
    estimate is the prior's: the nominal plant, ``ln a = ln b = 0``."""
    kwargs = {**PLANTS, "obs_delay_steps": 2}
    env = PlantEstimate(MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **kwargs)))
    obs, _ = env.reset(seed=0)
    seen = [obs[-2:]]
    for _ in range(11):
        obs, *_ = env.step(np.array([0.5], np.float32))
        seen.append(obs[-2:])
    assert np.all(np.array(seen[:12]) == 0.0)
    obs, *_ = env.step(np.array([0.5], np.float32))
    assert np.any(obs[-2:] != 0.0)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_the_batched_estimate_is_the_single_one_through_autoresets(mode: AutoresetMode) -> None:
    """Three tubes batched give, step for step and through their episodes' ends, the
    observations (estimate included) of three single wrapped environments seeded alike."""
    kwargs = {**PLANTS, "episode_s": 0.25, "obs_noise_std": 0.005, "obs_delay_steps": 1}
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(60, 3, 1)).astype(np.float32)
    venv = VectorPlantEstimate(
        VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=3, autoreset_mode=mode, **kwargs))
    )
    got = batched_observations(venv, [10, 11, 12], actions)
    for i in range(3):
        single = PlantEstimate(
            MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **kwargs))
        )
        expect = single_with_autoreset(single, 10 + i, actions[:, i], mode)
        np.testing.assert_allclose(got[:, i], expect, rtol=0, atol=1e-6)


def test_an_episodes_final_observation_carries_its_own_estimate() -> None:
    """SAME_STEP: ``info["final_obs"]`` of an ended tube is the single wrapped environment's
    last observation, the estimate of the episode that ended included; the new episode's
    observation ends with the nominal plant's."""
    kwargs = {**PLANTS, "episode_s": 0.3, "obs_noise_std": 0.005, "obs_delay_steps": 1}
    venv = VectorPlantEstimate(VectorMaterialSafetyShield(
        SoftTubeVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    ))  # fmt: skip
    venv.reset(seed=[0, 1])
    singles = [
        PlantEstimate(MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **kwargs)))
        for _ in range(2)
    ]
    for i, env in enumerate(singles):
        env.reset(seed=i)
    for _ in range(30):
        obs, _, term, trunc, info = venv.step(np.full((2, 1), 0.6, np.float32))
        last = [env.step(np.array([0.6], np.float32))[0] for env in singles]
    assert np.all(term | trunc)
    for i in range(2):
        assert info["final_obs"][i].shape == venv.single_observation_space.shape
        np.testing.assert_allclose(info["final_obs"][i], last[i], rtol=0, atol=1e-6)
        assert np.all(np.abs(info["final_obs"][i][-2:]) > 0.01)
    assert np.all(obs[:, -2:] == 0.0)


def test_a_zero_schedule_is_the_retuned_pid_exactly() -> None:
    """``GainSchedule()`` makes the adaptive PID the PID it schedules, bit for bit, over an
    episode on a drawn plant; a schedule that reads the estimate does not."""
    kwargs = {**PLANTS, "obs_noise_std": 0.005, "obs_delay_steps": 1, "episode_s": 1.0}
    cfg = SoftTubeConfig(**kwargs)
    for schedule, same in ((GainSchedule(), True), (GainSchedule(0.0, 1.0), False)):
        env = PlantEstimate(MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **kwargs)))
        adaptive, pid = AdaptivePID(_pid(cfg), schedule), _pid(cfg)
        obs, _ = env.reset(seed=7)
        differ = False
        for _ in range(100):
            a, b = adaptive(obs), pid(obs[:-2])
            differ |= bool(np.any(a != b))
            obs, *_ = env.step(a)
        assert differ != same


def test_the_gain_schedule_is_a_clipped_power_of_two() -> None:
    """``kp_scale``: ``2 ** clip(c0 + c1 ln b + c2 ln a, -2, 2)``, by hand."""
    s = GainSchedule(0.5, 1.5, -0.5)
    logs = np.array([[0.0, 0.0], [0.2, math.log(2.5)], [0.0, -5.0]])
    expect = [2**0.5, 2 ** (0.5 + 1.5 * math.log(2.5) - 0.1), 2**-2.0]
    np.testing.assert_allclose(s.kp_scale(logs), expect, rtol=1e-12)


def test_the_schedule_search_finds_the_grids_best_point() -> None:
    """tune_schedule scores c0 x c1, then c2 at the best pair, and returns the lowest; the
    retuned PID's point (0, 0, 0) is among those it scores."""
    seen = []

    def score(s: GainSchedule) -> float:
        seen.append(s)
        return (s.c0 - 1.0) ** 2 + (s.c1 - 1.5) ** 2 + (s.c2 + 0.5) ** 2

    best, value, points = tune_schedule(score)
    assert best == GainSchedule(1.0, 1.5, -0.5) and value == 0.0
    assert GainSchedule() in seen and points == len(seen)
    assert points == len(SCHEDULE_GRID["c0"]) * len(SCHEDULE_GRID["c1"]) + len(SCHEDULE_GRID["c2"])


def test_the_batched_adaptive_score_is_the_plain_evaluation() -> None:
    """The benchmark's schedule search scores the adaptive PID on a batch of tubes
    (VectorPlantEstimate); the same controller through agents.evaluation.evaluate, one
    episode at a time with PlantEstimate, gives the same RMSE against the reachable target."""
    from agents.evaluation import benchmark as B
    from agents.evaluation.evaluate import TUNING_SEED, evaluate

    setup = B.TaskSetup.of("SoftTubeTracking-v0")
    cfg = setup.config
    pid = PIDPolicy(cfg.params, 2e4, 1e4, 100.0, lookahead=5)
    schedule = GainSchedule(1.0, 1.5)
    fast = B.batch_score(setup, pid, 3, TUNING_SEED, schedule=schedule)
    policy = AdaptivePID(pid, schedule)
    plain, _ = evaluate(
        policy, True, episodes=3, seed=TUNING_SEED, env_kwargs=setup.kwargs,
        reset_policy=policy.reset, reach=setup.reach, policy_wrapper=PlantEstimate,
    )  # fmt: skip
    assert fast == pytest.approx(plain.reachable_rmse, rel=1e-9)
    assert fast != pytest.approx(B.batch_score(setup, pid, 3, TUNING_SEED), rel=1e-3)


def test_bad_settings_are_refused_by_name() -> None:
    """Bad settings raise errors that name them."""
    cfg = SoftTubeConfig()
    with pytest.raises(ValueError, match="window"):
        PlantEstimator(1, cfg.params, 0.01, 0, window=0)
    with pytest.raises(ValueError, match="prior"):
        PlantEstimator(1, cfg.params, 0.01, 0, prior=-1.0)
    with pytest.raises(ValueError, match="delay_steps"):
        PlantEstimator(1, cfg.params, 0.01, -1)
    with pytest.raises(ValueError, match="c1"):
        GainSchedule(0.0, math.nan)
    with pytest.raises(TypeError, match="PIDPolicy"):
        AdaptivePID("pid", GainSchedule())  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="SoftTube-v0"):
        PlantEstimate(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="autoreset_mode"):
        VectorPlantEstimate(SoftTubeVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.DISABLED))
    wrapped = PlantEstimate(gym.make("soft_tube_gym/SoftTube-v0"))
    with pytest.raises(ValueError, match="already wrapped in PlantEstimate"):
        PlantEstimate(MaterialSafetyShield(wrapped))
    vec = VectorPlantEstimate(SoftTubeVectorEnv(num_envs=2))
    with pytest.raises(ValueError, match="already wrapped in VectorPlantEstimate"):
        VectorPlantEstimate(vec)
    with pytest.raises(ValueError, match="observation_size"):
        AdaptivePID(_pid(cfg), GainSchedule(), observation_size=3)


def test_the_adaptive_pid_refuses_an_observation_without_the_estimate() -> None:
    """Given the size it expects (as the benchmark's and recorded_adaptive_pid's are), the
    adaptive PID refuses an environment's observation without the estimate, naming the
    wrapper, and a batch given to its single-observation call."""
    cfg = SoftTubeConfig()
    policy = AdaptivePID(_pid(cfg), GainSchedule(), observation_size=11)
    env = gym.make("soft_tube_gym/SoftTube-v0")
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="wrap the environment in PlantEstimate"):
        policy(obs)
    obs, _ = PlantEstimate(env).reset(seed=0)
    assert policy(obs).shape == (1,)
    with pytest.raises(ValueError, match="for a batch call batch"):
        policy(np.stack([obs, obs]))
    with pytest.raises(ValueError, match="a batch, shape"):
        policy.batch(obs, np.zeros(1))


@pytest.mark.long
def test_the_recorded_adaptive_pid_reproduces_its_benchmark_row(tmp_path, monkeypatch) -> None:
    """recorded_adaptive_pid reads the schedule of Tracking's pid_adaptive row in
    docs/results/benchmark.json; run batched on the benchmark's held-out episodes it gives
    the row's RMSE against the reachable target. A record without the row is refused."""
    import json

    from agents.evaluation import benchmark as B
    from agents.evaluation.evaluate import HELDOUT_SEED

    doc = json.loads(B.RECORDED.read_text())
    row = doc["tasks"]["SoftTubeTracking-v0"]["rows"]["pid_adaptive"]
    policy = B.recorded_adaptive_pid("SoftTubeTracking-v0")
    assert policy.schedule == GainSchedule(**row["schedule"]) != GainSchedule()
    setup = B.TaskSetup.of("SoftTubeTracking-v0")
    got = B.batch_score(setup, policy.pid, doc["episodes"], HELDOUT_SEED, schedule=policy.schedule)
    assert got == pytest.approx(row["reachable_rmse"], rel=1e-9)
    del doc["tasks"]["SoftTubeTracking-v0"]["rows"]["pid_adaptive"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc))
    monkeypatch.setattr(B, "RECORDED", old)
    with pytest.raises(ValueError, match="no adaptive PID for 'SoftTubeTracking-v0'"):
        B.recorded_adaptive_pid("SoftTubeTracking-v0")
