"""Run the README's results: algorithms x seeds, shielded and unshielded, plus the baselines.

``python -m agents.evaluation.experiments --out results/experiments [--seeds 0 1 2] [--algos ppo
sac td3]
[--jobs 2] [--ablation]``

``--algos ppo ppo-lag --cost-limits 0 10`` compares shielded PPO with PPO-Lagrangian (which
trains on the bare tube) at each cost limit: the README's constrained-RL table.

Each run is a ``train.py`` process (``python -m agents.training.run``; shielded, with the unshielded
comparison), so the numbers are exactly what ``train.py`` reports. Finished runs (with a
``metrics.json``) are skipped, so an interrupted sweep resumes. Writes ``summary.csv``,
``summary.md`` and ``summary.json`` (mean and sample standard deviation over seeds) into
``--out``, and the JSON also to ``--json FILE``: the README's results table is rendered from
``docs/results/experiments.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from agents.evaluation.plots import plot_cost_over_training
from agents.training.callbacks import TrainingHistory
from agents.training.factory import CONSTRAINED
from soft_tube_gym.cli import output_folder
from soft_tube_gym.results import ResultRecord, write_json

#: Training budgets in control steps (chosen to fit the 2-core machine; see the README).
STEPS = {"ppo": 300_000, "sac": 50_000, "td3": 50_000, **dict.fromkeys(CONSTRAINED, 300_000)}
#: The ablations: SAC/TD3 with the executed action in the replay buffer, and with an
#: intervention penalty; any agent with the residual action (a correction of the tuned PID's,
#: agents/training/residual.py). Each: (config changes, the algorithms it applies to).
ABLATIONS: dict[str, tuple[dict, tuple[str, ...]]] = {
    "executed_action": ({"store_executed_action": True}, ("sac", "td3")),
    "intervention_penalty": ({"intervention_penalty": 1.0}, ("sac", "td3")),
    "residual": ({"action": "residual"}, ("ppo", "sac", "td3")),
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
                "-m",
                "agents.training.run",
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


class Progress:
    """One line on stderr as each run ends: how many of how many, which, and the time so far
    (each run's own output is in ``OUT/NAME.log``)."""

    def __init__(self, total: int) -> None:
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        self._lock = threading.Lock()
        print(
            f"[experiments] {total} runs; each one's output goes to OUT/NAME.log", file=sys.stderr
        )

    def ran(self, path: Path) -> Path:
        with self._lock:
            self.done += 1
            minutes = (time.perf_counter() - self.t0) / 60
            print(
                f"[experiments] {self.done}/{self.total} done ({path.name}), {minutes:.1f} min",
                file=sys.stderr,
                flush=True,
            )
        return path


def sample_std(values: list[float]) -> float:
    """The sample standard deviation (``ddof=1``); NaN for fewer than two values."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")


#: The metrics the summary aggregates over seeds.
SUMMARY_KEYS = (
    "tracking_rmse",
    "reachable_rmse",
    "unsafe_physics_steps",
    "episodes_with_violation",
    "train_unsafe_physics_steps",
    "train_violation_steps",
    "intervention_rate",
    "mean_abs_intervention_pa",
    "mean_episode_cost",
    "mean_return",
    "train_last_episode_cost_mean",
    "eval_constrained_cost_mean",
    "final_multiplier",
    "mean_episode_length",
    "steady_state_error",
    "pressure_tv_pa_s",
    "train_wall_s",
)
#: The columns of ``summary.csv``.
CSV_KEYS = (
    "tracking_rmse",
    "reachable_rmse",
    "steady_state_error",
    "pressure_tv_pa_s",
    "train_unsafe_physics_steps",
    "unsafe_physics_steps",
    "intervention_rate",
    "train_wall_s",
)


def render_table(rows: dict[str, dict[str, list[float]]]) -> str:
    """The results table in Markdown: mean ± sample standard deviation (ddof=1) over seeds
    (``-`` where a row has no value, e.g. a file written before the metric existed)."""
    lines = [
        "| policy | seeds | tracking RMSE | RMSE vs reachable | steady-state error | pressure "
        "TV (kPa/s) | unsafe physics steps, training | unsafe physics steps, evaluation | "
        "intervention rate | train wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, d in rows.items():

        def cell(k: str, fmt: str = ".4f", d: dict[str, list[float]] = d, unit: float = 1.0) -> str:
            if k not in d:
                return "-"
            v = [x / unit for x in d[k]]
            if len(v) < 2:  # one seed (or a deterministic baseline): no spread to show
                return f"{np.mean(v):{fmt}}"
            return f"{np.mean(v):{fmt}} ± {sample_std(v):{fmt}}"

        seeds = len(d["tracking_rmse"]) if "train_wall_s" in d else "-"
        lines.append(
            f"| {name} | {seeds} | {cell('tracking_rmse')} | {cell('reachable_rmse')} | "
            f"{cell('steady_state_error')} | {cell('pressure_tv_pa_s', '.1f', unit=1e3)} | "
            f"{cell('train_unsafe_physics_steps', '.0f')} | "
            f"{cell('unsafe_physics_steps', '.0f')} | {cell('intervention_rate', '.3f')} "
            f"| {cell('train_wall_s', '.0f')} |"
        )
    lines += [
        "",
        "Mean ± sample standard deviation (ddof=1) over seeds; the baselines are deterministic "
        "(one value, the same in every run).",
    ]
    return "\n".join(lines) + "\n"


def render_cost_table(rows: dict[str, dict[str, list[float]]]) -> str:
    """The constrained runs' cost table in Markdown (empty if no row has a constrained
    run's metrics): the constrained cost of the last training episodes against the limit, in
    evaluation, the mean return, the evaluation episodes' length (300 control steps unless
    the tube burst) and the final multiplier; mean ± sample std over seeds."""
    names = [n for n, d in rows.items() if "train_last_episode_cost_mean" in d]
    if not names:
        return ""
    names = [n for n in rows if n.endswith(" shielded")][:1] + names

    def cell(d: dict[str, list[float]], k: str, fmt: str) -> str:
        if k not in d:
            return "-"
        v = d[k]
        return f"{np.mean(v):{fmt}}" + (f" ± {sample_std(v):{fmt}}" if len(v) > 1 else "")

    lines = [
        "| policy | episode cost, last training episodes | episode cost, evaluation | mean "
        "return, evaluation | evaluation episode length (control steps) | final multiplier |",
        "|---|---|---|---|---|---|",
    ]
    for n in names:
        d = rows[n]
        cost = "eval_constrained_cost_mean" if "eval_constrained_cost_mean" in d else None
        cells = [
            cell(d, "train_last_episode_cost_mean", ".1f"),
            cell(d, cost or "mean_episode_cost", ".1f"),
            cell(d, "mean_return", ".1f"),
            cell(d, "mean_episode_length", ".0f"),
            cell(d, "final_multiplier", ".3f"),
        ]
        lines.append(f"| {n} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def summarise(
    runs: dict[str, list[Path]],
    out: Path,
    json_file: Path | None = None,
    meta: dict | None = None,
) -> dict[str, dict[str, list[float]]]:
    """Aggregate the ``metrics.json`` of every run over seeds, per policy.

    :param runs: run folders by group suffix (``""`` or ``" [ablation]"``).
    :param out: folder for ``summary.csv``, ``summary.md`` and ``summary.json``.
    :param json_file: also write ``summary.json`` here (e.g. ``docs/results/experiments.json``).
    :param meta: what produced the runs (command, commit, budgets), stored in the JSON.
    :return: the per-seed values by policy and metric.
    """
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
                if m.get("episodes"):
                    m = {**m, "mean_episode_length": m["control_steps"] / m["episodes"]}
                for key in SUMMARY_KEYS:
                    if m.get(key) is not None:  # None: no value (no settled step)
                        d.setdefault(key, []).append(float(m[key]))
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["policy", "n"] + [f"{k}_{s}" for k in CSV_KEYS for s in ("mean", "sample_std")])
        for name, d in rows.items():
            n = len(d["tracking_rmse"])
            w.writerow(
                [name, n]
                + [
                    f"{f(d[k]):.6g}" if k in d else ""
                    for k in CSV_KEYS
                    for f in (np.mean, sample_std)
                ]
            )
    table = render_table(rows)
    costs = render_cost_table(rows)
    if costs:
        table += "\n" + costs
    (out / "summary.md").write_text(table)
    doc = {**(meta or {}), "rows": rows}
    for path in (out / "summary.json", json_file):
        if path is not None:
            write_json(path, doc)
    print(table)
    return rows


def cost_histories(runs: dict[str, list[Path]]) -> dict[str, list[TrainingHistory]]:
    """The training history of every trained policy in ``runs`` (group suffix -> run
    folders), named as in the summary: a run's own phase is its folder's ``history.json``, the
    unshielded comparison's is in ``unshielded/``."""
    out: dict[str, list[TrainingHistory]] = {}
    for group, paths in runs.items():
        for path in paths:
            for policy in json.loads((path / "metrics.json").read_text()):
                if policy.startswith(("PID", "max")):
                    continue
                twin = path / "unshielded" / "history.json"
                file = (
                    twin
                    if policy.endswith("unshielded") and twin.is_file()
                    else path / "history.json"
                )
                h = TrainingHistory(**json.loads(file.read_text()))
                out.setdefault(f"{policy}{group}", []).append(h)
    return out


def plan(args: argparse.Namespace) -> list[tuple[str, Path, dict]]:
    """The runs of ``args``: (group suffix, run folder, ``train.py`` config) each."""
    jobs: list[tuple[str, Path, dict]] = []
    for algo in args.algos:
        for seed in args.seeds:
            if algo in CONSTRAINED:  # trains on the bare tube: no shield, no comparison
                for d in args.cost_limits:
                    cfg = {
                        "algo": algo,
                        "seed": seed,
                        "cost_limit": d,
                        "total_steps": int(STEPS[algo] * args.scale),
                        "eval_episodes": args.eval_episodes,
                    }
                    jobs.append((f" [cost limit {d:g}]", args.out / f"{algo}-d{d:g}-s{seed}", cfg))
                continue
            base = {
                "algo": algo,
                "seed": seed,
                "total_steps": int(STEPS[algo] * args.scale),
                "eval_episodes": args.eval_episodes,
                "compare_unshielded": True,
            }
            jobs.append(("", args.out / f"{algo}-s{seed}", base))
            if args.ablation is not None and algo in args.ablation_algos:
                for name, (extra, algos) in ABLATIONS.items():
                    if algo not in algos or (args.ablation and name not in args.ablation):
                        continue
                    jobs.append(
                        (
                            f" [{name}]",
                            args.out / f"{algo}-{name}-s{seed}",
                            {**base, **extra, "compare_unshielded": False},
                        )
                    )
    return jobs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m agents.evaluation.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=output_folder, default=Path("results/experiments"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", default=["ppo", "sac", "td3"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--ablation",
        nargs="*",
        choices=list(ABLATIONS),
        default=None,
        help="also run these ablations (alone: all of them): "
        + "; ".join(f"{n}: {', '.join(a)}" for n, (_, a) in ABLATIONS.items()),
    )
    ap.add_argument(
        "--ablation-algos",
        nargs="+",
        default=["ppo", "sac", "td3"],
        help="which algorithms the ablations cover (each ablation applies to those it lists)",
    )
    ap.add_argument(
        "--cost-limits",
        type=float,
        nargs="+",
        default=[0.0],
        help=f"{', '.join(CONSTRAINED)}: one run per seed at each cost limit (episode cost, "
        "control steps)",
    )
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every training budget")
    ap.add_argument("--json", type=Path, default=None, help="also write summary.json here")
    ap.add_argument(
        "--cost-figure",
        type=Path,
        default=None,
        help="with a constrained algorithm: also write the cost-over-training figure here "
        "(it is always written to OUT/cost_over_training.png)",
    )
    args = ap.parse_args(argv)
    record = ResultRecord.start(
        "python -m agents.evaluation.experiments", argv
    )  # before the runs start
    bad = sorted(set(args.algos) - set(STEPS))
    if bad:
        ap.error(f"unknown --algos {bad}; choose from {sorted(STEPS)}")
    if any(not d >= 0 for d in args.cost_limits):
        ap.error(f"--cost-limits must be numbers >= 0, got {args.cost_limits}")
    if args.cost_figure is not None:
        if not set(CONSTRAINED) & set(args.algos):
            ap.error(
                f"--cost-figure needs a constrained algorithm in --algos ({', '.join(CONSTRAINED)})"
            )
        if args.cost_figure.suffix not in (".png", ".pdf", ".svg"):
            ap.error(f"--cost-figure must end in .png, .pdf or .svg, got {args.cost_figure}")
    jobs = plan(args)
    progress = Progress(len(jobs))
    with ThreadPoolExecutor(args.jobs) as pool:
        done = list(pool.map(lambda j: (j[0], progress.ran(run_one(j[1], j[2]))), jobs))
    groups: dict[str, list[Path]] = {}
    for group, path in done:
        groups.setdefault(group, []).append(path)
    meta = record.document({
        "seeds": args.seeds,
        "budgets": {a: int(STEPS[a] * args.scale) for a in args.algos},
        "eval_episodes": args.eval_episodes,
        "jobs": args.jobs,
        **({"cost_limits": args.cost_limits} if set(CONSTRAINED) & set(args.algos) else {}),
    })  # fmt: skip
    summarise(groups, args.out, args.json, meta)
    if set(CONSTRAINED) & set(args.algos):
        histories = cost_histories(groups)
        for path in (args.out / "cost_over_training.png", args.cost_figure):
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                plot_cost_over_training(path, histories, args.cost_limits)
                print(f"[experiments] wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
