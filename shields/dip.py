"""How far ``h`` dips below zero with the input held for ``dt`` (paper's scenario).

``python -m shields.dip [--dt 4e-4 2e-4 1e-4 5e-5] [--json FILE]``

For each ``dt`` prints the minimum ``h`` (J/m^3) of the correct HOCBF without and with the
sampled-data check, and of the paper's printed constraint; ``--json FILE`` writes them too (the
README's numbers come from ``docs/results/dip.json``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from shields.barriers import MaterialBarrier
from shields.scenario import ALPHA, T_END_S, W_SAFE_J_M3, nominal_pressure
from shields.shield import HOCBFShield
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.results import ResultRecord


def min_h(dt: float, form: str, sampled: bool, params: TubeParams | None = None) -> float:
    """Minimum ``h`` over the paper's scenario integrated at step ``dt`` (s)."""
    barrier = MaterialBarrier(W_SAFE_J_M3, ALPHA, ALPHA, form=form)  # type: ignore[arg-type]
    shield = HOCBFShield(
        params or TubeParams(),
        (barrier,),
        u_min=-math.inf,  # the paper's scenario has no input bounds
        u_max=math.inf,
        dt=dt,
        sampled_data=sampled,
    )
    t = np.arange(round(T_END_S / dt)) * dt
    return float(shield.run([1.0, 1.0, 0.0, 0.0], nominal_pressure(t)).h.min())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m shields.dip",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--dt", type=float, nargs="+", default=[4e-4, 2e-4, 1e-4, 5e-5])
    ap.add_argument("--json", type=Path, help="also write the table to this file")
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m shields.dip", argv)  # before it runs
    print(f"{'dt (s)':>10} {'correct, no check':>18} {'correct + check':>16} {'paper form':>12}")
    rows = []
    for dt in args.dt:
        row = {
            "dt_s": dt,
            "correct_no_check": min_h(dt, "correct", False),
            "correct_with_check": min_h(dt, "correct", True),
            "paper_form": min_h(dt, "paper", False),
        }
        rows.append(row)
        print(
            f"{dt:10.2e} {row['correct_no_check']:18.4g} {row['correct_with_check']:16.4g}"
            f" {row['paper_form']:12.4g}"
        )
    if args.json:
        record.write(args.json, {"units": "minimum h, J/m^3", "rows": rows}, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
