"""What choosing the PID's gains per plant is worth: the task's retuned PID with each held-out
episode's best proportional gain and lookahead, chosen from a grid.

``python -m agents.evaluation.gain_oracle --task SoftTubeTracking-v0 [--episodes N]
[--json FILE]``

The benchmark's retuned PID (:mod:`agents.evaluation.benchmark`) has one set of gains for the
task's whole distribution of plants. This command runs it on the task's held-out episodes
(seeds ``HELDOUT_SEED + i``, the plants and targets of the benchmark's rows) under the task's
shield with every gain of a grid: the proportional gain times each of :data:`KP_FACTORS` and
each lookahead of :data:`LOOKAHEADS` up to the task's preview (the factors 0.25, 0.5, 1, 2 and 4;
the lookaheads 0, 2, 4, 6, 8 and 10 control steps), the integral and derivative gains as
tuned. These are constant actions of the scheduled agent
(:mod:`agents.training.scheduled`), without its residual. Per episode it then picks:

* **in hindsight**: the grid point with the lowest RMSE against the reachable target over the
  whole episode. This is an oracle: it knows the plant, and it also fits the episode's own
  noise and targets, so it bounds from above what a per-plant gain is worth;
* **cross-validated**: the grid point best on the episode's first half, scored on its second
  half, beside the retuned PID's own second half. This one knows only the plant, through how
  each gain did on other targets of the same episode.

Each run holds its gains from the episode's start: the second half's number is that of a
run whose gains were the first half's choice throughout, not of one that switched at the
midpoint. It reports both RMSEs against the reachable target, the fraction of the benchmark's
gap (the retuned PID to the privileged reference, read from ``docs/results/benchmark.json``)
that the hindsight choice closes (on the benchmark's own held-out episodes only: with another
``--episodes``, ``null``), and each episode's plant and chosen gains. The grid is every
factor with every lookahead up to the task's preview (5 points without a preview, 30 with a
preview of 10), and the tuned point if it is not among them: as many batched runs of the
held-out episodes, about a minute.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from soft_tube_gym.cli import parser

#: The grid's factors on the retuned proportional gain.
KP_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)
#: The grid's lookaheads (control steps), those up to the task's preview.
LOOKAHEADS: tuple[int, ...] = (0, 2, 4, 6, 8, 10)


def _plant(params: Any) -> dict[str, float]:
    return {
        "shear_modulus_pa": float(params.material.shear_modulus_pa),
        "damping_pa_s": float(params.damping_pa_s),
        "wall_thickness_m": float(params.geometry.wall_thickness_m),
    }


def gain_oracle(task: str, episodes: int | None = None) -> dict[str, Any]:
    """The retuned PID of ``task`` against its per-episode best gains (see the module
    docstring), as a JSON-ready mapping; ``episodes`` held-out episodes (default the
    benchmark's)."""
    from agents.evaluation import benchmark as B
    from agents.evaluation.evaluate import HELDOUT_SEED

    doc = B._read_reuse(B.RECORDED)
    recorded = doc["tasks"].get(task)
    if recorded is None:
        raise ValueError(f"{B.RECORDED.name} has no task {task!r}; it has {sorted(doc['tasks'])}")
    if episodes is None:
        episodes = int(doc["episodes"])
    setup = B.TaskSetup.of(task)
    gains = recorded["rows"]["pid_retuned"]["gains"]
    pid = B.retuned_pid(setup, gains)
    preview = setup.config.preview_steps
    grid = [(k, look) for k in KP_FACTORS for look in LOOKAHEADS if look <= preview]
    tuned = (1.0, float(gains["lookahead"]))
    if tuned not in grid:
        grid.append(tuned)
    from tqdm import tqdm

    runs = [
        B.batch_squared_errors(setup, pid, episodes, HELDOUT_SEED,
                               np.full(episodes, k), np.full(episodes, float(look)))
        for k, look in tqdm(grid, desc=f"gain grid on {task}", disable=None)
    ]  # fmt: skip
    sq = np.stack([errors for errors, _ in runs])  # (grid, steps, episodes)
    plants = [_plant(p) for p in runs[0][1]]  # the same episodes, so the same plants
    steps = sq.shape[1]
    half = steps // 2
    fixed = grid.index(tuned)
    whole = sq.sum(axis=1)  # (grid, episodes)
    first, second = sq[:, :half].sum(axis=1), sq[:, half:].sum(axis=1)
    best_whole = whole.argmin(axis=0)
    best_first = first.argmin(axis=0)
    cols = np.arange(episodes)

    def rmse(total: float, n: int) -> float:
        return math.sqrt(total / (n * episodes))

    pid_rmse = rmse(whole[fixed].sum(), steps)
    hindsight = rmse(whole[best_whole, cols].sum(), steps)
    rows = recorded["rows"]
    ref = rows["nmpc_privileged"]["reachable_rmse"]
    gap = rows["pid_retuned"]["reachable_rmse"] - ref
    same = episodes == doc["episodes"]  # the recorded rows' episodes: the gap is comparable
    points = [{"kp_factor": k, "lookahead": look} for k, look in grid]
    return {
        "task": task,
        "episodes": episodes,
        "gains": gains,
        "grid": points,
        "pid_retuned": pid_rmse,
        "hindsight": hindsight,
        "reference": ref,
        "hindsight_gap_closed": (pid_rmse - hindsight) / gap if same and gap > 0 else None,
        "cross_validated": {
            "pid_retuned_second_half": rmse(second[fixed].sum(), steps - half),
            "chosen_on_first_half": rmse(second[best_first, cols].sum(), steps - half),
            "hindsight_second_half": rmse(second.min(axis=0).sum(), steps - half),
        },
        "per_episode": [
            {
                "plant": plants[i],
                "hindsight": points[int(best_whole[i])],
                "first_half": points[int(best_first[i])],
                "pid_retuned_rmse": rmse(whole[fixed, i], steps / episodes),
                "hindsight_rmse": rmse(whole[best_whole[i], i], steps / episodes),
            }
            for i in range(episodes)
        ],
    }


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m agents.evaluation.gain_oracle", __doc__)
    ap.add_argument("--task", required=True, help="a task the benchmark recorded")
    ap.add_argument(
        "--episodes", type=int, default=None,
        help="held-out episodes (default the benchmark's; with another number the gap closed "
        "is not computed)",
    )  # fmt: skip
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        ap.error(f"--episodes must be positive, got {args.episodes}")
    from soft_tube_gym.results import ResultRecord, write_json

    record = ResultRecord.start("python -m agents.evaluation.gain_oracle", argv)
    try:
        out = gain_oracle(args.task, args.episodes)
    except ValueError as e:
        ap.error(str(e))
    cv = out["cross_validated"]
    closed = out["hindsight_gap_closed"]
    gap = (
        f"{closed:.0%} of the gap to the reference's {out['reference']:.4f}"
        if closed is not None
        else "the gap closed is not computed: the benchmark's rows are on its own episodes"
    )
    print(
        f"{args.task}, RMSE against the reachable target on {out['episodes']} held-out "
        f"episodes:\n  retuned PID {out['pid_retuned']:.4f}; gains chosen per episode in "
        f"hindsight {out['hindsight']:.4f} ({gap})\n"
        f"  second halves: retuned PID {cv['pid_retuned_second_half']:.4f}; gains chosen on "
        f"the first half {cv['chosen_on_first_half']:.4f}; in hindsight "
        f"{cv['hindsight_second_half']:.4f}"
    )
    if args.json is not None:
        write_json(args.json, record.document(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
