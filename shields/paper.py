"""Reproduce the paper's simulation study.

``python -m shields.paper --out DIR [--form correct|paper] [--no-sampled-data]
[--shield hocbf|predictive [--horizon-steps N]] [--force] [--json FILE] [--figures DIR]``

``--shield predictive`` puts the predictive safety filter (:mod:`shields.predictive`, the
``mpc`` extra) in front of the HOCBF-QP, re-solved every 1 ms (10 physics steps) over ``N``
control periods of 0.01 s (default 10), within the shield's default pressure bounds on this
tube (``status`` and the "shield active" times are the QP's; the times the filter changed the
pressure are printed and in ``--json``); it
writes the same files, and ``--json`` then holds both runs side by side (the HOCBF-QP alone
and with the filter): peak and plateau of the safe pressure, ``int |u_safe - u_nom| dt``,
minimum ``h`` and the wall time per physics step.

``--form`` picks the HOCBF constraint (the correct one, or the paper's printed one) and
``--no-sampled-data`` switches the sampled-data check off, for either form: the same two
options, with the same meaning, as ``MaterialSafetyShield(form=..., sampled_data=...)``. The
paper's own run is ``--form paper --no-sampled-data``.

Writes ``DIR/trajectory.csv`` (``t,lam_t,lam_z,dlam_t,dlam_z,u_nom,u_safe,h``, SI units, one
row per ``dt``: the state before the step and the input applied over it), ``DIR/params.json``,
``DIR/summary.json`` and the figures ``safe_set.png``, ``run.png``, ``trajectory.png`` (and
``form_comparison.png`` with ``--form paper``), then prints a short summary. ``--json FILE``
also writes the summary to ``FILE`` (the README's numbers come from
``docs/results/paper.json``). ``--figures DIR`` copies the figures the README shows into
``DIR``: ``safe_set.png``, ``run.png`` and ``trajectory.png`` from a ``--form correct`` run,
``form_comparison.png`` from a ``--form paper`` one.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from shields import plots
from shields.qp import FAILURE, Status
from shields.scenario import (
    ALPHA,
    DT_S,
    S0,
    W_SAFE_J_M3,
    paper_shield,
    run_paper_scenario,
    scenario_features,
    time_grid,
)
from shields.shield import ShieldedRun, default_bounds_pa
from soft_tube_gym.cli import output_folder, program
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.results import ResultRecord

CSV_HEADER = "t,lam_t,lam_z,dlam_t,dlam_z,u_nom,u_safe,h"
OUTPUTS = (
    "trajectory.csv",
    "params.json",
    "summary.json",
    "safe_set.png",
    "run.png",
    "trajectory.png",
)
#: Written with ``--form paper`` only.
PAPER_FORM_OUTPUTS = ("form_comparison.png",)
#: What ``--figures`` copies from a run of each form.
README_FIGURES = {
    "correct": ("safe_set.png", "run.png", "trajectory.png"),
    "paper": PAPER_FORM_OUTPUTS,
}


def write_trajectory_csv(path: Path, t: np.ndarray, run: ShieldedRun) -> None:
    """One row per step: time, state before the step, nominal and applied input, ``h``."""
    table = np.column_stack([t, run.states[:-1], run.u_nom, run.u_safe, run.h[:-1]])
    np.savetxt(path, table, delimiter=",", header=CSV_HEADER, comments="", fmt="%.17g")


def params_record(params: TubeParams, form: str, sampled_data: bool) -> dict[str, object]:
    g = params.geometry
    return {
        "mu": params.material.shear_modulus_pa,
        "eta": params.damping_pa_s,
        "rho": params.density_kg_m3,
        "W_safe": W_SAFE_J_M3,
        "alpha1": ALPHA,
        "alpha2": ALPHA,
        "dt": DT_S,
        "Ri": g.inner_radius_m,
        "Ro": g.outer_radius_m,
        "Z": g.length_m,
        "form": form,
        "sampled_data": sampled_data,
        "material": type(params.material).__name__,
        "units": "SI: Pa, Pa*s, kg/m^3, J/m^3, 1/s, s, m",
    }


def summarise(run: ShieldedRun, form: str, sampled_data: bool) -> dict[str, object]:
    """The scenario's features, which constraint and checks ran, and the step counts."""
    f = scenario_features(run)
    corrected = int(np.count_nonzero(run.status & Status.SAMPLED_CORRECTED))
    failed = int(np.count_nonzero(run.status & FAILURE))
    active = run.status[: run.h.size - 1] != Status.INACTIVE
    # the largest margin (h before the step, a fraction of W_safe) at which the shield acted
    acted_at = float(np.max(run.h[:-1][active]) / W_SAFE_J_M3) if active.any() else float("nan")
    return {
        "form": form,
        "sampled_data_check": sampled_data,
        **f.as_dict(),
        "checks": f.checks,
        "sampled_data_corrections": corrected,
        "failure_steps": failed,
        "steps": int(run.u_safe.size),
        "max_active_margin_fraction": acted_at,
    }


def shield_measures(run: ShieldedRun) -> dict[str, float]:
    """What a shield comparison reads off a run: the first and last time (s) the applied
    pressure differed from the nominal one (by either layer), peak and plateau of the safe
    pressure (Pa), ``int |u_safe - u_nom| dt`` (Pa s) and the smallest ``h`` (J/m^3)."""
    f = scenario_features(run)
    changed = np.flatnonzero(run.u_safe != run.u_nom) * DT_S
    return {
        "changed_from_s": float(changed[0]) if changed.size else float("nan"),
        "changed_until_s": float(changed[-1]) if changed.size else float("nan"),
        "peak_safe_pressure_pa": f.peak_safe_pressure_pa,
        "plateau_pressure_pa": f.plateau_pressure_pa,
        "total_abs_intervention_pa_s": float(np.sum(np.abs(run.u_safe - run.u_nom)) * DT_S),
        "h_min_j_m3": f.h_min_j_m3,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog=program("soft-tube-paper", "shields.paper"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=output_folder, required=True, help="output folder")
    ap.add_argument(
        "--form",
        choices=("correct", "paper"),
        default="correct",
        help="HOCBF constraint: the correct form (default) or the paper's literal one",
    )
    ap.add_argument(
        "--no-sampled-data",
        action="store_true",
        help="plain continuous-time HOCBF-QP, without the check of the next state",
    )
    ap.add_argument(
        "--shield",
        choices=("hocbf", "predictive"),
        default="hocbf",
        help="the HOCBF-QP alone (default), or with the predictive safety filter in front",
    )
    ap.add_argument(
        "--horizon-steps",
        type=int,
        default=10,
        help="--shield predictive: the filter's horizon in 0.01 s control periods (default 10)",
    )
    ap.add_argument("--force", action="store_true", help="overwrite existing outputs in --out")
    ap.add_argument("--json", type=Path, help="also write the summary to this file")
    ap.add_argument(
        "--figures", type=Path, help="copy the figures the README shows into this folder"
    )
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m shields.paper", argv)  # before it runs

    if args.shield != "predictive" and args.horizon_steps != 10:
        print("error: --horizon-steps applies with --shield predictive only", file=sys.stderr)
        return 2
    if args.horizon_steps < 1:
        print(f"error: --horizon-steps must be >= 1, got {args.horizon_steps}", file=sys.stderr)
        return 2
    out: Path = args.out
    existing = [name for name in (*OUTPUTS, *PAPER_FORM_OUTPUTS) if (out / name).exists()]
    if existing and not args.force:
        print(
            f"error: {out} already holds {', '.join(existing)}; pass --force to overwrite",
            file=sys.stderr,
        )
        return 2
    out.mkdir(parents=True, exist_ok=True)
    # one option, one meaning: --form picks the constraint, --no-sampled-data the check (as
    # MaterialSafetyShield(form=..., sampled_data=...) does)
    sampled = not args.no_sampled_data
    params = TubeParams()
    t = time_grid()
    run = run_paper_scenario(params, form=args.form, sampled_data=sampled)
    hocbf_step_s = math.nan
    if args.shield == "predictive":  # timed warm: the run above compiled and loaded the kernels
        start = time.perf_counter()
        run_paper_scenario(params, form=args.form, sampled_data=sampled)
        hocbf_step_s = (time.perf_counter() - start) / t.size
    comparison = None
    if args.shield == "predictive":
        from shields.predictive import run_open_loop

        hocbf = run
        bounds = default_bounds_pa(params)
        run, stats, step_s = run_open_loop(
            paper_shield(params, args.form, sampled), S0, hocbf.u_nom, bounds, args.horizon_steps
        )
        comparison = {
            "hocbf": {**shield_measures(hocbf), "wall_s_per_physics_step": hocbf_step_s},
            "predictive": {
                **shield_measures(run),
                "wall_s_per_physics_step": step_s,
                "horizon_steps": args.horizon_steps,
                "horizon_s": args.horizon_steps * 0.01,
                "filter_bounds_pa": list(bounds),
                "solves": stats.solves,
                "failed_solves": stats.failures,
                "ipopt_iterations_per_solve": stats.iterations / max(stats.solves, 1),
            },
        }

    write_trajectory_csv(out / "trajectory.csv", t, run)
    setup = params_record(params, args.form, sampled)
    if comparison is not None:
        setup["shield"] = "predictive"
        setup["horizon_steps"] = args.horizon_steps
    (out / "params.json").write_text(json.dumps(setup, indent=2))
    summary = summarise(run, args.form, sampled)
    if comparison is not None:
        summary["comparison"] = comparison
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.json:
        lo, hi = default_bounds_pa(params)  # the shield's default bounds on this tube
        record.write(args.json, {**summary, "default_input_bounds_pa": [lo, hi]}, indent=2)
    plots.plot_safe_set(out / "safe_set.png", params.material, W_SAFE_J_M3)
    label = {"correct": "correct HOCBF", "paper": "paper's printed constraint"}[args.form]
    if comparison is not None:
        label += ", predictive filter in front"
    plots.plot_run(out / "run.png", t, run, f"Shielded run ({label})")
    runs = {label: run}
    if args.form == "paper":
        runs["correct HOCBF"] = run_paper_scenario(params, form="correct", sampled_data=True)
        plots.plot_form_comparison(out / "form_comparison.png", t, runs)
    plots.plot_trajectory(out / "trajectory.png", params.material, W_SAFE_J_M3, runs)

    print(f"paper scenario, form={args.form}, sampled-data check={'on' if sampled else 'off'}")
    if comparison is not None:
        for name, c in comparison.items():
            print(
                f"  {name:10s}: peak {c['peak_safe_pressure_pa']:7.1f} Pa, plateau "
                f"{c['plateau_pressure_pa']:7.1f} Pa, int |u_safe - u_nom| dt "
                f"{c['total_abs_intervention_pa_s']:.2f} Pa s, min h {c['h_min_j_m3']:+.4g} "
                f"J/m^3, {c['wall_s_per_physics_step'] * 1e6:.1f} us per physics step; "
                f"pressure changed from {c['changed_from_s']:.4f} s to {c['changed_until_s']:.4f} s"
            )
    print(f"  mu = {params.material.shear_modulus_pa:g} Pa, eta = {params.damping_pa_s:g} Pa*s")
    print(f"  peak safe pressure   {summary['peak_safe_pressure_pa']:9.1f} Pa")
    print(f"  plateau pressure     {summary['plateau_pressure_pa']:9.1f} Pa")
    print(
        f"  shield active        {summary['first_active_s']:.4f} s .. "
        f"{summary['last_active_s']:.4f} s"
    )
    print(f"  minimum h            {summary['h_min_j_m3']:+.6g} J/m^3")
    written = [*OUTPUTS, *(PAPER_FORM_OUTPUTS if args.form == "paper" else ())]
    if args.form != "paper":  # with --force: no stale figure of an earlier --form paper run
        for name in PAPER_FORM_OUTPUTS:
            (out / name).unlink(missing_ok=True)
    print(f"  wrote {', '.join(sorted(written))} to {out}")
    if args.figures is not None:
        import shutil

        args.figures.mkdir(parents=True, exist_ok=True)
        for name in README_FIGURES[args.form]:
            shutil.copyfile(out / name, args.figures / name)
        print(f"  copied {', '.join(README_FIGURES[args.form])} to {args.figures}")
    return 0


def cli() -> None:
    """The installed command (see ``[project.scripts]``): :func:`main`, then exit."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
