"""Model mismatch: the nominal shield on plants whose parameters differ from its model.

``python -m bench.mismatch [--envs 64] [--episodes-steps 300] [--json F]``

Every corner of the box mu +-20 %, eta +-50 %, radii +-5 % (Ri and Ro scaled together), with
and without observation noise (std 0.005 on the stretches and rates the policy sees), under
the maximum-pressure and random policies, with the shield's model fixed at the nominal
parameters. Reports the fraction of physics steps with ``W > W_safe`` (``h < 0``) and the worst
``W / W_safe`` over all physics steps. The shield sees the true state; observation noise only
perturbs the policy.
``--robust 0.2`` runs the shield's robust option (``modulus_uncertainty``) instead.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import soft_tube_gym  # noqa: F401
from shields import VectorMaterialSafetyShield
from soft_tube_gym.physics.params import (
    CALIBRATED_ETA_PA_S,
    CALIBRATED_MU_PA,
    TubeGeometry,
    TubeParams,
)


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
    vec = VectorMaterialSafetyShield(vec, model_params=TubeParams(), modulus_uncertainty=robust)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.mismatch",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=300, help="control steps per corner")
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--robust",
        type=float,
        default=0.0,
        help="the shield's modulus_uncertainty (0: nominal shield; 0.2 covers the box)",
    )
    args = ap.parse_args(argv)
    rows = []
    print(
        f"{'mu':>5s} {'eta':>5s} {'radii':>5s} {'noise':>6s} {'policy':>13s} "
        f"{'viol. rate':>10s} {'max W/Ws':>9s}"
    )
    for mu_f, eta_f, r_f, noise, policy in itertools.product(
        (0.8, 1.2), (0.5, 1.5), (0.95, 1.05), (0.0, 0.005), ("max_pressure", "random")
    ):
        r = run_corner(mu_f, eta_f, r_f, noise, policy, args.envs, args.steps, robust=args.robust)
        rows.append({"mu": mu_f, "eta": eta_f, "radii": r_f, "noise": noise, "policy": policy, **r})
        print(
            f"{mu_f:5.2f} {eta_f:5.2f} {r_f:5.2f} {noise:6.3f} {policy:>13s} "
            f"{r['violation_rate']:10.4f} {r['max_W_over_W_safe']:9.3f}",
            flush=True,
        )
    overall = sum(r["unsafe_physics_steps"] for r in rows) / sum(r["physics_steps"] for r in rows)
    print(f"overall violation rate over the box (modulus_uncertainty={args.robust}): {overall:.4f}")
    if args.json:
        args.json.write_text(
            json.dumps({"rows": rows, "overall_violation_rate": overall}, indent=2)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
