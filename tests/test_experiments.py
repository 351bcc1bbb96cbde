"""agents.evaluation.experiments: the summary over seeds."""

from __future__ import annotations

from pathlib import Path

import pytest


def test_experiment_summary_uses_the_sample_std(tmp_path: Path) -> None:
    import json

    import numpy as np

    from agents.evaluation.experiments import summarise

    runs = {}
    values = [0.10, 0.11, 0.13]
    for seed, v in enumerate(values):
        folder = tmp_path / f"ppo-s{seed}"
        folder.mkdir()
        metrics = {"PPO shielded": {"tracking_rmse": v, "reachable_rmse": v / 2}}
        metrics["PID + feedforward, shielded"] = {"tracking_rmse": 0.1035}
        (folder / "metrics.json").write_text(json.dumps(metrics))
        runs.setdefault("", []).append(folder)
    out_json = tmp_path / "docs" / "experiments.json"
    summarise(runs, tmp_path, out_json, {"commit": "abc"})
    doc = json.loads(out_json.read_text())
    assert doc["commit"] == "abc" and doc["rows"]["PPO shielded"]["tracking_rmse"] == values
    assert doc == json.loads((tmp_path / "summary.json").read_text())
    md = (tmp_path / "summary.md").read_text()
    assert f"{np.mean(values):.4f} ± {np.std(values, ddof=1):.4f}" in md
    assert "sample standard deviation (ddof=1)" in md
    assert "| 0.1035 |" in md  # a single value shows no spread
    assert "sample_std" in (tmp_path / "summary.csv").read_text()


def test_random_sweep_draws_distinct_trials() -> None:
    from agents.training.sweep import SweepError, trial_key, trials

    cfg = {
        "search": "random",
        "num_samples": 6,
        "space": {"seed": [0, 1, 2], "algo": ["ppo", "sac"]},
    }
    points = trials(cfg)
    assert len({trial_key(p) for p in points}) == 6
    with pytest.raises(SweepError, match="num_samples=7 exceeds the 6 distinct points"):
        trials({**cfg, "num_samples": 7})


def test_cost_figure_needs_a_constrained_algorithm_and_an_image_suffix(tmp_path, capsys) -> None:
    """Both refused before any run starts (nothing written)."""
    import pytest

    from agents.evaluation.experiments import main

    out = tmp_path / "runs"
    for argv, words in (
        (["--algos", "ppo", "--cost-figure", "f.png"], "--cost-figure needs a constrained"),
        (["--algos", "ppo-pid-lag", "--cost-figure", "f.txt"], "must end in .png, .pdf or .svg"),
    ):
        with pytest.raises(SystemExit):
            main(["--out", str(out), *argv])
        assert words in capsys.readouterr().err
        assert not out.exists()


def test_plan_runs_every_constrained_algorithm_at_each_limit_without_the_shield(tmp_path) -> None:
    import argparse

    from agents.evaluation.experiments import plan
    from agents.training.config import TrainConfig

    ns = argparse.Namespace(
        algos=["ppo-lag-critic", "ppo-pid-lag"],
        seeds=[0],
        cost_limits=[0.0, 10.0],
        scale=1.0,
        eval_episodes=20,
        ablation=None,
        ablation_algos=[],
        out=tmp_path,
    )
    jobs = plan(ns)
    assert [p.name for _, p, _ in jobs] == [
        "ppo-lag-critic-d0-s0",
        "ppo-lag-critic-d10-s0",
        "ppo-pid-lag-d0-s0",
        "ppo-pid-lag-d10-s0",
    ]
    for _, _, cfg in jobs:
        valid = TrainConfig(**cfg).validate()
        assert valid.shield is False and valid.total_steps == 300_000
