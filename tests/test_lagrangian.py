"""PPO-Lagrangian (agents.training.lagrangian): the penalty, the multiplier's rule, train.py's
ppo-lag."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

import agents.training.run as train
from agents.training.callbacks import SafetyMonitor
from agents.training.config import ConfigError, parse_args
from agents.training.factory import check_hyperparams, load_hyperparams, load_model, make_vec_env
from agents.training.lagrangian import CostPenalty, PPOLagrangian

TINY = {"n_steps": 32, "batch_size": 32, "n_epochs": 1}
SHORT = {"episode_s": 0.1}  # 10 control steps: episodes end inside every rollout


def test_penalty_is_the_documented_reward_and_counts_each_episode_cost() -> None:
    """The reward PPO sees is (r - lambda c) / (1 + lambda); the wrapper's episode costs equal
    the info costs summed by hand; the true reward stays in the info."""
    inner = make_vec_env(2, False, SHORT)
    env = CostPenalty(inner)
    env.multiplier = 3.0
    env.seed(0)
    env.reset()
    sums, by_hand = np.zeros(2), []
    rng = np.random.default_rng(0)
    for _ in range(25):
        a = rng.uniform(0.5, 1.0, (2, 1)).astype(np.float32)  # high pressure: violations
        _, penalised, dones, infos = env.step(a)
        for i, info in enumerate(infos):
            r, c = info["unpenalized_reward"], info["cost"]
            assert penalised[i] == pytest.approx((r - 3.0 * c) / 4.0, rel=1e-6)
            sums[i] += c
            if dones[i]:
                by_hand.append(sums[i])
                sums[i] = 0.0
    costs = env.pop_episode_costs()
    assert costs == by_hand and len(costs) == 4 and max(costs) > 0
    assert env.pop_episode_costs() == []


def test_missing_cost_key_is_named() -> None:
    env = CostPenalty(make_vec_env(1, False), cost_key="costs")
    env.reset()
    with pytest.raises(KeyError, match="no 'costs' entry"):
        env.step(np.zeros((1, 1), np.float32))


def test_multiplier_update_rule() -> None:
    """lambda <- max(0, lambda + eta (mean episode cost - d)), kept when no episode ended."""
    model = PPOLagrangian(
        "MlpPolicy", make_vec_env(1, False), cost_limit=5.0, lagrange_lr=0.01, **TINY
    )
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, []))
    assert model.update_multiplier([30.0, 10.0]) == pytest.approx(0.15)  # 0 + 0.01 (20 - 5)
    assert model.update_multiplier([]) == pytest.approx(0.15)
    assert model.update_multiplier([0.0]) == pytest.approx(0.10)  # 0.15 + 0.01 (0 - 5)
    assert model.update_multiplier([0.0, 0.0, 0.0]) == pytest.approx(0.05)
    assert model.update_multiplier([0.0]) == 0.0  # projected onto lambda >= 0
    assert model.update_multiplier([5.0]) == 0.0  # at the budget: no change


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cost_limit": -1.0}, "cost_limit must be a finite number >= 0"),
        ({"cost_limit": float("nan")}, "cost_limit must be a finite number >= 0"),
        ({"lagrange_lr": 0.0}, "lagrange_lr must be a finite number > 0"),
        ({"lagrange_init": -0.5}, "lagrange_init must be a finite number >= 0"),
        ({"cost_key": ""}, "cost_key must be a non-empty string"),
    ],
)
def test_bad_arguments_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PPOLagrangian("MlpPolicy", make_vec_env(1, False), **kwargs)


def test_learning_raises_the_multiplier_and_logs_the_true_return(tmp_path) -> None:
    """Violating episodes raise lambda; SB3's monitor (inside the penalty) and SafetyMonitor
    both record the true return, not the penalised one; save and load keep lambda."""
    env = make_vec_env(2, False, SHORT)
    model = PPOLagrangian(
        "MlpPolicy", env, cost_limit=0.0, lagrange_lr=0.05, seed=0, device="cpu", **TINY
    )
    monitor = SafetyMonitor()
    model.learn(256, callback=monitor)
    assert monitor.history.episode_costs and max(monitor.history.episode_costs) > 0
    assert model.lagrange_multiplier > 0
    assert isinstance(model.get_env(), CostPenalty)
    monitored = [ep["r"] for ep in model.ep_info_buffer]
    recorded = monitor.history.episode_returns[-len(monitored) :]
    np.testing.assert_allclose(sorted(recorded), sorted(monitored), atol=1e-4)
    model.save(tmp_path / "m.zip")
    again = load_model("ppo-lag", tmp_path / "m.zip", env=make_vec_env(2, False, SHORT))
    assert again.lagrange_multiplier == model.lagrange_multiplier
    assert (again.cost_limit, again.lagrange_lr) == (0.0, 0.05)
    assert isinstance(again.get_env(), CostPenalty)


@pytest.mark.long
def test_train_py_ppo_lag_runs_unshielded_with_its_cost_limit(tmp_path, capsys) -> None:
    cfg = parse_args(["--algo", "ppo-lag"])
    assert cfg.shield is False and cfg.cost_limit == 0.0
    assert parse_args(["--algo", "ppo-lag", "--cost-limit", "7"]).cost_limit == 7.0
    assert parse_args([]).shield is True and parse_args([]).cost_limit is None
    for argv, match in (
        (["--algo", "ppo-lag", "--shield"], "ppo-lag constrains the bare tube's cost"),
        (
            ["--cost-limit", "3"],
            "cost_limit applies to ppo-lag, ppo-lag-critic, ppo-pid-lag only, not ppo",
        ),
        (["--algo", "ppo-lag", "--cost-limit", "-2"], "cost_limit must be a finite number"),
    ):
        with pytest.raises(ConfigError, match=match):
            parse_args(argv)
    hp = load_hyperparams("ppo-lag")
    assert hp["lagrange_lr"] == 0.002 and hp["n_steps"] == load_hyperparams("ppo")["n_steps"]
    with pytest.raises(ValueError, match="cost_limit' is the config's top-level cost_limit"):
        check_hyperparams("ppo-lag", {**hp, "cost_limit": 1.0})
    with pytest.raises(ValueError, match="lagrange_lr must be a number > 0"):
        check_hyperparams("ppo-lag", {**hp, "lagrange_lr": -1})

    out = tmp_path / "run"
    conf = tmp_path / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": "ppo-lag",
                "cost_limit": 2.0,
                "total_steps": 128,
                "n_envs": 2,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": {**TINY, "lagrange_lr": 0.05},
                "env": SHORT,
            }
        )
    )
    assert train.main(["--config", str(conf), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert "PPO-Lagrangian unshielded" in metrics and "PPO-Lagrangian shielded" not in metrics
    assert not (out / "unshielded").exists()  # no comparison: it is the unshielded agent
    assert yaml.safe_load((out / "config.yaml").read_text())["compare_unshielded"] is False
    model = load_model("ppo-lag", out / "model.zip")
    assert model.cost_limit == 2.0 and model.lagrange_lr == 0.05
    m = metrics["PPO-Lagrangian unshielded"]
    assert m["intervention_rate"] == 0.0 and m["train_unsafe_physics_steps"] > 0
    history = json.loads((out / "history.json").read_text())
    assert m["cost_limit"] == 2.0 and m["final_multiplier"] == model.lagrange_multiplier
    assert m["train_last_episode_cost_mean"] == pytest.approx(
        np.mean(history["episode_costs"][-100:])
    )
    met = "met" if m["train_last_episode_cost_mean"] <= 2.0 else "NOT met"
    assert f"against the limit 2 ({met}); multiplier {model.lagrange_multiplier:.3f}" in printed
    # asking a finished run for more steps says that it only evaluates again
    assert (
        train.main(["--out", str(out), "--resume", str(out / "model.zip"), "--total-steps", "999"])
        == 0
    )
    assert "--total-steps 999 is not trained" in capsys.readouterr().out


def test_a_bad_cost_key_or_an_intervention_penalty_is_refused_before_anything_is_written(
    tmp_path, capsys
) -> None:
    """A cost_key missing from the info used to fail after the run folder was written; an
    intervention penalty on the bare tube was accepted and did nothing."""
    for extra, words in (
        (
            {"hyperparams": {"cost_key": "bogus"}},
            "hyperparams.cost_key: the environment's info has no 'bogus' entry",
        ),
        ({"intervention_penalty": 1.0}, "ppo-lag trains without the shield, so there is none"),
    ):
        conf = tmp_path / "cfg.yml"
        conf.write_text(yaml.safe_dump({"algo": "ppo-lag", "total_steps": 64, **extra}))
        out = tmp_path / "run"
        assert train.main(["--config", str(conf), "--out", str(out)]) == 2
        assert words in capsys.readouterr().err
        assert not out.exists()
    with pytest.raises(
        ConfigError, match="'lagrange_lr' applies to ppo-lag and ppo-lag-critic only"
    ):
        check_hyperparams("ppo", {"lagrange_lr": 0.1})


def test_the_multiplier_steps_at_each_rollout_end_before_the_logs_are_written(monkeypatch):
    """lagrangian/* used to be recorded in train(), after SB3 had dumped the rollout's logs:
    one rollout late, and the last update never logged."""
    env = make_vec_env(2, False, SHORT)
    model = PPOLagrangian("MlpPolicy", env, lagrange_lr=0.05, seed=0, device="cpu", **TINY)
    steps: list[tuple[int, int]] = []
    real_update, real_dump = model.update_multiplier, model.dump_logs
    monkeypatch.setattr(
        model,
        "update_multiplier",
        lambda c: steps.append(("update", model.num_timesteps)) or real_update(c),
    )
    monkeypatch.setattr(
        model, "dump_logs", lambda i=0: steps.append(("dump", model.num_timesteps)) or real_dump(i)
    )
    model.learn(192)  # three rollouts of 2 x 32
    assert steps == [(k, n) for n in (64, 128, 192) for k in ("update", "dump")]


@pytest.mark.long
def test_resumed_ppo_lag_run_equals_an_uninterrupted_one(tmp_path) -> None:
    """The multiplier and the penalty's episode sums are part of a checkpoint: a resumed run
    ends with the same parameters and the same multiplier as an uninterrupted one."""
    conf = tmp_path / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": "ppo-lag",
                "cost_limit": 1.0,
                "total_steps": 256,
                "n_envs": 2,
                "checkpoint_freq": 128,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": {**TINY, "lagrange_lr": 0.05},
                "env": {"episode_s": 0.25},  # episodes straddle the checkpoint
            }
        )
    )
    full, part = tmp_path / "full", tmp_path / "part"
    assert train.main(["--config", str(conf), "--out", str(full)]) == 0
    assert train.main(["--config", str(conf), "--out", str(part)]) == 0
    ckpt = part / "checkpoints" / "step_000000128.zip"
    resumed = tmp_path / "resumed"
    assert train.main(["--config", str(conf), "--out", str(resumed), "--resume", str(ckpt)]) == 0
    a, b = load_model("ppo-lag", full / "model.zip"), load_model("ppo-lag", resumed / "model.zip")
    assert a.lagrange_multiplier == b.lagrange_multiplier > 0
    for key, value in a.policy.state_dict().items():
        torch.testing.assert_close(value, b.policy.state_dict()[key], rtol=0, atol=0)


@pytest.mark.long
def test_experiments_compare_shielded_ppo_with_ppo_lag_and_render_the_table(
    tmp_path, monkeypatch
) -> None:
    """agents.evaluation.experiments runs PPO-Lagrangian at each cost limit (unshielded, no
    comparison)
    beside shielded PPO, and bench.readme renders the constrained block from its JSON."""
    import argparse

    from agents.evaluation import experiments
    from agents.training.config import TrainConfig
    from bench import readme

    ns = argparse.Namespace(
        algos=["ppo", "ppo-lag"],
        seeds=[0, 1],
        cost_limits=[0.0, 10.0],
        scale=1.0,
        eval_episodes=20,
        ablation=None,
        ablation_algos=[],
        out=tmp_path,
    )
    jobs = experiments.plan(ns)
    lag = [(g, p.name) for g, p, c in jobs if c["algo"] == "ppo-lag"]
    assert lag == [
        (" [cost limit 0]", "ppo-lag-d0-s0"),
        (" [cost limit 10]", "ppo-lag-d10-s0"),
        (" [cost limit 0]", "ppo-lag-d0-s1"),
        (" [cost limit 10]", "ppo-lag-d10-s1"),
    ]
    for _, _, cfg in jobs:
        valid = TrainConfig(**cfg).validate()
        assert valid.shield is (cfg["algo"] == "ppo")

    out, docs = tmp_path / "runs", tmp_path / "docs"
    argv = ["--out", str(out), "--algos", "ppo", "ppo-lag", "ppo-pid-lag", "--seeds", "0"]
    argv += ["--cost-limits", "5", "--scale", "0.007", "--eval-episodes", "1", "--jobs", "2"]
    argv += ["--json", str(docs / "constrained.json")]
    argv += ["--cost-figure", str(docs / "figures" / "cost.png")]
    assert experiments.main(argv) == 0
    rows = json.loads((docs / "constrained.json").read_text())["rows"]
    lag, pid = (
        "PPO-Lagrangian unshielded [cost limit 5]",
        "PPO-PID-Lagrangian unshielded [cost limit 5]",
    )
    assert {"PPO shielded", "PPO unshielded", lag, pid} <= set(rows)
    assert rows[pid]["final_multiplier"][0] >= 0 and "train_last_episode_cost_mean" in rows[pid]
    for fig in (docs / "figures" / "cost.png", out / "cost_over_training.png"):
        assert fig.stat().st_size > 10_000
    monkeypatch.setattr(readme, "RESULTS", docs)
    text = readme.constrained()
    assert f"| {lag} | 1 |" in text and f"| {pid} | 1 |" in text
    paid = rows[lag]["train_unsafe_physics_steps"][0]
    assert f"PPO-Lagrangian {paid:,.0f} (cost limit 5)" in text
    cost = rows[pid]["train_last_episode_cost_mean"][0]
    assert f"| {pid} | {cost:.1f} |" in text


def test_cost_key_unsafe_physics_steps_constrains_physics_steps() -> None:
    """The README's cost_key: unsafe_physics_steps counts physics steps, not control steps."""
    env = CostPenalty(make_vec_env(1, False, SHORT), cost_key="unsafe_physics_steps")
    env.reset()
    for _ in range(10):
        *_, infos = env.step(np.ones((1, 1), np.float32))
    (cost,) = env.pop_episode_costs()
    assert cost > 10  # many unsafe physics steps per control step at full pressure
