"""The residual action (agents/training/residual.py) and the evaluation's steady-state and chatter
metrics (agents/evaluation/evaluate.py)."""

from __future__ import annotations

import json
import math
import shutil

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import batched_observations, single_with_autoreset
from gymnasium.vector import AutoresetMode

import agents.training.run as train
from agents.controllers.baselines import MaxPressurePolicy, PIDPolicy
from agents.controllers.tune_pid import tuned_pid
from agents.evaluation.evaluate import HELDOUT_SEED, SETTLE_S, evaluate
from agents.training.factory import make_vec_env
from agents.training.residual import ResidualPID, VectorResidualPID
from agents.training.saved import load_agent
from shields.wrapper import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.envs.vector import SoftTubeVectorEnv

SHORT = {"episode_s": 0.6}  # 60 control steps: several episodes end in a short test


def _env(shield: bool = True, **kw) -> gym.Env:
    env = gym.make("soft_tube_gym/SoftTube-v0", **{**SHORT, **kw})
    return MaterialSafetyShield(env) if shield else env


def _zero(obs: np.ndarray) -> np.ndarray:
    return np.zeros(1, dtype=np.float32)


def test_a_zero_residual_is_the_tuned_pid_exactly() -> None:
    """The wrapper adds nothing of its own: with a zero correction, every metric of the
    held-out evaluation is the PID's (to the last bit)."""
    pid = tuned_pid(SoftTubeConfig())
    m_pid, t_pid = evaluate(pid, True, episodes=3, reset_policy=pid.reset)
    m_res, t_res = evaluate(_zero, True, episodes=3, policy_wrapper=ResidualPID)
    assert m_res.as_dict() == m_pid.as_dict()
    assert t_res.u_nom == t_pid.u_nom and t_res.lam_t == t_pid.lam_t


def test_the_wrapper_only_adds_the_bounded_correction() -> None:
    """Driven by random corrections, the wrapped env's observations, rewards and infos equal
    the bare (shielded) env's driven by ``clip(pid(obs) + scale * a)`` computed here, and the
    pressure received is within ``scale`` half-ranges of the PID's."""
    scale = 0.3
    wrapped, bare = ResidualPID(_env(), scale), _env()
    pid = tuned_pid(SoftTubeConfig(**SHORT))
    rng = np.random.default_rng(0)
    obs_w, _ = wrapped.reset(seed=3)
    obs_b, _ = bare.reset(seed=3)
    pid.reset()
    half = 0.5 * (8000.0 - (-2000.0))
    for _ in range(60):
        a = rng.uniform(-1.5, 1.5, size=1).astype(np.float32)  # out of range: clipped
        base = pid.step64(obs_b)
        residual = scale * np.clip(a.astype(np.float64), -1, 1)
        summed = np.clip(base + residual, -1, 1).astype(np.float32)
        ow, rw, tw, uw, iw = wrapped.step(a)
        ob, rb, tb, ub, ib = bare.step(summed)
        np.testing.assert_array_equal(ow, ob)
        assert (rw, tw, uw) == (rb, tb, ub)
        assert iw.keys() == ib.keys() and iw["pressure_command"] == ib["pressure_command"]
        u_pid = -2000.0 + (float(base[0]) + 1.0) * half
        assert abs(iw["pressure_command"] - u_pid) <= scale * half * (1 + 1e-6)
        obs_b = ob
        if tb or ub:
            break
    assert wrapped.action_space == gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_batched_equals_single_across_episode_ends(mode: AutoresetMode) -> None:
    """VectorResidualPID on 3 tubes gives each tube what ResidualPID gives it alone, through
    several automatic resets (each tube's PID integral restarts with its episode; an integral
    gain makes that visible; 150 steps are 2.5 episodes)."""
    n, steps = 3, 150
    gains = {"kp": 4e4, "ki": 3e4, "kd": 100.0}
    cfg = SoftTubeConfig(**SHORT)

    def pid() -> PIDPolicy:
        return PIDPolicy(cfg.params, **gains, pressure_range=cfg.pressure_range_pa)

    # the bare tube: the shield's batched and single loops agree to round-off only, which the
    # PID's feedback would mix into what this test checks
    venv = VectorResidualPID(
        SoftTubeVectorEnv(num_envs=n, autoreset_mode=mode, **SHORT), 0.4, pid()
    )
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(steps, n, 1)).astype(np.float32)
    got = batched_observations(venv, [10, 11, 12], actions)
    for i in range(n):
        env = ResidualPID(_env(shield=False), 0.4, pid())
        expect = single_with_autoreset(env, 10 + i, actions[:, i], mode)
        np.testing.assert_allclose(got[:, i], expect, rtol=0, atol=1e-6)


def test_bad_actions_and_scales_are_refused_by_name() -> None:
    env = ResidualPID(_env())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1))
    env.reset(seed=0)
    for bad in (np.array([np.nan]), np.zeros(2), np.array([np.inf])):
        with pytest.raises(ValueError, match="residual action must be 1 finite"):
            env.step(bad)
    for scale in (0.0, -0.1, 2.5, math.nan, True, "0.1"):
        with pytest.raises(ValueError, match="scale must be a number in"):
            ResidualPID(_env(), scale)
    venv = SoftTubeVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
    with pytest.raises(ValueError, match="SAME_STEP or NEXT_STEP"):
        VectorResidualPID(venv)


def test_make_vec_env_puts_the_residual_outside_the_shield() -> None:
    venv = make_vec_env(2, True, SHORT, residual_scale=0.1)
    layer = venv.venv.venv  # StatefulVecMonitor -> SB3VecEnvAdapter -> VectorResidualPID
    assert isinstance(layer, VectorResidualPID) and layer.scale == 0.1
    assert isinstance(layer.env, VectorMaterialSafetyShield)


def _run(tmp_path, **cfg) -> dict:
    cfg_file = tmp_path / "cfg.yml"
    base = {
        "total_steps": 128,
        "n_envs": 2,
        "eval_episodes": 2,
        "hyperparams": {"n_steps": 32, "batch_size": 32},
    }
    cfg_file.write_text(yaml.safe_dump({**base, **cfg}))
    out = tmp_path / "run"
    assert train.main(["--config", str(cfg_file), "--out", str(out), "--no-progress"]) == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.long
def test_a_residual_run_trains_and_is_evaluated_through_the_pid(tmp_path, capsys) -> None:
    """train.py with action: residual evaluates the agent through the PID: a tiny correction
    (0.001 of the half-range, 5 Pa) stays within a hair of the PID, which an absolute agent
    trained as briefly is nowhere near; agents.training.saved loads its models with the run's action
    (a lone model.zip, with no run folder, is taken as absolute, with a warning)."""
    metrics = _run(tmp_path, action="residual", residual_scale=0.001, compare_unshielded=True)
    agent, pid = metrics["PPO shielded"], metrics["PID + feedforward, shielded"]
    assert agent["unsafe_physics_steps"] == 0
    assert agent["reachable_rmse"] == pytest.approx(pid["reachable_rmse"], rel=1e-3)
    assert agent["steady_state_error"] == pytest.approx(pid["steady_state_error"], abs=1e-3)
    assert metrics["PPO unshielded"]["unsafe_physics_steps"] > 0  # the PID leaves the safe set
    tuned = tuned_pid(SoftTubeConfig())
    pid_2, _ = evaluate(tuned, True, episodes=2, reset_policy=tuned.reset)
    for zip_file in ("model.zip", "unshielded/model.zip"):
        agent = load_agent(tmp_path / "run" / zip_file)
        assert (agent.algo, agent.action, agent.residual_scale) == ("ppo", "residual", 0.001)
        assert agent.wrapper is not None and "action residual, scale 0.001" in agent.name
        m, _ = evaluate(agent.policy, True, episodes=2, policy_wrapper=agent.wrapper)
        assert m.reachable_rmse == pytest.approx(pid_2.reachable_rmse, rel=2e-3)
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(tmp_path / "run" / "model.zip", lone / "model.zip")
    agent = load_agent(lone / "model.zip")
    assert agent.action == "absolute" and agent.wrapper is None
    assert "no config.yaml beside or above" in capsys.readouterr().err


@pytest.mark.long
def test_a_scheduled_run_is_evaluated_and_loaded_through_the_scheduled_pid(tmp_path) -> None:
    """train.py with action: scheduled on a task with a preview: the run's model, loaded by
    agents.training.saved with the run's action, acts through ScheduledPID (a 3-entry action),
    and its held-out evaluation reproduces the run's metrics."""
    from agents.training.scheduled import ScheduledPID

    env = {"reference": "moving", "preview_steps": 4}
    metrics = _run(tmp_path, action="scheduled", residual_scale=0.1, env=env)
    agent = load_agent(tmp_path / "run" / "model.zip")
    assert (agent.action, agent.residual_scale) == ("scheduled", 0.1)
    assert "action scheduled, scale 0.1" in agent.name
    wrapped = agent.wrapper(MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0", **env)))
    assert isinstance(wrapped, ScheduledPID) and wrapped.action_space.shape == (3,)
    m, _ = evaluate(agent.policy, True, episodes=2, env_kwargs=env, policy_wrapper=agent.wrapper)
    assert m.reachable_rmse == pytest.approx(metrics["PPO shielded"]["reachable_rmse"], rel=1e-9)
    assert metrics["PPO shielded"]["unsafe_physics_steps"] == 0


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({"action": "relative"}, ["action must be one of", "'residual'"]),
        ({"residual_scale": 0.1}, ["residual_scale applies to action: residual or scheduled"]),
        ({"action": "residual", "residual_scale": 3.0}, ["residual_scale must be a number in"]),
        (
            {"action": "residual", "algo": "sac", "store_executed_action": True},
            ["store_executed_action", "do not combine"],
        ),
        (
            {"action": "scheduled", "algo": "td3", "store_executed_action": True},
            ["store_executed_action", "action: scheduled", "do not combine"],
        ),
        ({"action": "scheduled", "kp_span": 0.5}, ["kp_span must be a number in (1, 100]"]),
        ({"action": "residual", "kp_span": 2.0}, ["kp_span applies to action: scheduled only"]),
    ],
)
def test_bad_action_settings_are_one_line_before_anything_is_written(
    tmp_path, capsys, extra: dict, words: list
) -> None:
    cfg_file = tmp_path / "cfg.yml"
    cfg_file.write_text(yaml.safe_dump({"total_steps": 64, **extra}))
    out = tmp_path / "run"
    assert train.main(["--config", str(cfg_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("train.py: error:") and err.count("\n") == 1, err
    for word in words:
        assert word in err, (word, err)
    assert not out.exists()


def _reference_metrics(policy, episodes: int, settle_s: float) -> tuple[float, float]:
    """Steady-state error and pressure TV by a second bookkeeping: whole episodes recorded
    first, then the settled steps found from the recorded times of the target changes."""
    env = _env(shield=False)
    lam_reach = evaluate(policy, False, episodes=1, env_kwargs=SHORT)[1].max_safe_stretch
    errs, tvs = [], []
    for ep in range(episodes):
        env.reset(seed=HELDOUT_SEED + ep)
        rec = []
        while True:
            _, _, term, trunc, info = env.step(policy(None))
            rec.append(
                (info["time"], info["target"], info["tracking_error"], info["pressure_command"])
            )
            if term or trunc:
                break
        t, tgt, e, u = (np.array(c) for c in zip(*rec, strict=True))
        changes = [0.0] + [t[k] for k in range(1, len(t)) if tgt[k] != tgt[k - 1]]
        last_change = np.array([max(c for c in changes if c <= tk + 1e-12) for tk in t])
        settled = t - last_change >= settle_s - 1e-9
        reach = tgt + e - np.minimum(tgt, lam_reach)
        errs.extend(np.abs(reach[settled]))
        tvs.append(np.sum(np.abs(np.diff(u))) / t[-1])
    return float(np.mean(errs)), float(np.mean(tvs))


def test_steady_state_error_and_chatter_against_a_second_bookkeeping() -> None:
    """A bang-bang policy (full range every step) chatters at 10 kPa per 10 ms; a constant
    one does not chatter at all; both metrics agree with an independent count."""
    flip = {"a": 1.0}

    def bang_bang(obs) -> np.ndarray:
        flip["a"] = -flip["a"]
        return np.array([flip["a"]], dtype=np.float32)

    m, _ = evaluate(bang_bang, False, episodes=2, env_kwargs=SHORT)
    # 59 changes of 10 kPa in a 0.6 s episode
    assert m.pressure_tv_pa_s == pytest.approx(59 * 10_000.0 / 0.6, rel=1e-9)
    flip["a"] = 1.0
    ss, tv = _reference_metrics(bang_bang, 2, SETTLE_S)
    assert m.steady_state_error == pytest.approx(ss, rel=1e-9) and tv == pytest.approx(
        m.pressure_tv_pa_s, rel=1e-9
    )
    m_max, _ = evaluate(MaxPressurePolicy(), False, episodes=2, env_kwargs=SHORT)
    assert m_max.pressure_tv_pa_s == 0.0
    for settle in (0.0, 0.1):
        got, _ = evaluate(MaxPressurePolicy(), False, episodes=2, env_kwargs=SHORT, settle_s=settle)
        ss, _ = _reference_metrics(MaxPressurePolicy(), 2, settle)
        assert got.steady_state_error == pytest.approx(ss, rel=1e-9)
    never, _ = evaluate(MaxPressurePolicy(), False, episodes=1, env_kwargs=SHORT, settle_s=5.0)
    assert never.steady_state_error is None  # null in metrics.json, which stays valid JSON
    for bad in (-1.0, math.inf, "0.3"):
        with pytest.raises(ValueError, match="settle_s must be"):
            evaluate(MaxPressurePolicy(), False, episodes=1, settle_s=bad)


def test_the_pid_settles_and_the_first_steps_after_a_change_are_not_steady_state() -> None:
    """The tuned PID's settled error is small against its RMSE, which the first steps after
    each target change dominate."""
    pid = tuned_pid(SoftTubeConfig())
    m, _ = evaluate(pid, True, episodes=5, reset_policy=pid.reset)
    assert m.steady_state_error < 0.05 * m.reachable_rmse
    m0, _ = evaluate(pid, True, episodes=5, reset_policy=pid.reset, settle_s=0.0)
    assert m0.steady_state_error > 5 * m.steady_state_error


def test_the_error_split_adds_up_to_the_evaluations_rmse(tmp_path) -> None:
    """agents.evaluation.diagnose's bins hold every control step once: their shares add up to 1,
    their
    squared errors to the reachable RMSE that agents.evaluation.evaluate reports, and step 0 is
    counted
    once per target change of the episodes' own target sequences."""
    from agents.evaluation import diagnose

    pid = tuned_pid(SoftTubeConfig())
    split = diagnose.decompose(pid, pid.reset, 3)
    bins, rmse = split["bins"], split["reachable_rmse"]
    m, _ = evaluate(pid, True, episodes=3, reset_policy=pid.reset)
    assert rmse == pytest.approx(m.reachable_rmse, rel=1e-12)
    assert sum(b["share"] for b in bins.values()) == pytest.approx(1.0, abs=1e-12)
    assert sum(b["steps"] for b in bins.values()) == m.control_steps
    env = gym.make("soft_tube_gym/SoftTube-v0")
    changes = 0
    for ep in range(3):
        env.reset(seed=HELDOUT_SEED + ep)
        t = env.unwrapped._targets[
            : env.unwrapped.max_episode_steps + 1
        ]  # reset's, then each step's
        changes += sum(a != b for a, b in zip(t[:-1], t[1:], strict=True))
    assert changes > 3 and bins["0"]["steps"] == changes
    assert 0 <= bins["1-4"]["limited"] <= 1
    out = tmp_path / "d.json"
    assert diagnose.main(["--episodes", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["episodes"] == 1 and set(doc["rows"]) == {"PID + feedforward"}


def test_the_bias_split_of_a_task_matches_the_evaluations_trace() -> None:
    """On a benchmark task, agents.evaluation.diagnose uses each episode's own plant's reach:
    its RMSE is evaluate's with the task's reach, and its bias share is the episode's mean
    error squared over its mean squared error, computed here from evaluate's trace."""
    from agents.evaluation import diagnose
    from agents.evaluation.benchmark import TaskSetup, retuned_pid

    setup = TaskSetup.of("SoftTubeUnknownPlant-v0")
    pid = retuned_pid(setup, {"kp": 1e4, "ki": 0.0, "kd": 0.0, "lookahead": 0})
    split = diagnose.decompose(pid, pid.reset, 1, env_kwargs=setup.kwargs, reach=setup.reach)
    m, trace = evaluate(
        pid, True, episodes=1, env_kwargs=setup.kwargs, reset_policy=pid.reset, reach=setup.reach
    )
    e = np.array(trace.lam_t) - np.minimum(trace.target, trace.max_safe_stretch)
    assert split["reachable_rmse"] == pytest.approx(m.reachable_rmse, rel=1e-12)
    assert split["tracking_rmse"] == pytest.approx(m.tracking_rmse, rel=1e-12)
    assert split["reachable_rmse"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
    assert split["bias_share"] == pytest.approx(e.mean() ** 2 / np.mean(e**2), rel=1e-9)
    assert 0.0 < split["bias_share"] < 1.0
    beyond = np.array(trace.target) > trace.max_safe_stretch
    assert 0 < split["clamped_steps"] == beyond.sum() < len(e)
    assert split["clamped_share"] == pytest.approx(np.sum(e[beyond] ** 2) / np.sum(e**2), rel=1e-9)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--task", "Nope"], "--task: unknown task 'Nope'"),
        (["--reference"], "--reference, --information and --train need --task"),
        (["--information"], "--reference, --information and --train need --task"),
        (["--task", "SoftTubeTracking-v0", "--steps", "0"], "--steps must be >= 1"),
        (["--task", "SoftTubeTracking-v0", "--model", __file__], "with --task use --train"),
    ],
)
def test_diagnose_refuses_bad_arguments_before_any_work(argv, says, capsys) -> None:
    from agents.evaluation import diagnose

    with pytest.raises(SystemExit) as exc:
        diagnose.main(argv)
    assert exc.value.code == 2 and says in capsys.readouterr().err


def test_an_undefined_steady_state_error_is_null_and_said(tmp_path, capsys) -> None:
    """Episodes shorter than SETTLE_S: the metric is null in metrics.json (valid JSON) and the
    run says why."""
    text_metrics = _run(tmp_path, env={"episode_s": 0.25}, compare_unshielded=False)
    assert all(m["steady_state_error"] is None for m in text_metrics.values())
    raw = (tmp_path / "run" / "metrics.json").read_text()
    json.loads(raw, parse_constant=lambda c: pytest.fail(f"{c} in metrics.json"))
    assert "steady-state error undefined" in capsys.readouterr().out


def test_diagnose_information_adds_the_nmpcs_with_one_privilege_each() -> None:
    """--information: beside the PID, the NMPC with the true plant and the measured state and
    the one with the nominal model and the true state, each bound to the env at every reset."""
    from conftest import require_extra

    from agents.evaluation import diagnose

    require_extra("casadi", "mpc")
    policies = diagnose.task_policies("SoftTubeTracking-v0", False, None, 1, 0, information=True)
    assert len(policies) == 1 + len(diagnose.INFORMATION)
    for name, (true_state, true_plant) in diagnose.INFORMATION.items():
        nmpc, reset, wrapper, on_reset = policies[name]
        assert nmpc.true_state is true_state and (nmpc.model is None) is true_plant
        assert on_reset == nmpc.bind and reset is None and wrapper is None
