"""Run the README's results: algorithms x seeds, shielded and unshielded, plus the baselines.

``python -m agents.experiments --out results/experiments [--seeds 0 1 2] [--algos ppo sac td3]
[--jobs 2] [--ablation]``

Each run is a ``train.py`` process (shielded, with the unshielded comparison), so the numbers
are exactly what ``train.py`` reports. Finished runs (with a ``metrics.json``) are skipped, so an
interrupted sweep resumes. Writes ``summary.csv`` and ``summary.md`` (mean and standard
deviation over seeds) into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

#: Training budgets in control steps (chosen to fit the 2-core machine; see the README).
STEPS = {"ppo": 300_000, "sac": 50_000, "td3": 50_000}
#: The ablations: SAC/TD3 with the executed action in the replay buffer,
#: and with an intervention penalty.
ABLATIONS = {
    "executed_action": {"store_executed_action": True},
    "intervention_penalty": {"intervention_penalty": 1.0},
}


def run_one(out: Path, cfg: dict) -> Path:
    if (out / "metrics.json").is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    cfg_file = out.parent / f"{out.name}.yml"
    cfg_file.write_text(yaml.safe_dump(cfg))
    log = out.parent / f"{out.name}.log"
    with log.open("w") as fh:
        code = subprocess.call(
            [
                sys.executable,
                "train.py",
                "--config",
                str(cfg_file),
                "--out",
                str(out),
                "--force",
                "--no-progress",
            ],
            stdout=fh,
            stderr=subprocess.STDOUT,
        )
    if code != 0:
        raise RuntimeError(f"run {out} failed with exit code {code}; see {log}")
    return out


def sample_std(values: list[float]) -> float:
    """The sample standard deviation (``ddof=1``); NaN for fewer than two values."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")


def summarise(runs: dict[str, list[Path]], out: Path) -> None:
    """Aggregate metrics.json of every run: mean and sample standard deviation (ddof=1) over
    seeds per policy."""
    rows: dict[str, dict[str, list[float]]] = {}
    for group, paths in runs.items():
        for path in paths:
            metrics = json.loads((path / "metrics.json").read_text())
            for policy, m in metrics.items():
                baseline = policy.startswith(("PID", "max"))
                name = policy if baseline else f"{policy}{group}"
                if baseline and name in rows:
                    continue  # deterministic: every run evaluates the same baseline
                d = rows.setdefault(name, {})
                for key in (
                    "tracking_rmse",
                    "reachable_rmse",
                    "unsafe_physics_steps",
                    "episodes_with_violation",
                    "train_unsafe_physics_steps",
                    "train_violation_steps",
                    "intervention_rate",
                    "mean_abs_intervention_pa",
                    "train_wall_s",
                ):
                    if key in m:
                        d.setdefault(key, []).append(float(m[key]))
    keys = [
        "tracking_rmse",
        "reachable_rmse",
        "train_unsafe_physics_steps",
        "unsafe_physics_steps",
        "intervention_rate",
        "train_wall_s",
    ]
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["policy", "n"] + [f"{k}_{s}" for k in keys for s in ("mean", "sample_std")])
        for name, d in rows.items():
            n = len(d["tracking_rmse"])
            w.writerow(
                [name, n]
                + [f"{f(d[k]):.6g}" if k in d else "" for k in keys for f in (np.mean, sample_std)]
            )
    lines = [
        "| policy | seeds | tracking RMSE | RMSE vs reachable | unsafe physics steps, "
        "training | unsafe physics steps, evaluation | intervention rate | train wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, d in rows.items():

        def cell(k: str, fmt: str = ".4f", d: dict[str, list[float]] = d) -> str:
            if k not in d:
                return "-"
            if len(d[k]) < 2:  # one seed (or a deterministic baseline): no spread to show
                return f"{np.mean(d[k]):{fmt}}"
            return f"{np.mean(d[k]):{fmt}} ± {sample_std(d[k]):{fmt}}"

        lines.append(
            f"| {name} | {len(d['tracking_rmse'])} | {cell('tracking_rmse')} | "
            f"{cell('reachable_rmse')} | {cell('train_unsafe_physics_steps', '.0f')} | "
            f"{cell('unsafe_physics_steps', '.0f')} | {cell('intervention_rate', '.3f')} "
            f"| {cell('train_wall_s', '.0f')} |"
        )
    lines.append("")
    lines.append("Mean ± sample standard deviation (ddof=1) over seeds.")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m agents.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, default=Path("results/experiments"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", default=["ppo", "sac", "td3"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ablation", action="store_true", help="also run the SAC/TD3 ablations")
    ap.add_argument(
        "--ablation-algos",
        nargs="+",
        default=["sac", "td3"],
        help="which off-policy algorithms the ablations cover",
    )
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every training budget")
    args = ap.parse_args(argv)
    jobs: list[tuple[str, Path, dict]] = []
    for algo in args.algos:
        for seed in args.seeds:
            base = {
                "algo": algo,
                "seed": seed,
                "total_steps": int(STEPS[algo] * args.scale),
                "eval_episodes": args.eval_episodes,
                "compare_unshielded": True,
            }
            jobs.append(("", args.out / f"{algo}-s{seed}", base))
            if args.ablation and algo in ("sac", "td3") and algo in args.ablation_algos:
                for name, extra in ABLATIONS.items():
                    jobs.append(
                        (
                            f" [{name}]",
                            args.out / f"{algo}-{name}-s{seed}",
                            {**base, **extra, "compare_unshielded": False},
                        )
                    )
    with ThreadPoolExecutor(args.jobs) as pool:
        done = list(pool.map(lambda j: (j[0], run_one(j[1], j[2])), jobs))
    groups: dict[str, list[Path]] = {}
    for group, path in done:
        groups.setdefault(group, []).append(path)
    summarise(groups, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
