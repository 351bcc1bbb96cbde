"""Model mismatch: the nominal shield on plants whose parameters differ from its model.

``python -m bench.mismatch [--envs 32] [--steps 300] [--robust 0.2] [--json F] [--md F]``

Every corner of the box mu +-20 %, eta +-50 %, radii +-5 % (Ri and Ro scaled together), with
and without observation noise (std 0.005 on the stretches and rates the policy sees), under
the maximum-pressure and random policies, with the shield's model fixed at the nominal
modulus and radii and at the box's lowest damping (:data:`MODEL`: a fixed model more damped
than the plant is refused, since a less damped plant overshoots what it predicts; see
docs/model.md section 9). Reports the fraction of physics steps with ``W > W_safe``
(``h < 0``) and the worst ``W / W_safe`` over all physics steps. The shield sees the true
state; observation noise only perturbs the policy.
Every corner runs twice: with the nominal shield and with the robust option
``modulus_uncertainty = --robust`` (0.2 covers the box). The robust option's cost in tracking is
measured too: the tuned PID's held-out RMSE on the nominal plant under either shield.
``--json`` writes every number, ``--md`` the table the README shows (rendered from the JSON by
:func:`render`).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import soft_tube_gym  # noqa: F401
from shields import VectorMaterialSafetyShield
from soft_tube_gym.cli import parser
from soft_tube_gym.physics.params import (
    CALIBRATED_ETA_PA_S,
    CALIBRATED_MU_PA,
    TubeGeometry,
    TubeParams,
)
from soft_tube_gym.results import ResultRecord, write_json

#: The box's damping factors; the shield's model takes the lowest of them.
ETA_FACTORS = (0.5, 1.5)
#: The shield's fixed model: the nominal tube at the box's lowest damping.
MODEL = TubeParams(damping_pa_s=CALIBRATED_ETA_PA_S * min(ETA_FACTORS))


def run_corner(
    mu_f: float,
    eta_f: float,
    r_f: float,
    noise: float,
    policy: str,
    envs: int,
    steps: int,
    seed: int = 0,
    robust: float = 0.0,
) -> dict[str, float]:
    g = TubeGeometry()
    geometry = {
        "inner_radius_m": g.inner_radius_m * r_f,
        "outer_radius_m": g.outer_radius_m * r_f,
        "length_m": g.length_m,
    }
    vec = gym.make_vec(
        "soft_tube_gym/SoftTube-v0",
        num_envs=envs,
        vectorization_mode="vector_entry_point",
        material_params={"mu_pa": CALIBRATED_MU_PA * mu_f},
        damping_pa_s=CALIBRATED_ETA_PA_S * eta_f,
        geometry=geometry,
        obs_noise_std=noise,
    )
    vec = VectorMaterialSafetyShield(vec, model_params=MODEL, modulus_uncertainty=robust)
    w_safe = vec.unwrapped.w_safe
    rng = np.random.default_rng(seed)
    vec.reset(seed=seed)
    unsafe = 0
    worst = 0.0
    for _ in range(steps):
        a = (
            np.ones((envs, 1), np.float32)
            if policy == "max_pressure"
            else rng.uniform(-1, 1, (envs, 1)).astype(np.float32)
        )
        _, _, _, _, info = vec.step(a)
        unsafe += int(info["unsafe_physics_steps"].sum())
        # the largest W over every physics step, not only at the ends of control steps
        worst = max(worst, float(np.max(info["strain_energy_max"])) / w_safe)
    total = steps * envs * vec.unwrapped.substeps
    return {
        "violation_rate": unsafe / total,
        "unsafe_physics_steps": unsafe,
        "physics_steps": total,
        "max_W_over_W_safe": worst,
    }


def pid_rmse(robust: float, episodes: int) -> float:
    """The tuned PID's held-out tracking RMSE on the nominal plant under the shield with
    ``modulus_uncertainty = robust``."""
    from agents.controllers.tune_pid import tuned_pid
    from agents.evaluation.evaluate import evaluate
    from soft_tube_gym.envs.config import SoftTubeConfig

    pid = tuned_pid(SoftTubeConfig())
    m, _ = evaluate(
        pid,
        True,
        episodes=episodes,
        reset_policy=pid.reset,
        shield_kwargs={"modulus_uncertainty": robust},
    )
    return float(m.tracking_rmse)


def _pct(f: float) -> str:
    return f"{(f - 1) * 100:+.0f}%"


def render(doc: dict) -> str:
    """The README's mismatch table and summary (Markdown) from the JSON this command writes."""
    u = doc["robust"]
    lines = [
        f"| mu | eta | radii | violation rate, nominal shield | max W/W_safe | "
        f"violation rate, robust (u = {u:g}) | max W/W_safe |",
        "|---|---|---|---|---|---|---|",
    ]
    for corner in doc["corners"]:
        n, r = corner["nominal"], corner["robust"]
        lines.append(
            f"| {_pct(corner['mu'])} | {_pct(corner['eta'])} | {_pct(corner['radii'])} | "
            f"{n['violation_rate']:.3f} | {n['max_W_over_W_safe']:.3f} | "
            f"{r['violation_rate']:.3f} | {r['max_W_over_W_safe']:.3f} |"
        )
    lines += [
        "",
        f"Each row: {doc['settings_per_corner']} settings (observation noise 0 and "
        f"{max(doc['noise']):g}; max-pressure and random policies), {doc['envs']} tubes x "
        f"{doc['steps']} control steps each; {doc['physics_steps_per_column']:,} physics steps "
        f"per column. Overall violation rate: **{doc['overall']['nominal']:.3f}** with the "
        f"nominal shield, **{doc['overall']['robust']:.3g}** with the robust option. The tuned "
        f"PID's held-out tracking RMSE on the nominal plant ({doc['pid_episodes']} episodes): "
        f"{doc['pid_rmse']['nominal']:.4f} with the nominal shield, "
        f"{doc['pid_rmse']['robust']:.4f} with the robust option.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m bench.mismatch", __doc__)
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=300, help="control steps per corner")
    ap.add_argument("--json", type=Path, help="write every number to this file")
    ap.add_argument("--md", type=Path, help="write the README's table to this file")
    ap.add_argument(
        "--robust",
        type=float,
        default=0.2,
        help="the robust shield's modulus_uncertainty (0.2 covers the box)",
    )
    ap.add_argument("--pid-episodes", type=int, default=20, help="held-out episodes for the PID")
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m bench.mismatch", argv)  # before it runs
    if args.robust <= 0:
        ap.error(f"--robust must be > 0 (got {args.robust})")
    print(
        f"{'mu':>5s} {'eta':>5s} {'radii':>5s} {'noise':>6s} {'policy':>13s} "
        f"{'viol. rate':>10s} {'max W/Ws':>9s} {'robust: rate':>12s} {'max W/Ws':>9s}"
    )
    noises, policies = (0.0, 0.005), ("max_pressure", "random")
    corners = []
    totals = {"nominal": [0, 0], "robust": [0, 0]}
    for mu_f, eta_f, r_f in itertools.product((0.8, 1.2), ETA_FACTORS, (0.95, 1.05)):
        corner: dict = {"mu": mu_f, "eta": eta_f, "radii": r_f, "settings": []}
        for noise, policy in itertools.product(noises, policies):
            setting: dict = {"noise": noise, "policy": policy}
            for shield, u in (("nominal", 0.0), ("robust", args.robust)):
                r = run_corner(mu_f, eta_f, r_f, noise, policy, args.envs, args.steps, robust=u)
                setting[shield] = r
                totals[shield][0] += r["unsafe_physics_steps"]
                totals[shield][1] += r["physics_steps"]
            corner["settings"].append(setting)
            n, rb = setting["nominal"], setting["robust"]
            print(
                f"{mu_f:5.2f} {eta_f:5.2f} {r_f:5.2f} {noise:6.3f} {policy:>13s} "
                f"{n['violation_rate']:10.4f} {n['max_W_over_W_safe']:9.3f} "
                f"{rb['violation_rate']:12.4f} {rb['max_W_over_W_safe']:9.3f}",
                flush=True,
            )
        for shield in ("nominal", "robust"):  # the corner over its settings
            unsafe = sum(x[shield]["unsafe_physics_steps"] for x in corner["settings"])
            steps = sum(x[shield]["physics_steps"] for x in corner["settings"])
            worst = max(x[shield]["max_W_over_W_safe"] for x in corner["settings"])
            corner[shield] = {"violation_rate": unsafe / steps, "max_W_over_W_safe": worst}
        corners.append(corner)
    overall = {k: unsafe / steps for k, (unsafe, steps) in totals.items()}
    print(
        f"overall violation rate: nominal {overall['nominal']:.4f}, robust {overall['robust']:.4g}"
    )
    rmse = {
        k: pid_rmse(u, args.pid_episodes) for k, u in (("nominal", 0.0), ("robust", args.robust))
    }
    print(f"PID held-out RMSE: nominal shield {rmse['nominal']:.4f}, robust {rmse['robust']:.4f}")
    doc = record.document({
        "robust": args.robust,
        "envs": args.envs,
        "steps": args.steps,
        "noise": list(noises),
        "policies": list(policies),
        "settings_per_corner": len(noises) * len(policies),
        "physics_steps_per_column": totals["nominal"][1],
        "corners": corners,
        "overall": overall,
        "pid_rmse": rmse,
        "pid_episodes": args.pid_episodes,
    })  # fmt: skip
    if args.json:
        write_json(args.json, doc, indent=2)
    if args.md:
        args.md.write_text(render(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
