"""rl-zoo3 trains and replays the tube with the project's hyperparameters
(agents/training/zoo/*.yml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_extra

from agents.training import rl_zoo
from agents.training.factory import load_hyperparams

require_extra("rl_zoo3", "zoo")

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_files_are_generated_from_hyperparams_yml(tmp_path, capsys) -> None:
    assert rl_zoo.stale() == []
    assert rl_zoo.main(["--check"]) == 0
    (tmp_path / "ppo.yml").write_text("soft_tube_gym/SoftTube-v0: {}\n")
    assert rl_zoo.stale(tmp_path) == ["ppo", "sac", "td3"]  # edited by hand / missing
    assert rl_zoo.main(["--check", "--out", str(tmp_path)]) == 1
    assert f"run `python -m agents.training.rl_zoo --out {tmp_path}`" in capsys.readouterr().err
    rl_zoo.main(["--out", str(tmp_path)])
    assert rl_zoo.stale(tmp_path) == []


def test_translation_keeps_every_tuned_value() -> None:
    for algo in rl_zoo.ZOO_ALGOS:
        hp, zoo = load_hyperparams(algo), rl_zoo.zoo_hyperparams(algo)
        noise = hp.pop("action_noise_std", None)
        if noise is not None:
            assert (zoo.pop("noise_type"), zoo.pop("noise_std")) == ("normal", noise)
        assert zoo.pop("n_timesteps") == {"ppo": 300_000, "sac": 50_000, "td3": 50_000}[algo]
        assert zoo.pop("callback") == "agents.training.callbacks.SafetyMonitor"
        assert zoo == hp


def _zoo(tmp_path: Path, *args: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


@pytest.mark.long
@pytest.mark.parametrize(
    ("algo", "env_id", "steps"),
    [
        ("ppo", "soft_tube_gym/SoftTubeShielded-v0", 4096),  # 2 rollouts of 8 x 256: episodes end
        ("sac", "soft_tube_gym/SoftTubeShielded-v0", 1100),  # past learning_starts
        ("td3", "soft_tube_gym/SoftTube-v0", 1100),
    ],
)
def test_rl_zoo_trains_with_the_tuned_hyperparameters_and_enjoy_replays(
    tmp_path, algo: str, env_id: str, steps: int
) -> None:
    conf = ROOT / "agents" / "training" / "zoo" / f"{algo}.yml"
    out = _zoo(
        tmp_path,
        "rl_zoo3.train",
        *("--algo", algo, "--env", env_id, "--gym-packages", "soft_tube_gym"),
        *("--conf-file", str(conf), "-n", str(steps), "--seed", "0", "--eval-freq", "-1"),
        *("--log-folder", "logs", "--log-interval", "1"),
    )
    assert "Using 'default' hyperparameters" not in out
    assert "ep_cost_mean" in out  # SafetyMonitor ran: the episode cost is in the logs
    assert ("ep_intervention_rate_mean" in out) == ("Shielded" in env_id)
    run = tmp_path / "logs" / algo / f"{env_id.replace('/', '-')}_1"
    zip_file = run / f"{env_id.replace('/', '-')}.zip"
    assert zip_file.is_file(), sorted(p.name for p in run.iterdir())

    from agents.training.factory import load_model

    model = load_model(algo, zip_file)
    hp = load_hyperparams(algo)
    assert model.gamma == hp["gamma"]
    assert model.batch_size == hp["batch_size"]
    assert model.lr_schedule(1.0) == hp["learning_rate"]
    assert model.policy_kwargs["net_arch"] == hp["policy_kwargs"]["net_arch"]
    if algo == "ppo":
        assert (model.n_steps, model.n_envs, model.n_epochs) == (256, hp["n_envs"], 10)
    else:
        assert model.learning_starts == hp["learning_starts"]
        assert model.tau == hp["tau"]
    if algo == "td3":
        assert model.action_noise is not None and model.action_noise._sigma[0] == 0.1
    if algo != "ppo":
        return
    out = _zoo(
        tmp_path,
        "rl_zoo3.enjoy",
        *("--algo", algo, "--env", env_id, "--gym-packages", "soft_tube_gym"),
        *("-f", "logs", "--exp-id", "1", "-n", "300", "--no-render", "--deterministic"),
    )
    assert "Episode Length 300" in out  # one whole 3 s episode at 100 Hz
