"""The guarantee under bounded pressure, fuzzed.

``python -m bench.guarantee [--episodes 2] [--examples 200] [--steps 3000] [--json FILE]``

1. **The audit's configurations**: each configuration of the table in the README's "The
   guarantee, and where it holds" (lightly damped tubes of all four materials, a wide pressure
   range, a randomised damping, a tight max-stretch barrier) under maximum pressure,
   bang-bang at the control rate and every five control steps, random actions and a chirp,
   ``--episodes`` episodes each through ``gym.make("soft_tube_gym/SoftTubeShielded-v0")`` from
   the default reset. Counted: physics
   steps, unsafe physics steps (the environment's own count: ``W > W_safe`` on the plant),
   control steps flagged with a failure, and the largest ``W / W_safe``.
2. **Random shields**: ``--examples`` random tubes (four materials, moduli 3 kPa to 300 kPa,
   damping 10 to 1e5 Pa s, two geometries), ``W_safe``, gains and pressure ranges (up to
   (-1e6, 1e7) Pa), each under an adversarial nominal pressure for ``--steps`` physics steps
   from rest or from a random state of the viable set; every physics step is re-integrated
   with the NumPy reference (:func:`soft_tube_gym.physics.rk4_step`) and ``W`` recomputed by
   the material's own NumPy energy. Counted: physics steps, steps over ``W_safe``, failure
   flags.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from shields.barriers import MaxStretchBarrier
from soft_tube_gym.results import ResultRecord

CONFIGS: list[tuple[str, dict[str, Any]]] = [
    ("damping_pa_s=500", {"damping_pa_s": 500.0}),
    ("damping_pa_s=50", {"damping_pa_s": 50.0}),
    ('material="mooney_rivlin", damping_pa_s=300',
     {"material": "mooney_rivlin", "damping_pa_s": 300.0}),
    ('material="gent", damping_pa_s=300', {"material": "gent", "damping_pa_s": 300.0}),
    ('material="ogden", damping_pa_s=300', {"material": "ogden", "damping_pa_s": 300.0}),
    ("pressure_range_pa=(-1e6, 1e7)", {"pressure_range_pa": (-1e6, 1e7)}),
    ('randomize={"eta": 0.9}', {"randomize": {"eta": 0.9}}),
    ("the calibrated tube", {}),
    # a tight stretch limit makes the backup's terminal set small (V <= ~50 J/m^3) and the
    # viability check's rollouts long: the cost column shows it
    ('extra_barriers=[MaxStretchBarrier("lam_z", 1.05)]',
     {"extra_barriers": [MaxStretchBarrier("lam_z", 1.05)]}),
]  # fmt: skip
POLICIES = ("max", "bang", "bang5", "random", "chirp")


def _action(policy: str, k: int, rng: np.random.Generator) -> np.ndarray:
    if policy == "max":
        a = 1.0
    elif policy == "bang":
        a = 1.0 if k % 2 == 0 else -1.0
    elif policy == "bang5":
        a = 1.0 if (k // 5) % 2 == 0 else -1.0
    elif policy == "chirp":
        a = math.sin(1e-3 * k * k)
    else:
        a = float(rng.uniform(-1.0, 1.0))
    return np.array([a], dtype=np.float32)


def audit_configurations(episodes: int, progress: bool = True) -> list[dict[str, Any]]:
    """Part 1: the audit's configurations under each policy (see the module docstring)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401
    from shields.qp import FAILURE

    warm = gym.make("soft_tube_gym/SoftTubeShielded-v0")  # load the kernels before timing
    warm.reset(seed=0)
    for a in (1.0, -1.0, 1.0):
        warm.step(np.array([a], dtype=np.float32))
    rows = []
    for name, kwargs in CONFIGS:
        env = gym.make("soft_tube_gym/SoftTubeShielded-v0", **kwargs)
        w_safe = env.unwrapped.w_safe
        for policy in POLICIES:
            t0 = time.perf_counter()
            rng = np.random.default_rng(0)
            steps = unsafe = failed = 0
            w_max = 0.0
            for ep in range(episodes):
                env.reset(seed=ep + 1)
                k = 0
                done = False
                while not done:
                    _, _, term, trunc, info = env.step(_action(policy, k, rng))
                    k += 1
                    steps += env.unwrapped.substeps
                    unsafe += int(info["unsafe_physics_steps"])
                    failed += bool(int(info["shield"]["status"]) & int(FAILURE))
                    w_max = max(w_max, info["strain_energy_max"] / w_safe)
                    done = term or trunc
            row = {
                "config": name,
                "policy": policy,
                "physics_steps": steps,
                "unsafe_physics_steps": unsafe,
                "failed_control_steps": failed,
                "w_max_over_w_safe": w_max,
                "wall_s": time.perf_counter() - t0,
            }
            rows.append(row)
            if progress:
                print(
                    f"  {name:45s} {policy:7s} {steps:>9,} physics steps, {unsafe} unsafe, "
                    f"{failed} failed, max W/W_safe {w_max:.6f} ({row['wall_s']:.1f} s)",
                    flush=True,
                )
        env.close()
    return rows


def _random_shield(rng: np.random.Generator):
    from shields import HOCBFShield, MaterialBarrier
    from soft_tube_gym.physics import TubeParams
    from soft_tube_gym.physics.materials import Gent, MooneyRivlin, NeoHookean, Ogden
    from soft_tube_gym.physics.params import TubeGeometry
    from soft_tube_gym.physics.stability import check_rk4

    while True:
        mu = 10.0 ** rng.uniform(3.5, 5.5)
        kind = rng.choice(["neo_hookean", "mooney_rivlin", "gent", "ogden"])
        if kind == "neo_hookean":
            material = NeoHookean(mu_pa=mu)
        elif kind == "mooney_rivlin":
            f = rng.uniform(0.0, 0.9)
            material = MooneyRivlin(c1_pa=0.5 * mu * (1 - f), c2_pa=0.5 * mu * f)
        elif kind == "gent":
            material = Gent(mu_pa=mu, jm=rng.uniform(0.5, 50.0))
        else:
            n = int(rng.integers(1, 4))
            alpha = [rng.uniform(0.5, 6.0) * rng.choice([1.0, -1.0]) for _ in range(n)]
            mu_i = [rng.uniform(0.05, 1.0) / a for a in alpha]
            material = Ogden(mu_pa=mu_i, alpha=alpha).with_shear_modulus(mu)
        geometry = TubeGeometry() if rng.random() < 0.5 else TubeGeometry(5e-3, 6.5e-3, 0.03)
        tube = TubeParams(geometry=geometry, material=material,
                          damping_pa_s=10.0 ** rng.uniform(1.0, 5.0))  # fmt: skip
        w_safe = mu * rng.uniform(0.02, 2.0)
        p_scale = mu * geometry.wall_thickness_m / geometry.inner_radius_m
        lo, hi = (-1e6, 1e7) if rng.random() < 0.5 else (-0.35 * p_scale, 1.4 * p_scale)
        if not check_rk4(tube, 1e-4, w_safe, hi).stable:
            continue  # refused by the shield: not in the promise
        gain = 10.0 ** rng.uniform(0.0, 4.0)
        barrier = MaterialBarrier(w_safe_j_m3=w_safe, alpha1=gain, alpha2=gain)
        try:
            shield = HOCBFShield(tube, (barrier,), u_min=lo, u_max=hi)
        except ValueError as err:  # too little damping to certify a set: refused by name
            if "too small for the shield" not in str(err):
                raise
            continue
        return tube, shield, w_safe, (lo, hi)


#: The adversarial nominal pressures of :func:`nominal_pressures`.
NOMINAL_KINDS = ("max", "bang_physics", "bang_control", "bang_few", "chirp", "random")


def nominal_pressures(
    kind: str, lo: float, hi: float, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Adversarial nominal pressures (Pa) for ``n`` physics steps between ``lo`` and ``hi``:
    the highest (``max``), bang-bang every physics step, every control step (100 physics
    steps) or every 7 physics steps, a chirp, or uniform random values."""
    k = np.arange(n)
    if kind == "max":
        return np.full(n, hi)
    if kind == "bang_physics":
        return np.where(k % 2 == 0, hi, lo)
    if kind == "bang_control":
        return np.where((k // 100) % 2 == 0, hi, lo)
    if kind == "bang_few":
        return np.where((k // 7) % 2 == 0, hi, lo)
    if kind == "chirp":
        return 0.5 * (hi + lo) + 0.5 * (hi - lo) * np.sin(2e-5 * k * k)
    return rng.uniform(lo, hi, n)


def random_shields(examples: int, steps: int, seed: int = 0) -> dict[str, Any]:
    """Part 2: random shields under adversarial inputs, re-integrated with NumPy."""
    from shields.qp import FAILURE
    from soft_tube_gym.physics import rk4_step

    rng = np.random.default_rng(seed)
    total = over = failed = from_viable = 0
    worst = 0.0
    t0 = time.perf_counter()
    for i in range(examples):
        tube, shield, w_safe, (lo, hi) = _random_shield(rng)
        s0 = np.array([1.0, 1.0, 0.0, 0.0])
        if rng.random() < 0.5:  # a random state of the viable set, if one is drawn
            m = np.array(tube.mass_diag_kg_m) / np.array(tube.geometry.projected_areas_m2)
            level = shield.viable_set.level_j_m3
            r = min(1.0, 3.0 * math.sqrt(level / tube.material.shear_modulus_pa))
            for _ in range(50):
                lam = np.exp(rng.uniform(-r, r, 2))
                w = float(tube.material.energy(lam[0], lam[1]))
                if not (np.isfinite(w) and w < 3.0 * level):
                    continue
                v = rng.normal(size=2) * np.sqrt(abs(3.0 * level - w) * lam / m)
                cand = np.concatenate([lam, v])
                if shield.viability_margin(cand) >= 0.0:
                    s0, from_viable = cand, from_viable + 1
                    break
        run = shield.run(s0, nominal_pressures(str(rng.choice(NOMINAL_KINDS)), lo, hi, steps, rng))
        with np.errstate(all="ignore"):
            nxt = rk4_step(tube, run.states[:-1], run.u_safe, shield.dt)
            w = tube.material.energy(nxt[:, 0], nxt[:, 1])
        bad = ~(np.isfinite(w) & (w <= w_safe) & np.all(nxt[:, :2] > 0, axis=1))
        total += steps
        over += int(bad.sum())
        failed += int(np.count_nonzero(run.status & int(FAILURE)))
        worst = max(worst, float(np.nanmax(w)) / w_safe)
        if (i + 1) % max(1, examples // 20) == 0:
            print(
                f"  {i + 1}/{examples} shields, {total:,} physics steps, {over} over "
                f"W_safe, {failed} failed ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    return {
        "examples": examples,
        "steps_per_example": steps,
        "started_in_viable_set": from_viable,
        "physics_steps": total,
        "steps_over_w_safe": over,
        "failure_flags": failed,
        "w_max_over_w_safe": worst,
        "wall_s": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False, prog="python -m bench.guarantee", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--episodes", type=int, default=2, help="episodes per configuration and policy")
    ap.add_argument("--examples", type=int, default=200, help="random shields (part 2)")
    ap.add_argument("--steps", type=int, default=3000, help="physics steps per random shield")
    ap.add_argument("--json", type=Path, default=None, help="where to write the results")
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m bench.guarantee", argv)  # before it runs
    for name in ("episodes", "examples", "steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.json is not None and not args.json.parent.is_dir():
        ap.error(f"--json: folder {args.json.parent} does not exist")
    print(f"1. the audit's configurations ({args.episodes} episodes each)", flush=True)
    rows = audit_configurations(args.episodes)
    print(f"2. {args.examples} random shields, {args.steps} physics steps each", flush=True)
    fuzz = random_shields(args.examples, args.steps)
    out = {
        "episodes": args.episodes,
        "configurations": rows,
        "random_shields": fuzz,
    }
    unsafe = sum(r["unsafe_physics_steps"] for r in rows)
    print(
        f"audit: {sum(r['physics_steps'] for r in rows):,} physics steps, {unsafe} unsafe; "
        f"random shields: {fuzz['physics_steps']:,} physics steps, "
        f"{fuzz['steps_over_w_safe']} over W_safe, {fuzz['failure_flags']} failure flags"
    )
    if args.json is not None:
        record.write(args.json, out)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
