"""Sweeps over seeds, algorithms, shield settings and materials on Ray Tune.

``python -m agents.training.sweep --config FILE [--address ADDR] --out DIR``

The config file (YAML, read with the safe loader)::

    search: grid            # grid (every combination) or random (num_samples draws)
    num_samples: 1          # random search only
    max_concurrent: 2       # trials at once (each uses one CPU)
    trial:                  # train.py fields shared by every trial (see python train.py --help)
      total_steps: 50000
      eval_episodes: 10
    space:                  # each a list of values
      seed: [0, 1, 2]
      algo: [ppo, sac]
      shield: [true, false]
      alpha1: [1000.0, 2500.0]
      alpha2: [2500.0]
      w_safe_j_m3: [7900.0]
      material: [neo_hookean, mooney_rivlin]

Every trial is a ``train.py`` run (:func:`agents.training.run.main`) into ``DIR/trials/<key>/``,
the key
naming the trial's values. Locally the sweep starts Ray on this machine; with ``--address`` it
joins an existing Ray cluster (every node needs this package installed; see the README). A trial
whose ``metrics.json`` exists is not run again, so an interrupted sweep resumes where it
stopped. The results land in ``DIR/results.csv``, ``DIR/results.md`` and
``DIR/rmse_vs_violations.png`` (tracking RMSE against training violations per configuration,
mean and spread over seeds).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.training.keys import ConfigError, check_keys
from soft_tube_gym.cli import output_folder, program

SPACE_KEYS = ("seed", "algo", "shield", "alpha1", "alpha2", "w_safe_j_m3", "material")


class SweepError(ValueError):
    """A sweep configuration that cannot run; the message says what is wrong."""


def load_sweep(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise SweepError(f"sweep config {str(path)!r} does not exist")
    try:
        cfg = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise SweepError(f"sweep config {str(path)!r} is not valid YAML: {e}") from None
    try:
        check_keys(
            "sweep config", cfg, {"search", "num_samples", "max_concurrent", "trial", "space"}
        )
        check_keys("space", cfg.get("space") or {}, set(SPACE_KEYS))
    except ConfigError as e:
        raise SweepError(str(e)) from None
    space = cfg.get("space") or {}
    for k, v in space.items():
        if not isinstance(v, list) or not v:
            raise SweepError(f"space[{k!r}] must be a non-empty list, got {v!r}")
    if cfg.get("search", "grid") not in ("grid", "random"):
        raise SweepError(f"search must be 'grid' or 'random', got {cfg.get('search')!r}")
    return cfg


def trials(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """The trial points: every combination (grid) or ``num_samples`` distinct random draws."""
    space = cfg.get("space") or {}
    keys = [k for k in SPACE_KEYS if k in space]
    if cfg.get("search", "grid") == "grid":
        return [
            dict(zip(keys, vals, strict=True))
            for vals in itertools.product(*(space[k] for k in keys))
        ]
    # without replacement: two trials with one key would run into one folder at once
    grid = [
        dict(zip(keys, vals, strict=True)) for vals in itertools.product(*(space[k] for k in keys))
    ]
    n = int(cfg.get("num_samples", 1))
    if n > len(grid):
        raise SweepError(
            f"num_samples={n} exceeds the {len(grid)} distinct points of the space; lower it "
            "or use search: grid"
        )
    return random.Random(0).sample(grid, n)


def trial_key(point: dict[str, Any]) -> str:
    return "_".join(f"{k}-{point[k]}" for k in SPACE_KEYS if k in point)


def train_config(point: dict[str, Any], base: dict[str, Any], out: Path) -> dict[str, Any]:
    """The train.py configuration of one trial point."""
    cfg = json.loads(json.dumps(base))  # deep copy of plain data
    cfg["out"] = str(out)
    cfg.setdefault("progress", False)
    env = cfg.setdefault("env", {})
    shield_kwargs = cfg.setdefault("shield_kwargs", {})
    for k in ("seed", "algo", "shield"):
        if k in point:
            cfg[k] = point[k]
    for k in ("alpha1", "alpha2"):
        if k in point:
            shield_kwargs[k] = float(point[k])
    if "w_safe_j_m3" in point:
        env["w_safe_j_m3"] = float(point["w_safe_j_m3"])
    if "material" in point:
        env["material"] = point["material"]
    return cfg


def warm_up() -> float:
    """Load the compiled kernels a trial runs (or compile them, the first time on a node):
    :func:`shields.warmup.warm_up`, the batched and the single environment, each with and
    without the shield, one step each. Returns the seconds it took."""
    from shields.warmup import warm_up as _warm_up

    return _warm_up()["total"]


def run_trial(config: dict[str, Any]) -> dict[str, Any]:
    """One trial (runs in a Ray worker): a training run unless its metrics already exist.

    Its start-up (importing the package with torch and SB3, then :func:`warm_up`) is timed
    apart from the training and reported as ``startup_s`` (``import_s`` + ``kernels_s``).
    """
    out = Path(config["out"])
    metrics_file = out / "metrics.json"
    startup_file = out.parent / f"{out.name}.startup.json"
    if not metrics_file.is_file():
        t0 = time.perf_counter()
        from agents.training import run as train

        startup = {"import_s": time.perf_counter() - t0, "kernels_s": warm_up()}
        startup["startup_s"] = startup["import_s"] + startup["kernels_s"]
        cfg_file = out.parent / f"{out.name}.yml"
        cfg_file.parent.mkdir(parents=True, exist_ok=True)
        cfg_file.write_text(yaml.safe_dump(config))
        code = train.main(["--config", str(cfg_file), "--force"])
        if code != 0:
            raise RuntimeError(f"trial {out.name} failed with exit code {code}")
        startup_file.write_text(json.dumps(startup))
    metrics = json.loads(metrics_file.read_text())
    kind = "shielded" if config.get("shield", True) else "unshielded"
    label = f"{config.get('algo', 'ppo').upper()} {kind}"
    m = metrics[label]
    startup = json.loads(startup_file.read_text()) if startup_file.is_file() else {}
    return {
        "tracking_rmse": m["tracking_rmse"],
        "reachable_rmse": m["reachable_rmse"],
        "train_unsafe_physics_steps": m["train_unsafe_physics_steps"],
        "eval_unsafe_physics_steps": m["unsafe_physics_steps"],
        "train_wall_s": m["train_wall_s"],
        **{k: startup.get(k, math.nan) for k in ("startup_s", "import_s", "kernels_s")},
    }


def _trainable(config: dict[str, Any]) -> dict[str, Any]:
    return run_trial(config["trial"])


def summarise(rows: list[dict[str, Any]], out: Path) -> None:
    """``results.csv`` (one row per trial), ``results.md`` and the RMSE-vs-violations plot."""
    keys = list(rows[0])
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        name = trial_key({k: v for k, v in r.items() if k in SPACE_KEYS and k != "seed"})
        groups.setdefault(name or "all", []).append(r)
    lines = [
        "| configuration | seeds | tracking RMSE | reachable RMSE | unsafe physics steps "
        "(training) | unsafe physics steps (evaluation) | trial start-up (s) | training (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def spread(values: list[float], digits: int) -> str:
        """Mean ± sample standard deviation over seeds (the spread is undefined for one)."""
        std = f"{np.std(values, ddof=1):.{digits}f}" if len(values) > 1 else "n/a"
        return f"{np.mean(values):.{digits}f} ± {std}"

    for name, rs in groups.items():
        rm = [r["tracking_rmse"] for r in rs]
        rr = [r["reachable_rmse"] for r in rs]
        tv = [r["train_unsafe_physics_steps"] for r in rs]
        ev = [r["eval_unsafe_physics_steps"] for r in rs]
        up = [r["startup_s"] for r in rs]
        tw = [r["train_wall_s"] for r in rs]
        lines.append(
            f"| {name} | {len(rs)} | {spread(rm, 4)} | {spread(rr, 4)} | "
            f"{spread(tv, 0)} | {np.mean(ev):.0f} | "
            f"{np.mean(up):.1f} | {np.mean(tw):.1f} |"
        )
    (out / "results.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, rs in groups.items():
        x = np.array([r["train_unsafe_physics_steps"] for r in rs], dtype=float) + 1.0
        y = np.array([r["tracking_rmse"] for r in rs])
        ax.errorbar(x.mean(), y.mean(), xerr=x.std(), yerr=y.std(), fmt="o", capsize=3, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("unsafe physics steps during training + 1 (log)")
    ax.set_ylabel(r"held-out tracking RMSE of $\lambda_\theta$")
    ax.set_title("Sweep: tracking vs safety (mean and spread over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "rmse_vs_violations.png", dpi=120)
    plt.close(fig)
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog=program("soft-tube-sweep", "agents.training.sweep"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--config", type=Path, required=True, help="the sweep's YAML file (its keys: above)"
    )
    ap.add_argument("--address", help="join this Ray cluster (default: start Ray locally)")
    ap.add_argument(
        "--out", type=output_folder, required=True, help="output folder (trials/, results.csv, ...)"
    )
    args = ap.parse_args(argv)
    try:
        cfg = load_sweep(args.config)
    except SweepError as e:
        print(f"agents.training.sweep: error: {e}", file=sys.stderr)
        return 2
    try:
        import ray
        from ray import tune
    except ImportError:
        print(
            "agents.training.sweep: error: Ray is not installed; pip install -e '.[sweep]'",
            file=sys.stderr,
        )
        return 2
    out = args.out.resolve()
    points = trials(cfg)
    configs = [
        train_config(p, cfg.get("trial") or {}, out / "trials" / trial_key(p)) for p in points
    ]
    # the workers import the installed package (nothing is shipped: a copy of the checkout as
    # Ray's working_dir recompiled every kernel in each job, about 2 minutes a trial); a local
    # Ray inherits this process's environment, so an uninstalled checkout works there too
    root = str(Path(__file__).resolve().parent.parent)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH", "")) if p
    )
    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(include_dashboard=False, log_to_driver=False, num_cpus=os.cpu_count())
    tuner = tune.Tuner(
        tune.with_resources(_trainable, {"cpu": 1}),
        param_space={"trial": tune.grid_search(configs)},
        tune_config=tune.TuneConfig(max_concurrent_trials=int(cfg.get("max_concurrent", 2))),
        run_config=tune.RunConfig(storage_path=str(out / "ray"), name="sweep", verbose=0),
    )
    results = tuner.fit()
    ray.shutdown()
    rows = []
    for point, conf in zip(points, configs, strict=True):
        metrics_file = Path(conf["out"]) / "metrics.json"
        if not metrics_file.is_file():
            continue
        rows.append({**point, **run_trial(conf)})
    errors = [r.error for r in results if r.error is not None]
    if not rows:
        print(
            f"agents.training.sweep: error: no trial finished ({len(errors)} errors)",
            file=sys.stderr,
        )
        return 1
    summarise(rows, out)
    if errors:
        print(
            f"agents.training.sweep: {len(errors)} trial(s) failed; rerun to retry them",
            file=sys.stderr,
        )
        return 1
    return 0


def cli() -> None:
    """The installed command (see ``[project.scripts]``): :func:`main`, then exit."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
