"""What the shield of a tube with a valve costs: a control step timed against the plain tube.

``python -m bench.supply [--steps 300] [--repeats 5]``

Times one episode of control steps for four setups on the calibrated tube, each driven by
full pressure towards an unsafe target (the shield at the boundary for most of the episode;
an unshielded tube bursts and is reset) and by a proportional controller towards a safe one
(the shield inactive), and prints the median wall time per control step over ``--repeats``
episodes and its ratio to the pressure-actuated tube without a shield, measured in the same
run: the pressure-actuated tube, the same under the HOCBF-QP shield, the tube with a valve, and
the same under its backup filter (docs/model.md section 13). The kernels are compiled before
any timing.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from shields import MaterialSafetyShield
from soft_tube_gym.cli import parser
from soft_tube_gym.envs.soft_tube import SoftTubeEnv

SETUPS = {
    "pressure": ({}, False),
    "pressure, shielded": ({}, True),
    "valve": ({"valve": True}, False),
    "valve, shielded": ({"valve": True}, True),
}


def episode(env, steps: int, target: float) -> float:
    """The wall time per control step (s) of ``steps`` control steps towards ``target``: full
    pressure above the boundary's stretch (1.705), a proportional controller below. An
    unshielded tube that bursts is reset and goes on (the resets are timed too)."""
    options = {"targets": [target]}
    env.reset(seed=0, options=options)
    base = env.unwrapped
    t0 = time.perf_counter()
    for _ in range(steps):
        if target > 1.705:
            a = 1.0
        else:
            a = float(np.clip(5.0 * (target - base.state[0]), -1.0, 1.0))
        *_, terminated, truncated, _ = env.step(np.array([a], np.float32))
        if terminated or truncated:
            env.reset(options=options)
    return (time.perf_counter() - t0) / steps


def main(argv: list[str] | None = None) -> int:
    p = parser("bench.supply", __doc__)
    p.add_argument("--steps", type=int, default=300, help="control steps per episode")
    p.add_argument("--repeats", type=int, default=5, help="episodes per setup")
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        p.error("--steps and --repeats must be at least 1")
    envs = {}
    for name, (kwargs, shielded) in SETUPS.items():
        env = SoftTubeEnv(**kwargs)
        envs[name] = MaterialSafetyShield(env) if shielded else env
        episode(envs[name], 5, 1.9)  # compiles the kernels before the timing
    for target, what in ((1.9, "full pressure to an unsafe target"),
                         (1.4, "a proportional controller to a safe one")):  # fmt: skip
        print(f"{what} (lam_t* = {target}), {args.steps} control steps x {args.repeats}:")
        base_s = None
        for name, env in envs.items():
            med = statistics.median(episode(env, args.steps, target) for _ in range(args.repeats))
            base_s = med if base_s is None else base_s
            print(f"  {name:<20} {med * 1e6:10.1f} us per control step  x{med / base_s:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
