"""The two-critic constrained baselines (agents.training.cost_critic): the cost GAE against
SB3's own, the multiplier's Adam against PyTorch's, the PID Lagrangian against a reference
written from the paper, the bootstrap of truncated episodes, the cost critic's fit, saving and
train.py's ``ppo-lag-critic`` and ``ppo-pid-lag``."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest
import torch
import yaml
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import configure

import agents.training.run as train
from agents.training.config import ConfigError, parse_args
from agents.training.cost_critic import (
    PPOLagrangianCostCritic,
    PPOPIDLagrangian,
    adam_step,
    combined_advantage,
    cost_gae,
    pid_state,
    pid_step,
)
from agents.training.factory import check_hyperparams, load_hyperparams, load_model, make_vec_env
from agents.training.lagrangian import CostPenalty

TINY = {"n_steps": 32, "batch_size": 32, "n_epochs": 1}
SHORT = {"episode_s": 0.1}  # 10 control steps: episodes end inside every rollout
TWO_CRITIC = {"ppo-lag-critic": PPOLagrangianCostCritic, "ppo-pid-lag": PPOPIDLagrangian}


def _sb3_gae(costs, values, starts, last_values, last_dones, gamma, lam):
    """SB3's RolloutBuffer on the costs as rewards: the reference."""
    steps, n = costs.shape
    buf = RolloutBuffer(
        steps,
        spaces.Box(-1, 1, (1,)),
        spaces.Box(-1, 1, (1,)),
        "cpu",
        gamma=gamma,
        gae_lambda=lam,
        n_envs=n,
    )
    buf.rewards[:] = costs
    buf.values[:] = values
    buf.episode_starts[:] = starts
    buf.compute_returns_and_advantage(torch.as_tensor(last_values), last_dones)
    return buf.advantages, buf.returns


def test_cost_gae_equals_sb3_rollout_buffer() -> None:
    """Random costs, values and episode boundaries: the same advantages and returns as SB3's
    RolloutBuffer given the costs as rewards (float32 there, hence the tolerance)."""
    rng = np.random.default_rng(0)
    steps, n = 40, 3
    costs = rng.integers(0, 2, (steps, n)).astype(np.float64)
    values = rng.normal(0, 3, (steps, n))
    starts = (rng.random((steps, n)) < 0.1).astype(np.float64)
    last_v, last_d = rng.normal(0, 3, n), np.array([True, False, False])
    adv, ret = cost_gae(costs, values, starts, last_v, last_d, 0.98, 0.95)
    ref_adv, ref_ret = _sb3_gae(costs, values, starts, last_v, last_d, 0.98, 0.95)
    assert starts.sum() > 5 and np.abs(adv).max() > 1  # boundaries and signal to check
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-4)


def test_combined_advantage_is_omnisafes() -> None:
    """lambda = 0: the standardised reward advantage; large lambda: minus the centred cost
    advantage; in between the documented mix."""
    rng = np.random.default_rng(1)
    a_r, a_c = rng.normal(2, 5, 500), rng.normal(1, 3, 500)
    at0 = combined_advantage(a_r, a_c, 0.0)
    assert abs(at0.mean()) < 1e-12 and at0.std() == pytest.approx(1.0)
    np.testing.assert_allclose(combined_advantage(a_r, a_c, 1e9), -(a_c - a_c.mean()), atol=1e-6)
    std_r = (a_r - a_r.mean()) / a_r.std()
    np.testing.assert_allclose(
        combined_advantage(a_r, a_c, 2.0), (std_r - 2.0 * (a_c - a_c.mean())) / 3.0, atol=1e-7
    )


def test_adam_multiplier_follows_pytorchs_adam_with_projection() -> None:
    """lambda's path under adam_step equals torch.optim.Adam on the loss -lambda (J_C - d)
    with the clamp at 0 (OmniSafe's Lagrange), including the stretch it spends at 0."""
    jcs = [30.0, 25.0, 12.0, 40.0] + [0.0] * 15 + [60.0] * 8
    d, lr, init = 20.0, 0.3, 0.001
    lam_ref = torch.tensor(init, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([lam_ref], lr=lr)
    lam, state, path, ref = init, {"m": 0.0, "v": 0.0, "t": 0}, [], []
    for jc in jcs:
        opt.zero_grad()
        (-lam_ref * (jc - d)).backward()
        opt.step()
        lam_ref.data.clamp_(0.0)
        ref.append(lam_ref.item())
        lam = max(0.0, lam - adam_step(state, -(jc - d), lr))
        path.append(lam)
    np.testing.assert_allclose(path, ref, rtol=1e-12, atol=1e-14)
    assert min(ref) == 0.0 and max(ref) > 0.5 and ref[-1] > 0  # projection, rise, recovery


class _PaperPID:
    """Stooke, Achiam, Abbeel (2020), Algorithm 2, with EMA-smoothed error and cost and a
    delayed derivative, written independently with a deque."""

    def __init__(self, kp, ki, kd, delay, ap, ad, i0):
        self.kp, self.ki, self.kd, self.ap, self.ad = kp, ki, kd, ap, ad
        self.i, self.p, self.c = i0, 0.0, 0.0
        self.hist = deque([0.0], maxlen=delay)

    def __call__(self, jc, d):
        err = jc - d
        self.i = max(0.0, self.i + self.ki * err)
        self.p = self.ap * self.p + (1 - self.ap) * err
        self.c = self.ad * self.c + (1 - self.ad) * jc
        deriv = max(0.0, self.c - self.hist[0])
        self.hist.append(self.c)
        return max(0.0, self.kp * self.p + self.i + self.kd * deriv)


def test_pid_lagrangian_matches_the_paper_reference() -> None:
    rng = np.random.default_rng(2)
    jcs = np.concatenate([rng.uniform(20, 60, 15), rng.uniform(0, 5, 30), rng.uniform(5, 30, 15)])
    gains = (0.5, 0.05, 0.3, 4, 0.8, 0.7)
    ref, state = _PaperPID(*gains, 0.01), pid_state(0.01)
    got = [pid_step(state, jc, 10.0, *gains) for jc in jcs]
    want = [ref(jc, 10.0) for jc in jcs]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    assert len(state["cost_ds"]) == 4  # the delay line keeps d_delay entries


def test_pid_terms_each_do_what_the_paper_says() -> None:
    """ki alone is the projected integral of the error; kp alone follows the smoothed error;
    kd alone reacts to a rising cost and not to a falling one."""
    jcs = [12.0, 15.0, 3.0, 0.0, 0.0, 9.0]
    s, lam = pid_state(0.0), []
    for jc in jcs:
        lam.append(pid_step(s, jc, 5.0, 0.0, 0.1, 0.0, 1, 0.0, 0.0))
    integral, want = 0.0, []
    for jc in jcs:
        integral = max(0.0, integral + 0.1 * (jc - 5.0))
        want.append(integral)
    np.testing.assert_allclose(lam, want)
    s = pid_state()
    assert [pid_step(s, jc, 5.0, 2.0, 0.0, 0.0, 1, 0.0, 0.0) for jc in jcs] == pytest.approx(
        [max(0.0, 2.0 * (jc - 5.0)) for jc in jcs]
    )
    s = pid_state()
    rising = [pid_step(s, jc, 100.0, 0.0, 0.0, 1.0, 1, 0.0, 0.0) for jc in (1.0, 4.0, 9.0)]
    falling = [pid_step(s, jc, 100.0, 0.0, 0.0, 1.0, 1, 0.0, 0.0) for jc in (5.0, 2.0)]
    assert rising == pytest.approx([1.0, 3.0, 5.0]) and falling == [0.0, 0.0]


def _model(algo: str, n_envs: int = 2, env_kwargs=SHORT, **kw):
    model = TWO_CRITIC[algo](
        "MlpPolicy", make_vec_env(n_envs, False, env_kwargs), seed=0, device="cpu", **TINY, **kw
    )
    model.set_logger(configure(None, []))
    return model


def test_truncated_episodes_bootstrap_the_cost_with_the_critic(monkeypatch) -> None:
    """After a rollout (10-step episodes, truncated by the time limit), the advantage PPO
    gets is OmniSafe's mix of SB3's reward GAE and a cost GAE whose truncated steps carry
    c_T + gamma V_C(s_T). V_C is replaced by a known function of the observation, and the
    reference cost GAE is SB3's RolloutBuffer."""
    model = _model("ppo-lag-critic", lagrange_init=0.7)
    model.cost_values = lambda obs: np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)[:, 0]
    seen = {}
    original = model._cost_advantage

    def capture(buf, costs, truncations):
        seen.update(adv_r=buf.advantages.copy(), costs=costs.copy(), truncations=truncations)
        seen.update(obs=buf.observations.copy(), starts=buf.episode_starts.copy())
        original(buf, costs, truncations)

    monkeypatch.setattr(model, "_cost_advantage", capture)
    model._setup_learn(10_000, None)
    from stable_baselines3.common.callbacks import CallbackList

    cb = CallbackList([])
    cb.init_callback(model)
    assert model.collect_rollouts(model.env, cb, model.rollout_buffer, model.n_steps)
    truncs = seen["truncations"]
    assert len(truncs) == 6  # 2 tubes x 3 episodes ended in 32 steps
    for t, i, _ in truncs:
        assert t + 1 >= model.n_steps or seen["starts"][t + 1, i] == 1.0
    costs = seen["costs"].copy()
    for t, i, o in truncs:
        costs[t, i] += model.gamma * float(np.ravel(o)[0])
    values = seen["obs"][:, :, 0].astype(np.float64)
    last = np.asarray(model._last_obs)[:, 0]
    ref_adv, _ = _sb3_gae(
        costs,
        values,
        seen["starts"],
        last,
        model._last_episode_starts,
        model.gamma,
        model.gae_lambda,
    )
    want = combined_advantage(seen["adv_r"], ref_adv, model.lagrange_multiplier)
    np.testing.assert_allclose(model.rollout_buffer.advantages, want, rtol=1e-4, atol=1e-4)
    assert seen["costs"].sum() >= 0 and model.lagrange_multiplier != 0.7  # one step was taken


def test_cost_critic_fits_its_returns() -> None:
    """Fitting V_C to a batch of returns (here a smooth function of the observation) cuts the
    squared error by far."""
    model = _model("ppo-pid-lag", n_envs=1)
    model.n_epochs = 30
    rng = np.random.default_rng(3)
    obs = rng.uniform(-1, 1, (512, *model.observation_space.shape)).astype(np.float32)
    target = (5 * obs[:, 0] + 3 * obs[:, 1] ** 2).astype(np.float32)
    before = np.mean((model.cost_values(obs) - target) ** 2)
    model._cost_batch = (obs, target)
    model._fit_cost_critic()
    after = np.mean((model.cost_values(obs) - target) ** 2)
    assert after < 0.2 * before, (before, after)
    assert model._cost_batch is None


@pytest.mark.parametrize("algo", sorted(TWO_CRITIC))
def test_training_raises_the_multiplier_and_saving_keeps_everything(algo, tmp_path) -> None:
    """At cost limit 0 on the bare tube the multiplier rises; a saved model comes back with
    the cost critic, its optimiser, the multiplier and the multiplier's state."""
    model = _model(algo, n_envs=2, env_kwargs=None, cost_limit=0.0)
    model.learn(128)
    assert model.lagrange_multiplier > 0.001
    model.save(tmp_path / "m.zip")
    again = load_model(algo, tmp_path / "m.zip", env=make_vec_env(2, False))
    assert again.lagrange_multiplier == model.lagrange_multiplier
    assert again.lagrange_state == model.lagrange_state and again.lagrange_state != {}
    for key, v in model.cost_critic.state_dict().items():
        torch.testing.assert_close(again.cost_critic.state_dict()[key], v, rtol=0, atol=0)
    opt = again.cost_critic_optimizer.state_dict()["state"]
    assert opt and all(int(s["step"]) == 4 for s in opt.values())  # 4 rollouts x 1 batch
    assert again.normalize_advantage is False


def test_bad_arguments_are_named() -> None:
    env = make_vec_env(1, False)
    for cls, kw, msg in [
        (PPOLagrangianCostCritic, {"lagrange_lr": 0.0}, "lagrange_lr must be a finite number > 0"),
        (PPOPIDLagrangian, {"pid_kp": -1.0}, "pid_kp must be a finite number >= 0"),
        (PPOPIDLagrangian, {"pid_d_delay": 0}, "pid_d_delay must be an integer >= 1"),
        (PPOPIDLagrangian, {"pid_delta_p_ema_alpha": 1.0}, r"must be in \[0, 1\)"),
        (PPOPIDLagrangian, {"normalize_advantage": True}, "normalize_advantage must be false"),
        (PPOLagrangianCostCritic, {"cost_limit": float("nan")}, "cost_limit must be a finite"),
    ]:
        with pytest.raises(ValueError, match=msg):
            cls("MlpPolicy", env, **kw)


def test_config_and_hyperparams_of_the_new_algorithms() -> None:
    for algo in TWO_CRITIC:
        cfg = parse_args(["--algo", algo, "--cost-limit", "4"])
        assert cfg.shield is False and cfg.cost_limit == 4.0
        with pytest.raises(ConfigError, match=f"{algo} constrains the bare tube's cost"):
            parse_args(["--algo", algo, "--shield"])
        check_hyperparams(algo, load_hyperparams(algo))
    with pytest.raises(ValueError, match="pid_kp.*applies to ppo-pid-lag only"):
        check_hyperparams("ppo-lag-critic", {"pid_kp": 0.1})
    with pytest.raises(ValueError, match="lagrange_lr.*applies to ppo-lag and ppo-lag-critic"):
        check_hyperparams("ppo", {"lagrange_lr": 0.1})
    with pytest.raises(ValueError, match="hyperparams.pid_d_delay must be an integer >= 1"):
        check_hyperparams("ppo-pid-lag", {"pid_d_delay": 2.5})
    assert load_hyperparams("ppo-pid-lag")["n_steps"] == load_hyperparams("ppo")["n_steps"]


@pytest.mark.parametrize("algo", sorted(TWO_CRITIC))
def test_train_py_runs_and_reports_the_constraint(algo, tmp_path, capsys) -> None:
    out, conf = tmp_path / "run", tmp_path / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": algo,
                "cost_limit": 2.0,
                "total_steps": 128,
                "n_envs": 2,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": TINY,
                "env": SHORT,
            }
        )
    )
    assert train.main(["--config", str(conf), "--out", str(out)]) == 0
    from agents.training.factory import LABELS

    m = json.loads((out / "metrics.json").read_text())[f"{LABELS[algo]} unshielded"]
    model = load_model(algo, out / "model.zip")
    assert m["cost_limit"] == 2.0 and m["final_multiplier"] == model.lagrange_multiplier
    assert f"multiplier {model.lagrange_multiplier:.3f}" in capsys.readouterr().out
    tb = list((out / "tb").rglob("events.out.tfevents.*"))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for f in tb:
        acc = EventAccumulator(str(f))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    assert {"lagrangian/multiplier", "lagrangian/ep_cost", "train/cost_value_loss"} <= tags


@pytest.mark.long
def test_resumed_pid_lagrangian_run_equals_an_uninterrupted_one(tmp_path) -> None:
    """A checkpoint carries the cost critic, its optimiser and the PID state: the resumed run
    ends bit for bit where the uninterrupted one does."""
    conf = tmp_path / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": "ppo-pid-lag",
                "total_steps": 256,
                "n_envs": 2,
                "checkpoint_freq": 128,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": TINY,
                "env": SHORT,
            }
        )
    )
    full, part, resumed = tmp_path / "full", tmp_path / "part", tmp_path / "resumed"
    assert train.main(["--config", str(conf), "--out", str(full)]) == 0
    assert train.main(["--config", str(conf), "--out", str(part)]) == 0
    ckpt = part / "checkpoints" / "step_000000128.zip"
    resumed.mkdir()
    assert train.main(["--config", str(conf), "--out", str(resumed), "--resume", str(ckpt)]) == 0
    a, b = (load_model("ppo-pid-lag", d / "model.zip") for d in (full, resumed))
    assert a.lagrange_state == b.lagrange_state and a.lagrange_multiplier == b.lagrange_multiplier
    for mod in ("policy", "cost_critic"):
        sa, sb = getattr(a, mod).state_dict(), getattr(b, mod).state_dict()
        for key in sa:
            torch.testing.assert_close(sa[key], sb[key], rtol=0, atol=0)


def test_cost_penalty_records_only_while_asked() -> None:
    env = CostPenalty(make_vec_env(2, False, SHORT))
    env.reset()
    env.step(np.ones((2, 1), np.float32))
    assert env.step_costs is None
    env.start_recording()
    for _ in range(12):
        env.step(np.ones((2, 1), np.float32))
    costs, truncations = env.stop_recording()
    assert costs.shape == (12, 2) and [(t, i) for t, i, _ in truncations] == [(8, 0), (8, 1)]
    assert env.step_costs is None and costs.sum() > 0


def test_the_last_line_judges_the_constrained_cost_and_says_over_how_many_episodes(
    tmp_path, capsys
) -> None:
    """With cost_key unsafe_physics_steps the verdict used to compare the control-step cost
    (info['cost']) with the limit, and always said 'last 100' episodes: a README-only review
    saw '(met)' for a constraint about 97 times over."""
    out, conf = tmp_path / "run", tmp_path / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": "ppo-lag",
                "cost_limit": 100.0,
                "total_steps": 128,
                "n_envs": 2,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": {**TINY, "cost_key": "unsafe_physics_steps"},
                "env": SHORT,
            }
        )
    )
    assert train.main(["--config", str(conf), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())["PPO-Lagrangian unshielded"]
    model = load_model("ppo-lag", out / "model.zip")
    history = json.loads((out / "history.json").read_text())
    n = len(history["episode_costs"])
    assert m["cost_key"] == "unsafe_physics_steps" and m["train_last_episodes"] == n < 100
    assert m["train_last_episode_cost_mean"] == pytest.approx(np.mean(model.recent_episode_costs))
    assert m["train_last_episode_cost_mean"] > 5 * np.mean(history["episode_costs"])
    assert m["eval_constrained_cost_mean"] == m["unsafe_physics_steps"] / m["episodes"]
    met = "met" if m["train_last_episode_cost_mean"] <= 100 else "NOT met"
    words = f"episode cost (info['unsafe_physics_steps'] summed) of the last {n} training episodes"
    assert words in printed and f"against the limit 100 ({met})" in printed


def test_the_verdict_says_when_evaluation_episodes_ended_early() -> None:
    lag = {
        "cost_limit": 5.0,
        "train_last_episode_cost_mean": 3.0,
        "train_last_episodes": 40,
        "final_multiplier": 0.25,
        "eval_constrained_cost_mean": 53.0,
        "control_steps": 75,
        "episodes": 1,
    }
    line = train.constraint_verdict("X", lag, 300)
    assert "last 40 training episodes 3.00 against the limit 5 (met)" in line
    assert "in evaluation 53.00" in line and "ended early: 75 of 300 control steps" in line
    assert "ended early" not in train.constraint_verdict("X", {**lag, "control_steps": 300}, 300)


def test_loading_with_the_wrong_algorithm_names_the_way_out(tmp_path) -> None:
    model = _model("ppo-pid-lag")
    model.save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="was it saved by another algorithm.*config.yaml"):
        load_model("ppo", tmp_path / "m.zip")


def test_cost_table_shows_the_constrained_runs_beside_the_shielded_agent() -> None:
    from agents.evaluation.experiments import render_cost_table

    rows = {
        "PPO shielded": {
            "mean_return": [-40.0, -42.0],
            "mean_episode_cost": [0.0, 0.0],
            "mean_episode_length": [300.0, 300.0],
        },
        "PPO unshielded": {"mean_return": [-30.0]},
        "PPO-PID-Lagrangian unshielded [cost limit 0]": {
            "train_last_episode_cost_mean": [2.0, 4.0],
            "eval_constrained_cost_mean": [1.0, 1.0],
            "mean_return": [-50.0, -52.0],
            "mean_episode_length": [300.0, 290.0],
            "final_multiplier": [1.5, 2.5],
        },
    }
    lines = render_cost_table(rows).splitlines()
    assert len(lines) == 4 and lines[2].startswith("| PPO shielded | - | 0.0 ± 0.0 | -41.0")
    assert lines[3] == (
        "| PPO-PID-Lagrangian unshielded [cost limit 0] | 3.0 ± 1.4 | 1.0 ± 0.0 | -51.0 ± 1.4 "
        "| 295 ± 7 | 2.000 ± 0.707 |"
    )
    assert render_cost_table({"PPO shielded": rows["PPO shielded"]}) == ""
