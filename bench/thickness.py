"""A wall thicker or thinner than the shield's model: the measurement behind its thinnest wall.

``python -m bench.thickness [--tubes 24] [--steps 300] [--json FILE]``

The shield's fixed model takes the thinnest wall of a randomised thickness range
(docs/model.md section 10): a thinner plant stretches further under the same pressure than the
model predicts. This runs fixed plants with walls of ``--plants`` times the nominal under a
shield whose model has a wall of ``--model-walls`` times the nominal, every tube driven by
maximum pressure, bang-bang (switching every 5-15 control steps) or random pressures, and
prints for each pair the largest ``W / W_safe`` over every physics step and the unsafe physics
steps (``W > W_safe``). A plant at least as thick as the model should stay inside; a thinner
one need not.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import soft_tube_gym  # noqa: F401  (registers the ids)
from shields import VectorMaterialSafetyShield
from soft_tube_gym.cli import parser
from soft_tube_gym.physics.params import TubeGeometry
from soft_tube_gym.results import ResultRecord


def run(model_wall: float, plant_wall: float, tubes: int, steps: int) -> dict[str, float]:
    """The largest ``W / W_safe`` and the unsafe physics steps of ``tubes`` tubes with a wall
    ``plant_wall`` times the nominal, shielded with a model whose wall is ``model_wall`` times
    the nominal, over ``steps`` control steps."""
    g0 = TubeGeometry()
    base = gym.make_vec(
        "soft_tube_gym/SoftTube-v0",
        num_envs=tubes,
        vectorization_mode="vector_entry_point",
        geometry=g0.with_wall_factor(plant_wall),
    )
    nominal = base.unwrapped.nominal_params
    model = nominal.replace(geometry=g0.with_wall_factor(model_wall))
    vec = VectorMaterialSafetyShield(base, model_params=model)
    vec.reset(seed=1)
    rng = np.random.default_rng(0)
    w_safe = base.unwrapped.w_safe
    worst, unsafe = 0.0, 0
    third = tubes // 3
    for k in range(steps):
        a = np.ones((tubes, 1), np.float32)
        a[third : 2 * third] = 1.0 if (k // (5 + k % 3 * 5)) % 2 == 0 else -1.0
        a[2 * third :] = rng.uniform(-1, 1, (tubes - 2 * third, 1))
        *_, info = vec.step(a)
        worst = max(worst, float(info["strain_energy_max"].max()) / w_safe)
        unsafe += int(info["unsafe_physics_steps"].sum())
    physics = tubes * steps * base.unwrapped.substeps
    return {"model_wall": model_wall, "plant_wall": plant_wall, "worst_w_ratio": worst,
            "unsafe_physics_steps": unsafe, "physics_steps": physics}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m bench.thickness", __doc__)
    ap.add_argument("--tubes", type=int, default=24)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--model-walls", type=float, nargs="+", default=[0.85, 1.0])
    ap.add_argument("--plants", type=float, nargs="+", default=[0.85, 0.8501, 0.86, 0.9, 1.0, 1.15])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m bench.thickness", argv)
    if args.tubes < 3 or args.steps < 1:
        ap.error(f"--tubes must be >= 3 and --steps >= 1, got {args.tubes}, {args.steps}")
    for name in ("model_walls", "plants"):
        bad = [f for f in getattr(args, name) if not 0.2 <= f <= 3.0]
        if bad:
            ap.error(f"--{name.replace('_', '-')} are wall factors in [0.2, 3], got {bad}")
    rows = []
    print("model wall | plant wall | worst W/W_safe | unsafe physics steps")
    for m in args.model_walls:
        for p in args.plants:
            r = run(m, p, args.tubes, args.steps)
            rows.append(r)
            print(f"{m:10.4g} | {p:10.4g} | {r['worst_w_ratio']:14.7f} | "
                  f"{r['unsafe_physics_steps']} of {r['physics_steps']}", flush=True)  # fmt: skip
    if args.json:
        record.write(args.json, {"rows": rows, "tubes": args.tubes, "steps": args.steps})
    return 0


if __name__ == "__main__":
    sys.exit(main())
