"""examples/: each script runs as a reader would run it, at a tiny budget."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PPO = ROOT / "examples" / "ppo_shielded.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(PPO), *args], capture_output=True, text=True, cwd=ROOT, timeout=300
    )


@pytest.mark.long
def test_the_cleanrl_style_ppo_trains_under_the_shield() -> None:
    """Three iterations of 4 tubes x 128 steps: a line per iteration, episodes finishing with
    cost 0 and the shield acting, and 0 unsafe physics steps at the end."""
    done = _run("--total-timesteps", "1536", "--num-envs", "4", "--num-steps", "128")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines.pop(0) == "training 1536 control steps: 3 iterations of 4 tubes x 128 steps"
    assert [line.split()[1] for line in lines[:-1]] == ["512", "1024", "1536"]
    episodes = [line for line in lines if "return" in line]
    assert episodes and all("cost  0.0" in line for line in episodes)
    rates = [float(line.split("intervention rate")[1].split()[0]) for line in episodes]
    assert all(0 < r <= 1 for r in rates)
    assert lines[-1] == "done: 1536 control steps, 0 unsafe physics steps"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--num-envs", "0"], "--num-envs must be at least 1, got 0"),
        (["--num-envs", "3", "--num-steps", "5"], "must divide the batch (15)"),
        (["--gamma", "2"], "--gamma must be in (0, 1], got 2"),
        (["--learning-rate", "-1"], "--learning-rate must be > 0, got -1"),
        (["--seed", "-1"], "must not be negative"),
        (["--total-timesteps", "100"], "less than one rollout of --num-envs x --num-steps = 2048"),
    ],
)
def test_the_example_refuses_bad_settings_in_one_line(args: list[str], words: str) -> None:
    done = _run(*args)
    assert done.returncode == 2 and words in done.stderr and "Traceback" not in done.stderr
