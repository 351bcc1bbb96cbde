"""The scheduled action (agents/training/scheduled.py): the agent sets the PID's gain and
lookahead and corrects its output; and the PID law's per-tube gain and fractional lookahead
(agents/controllers/baselines.py)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import batched_observations, single_with_autoreset
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.controllers.baselines import PIDPolicy
from agents.training.factory import make_vec_env
from agents.training.scheduled import (
    DEFAULT_KP_SPAN,
    ScheduledPID,
    VectorScheduledPID,
    schedule,
)
from shields.wrapper import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.envs.vector import SoftTubeVectorEnv

#: moving targets with a preview of 6, 60 control steps per episode
TASK = {"episode_s": 0.6, "reference": "moving", "preview_steps": 6}
GAINS = {"kp": 2e4, "ki": 3e4, "kd": 100.0}


def _pid(lookahead: int = 3, preview_start: int = 9, **kw) -> PIDPolicy:
    cfg = SoftTubeConfig(**TASK)
    gains = {**GAINS, **kw}
    return PIDPolicy(cfg.params, **gains, pressure_range=cfg.pressure_range_pa,
                     lookahead=lookahead, preview_start=preview_start)  # fmt: skip


def _env(shield: bool = True) -> gym.Env:
    env = gym.make("soft_tube_gym/SoftTube-v0", **TASK)
    return MaterialSafetyShield(env) if shield else env


def test_a_zero_action_is_the_tuned_pid_exactly() -> None:
    """With a zero action the wrapped env sees the PID's own actions, bit for bit, through
    an episode (the integral and derivative terms and the lookahead included)."""
    wrapped, bare = ScheduledPID(_env(), pid=_pid()), _env()
    pid = _pid()
    ow, _ = wrapped.reset(seed=4)
    ob, _ = bare.reset(seed=4)
    for _ in range(60):
        ow, rw, tw, uw, iw = wrapped.step(np.zeros(3, np.float32))
        ob, rb, tb, ub, ib = bare.step(pid(ob))
        np.testing.assert_array_equal(ow, ob)
        assert (rw, tw, uw) == (rb, tb, ub)
        assert iw["pressure_command"] == ib["pressure_command"]
        if tw or uw:
            break
    assert wrapped.action_space == gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)


def test_whole_step_lookaheads_and_gains_are_the_pid_with_those_gains() -> None:
    """An action whose gain is ``kp * span**a0`` and whose lookahead is a whole number of
    steps drives the env exactly as a PID built with that gain and lookahead does, and the
    residual adds ``scale * a2`` on the action scale."""
    scale = 0.2
    for a0, look in ((0.5, 0), (-1.0, 6), (1.0, 3)):
        a1 = (look - 3) / 6  # lookahead 3 + a1 * 6 (each a1 exact in float32)
        for a2 in (0.0, -0.75):
            wrapped = ScheduledPID(_env(shield=False), scale, _pid())
            bare = _env(shield=False)
            other = _pid(lookahead=look, kp=GAINS["kp"] * DEFAULT_KP_SPAN**a0)
            ow, _ = wrapped.reset(seed=5)
            ob, _ = bare.reset(seed=5)
            for _ in range(40):
                ow, *_ = wrapped.step(np.array([a0, a1, a2], np.float32))
                summed = np.clip(other.step64(ob) + scale * a2, -1, 1).astype(np.float32)
                ob, *_ = bare.step(summed)
                np.testing.assert_allclose(ow, ob, rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 6.0), min_size=1, max_size=4),
    st.integers(0, 2**31 - 1),
    st.sampled_from([9, 10]),
)
def test_a_fractional_lookahead_interpolates_the_previewed_targets(looks, seed, first) -> None:
    """Between whole steps the feedforward's target is the linear interpolation of the two
    previewed targets (computed here entry by entry), the preview starting at entry 9, or 10
    with a valve (whose chamber pressure, entry 9, is no target): the PID's output equals a
    PID with no lookahead shown that interpolated target as its current one (the error term
    keeps the real one)."""
    rng = np.random.default_rng(seed)
    n = len(looks)
    obs = rng.uniform(1.0, 2.0, size=(n, first + 6))
    obs[:, 2] = rng.normal(0, 0.5, n)
    if first == 10:
        obs[:, 9] = -50.0  # a chamber pressure: read as a target, the feedforward would show it
    pid = _pid(ki=0.0, preview_start=first)
    got = pid.batch(obs, np.zeros(n), np.ones(n), np.array(looks))
    targets = [[row[4], *row[first:]] for row in obs]  # lookahead 0 .. 6
    for i, k in enumerate(looks):
        lo = math.floor(k)
        hi = min(lo + 1, 6)
        ahead = (1 - (k - lo)) * targets[i][lo] + (k - lo) * targets[i][hi]
        u_ff = np.interp(ahead, pid.inverse.lam_t, pid.inverse.pressure_pa)
        u = u_ff + GAINS["kp"] * (obs[i, 4] - obs[i, 0]) - GAINS["kd"] * obs[i, 2]
        u = min(max(u, pid.lo), pid.hi)
        expect = 2 * (u - pid.lo) / (pid.hi - pid.lo) - 1
        assert got[i, 0] == pytest.approx(expect, abs=1e-12)


def test_the_schedule_spans_the_gain_and_the_preview() -> None:
    a = np.array([[-1.0, -1.0, 0], [0.0, 0.0, 0], [1.0, 1.0, 0], [0.5, 0.1, 0]])
    kp_scale, look = schedule(a, _pid(lookahead=3), 6, 4.0)
    np.testing.assert_allclose(kp_scale, [0.25, 1.0, 4.0, 2.0])
    np.testing.assert_allclose(look, [0.0, 3.0, 6.0, 3.6])


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_batched_equals_single_across_episode_ends(mode: AutoresetMode) -> None:
    """VectorScheduledPID on 3 tubes gives each tube what ScheduledPID gives it alone,
    through several automatic resets (150 steps are 2.5 episodes; the integral gain makes a
    missed reset of a tube's PID visible)."""
    n, steps = 3, 150
    venv = VectorScheduledPID(
        SoftTubeVectorEnv(num_envs=n, autoreset_mode=mode, **TASK), 0.3, _pid()
    )
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, size=(steps, n, 3)).astype(np.float32)
    got = batched_observations(venv, [20, 21, 22], actions)
    for i in range(n):
        env = ScheduledPID(_env(shield=False), 0.3, _pid())
        expect = single_with_autoreset(env, 20 + i, actions[:, i], mode)
        np.testing.assert_allclose(got[:, i], expect, rtol=0, atol=1e-6)


def test_bad_actions_and_spans_are_refused_by_name() -> None:
    env = ScheduledPID(_env(), pid=_pid())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(3))
    env.reset(seed=0)
    for bad in (np.array([np.nan, 0, 0]), np.zeros(1), np.array([0, np.inf, 0])):
        with pytest.raises(ValueError, match="scheduled action must be 3 finite"):
            env.step(bad)
    for span in (1.0, 0.5, 200.0, math.nan, True, "4"):
        with pytest.raises(ValueError, match="kp_span must be a number in"):
            ScheduledPID(_env(), pid=_pid(), kp_span=span)
    with pytest.raises(ValueError, match="scheduled needs residual_scale"):
        make_vec_env(2, True, TASK, scheduled=True)
    venv = VectorScheduledPID(SoftTubeVectorEnv(num_envs=2, **TASK), pid=_pid())
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"of shape \(2, 3\), got"):
        venv.step(np.zeros((3, 2)))  # transposed: refused, not read in the wrong order
    valve = gym.make("soft_tube_gym/SoftTube-v0", valve=True, preview_steps=4)
    with pytest.raises(ValueError, match="reads the preview from entry 9, the environment's"):
        ScheduledPID(valve, pid=_pid())
    from agents.evaluation import benchmark as B
    from agents.training.scheduled import action_wrapper

    with pytest.raises(ValueError, match="unknown action 'relative'"):
        action_wrapper("relative", 0.1)
    setup = B.TaskSetup.of("SoftTubeTracking-v0")
    with pytest.raises(ValueError, match="needs residual: the PID whose gains it sets"):
        B.train_agent(setup, "ppo", 0, 64, 1, scheduled=True)


def test_the_default_pid_of_a_valve_task_reads_its_preview() -> None:
    """The tuned PID that ScheduledPID builds by default for a task with a valve reads the
    preview from entry 10 (entry 9 is the chamber pressure): its law with a lookahead of 2
    steps is that of a PID built with lookahead 2 on that preview."""
    cfg = SoftTubeConfig(valve=True, preview_steps=4)
    env = ScheduledPID(gym.make("soft_tube_gym/SoftTube-v0", valve=True, preview_steps=4))
    assert env.pid.preview_start == cfg.preview_start == 10
    obs, _ = env.reset(seed=1)
    obs = np.asarray(obs, np.float64)[None, :]
    ahead = env.pid.batch(obs, np.zeros(1), np.ones(1), np.array([2.0]))
    pid = env.pid
    plain = PIDPolicy(cfg.params, pid.kp, pid.ki, pid.kd, cfg.pressure_range_pa,
                      cfg.control_period_s, lookahead=2, preview_start=10)  # fmt: skip
    np.testing.assert_array_equal(ahead, plain.batch(obs, np.zeros(1)))


def test_make_vec_env_puts_the_schedule_outside_the_shield() -> None:
    venv = make_vec_env(2, True, TASK, residual_scale=0.1, residual_pid=_pid(), scheduled=True)
    layer = venv.venv.venv  # StatefulVecMonitor -> SB3VecEnvAdapter -> VectorScheduledPID
    assert isinstance(layer, VectorScheduledPID) and layer.scale == 0.1
    assert isinstance(layer.env, VectorMaterialSafetyShield)
    assert venv.action_space.shape == (3,)
    venv.close()


@pytest.mark.long
def test_the_gain_oracles_grid_points_are_constant_scheduled_actions(monkeypatch) -> None:
    """agents.evaluation.gain_oracle on 2 held-out episodes of SoftTubeTracking-v0 with a
    2 x 2 grid: each episode's RMSE at its chosen grid point equals the held-out evaluation
    (one shielded tube at a time, agents.evaluation.evaluate) of the scheduled agent holding
    that point as a constant action; the tuned point is the benchmark's PID."""
    from agents.evaluation import benchmark as B
    from agents.evaluation import gain_oracle as G
    from agents.evaluation.evaluate import HELDOUT_SEED, evaluate

    monkeypatch.setattr(G, "KP_FACTORS", (1.0, 2.0))
    monkeypatch.setattr(G, "LOOKAHEADS", (0, 5))
    out = G.gain_oracle("SoftTubeTracking-v0", episodes=2)
    setup = B.TaskSetup.of("SoftTubeTracking-v0")
    gains = out["gains"]
    preview = setup.config.preview_steps
    assert out["pid_retuned"] == pytest.approx(
        B.batch_score(setup, B.retuned_pid(setup, gains), 2, HELDOUT_SEED), rel=1e-12
    )
    for i, ep in enumerate(out["per_episode"]):
        point = ep["hindsight"]
        a0 = math.log(point["kp_factor"]) / math.log(DEFAULT_KP_SPAN)  # 0 or 0.5
        a1 = (point["lookahead"] - gains["lookahead"]) / preview
        action = np.array([a0, a1, 0.0], np.float32)
        m, _ = evaluate(
            lambda obs, action=action: action, True, episodes=1, env_kwargs=setup.kwargs,
            seed=HELDOUT_SEED + i, reach=setup.reach,
            policy_wrapper=lambda env: ScheduledPID(env, pid=B.retuned_pid(setup, gains)),
        )  # fmt: skip
        assert m.reachable_rmse == pytest.approx(ep["hindsight_rmse"], rel=1e-5)
    assert out["hindsight_gap_closed"] is None  # 2 episodes: not the benchmark's rows


def test_the_recorded_pid_is_the_benchmark_rows_controller() -> None:
    """recorded_pid(task) has the gains of the task's PID row in benchmark.json and reads the
    task's preview (a valve task's from entry 10); an unrecorded task is refused by name."""
    import json

    from agents.evaluation import benchmark as B

    doc = json.loads(B.RECORDED.read_text())
    for task in ("SoftTubeTracking-v0", "soft_tube_gym/SoftTubePneumatic-v0"):
        name = task.removeprefix("soft_tube_gym/")
        gains = doc["tasks"][name]["rows"]["pid_retuned"]["gains"]
        pid = B.recorded_pid(task)
        assert (pid.kp, pid.ki, pid.kd, pid.lookahead) == (
            gains["kp"],
            gains["ki"],
            gains["kd"],
            gains["lookahead"],
        )
        assert pid.preview_start == B.TaskSetup.of(name).config.preview_start
    with pytest.raises(ValueError, match="has no task 'SoftTubeNone-v0'; it has"):
        B.recorded_pid("SoftTubeNone-v0")
