"""Small defects found by review: import side effects, the numba cache guard, sweep draws."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest


def test_plot_modules_do_not_switch_the_matplotlib_backend() -> None:
    """They used to call matplotlib.use("Agg") at import, which broke render_mode="human"
    when imported first."""
    code = (
        "import matplotlib\n"
        "matplotlib.use('svg')\n"
        "import shields.plots, agents.plots\n"
        "print(matplotlib.get_backend())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={}
    )
    assert out.stdout.strip() == "svg"


def test_plots_still_write_figures(tmp_path: Path) -> None:
    from shields import plots
    from soft_tube_gym.physics import TubeParams

    plots.plot_safe_set(tmp_path / "s.png", TubeParams().material, 7900.0)
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_numba_cache_guard_watches_materials() -> None:
    """The material kind codes are compiled into the physics kernels: their cache must be
    keyed on materials.py too (the stamp holds the digest of the watched sources)."""
    from soft_tube_gym.physics import kernels, materials

    stamp = Path(kernels.__file__).parent / "__pycache__" / "kernels.deps.sha256"
    want = hashlib.sha256(Path(materials.__file__).read_bytes()).hexdigest()
    assert stamp.read_text() == want


def test_random_sweep_draws_distinct_trials() -> None:
    from agents.sweep import SweepError, trial_key, trials

    cfg = {
        "search": "random",
        "num_samples": 6,
        "space": {"seed": [0, 1, 2], "algo": ["ppo", "sac"]},
    }
    points = trials(cfg)
    assert len({trial_key(p) for p in points}) == 6
    with pytest.raises(SweepError, match="num_samples=7 exceeds the 6 distinct points"):
        trials({**cfg, "num_samples": 7})


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"randomize": True}, ["randomize", "{'mu': 0.2, 'eta': 0.5}"]),
        ({"randomize": ["mu"]}, ["randomize", "mapping"]),
        ({"material_params": "x"}, ["material_params", "mu_pa"]),
        ({"material_params": {"foo": 1.0}}, ["material_params", "foo", "mu_pa"]),
        ({"material": "gent", "material_params": {"mu": 1.0}}, ["'mu'", "jm", "mu_pa"]),
        ({"geometry": {"radius": 1.0}}, ["geometry", "radius", "inner_radius_m"]),
    ],
)
def test_bad_make_keywords_are_named_with_their_valid_form(kwargs: dict, names: list) -> None:
    """Every gym.make keyword of a wrong type or with unknown keys gets a ValueError that names
    it and its valid form (was: a raw TypeError such as 'bool' object is not iterable)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401

    with pytest.raises(ValueError) as err:
        gym.make("soft_tube_gym/SoftTube-v0", **kwargs)
    for name in names:
        assert name in str(err.value), (name, str(err.value))


def test_license_is_declared_as_spdx_and_shipped() -> None:
    """The deprecated license table (three setuptools warnings per install) is an SPDX string
    now, and the LICENSE file it names exists and matches it."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    assert (root / "LICENSE").read_text().startswith("MIT License")


STALE = ("(N, 10)", "(1, 10)", "N,10", "agents issue", "about 1.68", "agents README section")


def test_no_stale_facts_in_the_sources() -> None:
    root = Path(__file__).resolve().parents[1]
    files = [
        p
        for folder in ("soft_tube_gym", "shields", "agents", "bench")
        for p in (root / folder).rglob("*")
        if p.suffix in (".py", ".yml")
    ]
    hits = [(p.name, s) for p in files for s in STALE if s in p.read_text()]
    assert hits == []


#: References to places outside the repository that a clone does not have.
OUTSIDE = ("../shared", "SPEC.md", "SPEC section", "/work/", "/root/", "/opt/")


def test_no_file_refers_to_anything_outside_the_repository() -> None:
    """The README linked ../shared/SPEC.md and about twenty docstrings cited "SPEC section N";
    the model is documented in docs/model.md, inside the repository."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    listed = subprocess.run(
        ["git", "ls-files"], cwd=root, capture_output=True, text=True, check=False
    ).stdout.split()
    if not listed:
        pytest.skip("not a git checkout: the repository's files are unknown")
    files = [
        root / name
        for name in listed
        if Path(name).suffix in (".py", ".md", ".yml", ".yaml", ".toml", ".json", ".c", ".txt", "")
        and root / name != Path(__file__).resolve()
        and (root / name).is_file()
    ]
    assert len(files) > 50
    hits = [
        (str(p.relative_to(root)), s)
        for p in files
        for s in OUTSIDE
        if s in p.read_text(errors="replace")
    ]
    assert hits == []


def test_model_doc_has_the_sections_the_code_cites() -> None:
    """Every "docs/model.md section N" cited in the code exists in docs/model.md."""
    import re

    root = Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "model.md").read_text()
    sections = {int(n) for n in re.findall(r"^## (\d+)\.", doc, re.M)}
    cited: set[int] = set()
    for p in [*root.glob("*.md"), *root.rglob("*.py")]:
        if ".venv" in p.parts:
            continue
        for m in re.finditer(r"docs/model\.md`{0,2}'?s? sections? (\d+)(?:-(\d+))?", p.read_text()):
            lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
            cited |= set(range(lo, hi + 1))
    assert cited and cited <= sections, sorted(cited - sections)


def test_env_docstring_states_the_reachable_limit() -> None:
    from agents.baselines import StaticInverse
    from soft_tube_gym.envs.soft_tube import SoftTubeEnv
    from soft_tube_gym.physics import TubeParams

    lam = StaticInverse.build(TubeParams()).max_safe_stretch(7900.0)
    assert f"about {lam:.3f}" in SoftTubeEnv.__doc__


def test_experiment_summary_uses_the_sample_std(tmp_path: Path) -> None:
    import json

    import numpy as np

    from agents.experiments import summarise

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


def test_entry_points_name_callables_and_train_py_is_thin() -> None:
    """Every ``[project.scripts]`` command names a function that exists; the checkout's
    ``train.py`` only calls the installed run (the run itself lives in ``agents.run``)."""
    import importlib
    import tomllib

    scripts = tomllib.loads(Path("pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == {
        "soft-tube-train",
        "soft-tube-paper",
        "soft-tube-bench",
        "soft-tube-sweep",
    }
    for name, target in scripts.items():
        module, attr = target.split(":")
        assert callable(getattr(importlib.import_module(module), attr)), name
    import ast

    body = ast.parse(Path("train.py").read_text()).body
    statements = [ast.unparse(node) for node in body if not isinstance(node, ast.Expr)]
    assert statements == ["from agents.run import cli", "if __name__ == '__main__':\n    cli()"]
    for module in ("agents/sweep.py", "agents/experiments.py", "bench/main_job.py"):
        text = Path(module).read_text()
        assert "import train\n" not in text and '"train.py",' not in text, module


@pytest.mark.parametrize(
    "make",
    [
        "NeoHookean(mu_pa=v)",
        "MooneyRivlin(c1_pa=v, c2_pa=1.0)",
        "TubeGeometry(inner_radius_m=v)",
        "MaterialBarrier(w_safe_j_m3=v)",
        "SoftTubeConfig(w_safe_j_m3=v)",
    ],
)
@pytest.mark.parametrize(
    ("value", "words"),
    [
        (float("nan"), "must be finite, got nan"),
        (float("inf"), "must be finite, got inf"),
        (-1.0, "must be > 0, got -1.0"),
        (0.0, "must be > 0, got 0.0"),
        ("x", "must be a real number, got 'x'"),
        (True, "must be a real number, got True"),
    ],
)
def test_one_validator_words_every_bad_number_alike(make: str, value: object, words: str) -> None:
    """Materials, geometry, barriers and the environment's config share one check
    (soft_tube_gym.physics.validation.real): the same message names the field and the value."""
    from shields.barriers import MaterialBarrier  # noqa: F401
    from soft_tube_gym.envs.config import SoftTubeConfig  # noqa: F401
    from soft_tube_gym.physics import MooneyRivlin, NeoHookean, TubeGeometry  # noqa: F401

    field = make.split("(")[1].split("=")[0]
    with pytest.raises(ValueError) as err:
        eval(make, {**globals(), **locals(), "v": value})
    assert field in str(err.value) and str(err.value).endswith(words), str(err.value)


def test_every_train_flag_comes_from_the_config_with_its_default() -> None:
    """train.py's flags are generated from TrainConfig: one per scalar field, each with a help
    text that ends with its default (most had none when the flags were written by hand)."""
    import argparse
    import dataclasses

    from agents.config import TrainConfig, add_config_flags

    ap = argparse.ArgumentParser()
    add_config_flags(ap)
    actions = [a for a in ap._actions if a.dest != "help"]
    scalar = [f for f in dataclasses.fields(TrainConfig) if not f.type.startswith("dict")]
    assert [a.dest for a in actions] == [f.name for f in scalar]
    for action, f in zip(actions, scalar, strict=True):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is None and "unset:" in action.help:  # says what unset means instead
            continue
        assert action.help.endswith(f"(default: {default!s})"), (f.name, action.help)


def test_review_edges_are_refused_by_name(monkeypatch) -> None:
    """Found by a new user: an episode_s that is no whole number of control periods (was
    rounded silently), batched actions of the wrong size (a raw numpy reshape error), n_envs
    given twice with two values (one silently won), a single-env shield on a batched env (a
    bare TypeError), and installed commands that named themselves 'python -m ...'."""
    import numpy as np

    from agents.config import ConfigError, TrainConfig
    from shields import MaterialSafetyShield
    from soft_tube_gym.cli import program
    from soft_tube_gym.envs.config import SoftTubeConfig
    from soft_tube_gym.envs.vector import SoftTubeVectorEnv

    with pytest.raises(ValueError, match="whole number of control periods"):
        SoftTubeConfig(episode_s=0.015)
    assert SoftTubeConfig(episode_s=0.02).max_episode_steps == 2
    vec = SoftTubeVectorEnv(num_envs=3)
    vec.reset(seed=0)
    for bad in (np.zeros((1, 1)), 0.0, np.zeros((4, 1)), np.zeros((3, 2))):
        with pytest.raises(ValueError, match=r"shape \(3, 1\)"):
            vec.step(bad)
    vec.step(np.zeros(3))  # (N,) is a batch of scalar actions
    with pytest.raises(ConfigError, match="disagree"):
        TrainConfig(n_envs=4, hyperparams={"n_envs": 2}).validate()
    TrainConfig(n_envs=4, hyperparams={"n_envs": 4}).validate()
    with pytest.raises(TypeError, match="VectorMaterialSafetyShield"):
        MaterialSafetyShield(vec)
    monkeypatch.setattr(sys, "argv", ["/venv/bin/soft-tube-paper"])
    assert program("soft-tube-paper", "shields.paper") == "soft-tube-paper"
    monkeypatch.setattr(sys, "argv", ["/repo/shields/paper.py"])
    assert program("soft-tube-paper", "shields.paper") == "python -m shields.paper"
