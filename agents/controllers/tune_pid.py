"""Tune the PID baseline's gains by a documented grid search.

``python -m agents.controllers.tune_pid [--episodes 5] [--write]``

Every point of :data:`agents.controllers.baselines.PID_GRID` is evaluated under the shield on the
*tuning* target sequences (seeds ``TUNING_SEED + i``, disjoint from the held-out set); the
gains with the lowest tracking RMSE are written to ``agents/controllers/pid_gains.yml`` with
``--write``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import yaml
from tqdm import tqdm

from agents.controllers.baselines import PID_GRID, PIDPolicy, StaticInverse, tune_pid
from agents.evaluation.evaluate import TUNING_SEED, evaluate
from soft_tube_gym.cli import parser
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.physics.params import TubeParams

GAINS_FILE = Path(__file__).resolve().parent / "pid_gains.yml"


def load_gains(path: Path = GAINS_FILE) -> dict[str, float]:
    """The tuned gains (``kp`` Pa, ``ki`` Pa/s, ``kd`` Pa s, per unit stretch)."""
    data = yaml.safe_load(path.read_text())
    return {k: float(data[k]) for k in ("kp", "ki", "kd")}


def tuned_pid(config: SoftTubeConfig, inverse: StaticInverse | None = None) -> PIDPolicy:
    """The PID baseline with the tuned gains, for the environment ``config`` describes (its
    nominal parameters, pressure range and control period)."""
    return PIDPolicy(
        config.params,
        **load_gains(),
        pressure_range=config.pressure_range_pa,
        control_period_s=config.control_period_s,
        inverse=inverse,
        preview_start=config.preview_start,
    )


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m agents.controllers.tune_pid", __doc__)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--write", action="store_true", help=f"write {GAINS_FILE.name}")
    args = ap.parse_args(argv)
    params = TubeParams()
    n = len(PID_GRID["kp"]) * len(PID_GRID["ki"]) * len(PID_GRID["kd"])
    bar = tqdm(total=n, desc="PID grid")

    def score(policy: PIDPolicy) -> float:
        m, _ = evaluate(
            policy, shield=True, episodes=args.episodes, seed=TUNING_SEED, reset_policy=policy.reset
        )
        bar.update()
        return m.tracking_rmse

    best, table = tune_pid(params, score)
    bar.close()
    rmse = min(row[3] for row in table)
    print(f"best gains {best}, tuning RMSE {rmse:.4f} (grid of {len(table)})")
    for kp, ki, kd, r in sorted(table, key=lambda row: row[3])[:5]:
        print(f"  kp={kp:8g} ki={ki:8g} kd={kd:6g}  rmse={r:.4f}")
    if args.write:
        GAINS_FILE.write_text(
            "# Written by python -m agents.controllers.tune_pid --write: grid search under the\n"
            f"# shield on the tuning targets ({args.episodes} episodes, seeds {TUNING_SEED}+i).\n"
            "# Units per unit stretch: kp in Pa, ki in Pa/s, kd in Pa*s.\n"
            + yaml.safe_dump(
                {**best, "tuning_rmse": float(rmse), "grid": PID_GRID}, sort_keys=False
            )
        )
        print(f"wrote {GAINS_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
