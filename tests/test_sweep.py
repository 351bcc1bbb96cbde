"""A tiny Ray Tune sweep end to end (two trials of a few hundred steps)."""

from __future__ import annotations

import csv

import pytest
import yaml
from conftest import require_extra

require_extra("ray", "sweep")

from agents.training import sweep  # noqa: E402

CONFIG = {
    "search": "grid",
    "max_concurrent": 2,
    "trial": {
        "total_steps": 256,
        "eval_episodes": 1,
        "n_envs": 2,
        "compare_unshielded": False,
        "hyperparams": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
    },
    "space": {"seed": [0], "algo": ["ppo"], "shield": [True, False]},
}


@pytest.mark.long
def test_tiny_local_sweep_end_to_end_and_resume(tmp_path) -> None:
    cfg = tmp_path / "sweep.yml"
    cfg.write_text(yaml.safe_dump(CONFIG))
    out = tmp_path / "out"
    assert sweep.main(["--config", str(cfg), "--out", str(out)]) == 0
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2
    by_shield = {r["shield"]: r for r in rows}
    assert int(by_shield["True"]["train_unsafe_physics_steps"]) == 0
    for r in rows:  # each trial's start-up, timed apart from its training
        up, imp, kern = (float(r[k]) for k in ("startup_s", "import_s", "kernels_s"))
        assert up == pytest.approx(imp + kern) and imp > 0 and kern > 0
    table = (out / "results.md").read_text()
    assert "trial start-up (s)" in table and "reachable RMSE" in table
    assert "± n/a" in table  # one seed per configuration: no spread to show
    assert (out / "results.md").is_file() and (out / "rmse_vs_violations.png").is_file()
    # resume: a finished trial is not trained again
    points = sweep.trials(sweep.load_sweep(cfg))
    conf = sweep.train_config(
        points[0], CONFIG["trial"], out / "trials" / sweep.trial_key(points[0])
    )
    metrics = out / "trials" / sweep.trial_key(points[0]) / "metrics.json"
    before = metrics.stat().st_mtime_ns
    assert sweep.run_trial(conf)["tracking_rmse"] == pytest.approx(
        float(rows[0]["tracking_rmse"])
        if rows[0]["shield"] == str(points[0]["shield"])
        else float(rows[1]["tracking_rmse"])
    )
    assert metrics.stat().st_mtime_ns == before


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("space: {seed: 3}\n", "non-empty list"),
        ("space: {gamma: [1]}\n", "unknown keys"),
        ("search: bayes\n", "grid"),
        ("spaces: {}\n", "unknown keys"),
    ],
)
def test_bad_sweep_configs_are_refused(tmp_path, text: str, message: str, capsys) -> None:
    cfg = tmp_path / "bad.yml"
    cfg.write_text(text)
    assert sweep.main(["--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
