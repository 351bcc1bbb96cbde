"""One benchmark agent with some of its hyperparameters changed, beside its recorded row.

``python -m bench.agent_ablation --task SoftTubeTracking-v0 --algo ppo --set gamma=0.995
[--history 4] [--steps 300000] [--seeds 0 1 2] [--residual-scale 0.1] [--jobs 2] [--json FILE]``

This trains ``--algo`` as the benchmark trains its agents
(:func:`agents.evaluation.benchmark.agent_run`): the task's shield, 4 stacked observations
(``--history``) and the factory's defaults, with each ``--set KEY=VALUE`` replacing one of
them. A ``-residual`` agent (``ppo-residual``) corrects the task's recorded retuned PID by at
most ``--residual-scale`` of the action range's half-width, as in the benchmark; a
``-scheduled`` one (``ppo-scheduled``) also sets that PID's gain and lookahead
(:mod:`agents.training.scheduled`). The values
are read as YAML, and all of them are checked as ``train.py`` checks them, before any training.
Each seed is evaluated on the task's held-out episodes. The command then prints the summary
beside the benchmark's recorded row of the same agent and the task's PID and reference rows,
all read from ``docs/results/benchmark.json``.

Use it to ask whether one setting explains a gap before tuning several. The discount is an
example: ``gamma`` 0.98 looks about 50 control steps (0.5 s) ahead.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import yaml

from agents.evaluation import benchmark as B
from agents.training.scheduled import DEFAULT_KP_SPAN
from soft_tube_gym.results import ResultRecord, write_json

RECORDED = B.RECORDED
HISTORY = B.HISTORY


def parse_set(values: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (values as YAML) into a mapping; a clear error for a bad one."""
    out = {}
    for item in values:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set takes KEY=VALUE, got {item!r}")
        out[key] = yaml.safe_load(value)
    return out


#: The agents ``--algo`` takes: the benchmark's algorithms, their residual and scheduled forms,
#: and RecurrentPPO (``ppo-lstm``, also scheduled), which the benchmark has not run.
ALGOS = ("ppo", "sac", "td3", "ppo-lstm", "ppo-residual", "sac-residual", "td3-residual",
         "ppo-scheduled", "sac-scheduled", "td3-scheduled", "ppo-lstm-scheduled")  # fmt: skip


def _unit(args: tuple) -> dict[str, Any]:
    setup, algo, seed, steps, history, episodes, residual, scale, overrides, scheduled, span = args
    return B.agent_run(
        setup, algo, seed, steps, history, episodes, residual, scale, overrides, scheduled, span
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.agent_ablation",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    ap.add_argument("--task", required=True, help="a task the benchmark recorded")
    ap.add_argument("--algo", required=True, choices=ALGOS)
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument(
        "--history", type=int, default=HISTORY,
        help=f"observations the agent sees (VecFrameStack; default {HISTORY}, the benchmark's)",
    )  # fmt: skip
    ap.add_argument("--steps", type=int, default=B.AGENT_STEPS)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument(
        "--residual-scale", type=float, default=None,
        help="a -residual agent's correction bound, a fraction of the action range's "
        f"half-width (default {B.RESIDUAL_SCALE}, the benchmark's)",
    )  # fmt: skip
    ap.add_argument(
        "--kp-span", type=float, default=None,
        help="a -scheduled agent's gain span: the proportional gain ranges over the tuned gain "
        "divided or multiplied by it (default 4, the benchmark's)",
    )  # fmt: skip
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    algo, form = B.split_agent(args.algo)
    residual_agent = form is not None
    if args.residual_scale is not None and not residual_agent:
        ap.error(f"--residual-scale is for a -residual or -scheduled agent, not {args.algo!r}")
    if args.kp_span is not None and form != "scheduled":
        ap.error(f"--kp-span is for a -scheduled agent, not {args.algo!r}")
    if args.residual_scale is None:
        args.residual_scale = B.RESIDUAL_SCALE
    record = ResultRecord.start("python -m bench.agent_ablation", argv)
    from agents.training.factory import check_hyperparams, load_hyperparams

    try:  # everything checked before any training
        overrides = parse_set(args.set)
        for key, flag in (("kp_span", "--kp-span"), ("residual_scale", "--residual-scale")):
            if key in overrides:
                raise ValueError(f"--set {key}: not a hyperparameter of {algo}; use {flag}")
        check_hyperparams(algo, {**load_hyperparams(algo), **overrides})
        if residual_agent:
            from agents.training.residual import check_scale

            check_scale(args.residual_scale, "--residual-scale")
        if args.kp_span is not None:
            from agents.training.scheduled import check_kp_span

            check_kp_span(args.kp_span, "--kp-span")
    except ValueError as e:
        ap.error(str(e))
    for name in ("steps", "jobs", "history"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be positive, got {getattr(args, name)}")
    doc = B._read_reuse(RECORDED)
    task = doc["tasks"].get(args.task)
    if task is None:
        ap.error(f"--task: {RECORDED.name} has no {args.task!r}; it has {sorted(doc['tasks'])}")
    # the benchmark's row of this agent, or (one the benchmark has not run, such as
    # ppo-lstm or ppo-lstm-scheduled) of PPO in the same form, which it extends
    recorded_algo = args.algo
    if algo == "ppo-lstm" and f"{args.algo}-history{HISTORY}" not in task.get("agents", {}):
        recorded_algo = "ppo" + (f"-{form}" if form else "")
    recorded = task.get("agents", {}).get(f"{recorded_algo}-history{HISTORY}")
    setup = B.TaskSetup.of(args.task)
    span = DEFAULT_KP_SPAN if args.kp_span is None else args.kp_span
    residual = None
    if residual_agent:  # the PID of the task's recorded row, as the benchmark corrects it
        residual = B.retuned_pid(setup, task["rows"]["pid_retuned"]["gains"])
    scale = args.residual_scale if residual_agent else None
    units = [
        (setup, algo, s, args.steps, args.history, doc["episodes"], residual,
         args.residual_scale, overrides, form == "scheduled", span)
        for s in args.seeds
    ]  # fmt: skip
    what = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "the benchmark's settings"
    if args.history != HISTORY:
        what += f", history {args.history}"
    if residual_agent and args.residual_scale != (recorded or {}).get(
        "residual_scale", B.RESIDUAL_SCALE
    ):
        what += f", residual scale {args.residual_scale}"
    if args.kp_span is not None:
        what += f", gain span {args.kp_span:g}"
    print(
        f"[ablation] {len(units)} runs of {args.algo} on {args.task} with {what}",
        file=sys.stderr,
        flush=True,
    )
    with ProcessPoolExecutor(args.jobs) as pool:
        runs = list(pool.map(_unit, units))
    result = B.summarise(algo, args.history, args.steps, runs, scale, form == "scheduled", span)
    rows = {k: task["rows"][k] for k in ("pid_retuned", "nmpc_privileged")}
    best = task["headroom"]["best_classical"]
    rows.setdefault(best, task["rows"][best])
    lines = [f"{args.task}, {args.algo} with {what} ({len(runs)} seeds):", ""]
    lines.append("| row | RMSE vs reachable | tracking RMSE |")
    lines.append("|---|---|---|")
    for name, r in rows.items():
        lines.append(f"| {name} | {r['reachable_rmse']:.4f} | {r['tracking_rmse']:.4f} |")

    def agent(label: str, a: dict[str, Any]) -> str:
        cells = [
            B.summary_cell(a["summary"][k], ".4f") for k in ("reachable_rmse", "tracking_rmse")
        ]
        return f"| {label} | {cells[0]} | {cells[1]} |"

    if recorded is not None:
        lines.append(agent(f"recorded {recorded_algo}, {recorded['steps']:,} steps", recorded))
    lines.append(agent(f"{args.algo} with {what}, {result['steps']:,} steps", result))
    result["gap_closed"] = B.gap_closed(task, result)
    closed = result["gap_closed"]
    lines += ["", f"gap closed (best classical row: {task['headroom']['best_classical']}): "
              f"{closed['reachable_rmse']:.1%} against the reachable target, "
              f"{closed['tracking_rmse']:.1%} in tracking RMSE (goal: 50 %)"]  # fmt: skip
    print("\n".join(lines))
    if args.json is not None:
        write_json(
            args.json,
            record.document(
                {
                    "task": args.task,
                    "algo": args.algo,
                    "overrides": overrides,
                    "history": args.history,
                    "agent": result,
                    "recorded": recorded,
                    "recorded_algo": recorded_algo,
                    "rows": rows,
                }
            ),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
