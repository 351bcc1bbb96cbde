"""The measured numbers of the README and the documentation pages, rendered from the result
files in ``docs/results/``.

``python -m bench.readme [--check]``

Every measured number in ``README.md`` and ``docs/*.md`` sits between
``<!-- generated: NAME -->`` and ``<!-- /generated -->`` and is rendered here from a file that a
named command wrote (its ``command`` field is shown beside it). Each block lives on one page,
wherever its section is; the command rewrites the blocks of every page, and ``--check`` exits
1, naming page and block, when a page differs from what the files say (a test runs it). The
text outside the blocks states no measured number.

To regenerate everything at a commit (about 1.5 h on 2 cores, most of it the experiments): run
the commands of ``scripts/regenerate-results`` in order, then this one.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation.experiments import render_cost_table, render_table, sample_std
from agents.training.factory import CONSTRAINED, LABELS
from bench import describe_machine
from bench.mismatch import render as render_mismatch

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
CALIBRATION = ROOT / "soft_tube_gym" / "physics" / "calibration.json"
BLOCK = re.compile(r"(<!-- generated: ([\w-]+) -->\n)(.*?)(<!-- /generated -->)", re.S)


def _load(name: str) -> dict[str, Any]:
    path = RESULTS / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: run the command that writes it")
    return json.loads(path.read_text())


#: Modules a recorded command names that have since moved (agents/ grouped in rooms).
MOVED = {
    f"agents.{m}": f"agents.{room}.{m}"
    for room, modules in {
        "training": ("run", "rl_zoo", "sweep"),
        "controllers": ("tune_pid", "nmpc"),
        "evaluation": ("experiments", "compare_shields", "diagnose", "videos", "benchmark"),
    }.items()
    for m in modules
}
# soft_tube_gym.materials (fits to tensile data) became soft_tube_gym.tensile: the name collided
# with soft_tube_gym.physics.materials (the strain energies)
MOVED.update({f"soft_tube_gym.materials.{m}": f"soft_tube_gym.tensile.{m}" for m in
              ("fit", "treloar", "data", "file", "stress", "equilibrium")})  # fmt: skip


def _cmd(d: dict[str, Any]) -> str:
    """The command a result file records, as run, and today's spelling if its module moved."""
    command = d["command"]
    now = re.sub(
        r"python -m ((?:agents|soft_tube_gym)[\w.]*)",
        lambda m: f"python -m {MOVED.get(m.group(1), m.group(1))}",
        command,
    )  # fmt: skip
    return f"`{command}`" + (f" (today `{now}`)" if now != command else "")


def _source(*docs: dict[str, Any]) -> str:
    return "; ".join(_cmd(d) for d in docs if "command" in d)


def _minsec(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"


def _job(name: str) -> str:
    """A timed train.py run (a file of ``bench.main_job``): its time and the table it printed."""
    from agents.training.run import SUMMARY_COLUMNS, summary_rows

    d = _load(name)
    lines = [
        f"Measured by {_cmd(d)} (`docs/results/{name}`, commit {d['commit']}): "
        f"`{d['train_command']}` took **{_minsec(d['wall_s'])}** on "
        f"{describe_machine(d['machine'])}, once `.venv` exists, and printed (held-out "
        "episodes: RMSE of `lam_t` against the target and against the reachable target, the "
        "steady-state error, the commanded pressure's total variation, unsafe physics steps in "
        "evaluation and in training, the shield's intervention rate):",
        "",
        "| " + " | ".join(SUMMARY_COLUMNS) + " |",
        "|" + "---|" * len(SUMMARY_COLUMNS),
        *("| " + " | ".join(row) + " |" for row in summary_rows(d["metrics"])),
    ]
    return "\n".join(lines) + "\n"


def main_job() -> str:
    """The main job's time and printed table (``main_job.json``)."""
    return _job("main_job.json")


def first_run() -> str:
    """A new user's first run on a fresh clone (``first_run.json``)."""
    d = _load("first_run.json")
    compile_s = (
        "" if d["warmup_s"] is None else f", of which compiling the kernels {d['warmup_s']:.0f} s"
    )
    return (
        f"Measured by {_cmd(d)} (`docs/results/first_run.json`, commit {d['commit']}) on "
        f"{describe_machine(d['machine'])}: on a fresh clone, `{d['train_command']}` took "
        f"**{_minsec(d['first_s'])}** the first time (building `.venv`{compile_s}) and "
        f"**{_minsec(d['warm_s'])}** the second (the same command with `--force`: its folder "
        "holds the first run now).\n"
    )


def smoke_job() -> str:
    """The one-minute try's time and printed table (``smoke_job.json``)."""
    return _job("smoke_job.json")


def paper() -> str:
    p, c = _load("paper.json"), json.loads(CALIBRATION.read_text())
    r = c["residuals"]
    lo, hi = p["default_input_bounds_pa"]
    return (
        f"From `{c['source']}` (`soft_tube_gym/physics/calibration.json`): "
        f"**`mu = {c['mu_pa']:,.0f} Pa`, `eta = {c['eta_pa_s']:,.0f} Pa s`**; residuals: peak "
        f"{r['peak'] * 100:+.2f} %, plateau {r['plateau'] * 100:+.2f} %, order of magnitude "
        f"{r['order_of_magnitude']:+.3f} decades. At these values, {_cmd(p)} "
        f"(`docs/results/paper.json`) finds every feature of the paper's run "
        f"({sum(p['checks'].values())} of {len(p['checks'])} checks hold): the safe pressure "
        f"follows the nominal one to **{p['peak_safe_pressure_pa'] / 1e3:.2f} kPa**, then drops "
        f"to a plateau of **{p['plateau_pressure_pa'] / 1e3:.2f} kPa**; the shield is active "
        f"from {p['first_active_s']:.3f} s to {p['last_active_s']:.3f} s, and only at margins "
        f"`h` below {p['max_active_margin_fraction'] * 100:.1f} % of `W_safe`; the axial "
        f"stretch changes by {p['axial_change_while_active']:+.2f} while it is active; the "
        f"circumferential rates span {p['circumferential_to_axial_rate_range']:.1f} times the "
        f"axial ones; the stretches are still settling at 1 s (distance "
        f"{p['distance_from_rest_at_end']:.3f} from rest); minimum `h` "
        f"{p['h_min_j_m3']:+.2g} J/m^3. The shield's default pressure bounds on this tube "
        f"(not used in the paper's scenario) are [{lo / 1e3:.2f}, {hi / 1e3:.2f}] kPa.\n"
    )


def dip() -> str:
    d, p = _load("dip.json"), _load("paper.json")
    rows = {row["dt_s"]: row for row in d["rows"]}
    at = rows[1e-4]

    def seq(key: str) -> str:
        return ", ".join(f"{row[key]:.3g}" for row in d["rows"])

    steps = ", ".join(f"{row['dt_s']:g}" for row in d["rows"])
    return (
        "| constraint | minimum `h` (J/m^3) | options of `python -m shields.paper` |\n"
        "|---|---|---|\n"
        f"| the paper's printed constraint (missing `a1 h'`) | **{at['paper_form']:.3g}** | "
        "`--form paper --no-sampled-data` |\n"
        f"| correct HOCBF, continuous-time QP only | **{at['correct_no_check']:.3g}** | "
        "`--no-sampled-data` |\n"
        f"| correct HOCBF + sampled-data check (default) | **{at['correct_with_check']:+.2g}** | "
        "(default) |\n\n"
        f"At `dt` = {steps} s ({_cmd(d)}, `docs/results/dip.json`), the minimum `h` "
        f"(J/m^3) is {seq('paper_form')} with the paper's constraint, {seq('correct_no_check')} "
        f"with the correct HOCBF alone and {seq('correct_with_check')} with the sampled-data "
        f"check, which corrects {p['sampled_data_corrections']} of {p['steps']:,} steps of the "
        "paper's run.\n"
    )


def randomized() -> str:
    d = _load("randomized.json")
    pol = d["policies"]
    unsafe = sum(m["unsafe_physics_steps"] for m in pol.values())
    steps = {m["physics_steps"] for m in pol.values()}
    rand = ", ".join(f'"{k}": {v:g}' for k, v in d["randomize"].items())
    return (
        f"On {d['episodes']} held-out episodes with `randomize={{{rand}}}` and the default "
        f"shield (`modulus_uncertainty = {d['modulus_uncertainty']:g}`), the policies "
        f"{', '.join(pol)} had **{unsafe} unsafe physics steps** in all "
        f"({' / '.join(f'{s:,}' for s in sorted(steps))} physics steps each; {_cmd(d)}, "
        "`docs/results/randomized.json`).\n"
    )


def thickness() -> str:
    d = _load("thickness.json")
    rows = d["rows"]
    inside = [r for r in rows if r["plant_wall"] >= r["model_wall"]]
    thinner = [r for r in rows if r["plant_wall"] < r["model_wall"]]
    ratio = {(r["plant_wall"] / r["model_wall"]): r["worst_w_ratio"] for r in inside}
    near = min(k for k in ratio if k > 1)
    far = max(ratio)
    out = (
        f"Measured by {_cmd(d)} ({d['tubes']} tubes under maximum, bang-bang and random "
        f"pressures, {rows[0]['physics_steps']:,} physics steps per pair, "
        "`docs/results/thickness.json`): every plant at least as thick as the model had "
        f"**{sum(r['unsafe_physics_steps'] for r in inside)} unsafe physics steps**, with the "
        f"largest `W / W_safe` {ratio[near]:.7f} for a wall {near:.5g} times the model's and "
        f"{ratio[far]:.4f} at {far:.3g} times"
    )
    if thinner:
        worst = max(thinner, key=lambda r: r["worst_w_ratio"])
        out += (
            f", while a model {worst['model_wall'] / worst['plant_wall']:.3g} times as thick as "
            f"the plant let it over `W_safe` (largest `W / W_safe` {worst['worst_w_ratio']:.7f}, "
            f"on {worst['unsafe_physics_steps'] / worst['physics_steps']:.0%} of its physics "
            "steps)"
        )
    return out + ".\n"


def _mean(rows: dict, name: str, key: str) -> float:
    return float(np.mean(rows[name][key]))


def agents() -> str:
    d, mj = _load("experiments.json"), _load("main_job.json")
    rows = dict(d["rows"])
    budgets = ", ".join(f"{a.upper()} {n:,}" for a, n in d["budgets"].items())
    nmpc_row, nmpc_note = _nmpc_row(rows, d["eval_episodes"])
    if nmpc_row is not None:  # the reference goes right under the PID
        items = list(rows.items())
        at = 1 + [k for k, _ in items].index("PID + feedforward, shielded")
        rows = dict(items[:at] + [nmpc_row] + items[at:])
    lines = [
        f"Produced by {_cmd(d)} at commit "
        f"{d['commit']} (`docs/results/experiments.json`): budgets {budgets} control steps; "
        f"seeds {', '.join(map(str, d['seeds']))}; each shielded run paired with the same agent "
        f"trained unshielded; {d['eval_episodes']} held-out episodes; wall times with "
        f"{d['jobs']} runs sharing the 2 cores." + nmpc_note,
        "",
        render_table(rows).rstrip("\n"),
        "",
    ]
    shielded = [
        n for n in rows if n.split(" [")[0].endswith(" shielded") and "train_wall_s" in rows[n]
    ]
    unshielded = [n for n in rows if " unshielded" in n]
    pid = "PID + feedforward, shielded"
    train_unsafe = sum(sum(rows[n].get("train_unsafe_physics_steps", [0])) for n in shielded)
    eval_unsafe = sum(sum(rows[n]["unsafe_physics_steps"]) for n in shielded)
    if train_unsafe == 0 and eval_unsafe == 0:
        lines.append(
            "- **Shielded agents had zero violations** in all of training (every physics step "
            "of every run, ablations included) and in evaluation."
        )
    else:
        lines.append(
            f"- **Shielded agents violated**: {train_unsafe:.0f} unsafe physics steps in "
            f"training, {eval_unsafe:.0f} in evaluation (see the failure flags)."
        )
    if unshielded:

        def span(names: list[str], key: str, fmt: str = ".3f") -> str:
            v = [_mean(rows, n, key) for n in names]
            return f"{min(v):{fmt}}-{max(v):{fmt}}"

        lines.append(
            f"- Unshielded agents left the safe set in "
            f"{span(unshielded, 'unsafe_physics_steps', ',.0f')} of the evaluation's physics "
            f"steps (means over seeds). Their tracking RMSE ({span(unshielded, 'tracking_rmse')}) "
            "counts reaching the unreachable targets by leaving the safe set; against the "
            f"reachable targets they are at {span(unshielded, 'reachable_rmse')}, the shielded "
            f"agents at {span(shielded, 'reachable_rmse')}."
        )
    for key, what in (("tracking_rmse", "tracking RMSE"), ("reachable_rmse", "RMSE vs reachable")):
        best = min(shielded, key=lambda n, key=key: _mean(rows, n, key))
        b, p = _mean(rows, best, key), _mean(rows, pid, key)
        spread = sample_std(rows[best][key])
        verdict = "beats" if b < p else "**does not beat** (target not met)"
        lines.append(
            f"- {what}: the best shielded agent, {best}, at {b:.5f} ± {spread:.5f} "
            f"{verdict} the tuned PID's {p:.5f} ({(b / p - 1) * 100:+.2f} %)."
        )
    if all("steady_state_error" in rows[n] for n in (pid, *shielded)):
        for name in [n for n in shielded if " [" not in n or n.endswith("[residual]")]:
            lines.append(
                f"- {name}: steady-state error {_mean(rows, name, 'steady_state_error'):.4f} "
                f"and pressure TV {_mean(rows, name, 'pressure_tv_pa_s') / 1e3:.1f} kPa/s, "
                f"against the PID's {_mean(rows, pid, 'steady_state_error'):.4f} and "
                f"{_mean(rows, pid, 'pressure_tv_pa_s') / 1e3:.1f} kPa/s."
            )
    main = next(k for k in mj["metrics"] if k.endswith("shielded") and "PID" not in k)
    m, p = mj["metrics"][main], mj["metrics"][pid]
    lines.append(
        f"- The main job (`docs/results/main_job.json`, seed 0): {main} {m['tracking_rmse']:.4f} "
        f"/ {m['reachable_rmse']:.4f} (tracking / vs reachable) against the PID's "
        f"{p['tracking_rmse']:.4f} / {p['reachable_rmse']:.4f}; "
        f"{m['train_unsafe_physics_steps']} unsafe physics steps in training."
    )
    for algo in ("SAC", "TD3"):
        base = f"{algo} shielded"
        ex, pen = f"{base} [executed_action]", f"{base} [intervention_penalty]"
        if not {base, ex, pen} <= set(rows):
            continue
        ir = {n: _mean(rows, n, "intervention_rate") for n in (base, ex, pen)}
        rm = {n: _mean(rows, n, "tracking_rmse") for n in (base, ex, pen)}
        lines.append(
            f"- {algo} ablations: intervention rate {ir[base]:.3f} -> {ir[ex]:.3f} with the "
            f"executed action stored, {ir[pen]:.3f} with the intervention penalty; tracking "
            f"RMSE {rm[base]:.4f} -> {rm[ex]:.4f} / {rm[pen]:.4f}."
        )
    return "\n".join(lines) + "\n"


#: the NMPC horizon shown in the agents table (the others are in the ``nmpc`` block)
NMPC_TABLE_HORIZON = "nmpc-0.1s"


def _nmpc_row(rows: dict, episodes: int) -> tuple[tuple[str, dict] | None, str]:
    """The NMPC reference's row for the agents table, from ``nmpc.json`` when it covers the
    same held-out episodes, and the sentence that names its source. Its PID row must equal the
    experiments' (both deterministic): a difference means the two files describe different
    environments, and the table would mix them."""
    if not (RESULTS / "nmpc.json").is_file():
        return None, ""
    n = _load("nmpc.json")
    if n["episodes"] != episodes or NMPC_TABLE_HORIZON not in n["rows"]:
        return None, ""
    pid = "PID + feedforward, shielded"
    for key in ("tracking_rmse", "reachable_rmse"):
        a, b = float(np.mean(rows[pid][key])), float(n["rows"]["pid"][key])
        if abs(a - b) > 1e-9 * abs(a):
            raise ValueError(
                f"nmpc.json's PID {key} {b} differs from experiments.json's {a}: rerun the "
                "command of the older file"
            )
    r = n["rows"][NMPC_TABLE_HORIZON]
    keys = ("tracking_rmse", "reachable_rmse", "unsafe_physics_steps", "intervention_rate")
    keys += tuple(k for k in ("steady_state_error", "pressure_tv_pa_s") if r.get(k) is not None)
    row = {k: [float(r[k])] for k in keys}
    name = f"NMPC reference, {r['horizon_s']:g} s ahead, shielded"
    note = (
        f" The NMPC row: {_cmd(n)} at commit {n['commit']} (`docs/results/nmpc.json`), "
        "the same held-out episodes."
    )
    return (name, row), note


#: The benchmark tasks whose graded diagnosis is recorded (``diagnosis_<task>.json``).
DIAGNOSED_TASKS = ("SoftTubeUnknownPlant", "SoftTubeTracking", "SoftTubePneumatic")


def diagnosis_tasks() -> str:
    """Where each benchmark task's error comes from, for its PID, its privileged reference and
    PPO: the RMS error where the target is reachable and where it is beyond the plant's reach
    (``diagnosis_<task>.json``, written by ``agents.evaluation.diagnose --task``)."""
    lines = []
    table = [
        "| task | policy | RMSE vs reachable | RMS where the target is reachable (steps) | "
        "RMS where it is beyond reach (steps) | share of the squared error beyond reach |",
        "|---|---|---|---|---|---|",
    ]
    for task in DIAGNOSED_TASKS:
        name = f"diagnosis_{task}.json"
        d = _load(name)
        lines.append(f"- {task}: {_cmd(d)} at commit {d['commit']} (`docs/results/{name}`).")
        for policy, r in d["rows"].items():
            n = sum(b["steps"] for b in r["bins"].values())
            total = n * r["reachable_rmse"] ** 2
            k = r["clamped_steps"]
            inside = (total * (1 - r["clamped_share"]) / (n - k)) ** 0.5 if n > k else math.nan
            beyond = (total * r["clamped_share"] / k) ** 0.5 if k else math.nan
            table.append(
                f"| {task} | {policy} | {r['reachable_rmse']:.4f} | {inside:.4f} ({n - k}) | "
                f"{beyond:.4f} ({k}) | {r['clamped_share'] * 100:.0f} % |"
            )
    intro = (
        "Each task's held-out episodes under its default shield: the retuned PID, the "
        "privileged NMPC (the reference) and one PPO seed trained as the benchmark trains it "
        "(300,000 steps, 4 stacked observations). The squared error against the reachable "
        "target is split into the steps whose target the plant can reach and those where it "
        "is beyond reach (the tube should sit at the edge of the safe set). The commands ran "
        "in a clean worktree of the commit named; their JSON was copied here:"
    )
    return "\n".join([intro, "", *lines, "", *table]) + "\n"


def ablations() -> str:
    """The benchmark agents with one setting changed (``ablation_*.json``, written by
    ``bench.agent_ablation``), beside the recorded agent of the same task, each with the
    fraction of the task's gap it closes (against the best classical row of
    ``benchmark.json``, from the rows the ablation recorded)."""
    from agents.evaluation.benchmark import gap_closed, summary_cell

    bench = _load("benchmark.json")["tasks"]

    def closed(task: str, rows: dict[str, Any], agent: dict[str, Any]) -> str:
        if task not in bench:
            raise ValueError(f"an ablation of {task}, which benchmark.json does not record")
        best = bench[task]["headroom"]["best_classical"]
        frac = gap_closed({"rows": {**bench[task]["rows"], **rows},
                           "headroom": {"best_classical": best}}, agent)  # fmt: skip
        return ", ".join("n/a (no gap)" if math.isnan(frac[k]) else f"{frac[k]:.1%}"
                         for k in ("reachable_rmse", "tracking_rmse"))  # fmt: skip

    lines = [
        "| task | agent | change | steps per seed | RMSE vs reachable | tracking RMSE | "
        "gap closed (reachable, tracking) | command, commit |",
        "|---|---|---|---|---|---|---|---|",
    ]
    recorded_done = set()
    docs = [(path, _load(path.name)) for path in sorted(RESULTS.glob("ablation_*.json"))]
    for path, d in sorted(docs, key=lambda pd: (pd[1]["task"], pd[0].name)):
        task = d["task"].removesuffix("-v0")
        rec = d.get("recorded")
        rec_algo = d.get("recorded_algo", d["algo"])  # PPO's row beside a new algorithm's
        a = d["agent"]
        agent_name = d["algo"]  # the agent as --algo named it (ppo-residual)
        if rec is not None and (task, rec_algo) not in recorded_done:
            recorded_done.add((task, rec_algo))
            lines.append(
                f"| {task} | {rec_algo} | none (the benchmark's row) | {rec['steps']:,} | "
                f"{summary_cell(rec['summary']['reachable_rmse'], '.4f')} | "
                f"{summary_cell(rec['summary']['tracking_rmse'], '.4f')} | "
                f"{closed(d['task'], d['rows'], rec)} | `benchmark.json` |"
            )
        change = ", ".join(f"{k}={v}" for k, v in d["overrides"].items())
        if rec_algo != agent_name:
            change = ", ".join(x for x in (f"the algorithm ({rec_algo} -> {agent_name})", change)
                               if x)  # fmt: skip
        history = d.get("history", a.get("history", 4))
        if history != 4:
            change = ", ".join(x for x in (change, f"history {history}") if x)
        if a["steps"] != (rec or {}).get("steps", a["steps"]):
            change = ", ".join(x for x in (change, "budget") if x)
        scale = a.get("residual_scale")
        if scale is not None and scale != (rec or {}).get("residual_scale", scale):
            change = ", ".join(x for x in (change, f"residual scale {scale}") if x)
        span = a.get("kp_span")
        if span is not None and span != (rec or {}).get("kp_span", span):
            change = ", ".join(x for x in (change, f"gain span {span:g}") if x)
        lines.append(
            f"| {task} | {agent_name} | {change or 'none'} | {a['steps']:,} | "
            f"{summary_cell(a['summary']['reachable_rmse'], '.4f')} | "
            f"{summary_cell(a['summary']['tracking_rmse'], '.4f')} | "
            f"{closed(d['task'], d['rows'], a)} | "
            f"`{d['command']}`, {d['commit']} (`docs/results/{path.name}`) |"
        )
    return "\n".join(lines) + "\n"


def information() -> str:
    """What the privileged reference's two privileges are worth on each task
    (``information_*.json``, written by ``diagnose --information``), between the benchmark's
    nominal NMPC (neither) and its reference (both) from ``benchmark.json``."""
    from agents.evaluation.diagnose import INFORMATION

    bench = _load("benchmark.json")
    names = {
        "nominal": "NMPC, nominal model, measured state (`nmpc_nominal`)",
        **{name: name for name in INFORMATION},
        "privileged": "NMPC, true plant and state (`nmpc_privileged`, the reference)",
    }
    docs = [(path, _load(path.name)) for path in sorted(RESULTS.glob("information_*.json"))]
    if not docs:
        raise FileNotFoundError(f"{RESULTS}/information_*.json: run diagnose --information")
    order = list(bench["tasks"])  # the benchmark's order of the tasks
    docs.sort(key=lambda pd: order.index(pd[1]["task"]) if pd[1]["task"] in order else -1)
    tasks = [d["task"] for _, d in docs]
    lines = [
        "Each cell: RMSE against the reachable target / tracking RMSE on the task's held-out "
        f"episodes under its shield (the benchmark's {bench['episodes']}).",
        "",
        "| row | " + " | ".join(f"`{t}`" for t in tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    labels = {"pid": "PID retuned (`pid_retuned`)", **names}
    cells: dict[str, list[str]] = {k: [] for k in labels}
    for path, d in docs:
        if d["task"] not in bench["tasks"] or d["episodes"] != bench["episodes"]:
            raise ValueError(
                f"{path.name}: {d['task']} on {d['episodes']} episodes, which benchmark.json "
                f"does not record (it has {sorted(bench['tasks'])} on {bench['episodes']})"
            )
        rows = bench["tasks"][d["task"]]["rows"]
        pids = [r for k, r in d["rows"].items() if k.startswith("PID retuned")]
        missing = [k for k in INFORMATION if k not in d["rows"]]
        if len(pids) != 1 or missing:
            raise ValueError(
                f"{path.name} lacks rows ({missing or 'the PID'}): run diagnose --information"
            )
        ours, theirs = pids[0]["reachable_rmse"], rows["pid_retuned"]["reachable_rmse"]
        if not math.isclose(ours, theirs, rel_tol=1e-9):
            raise ValueError(
                f"{path.name}: its PID's RMSE {ours!r} is not benchmark.json's {theirs!r} "
                "(other gains or episodes): run both at one commit"
            )
        got = {"pid": pids[0], "nominal": rows["nmpc_nominal"],
               "privileged": rows["nmpc_privileged"], **d["rows"]}  # fmt: skip
        for key in labels:
            row = got[key]
            cells[key].append(f"{row['reachable_rmse']:.4f} / {row['tracking_rmse']:.4f}")
    for key, label in labels.items():
        lines.append(f"| {label} | " + " | ".join(cells[key]) + " |")
    sources = "; ".join(
        f"{_cmd(d)} at {d['commit']} (`docs/results/{path.name}`)" for path, d in docs
    )
    lines += ["", f"The middle rows: {sources}. The others: `docs/results/benchmark.json`."]
    return "\n".join(lines) + "\n"


def gain_oracle() -> str:
    """What choosing the PID's gains per plant is worth on each task (``gain_oracle_*.json``,
    written by ``python -m agents.evaluation.gain_oracle``)."""
    bench = _load("benchmark.json")
    docs = [(path, _load(path.name)) for path in sorted(RESULTS.glob("gain_oracle_*.json"))]
    if not docs:
        raise FileNotFoundError(f"{RESULTS}/gain_oracle_*.json: run agents.evaluation.gain_oracle")
    order = list(bench["tasks"])
    docs.sort(key=lambda pd: order.index(pd[1]["task"]) if pd[1]["task"] in order else -1)
    lines = [
        "RMSE against the reachable target on the task's held-out episodes under its shield; "
        "the gains chosen per episode from a grid of the proportional gain (the retuned one "
        "times 0.25 to 4) and the lookahead, the other gains as tuned.",
        "",
        "| task | PID retuned | gains chosen in hindsight | gap closed | reference | "
        "second half: PID retuned | second half: gains chosen on the first half |",
        "|---|---|---|---|---|---|---|",
    ]
    for path, d in docs:
        task = bench["tasks"].get(d["task"])
        if task is None or d["episodes"] != bench["episodes"]:
            raise ValueError(f"{path.name}: {d['task']} on {d['episodes']} episodes, which "
                             "benchmark.json does not record")  # fmt: skip
        ours, theirs = d["pid_retuned"], task["rows"]["pid_retuned"]["reachable_rmse"]
        if not math.isclose(ours, theirs, rel_tol=1e-9):
            raise ValueError(
                f"{path.name}: its PID's RMSE {ours!r} is not benchmark.json's {theirs!r} "
                "(other gains or episodes): run both at one commit"
            )
        cv = d["cross_validated"]
        lines.append(
            f"| `{d['task']}` | {ours:.4f} | {d['hindsight']:.4f} | "
            f"{d['hindsight_gap_closed']:.0%} | {d['reference']:.4f} | "
            f"{cv['pid_retuned_second_half']:.4f} | {cv['chosen_on_first_half']:.4f} |"
        )
    sources = "; ".join(
        f"{_cmd(d)} at {d['commit']} (`docs/results/{path.name}`)" for path, d in docs
    )
    lines += ["", f"Produced by {sources}."]
    return "\n".join(lines) + "\n"


def diagnosis() -> str:
    """Where the tracking error comes from, by time since the target changed
    (``diagnosis.json``)."""
    d = _load("diagnosis.json")
    names = list(d["rows"])
    lines = [
        f"Produced by {_cmd(d)} at commit {d['commit']} (`docs/results/diagnosis.json`): "
        f"{d['episodes']} held-out episodes under the default shield. Each cell: the share of "
        "the policy's squared error against the reachable target, the RMS error in those "
        "steps, and how many of them had the pressure at the end of its range or changed by "
        "the shield.",
        "",
        "| control steps since the target changed | steps | "
        + " | ".join(f"{n}: share, rms, at a bound or shielded" for n in names)
        + " |",
        "|---|---|" + "---|" * len(names),
    ]
    first = d["rows"][names[0]]["bins"]
    for b in first:
        cells = [
            f"{r['bins'][b]['share'] * 100:.1f} %, {r['bins'][b]['rms']:.4f}, "
            f"{r['bins'][b]['limited'] * 100:.0f} %"
            for r in d["rows"].values()
        ]
        lines.append(f"| {b} | {first[b]['steps']} | " + " | ".join(cells) + " |")
    lines.append(
        "| all (RMSE vs reachable) | - | "
        + " | ".join(f"{r['reachable_rmse']:.4f}" for r in d["rows"].values())
        + " |"
    )
    return "\n".join(lines) + "\n"


def _jobs(d: dict) -> str:
    """How the benchmark's task times add up: one task at a time, or ``jobs`` at a time."""
    jobs = int(d.get("jobs", 1))
    return "in all" if jobs == 1 else f"of task time, {jobs} tasks at a time"


def benchmark() -> str:
    """The graded benchmark's headroom table (``benchmark.json``)."""
    from agents.evaluation.benchmark import render as render_benchmark

    d = _load("benchmark.json")
    if "wall_s" in d:  # the run's own elapsed time (what it copied with --reuse took none)
        jobs = int(d.get("jobs", 1))
        took = f"{d['wall_s'] / 60:.0f} min" + (f", {jobs} runs at a time" if jobs > 1 else "")
    else:
        took = f"{sum(t['wall_s'] for t in d['tasks'].values()) / 60:.0f} min {_jobs(d)}"
    return (
        f"Produced by {_cmd(d)} at commit {d['commit']} (`docs/results/benchmark.json`; "
        f"{d['episodes']} held-out episodes per task, the PID tuned on {d['tuning_episodes']}; "
        f"{took}):\n\n" + render_benchmark(d)
    )


def nmpc() -> str:
    """The NMPC at each horizon against the PID (``nmpc.json``)."""
    n = _load("nmpc.json")
    pid = n["rows"]["pid"]
    lines = [
        f"Produced by {_cmd(n)} at commit {n['commit']} (`docs/results/nmpc.json`): "
        f"{n['episodes']} held-out episodes under the default shield; times from one process "
        "on the machine that ran the command (2 cores; the file does not record which).",
        "",
        "| policy | tracking RMSE | RMSE vs reachable | unsafe physics steps | intervention rate "
        "| ms per control step (solve) | IPOPT iterations per solve | failed solves |",
        "|---|---|---|---|---|---|---|---|",
        f"| PID + feedforward | {pid['tracking_rmse']:.4f} | {pid['reachable_rmse']:.4f} | "
        f"{pid['unsafe_physics_steps']} | {pid['intervention_rate']:.3f} | "
        f"{pid['ms_per_control_step']:.2f} | - | - |",
    ]
    for name, r in n["rows"].items():
        if name == "pid":
            continue
        lines.append(
            f"| NMPC, {r['horizon_s']:g} s ({r['horizon_steps']} steps) ahead | "
            f"{r['tracking_rmse']:.4f} | {r['reachable_rmse']:.4f} | "
            f"{r['unsafe_physics_steps']} | {r['intervention_rate']:.3f} | "
            f"{r['ms_per_control_step']:.1f} ({r['solve_ms_per_control_step']:.1f}) | "
            f"{r['ipopt_iterations_per_solve']:.1f} | {r['failed_solves']} |"
        )
    best = min((k for k in n["rows"] if k != "pid"), key=lambda k: n["rows"][k]["reachable_rmse"])
    b = n["rows"][best]
    lines += [
        "",
        f"- Best NMPC ({b['horizon_s']:g} s ahead) against the PID: tracking RMSE "
        f"{(b['tracking_rmse'] / pid['tracking_rmse'] - 1) * 100:+.2f} %, RMSE vs reachable "
        f"{(b['reachable_rmse'] / pid['reachable_rmse'] - 1) * 100:+.2f} %.",
    ]
    return "\n".join(lines) + "\n"


def predictive() -> str:
    """The predictive filter against the HOCBF-QP: the paper's scenario
    (``paper_predictive.json``) and the held-out episodes (``compare_shields.json``)."""
    pp, cs = _load("paper_predictive.json"), _load("compare_shields.json")
    c = pp["comparison"]
    h, p = c["hocbf"], c["predictive"]
    lines = [
        f"The paper's scenario: {_cmd(pp)} (`docs/results/paper_predictive.json`; the "
        f"filter re-solved every 1 ms over {p['horizon_s']:g} s, within the shield's default "
        "bounds on this tube).",
        "",
        "| shield | peak safe pressure (kPa) | plateau (kPa) | int abs(u_safe - u_nom) dt (Pa s) | "
        "min h (J/m^3) | wall time per physics step |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in (("HOCBF-QP", h), ("predictive filter + HOCBF-QP", p)):
        lines.append(
            f"| {name} | {r['peak_safe_pressure_pa'] / 1e3:.2f} | "
            f"{r['plateau_pressure_pa'] / 1e3:.2f} | {r['total_abs_intervention_pa_s']:.1f} | "
            f"{r['h_min_j_m3']:.2g} | {r['wall_s_per_physics_step'] * 1e6:,.3g} us |"
        )
    lines += [
        "",
        f"Under policies, on {cs['episodes']} held-out episodes: {_cmd(cs)} at commit "
        f"{cs['commit']} (`docs/results/compare_shields.json`; filter {cs['horizon_steps']} "
        "control steps ahead).",
        "",
        "| policy, shield | tracking RMSE | RMSE vs reachable | intervention rate | "
        "mean abs(u_safe - u_nom) (Pa) | unsafe physics steps | ms per control step | "
        "failed solves |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in cs["rows"].items():
        lines.append(
            f"| {name} | {r['tracking_rmse']:.4f} | {r['reachable_rmse']:.4f} | "
            f"{r['intervention_rate']:.3f} | {r['mean_abs_intervention_pa']:,.0f} | "
            f"{r['unsafe_physics_steps']} | {r['ms_per_control_step']:.1f} | "
            f"{r.get('failed_solves', '-')} |"
        )
    dev = p["total_abs_intervention_pa_s"] / h["total_abs_intervention_pa_s"] - 1
    cost = p["wall_s_per_physics_step"] / h["wall_s_per_physics_step"]
    which = "less" if dev < 0 else "more"
    peak = p["peak_safe_pressure_pa"] / h["peak_safe_pressure_pa"] - 1
    lines += [
        "",
        f"- On the paper's scenario the filter is **{which} conservative** than the QP alone: "
        f"its total change of the nominal pressure (int abs(u_safe - u_nom) dt) is "
        f"{dev * 100:+.2f} % against the QP's, its peak safe pressure {peak * 100:+.1f} % "
        "(it holds "
        "each pressure over a whole control period in its model, so it brakes earlier than a "
        f"QP that acts every physics step), and it costs {cost:,.0f} times the QP's compute "
        "per physics step. It first changes the nominal pressure at "
        f"{p['changed_from_s']:.3f} s, the QP alone at {h['changed_from_s']:.3f} s (the "
        "filter's own changes do not set the QP's status flags).",
    ]
    for policy in dict.fromkeys(n.rsplit(", ", 1)[0] for n in cs["rows"]):
        a, b = cs["rows"][f"{policy}, HOCBF-QP"], cs["rows"][f"{policy}, predictive filter"]
        lines.append(
            f"- Under {policy}: intervention rate {a['intervention_rate']:.3f} -> "
            f"{b['intervention_rate']:.3f}, mean abs(u_safe - u_nom) "
            f"{a['mean_abs_intervention_pa']:,.0f} -> {b['mean_abs_intervention_pa']:,.0f} Pa, "
            f"RMSE vs reachable {a['reachable_rmse']:.4f} -> {b['reachable_rmse']:.4f}, "
            f"{a['ms_per_control_step']:.1f} -> {b['ms_per_control_step']:.1f} ms per control step."
        )
    return "\n".join(lines) + "\n"


def constrained() -> str:
    """Shielded PPO against PPO-Lagrangian on the bare tube (``constrained.json``)."""
    d = _load("constrained.json")
    rows = d["rows"]
    constrained_labels = tuple(LABELS[a] for a in CONSTRAINED)
    lag = [n for n in rows if n.startswith(constrained_labels)]
    shielded, bare = "PPO shielded", "PPO unshielded"
    limits = ", ".join(f"{c:g}" for c in d.get("cost_limits", []))
    lines = [
        f"Produced by {_cmd(d)} at commit {d['commit']} "
        f"(`docs/results/constrained.json`): {d['budgets']['ppo']:,} control steps each; seeds "
        f"{', '.join(map(str, d['seeds']))}; the constrained baselines at cost limits {limits} "
        f"(episode cost: control steps with a violation per 300-step episode); "
        f"{d['eval_episodes']} held-out episodes; {d['jobs']} runs sharing the 2 cores.",
        "",
        render_table(rows).rstrip("\n"),
        "",
    ]
    if not any("steady_state_error" in r for r in rows.values()):
        lines[0] += (
            " The steady-state error and pressure TV columns are empty: this run predates "
            "those metrics."
        )

    def mean_std(name: str, key: str, fmt: str) -> str:
        v = rows[name][key]
        spread = f" ± {sample_std(v):{fmt}}" if len(v) > 1 else ""
        return f"{np.mean(v):{fmt}}{spread}"

    train_s = sum(rows[shielded]["train_unsafe_physics_steps"])
    eval_s = sum(rows[shielded]["unsafe_physics_steps"])

    def per_limit(names: list[str], key: str, fmt: str) -> str:
        return " and ".join(
            f"{mean_std(n, key, fmt)} ({n.split('[')[-1].rstrip(']')})" for n in names
        )

    def algo_of(name: str) -> str:  # "X unshielded [cost limit 0]" -> "X"
        return name.split(" [")[0].removesuffix(" unshielded").removesuffix(" shielded")

    by_algo = {
        label: [n for n in lag if algo_of(n) == label]
        for label in constrained_labels
        if any(algo_of(n) == label for n in lag)
    }

    costs = render_cost_table(rows)
    if costs:
        lines += [
            "Cost and return of each constrained run (mean ± sample std over seeds; "
            "`docs/figures/constrained_cost.png`, below, shows the cost over training):",
            "",
            costs.rstrip("\n"),
            "",
        ]

    lines += [
        "- **Violations while learning** (unsafe physics steps during training, mean ± sample "
        "std over seeds): "
        + "; ".join(
            f"{label} {per_limit(names, 'train_unsafe_physics_steps', ',.0f')}"
            for label, names in by_algo.items()
        )
        + f"; PPO without a constraint {mean_std(bare, 'train_unsafe_physics_steps', ',.0f')}; "
        f"shielded PPO {train_s:,.0f} in all its runs ({eval_s:,.0f} in evaluation).",
        "- **In evaluation**, unsafe physics steps: "
        + "; ".join(
            f"{label} {per_limit(names, 'unsafe_physics_steps', ',.0f')}"
            for label, names in by_algo.items()
        )
        + ".",
        f"- **Tracking** (RMSE vs reachable): shielded PPO "
        f"{mean_std(shielded, 'reachable_rmse', '.4f')}; "
        + "; ".join(
            f"{label} {per_limit(names, 'reachable_rmse', '.4f')}"
            for label, names in by_algo.items()
        )
        + ".",
    ]
    return "\n".join(lines) + "\n"


def constrained_summary() -> str:
    """The README's short form of the constrained table (``constrained.json``): per policy the
    unsafe physics steps paid in training, the last training episodes' cost and the tracking."""
    d = _load("constrained.json")
    rows = d["rows"]
    names = [n for n in rows if n.startswith(("PPO shielded", "PPO unshielded"))] + [
        n for n in rows if n.startswith(tuple(LABELS[a] for a in CONSTRAINED))
    ]

    def cell(n: str, k: str, fmt: str) -> str:
        v = rows[n].get(k)
        if not v:
            return "-"
        return f"{np.mean(v):{fmt}}" + (f" ± {sample_std(v):{fmt}}" if len(v) > 1 else "")

    lines = [
        f"Produced by {_cmd(d)} at commit {d['commit']} (`docs/results/constrained.json`; "
        f"seeds {', '.join(map(str, d['seeds']))}, {d['budgets']['ppo']:,} control steps each; "
        "every column in [Agents](docs/agents.md)):",
        "",
        "| policy | unsafe physics steps, training | episode cost, last training episodes | "
        "RMSE vs reachable |",
        "|---|---|---|---|",
    ]
    for n in names:
        lines.append(
            f"| {n} | {cell(n, 'train_unsafe_physics_steps', ',.0f')} | "
            f"{cell(n, 'train_last_episode_cost_mean', '.1f')} | "
            f"{cell(n, 'reachable_rmse', '.4f')} |"
        )
    return "\n".join(lines) + "\n"


def materials() -> str:
    """Each model fitted to Treloar's data (``materials.json``)."""
    d = _load("materials.json")
    modes = d["modes"]
    lines = [
        f"Produced by {_cmd(d)} (`docs/results/materials.json`): all of Treloar's tests "
        "fitted jointly, relative residuals, `W_safe` at a uniaxial stretch of 2.",
        "",
        "| model | parameters (SI, ± standard error) | relative RMS error: "
        + " / ".join(m.replace("_", " ") for m in modes)
        + " | `W_safe` (J/m^3) | at rest in the default tube: `lam_t`, pressure |",
        "|---|---|---|---|---|",
    ]
    for model, r in d["rows"].items():
        errors = " / ".join(f"{100 * r['fit']['rms_relative_error'][m]:.1f} %" for m in modes)
        reach = r["reach_in_default_tube"]
        at = f"{reach['lam_t']:.3f}, {reach['pressure_pa'] / 1e3:.1f} kPa"
        params = _material_parameters(r["parameters"], r["standard_errors"])
        lines.append(f"| {model} | {params} | {errors} | {r['w_safe_j_m3']:,.0f} | {at} |")
    for name, r in d.get("published", {}).items():
        errors = " / ".join(f"{100 * r['rms_relative_error'][m]:.1f} %" for m in modes)
        reach = r["reach_in_default_tube"]
        at = f"{reach['lam_t']:.3f}, {reach['pressure_pa'] / 1e3:.1f} kPa"
        params = _material_parameters(r["parameters"], None)
        lines.append(
            f"| {name}, published ({r['source']}) | {params} | {errors} | "
            f"{r['w_safe_j_m3']:,.0f} | {at} |"
        )
    return "\n".join(lines) + "\n"


def _material_parameters(values: dict, errors: dict | None) -> str:
    """A fit's parameters for the table: Pa to the unit, ``jm``/``alpha`` to 4 figures."""

    def one(k: str, v: float, e: float | None) -> str:
        if k in ("jm", "alpha"):
            return f"{v:.4g}" + ("" if e is None else f" ± {e:.2g}")
        return f"{v:,.0f}" + ("" if e is None else f" ± {e:,.0f}") + " Pa"

    if "alpha" in values:  # Ogden: a term per mu_i, alpha_i
        return "; ".join(
            f"mu{i + 1} = {one('mu', m, None if errors is None else errors['mu'][i])}, "
            f"alpha{i + 1} = {one('alpha', a, None if errors is None else errors['alpha'][i])}"
            for i, (m, a) in enumerate(zip(values["mu"], values["alpha"], strict=True))
        )
    return ", ".join(
        f"{k} = {one(k, v, None if errors is None else errors[k])}" for k, v in values.items()
    )


def bench() -> str:
    """The benchmark table, with the targets of issue 27 and whether each is met."""
    d = _load("bench.json")
    m = d["machine"]
    v = d["vector_substeps_per_s"]
    rates = " / ".join(f"{v[n] / 1e6:.1f} M" for n in ("1", "64", "1024", "8192"))
    parts = d["cold_start_parts_s"]
    cold = " + ".join(f"{parts[k]:.1f}" for k in ("import", "bare", "shielded", "batched_shielded"))
    scen = d["render_scenarios_ms"]
    worst = d["render_scenarios_worst_ms"]
    frames = " / ".join(f"{scen[k]:.1f}" for k in ("random_shielded", "max_shielded",
                                                    "max_unshielded"))  # fmt: skip
    slowest = " / ".join(f"{worst[k]:.0f}" for k in ("random_shielded", "max_shielded",
                                                      "max_unshielded"))  # fmt: skip
    #: (figure, measured, target, met); the short names of the missed ones follow the table
    rows = [
        (
            "first steps on an empty kernel cache: import + bare + shielded + batched "
            "shielded (`cold_start_s`, a fresh process)",
            f"**{d['cold_start_s']:.1f} s** ({cold} s; {d['warm_start_s']:.1f} s once cached)",
            "<= 10 s",
            d["cold_start_s"] <= 10,
        ),
        (
            "paper scenario, 10,000 shielded RK4 steps (`paper_scenario_s`)",
            f"{d['paper_scenario_s'] * 1e3:.2f} ms (**{d['paper_substep_ns']:.0f} ns** a step)",
            "<= 80 ns a step",
            d["paper_substep_ns"] <= 80,
        ),
        (
            "ratio to the same arithmetic as a plain C loop, `-O2` "
            f"({d['paper_scenario_native_s'] * 1e3:.2f} ms, `paper_scenario_native_s`)",
            f"**{d['paper_vs_native_ratio']:.2f}x**",
            "<= 1.0x",
            d["paper_vs_native_ratio"] <= 1.0,
        ),
        (
            "speed-up over CVXPY per step, as in the paper "
            f"({d['paper_scenario_cvxpy_s']:.1f} s, `paper_scenario_cvxpy_s`)",
            f"**{d['cvxpy_vs_paper_speedup']:,.0f}x**",
            ">= 3,000x",
            d["cvxpy_vs_paper_speedup"] >= 3000,
        ),
        (
            "shielded `SoftTube-v0` step via `gym.make`, random actions (`env_step_us`), "
            f"against `Pendulum-v1` ({d['pendulum_step_us']:.1f} us)",
            f"{d['env_step_us']:.1f} us: **{d['env_vs_pendulum_ratio']:.2f}x**",
            "<= 1.3x",
            d["env_vs_pendulum_ratio"] <= 1.3,
        ),
        (
            "batched shielded physics steps/s, N = 1 / 64 / 1024 / 8192",
            rates,
            ">= 25 M at 8192",
            v["8192"] >= 25e6,
        ),
        (
            "memory added at N = 8192 (`vector_rss_mb`)",
            f"**{d['vector_rss_mb']:.1f} MB**",
            "< 50 MB",
            d["vector_rss_mb"] < 50,
        ),
        (
            f"SB3 PPO steps/s, shielded batched tube vs `Pendulum-v1` ({d['ppo_n_envs']} envs)",
            f"{d['ppo_steps_per_s_tube']:.0f} vs {d['ppo_steps_per_s_pendulum']:.0f}: "
            f"**{d['ppo_tube_vs_pendulum']:.2f}**",
            ">= 0.95",
            d["ppo_tube_vs_pendulum"] >= 0.95,
        ),
        (
            "one `rgb_array` frame, median: random actions shielded / maximum pressure "
            "shielded / maximum pressure unshielded (`render_scenarios_ms`; the slowest frame "
            f"{slowest} ms; random actions drawn in full: {d['render_full_ms']:.0f} ms)",
            f"**{frames} ms**",
            "<= 10 ms in every scenario",
            max(scen.values()) <= 10,
        ),
    ]
    short = ["cold start", "paper ns a step", "paper vs C", "CVXPY", "env vs Pendulum",
             "batched at 8192", "memory", "PPO vs Pendulum", "render"]  # fmt: skip
    missed = [name for name, (_, _, _, ok) in zip(short, rows, strict=True) if not ok]
    lines = [
        f"{_cmd(d)} (`docs/results/bench.json`; medians after warm-up, all in one "
        f"process; {describe_machine(m)}, numpy {m['numpy']}, numba "
        f"{m['numba']}{', quick mode' if d.get('quick') else ''}):",
        "",
        "| figure | measured | target | met |",
        "|---|---|---|---|",
        *(f"| {a} | {b} | {c} | {'yes' if ok else '**no**'} |" for a, b, c, ok in rows),
        "",
        "Every target met."
        if not missed
        else f"**Target not met** ({len(missed)} of {len(rows)}): " + "; ".join(missed) + ".",
    ]
    return "\n".join(lines) + "\n"


def mismatch() -> str:
    d = _load("mismatch.json")
    at = f", commit {d['commit']}" if "commit" in d else ""
    head = f"{_cmd(d)} (`docs/results/mismatch.json`, `docs/results/mismatch.md`{at}):"
    return head + "\n\n" + render_mismatch(d)


def soak() -> str:
    d = _load("soak.json")
    pol = d["policies"]
    total = sum(p["physics_steps"] for p in pol.values())
    unsafe = sum(p["unsafe_physics_steps"] for p in pol.values())
    bad = sum(p["non_finite"] for p in pol.values())
    each = {p["physics_steps"] for p in pol.values()}
    rand = ", ".join(f"{k} +-{v * 100:.0f} %" for k, v in d["randomize"].items())
    return (
        f"{_cmd(d)} (`docs/results/soak.json`): {d['envs']:,} batched shielded tubes, "
        f"{rand} per episode, the shield using each episode's parameters "
        f'(`model_params="plant"`); {" / ".join(f"{s / 1e6:.2f} M" for s in sorted(each))} '
        f"physics steps per policy ({', '.join(pol)}; `--steps` split evenly over the policies "
        f"and rounded up to whole control steps of all tubes), {total / 1e6:.2f} M in all: "
        f"**{unsafe}** unsafe physics steps, **{bad}** non-finite observations or rewards, "
        f"resident memory {d['rss_mb_start']:.1f} MB after warm-up and {d['rss_mb_end']:.1f} MB "
        "at the end.\n"
    )


def guarantee() -> str:
    d = _load("guarantee.json")
    rows = d["configurations"]
    configs = list(dict.fromkeys(r["config"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    lines = [
        f"{_cmd(d)} (`docs/results/guarantee.json`): the audit's configurations, "
        f"{d['episodes']} episodes of each policy from the default reset (`max`: maximum "
        "pressure; `bang`: bang-bang at the control rate; `bang5`: every five control steps; "
        "`random`; `chirp`), unsafe physics steps / physics steps:",
        "",
        "| configuration | " + " | ".join(policies) + " | largest W / W_safe | ms per control "
        "step (slowest policy) |",
        "|---|" + "---|" * (len(policies) + 2),
    ]
    for c in configs:
        mine = {r["policy"]: r for r in rows if r["config"] == c}
        cells = [
            f"{mine[p]['unsafe_physics_steps']} / {mine[p]['physics_steps']:,}" for p in policies
        ]
        w = max(r["w_max_over_w_safe"] for r in mine.values())
        # 100 physics steps per control step (the environment's default)
        ms = max(1e3 * r["wall_s"] / (r["physics_steps"] / 100) for r in mine.values())
        lines.append(f"| `{c}` | " + " | ".join(cells) + f" | {w:.9f} | {ms:.2f} |")
    f = d["random_shields"]
    lines += [
        "",
        f"Random shields: {f['examples']} random tubes (four materials, damping drawn from "
        "10 to 1e5 Pa s "
        "and redrawn where the shield refuses it, "
        f"pressure ranges up to (-1e6, 1e7) Pa, random `W_safe` and gains; "
        f"{f['started_in_viable_set']} started from a random viable state, the rest from "
        f"rest), {f['steps_per_example']:,} physics steps each under adversarial pressures, "
        f"every step re-integrated with the NumPy reference: **{f['steps_over_w_safe']}** of "
        f"{f['physics_steps']:,} physics steps over `W_safe`, **{f['failure_flags']}** failure "
        f"flags, largest `W / W_safe` {f['w_max_over_w_safe']:.9f}.",
        "",
    ]
    return "\n".join(lines)


#: Block name -> renderer.
BLOCKS: dict[str, Callable[[], str]] = {
    "guarantee": guarantee,
    "main-job": main_job,
    "smoke-job": smoke_job,
    "first-run": first_run,
    "paper": paper,
    "dip": dip,
    "randomized": randomized,
    "thickness": thickness,
    "agents": agents,
    "constrained": constrained,
    "constrained-summary": constrained_summary,
    "materials": materials,
    "nmpc": nmpc,
    "benchmark": benchmark,
    "diagnosis": diagnosis,
    "diagnosis-tasks": diagnosis_tasks,
    "ablations": ablations,
    "information": information,
    "gain-oracle": gain_oracle,
    "predictive": predictive,
    "bench": bench,
    "mismatch": mismatch,
    "soak": soak,
}


def pages(root: Path = ROOT) -> list[Path]:
    """The pages that hold generated blocks: the README, then ``docs/*.md``."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def render(text: str) -> str:
    """``text`` (a page) with every generated block in it rendered from its result files."""

    def fill(match: re.Match[str]) -> str:
        name = match.group(2)
        if name not in BLOCKS:
            raise KeyError(f"block {name!r} has no renderer (known: {sorted(BLOCKS)})")
        return match.group(1) + BLOCKS[name]() + match.group(4)

    return BLOCK.sub(fill, text)


def block_pages(texts: dict[Path, str]) -> dict[str, Path]:
    """``{block name: the page that holds it}``; every block must be on exactly one page."""
    where: dict[str, list[Path]] = {}
    for page, text in texts.items():
        for m in BLOCK.finditer(text):
            where.setdefault(m.group(2), []).append(page)
    twice = {k: [str(p) for p in v] for k, v in where.items() if len(v) > 1}
    if twice:
        raise KeyError(f"blocks on more than one page: {twice}")
    missing = sorted(set(BLOCKS) - set(where))
    if missing:
        raise KeyError(f"no page has a block for {missing}")
    return {k: v[0] for k, v in where.items()}


def stale_blocks(text: str) -> list[str]:
    """The names of the blocks of ``text`` whose text differs from what the files say."""
    current = {m.group(2): m.group(3) for m in BLOCK.finditer(text)}
    fresh = {m.group(2): m.group(3) for m in BLOCK.finditer(render(text))}
    return sorted(k for k in fresh if fresh[k] != current.get(k))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m bench.readme",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if stale")
    ap.add_argument("--results", type=Path, help="the result files' folder (docs/results)")
    args = ap.parse_args(argv)
    global RESULTS
    RESULTS = args.results or RESULTS
    texts = {page: page.read_text() for page in pages()}
    block_pages(texts)
    stale = {page: stale_blocks(text) for page, text in texts.items()}
    names = [f"{page.relative_to(ROOT)}: {b}" for page, bs in stale.items() for b in bs]
    if args.check:
        if names:
            print(f"blocks out of date with docs/results: {'; '.join(names)}")
            return 1
        print("the README's and the pages' numbers match docs/results")
        return 0
    for page, text in texts.items():
        if stale[page]:
            page.write_text(render(text))
    print(f"rewrote {len(names)} block(s): {'; '.join(names) or 'none changed'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
