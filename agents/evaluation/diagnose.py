"""Where the tracking error comes from: the squared error by time since the target changed.

``python -m agents.evaluation.diagnose [--episodes 20] [--model RUN/model.zip] [--json FILE]``

Runs the tuned PID and, with ``--model``, a trained agent (with its run's action
parameterisation, read from the run's ``config.yaml``), both under the shield, on the held-out
episodes, and splits each one's squared error against the reachable target
(``min(lam_t*, lam_t_reach)``, the ``reachable_rmse`` of :mod:`agents.evaluation.evaluate`) by
the number of
control steps since the target last changed.

Step 0 is the control step at whose end the target changes: its error is measured against a
target the policy had not yet been shown (the environment's observation shows the target for
the next step), so no policy that sees only the observation can reduce it. The later bins are
the transient (limited by the pressure range and the shield) and the settled error.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from soft_tube_gym.cli import parser

#: The bins of control steps since the target last changed: [lo, hi).
BINS: tuple[tuple[int, int], ...] = ((0, 1), (1, 5), (5, 10), (10, 30), (30, 10**9))


def bin_name(lo: int, hi: int) -> str:
    """``"0"``, ``"1-4"``, ..., ``"30+"``."""
    if hi - lo == 1:
        return str(lo)
    return f"{lo}+" if hi >= 10**9 else f"{lo}-{hi - 1}"


def error_by_time_since_change(policy: Any, reset: Any, episodes: int, wrapper: Any = None):
    """Squared reachable error per control step since the target changed, over the held-out
    episodes under the default shield: returns ``{bin: {"share", "rms", "steps", "limited"}}``
    and the reachable RMSE they add up to. ``limited`` is the fraction of the bin's steps whose
    pressure was at the end of the range or changed by the shield: where the tube moves as fast
    as it is allowed to."""
    from agents.controllers.baselines import StaticInverse
    from agents.evaluation.evaluate import HELDOUT_SEED, make_eval_env

    env = make_eval_env(True, policy_wrapper=wrapper)
    base = env.unwrapped
    lam_reach = StaticInverse.build(base.nominal_params).max_reachable_stretch(
        base.w_safe, base.pressure_range[1]
    )
    lo_pa, hi_pa = base.pressure_range
    since, sq, limited = [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=HELDOUT_SEED + ep)
        if reset is not None:
            reset()
        k, last = 0, info["target"]
        while True:
            obs, _, term, trunc, info = env.step(policy(obs))
            target = info["target"]
            k = 0 if target != last else k + 1
            last = target
            since.append(k)
            u = info["pressure_command"]
            at_bound = min(u - lo_pa, hi_pa - u) < 1e-6 * (hi_pa - lo_pa)
            limited.append(at_bound or info["shield"]["intervention_steps"] > 0)
            sq.append((target + info["tracking_error"] - min(target, lam_reach)) ** 2)
            if term or trunc:
                break
    env.close()
    since_a, sq_a, lim_a = np.array(since), np.array(sq), np.array(limited)
    total = float(sq_a.sum())
    bins = {}
    for lo, hi in BINS:
        sel = (since_a >= lo) & (since_a < hi)
        bins[bin_name(lo, hi)] = {
            "share": float(sq_a[sel].sum() / total),
            "rms": float(np.sqrt(sq_a[sel].mean())) if sel.any() else float("nan"),
            "steps": int(sel.sum()),
            "limited": float(lim_a[sel].mean()) if sel.any() else float("nan"),
        }
    return bins, float(np.sqrt(sq_a.mean()))


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m agents.evaluation.diagnose", __doc__)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--model", type=Path, help="a trained agent's model.zip (e.g. results/main)")
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.model is not None and not args.model.is_file():
        ap.error(f"--model {str(args.model)!r} is not a file")
    if args.json is not None and args.json.is_dir():
        ap.error(f"--json {args.json} is a folder; give a file name")
    from soft_tube_gym.results import ResultRecord

    record = ResultRecord.start("python -m agents.evaluation.diagnose", argv)
    from agents.controllers.tune_pid import tuned_pid
    from soft_tube_gym.envs.config import SoftTubeConfig

    pid = tuned_pid(SoftTubeConfig())
    policies: dict[str, tuple[Any, Any, Any]] = {"PID + feedforward": (pid, pid.reset, None)}
    if args.model is not None:  # with its run's algorithm and action (agents.training.saved)
        from agents.training.saved import load_agent

        agent = load_agent(args.model)
        policies[agent.name] = (agent.policy, None, agent.wrapper)
    rows = {}
    for name, (policy, reset, wrapper) in policies.items():
        bins, rmse = error_by_time_since_change(policy, reset, args.episodes, wrapper)
        rows[name] = {"reachable_rmse": rmse, "bins": bins}
        print(f"{name}: RMSE vs reachable {rmse:.5f}")
        for b, v in bins.items():
            print(
                f"  {b:>5s} steps since the change: {v['share'] * 100:5.1f} % of the squared "
                f"error, rms {v['rms']:.4f} over {v['steps']} steps, "
                f"{v['limited'] * 100:.0f} % at a pressure bound or shielded"
            )
    if args.json is not None:
        record.write(args.json, {"episodes": args.episodes, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
