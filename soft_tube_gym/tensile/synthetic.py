"""A synthetic loading-unloading data set for the softening fit's tests and examples.

``python -m soft_tube_gym.tensile.synthetic [--out FILE]`` writes (default: prints) the CSV
shipped as ``soft_tube_gym/tensile/data/synthetic_mullins_uniaxial.csv``.

**Synthetic, not measured.** The virgin material is Ogden's (1972) published three-term fit of
Treloar's rubber (:data:`~soft_tube_gym.physics.materials.OGDEN_1972`); the softening on top
of it is Ogden and Roxburgh's model with the parameters :data:`DAMAGE`, which are chosen here,
not published. The protocol is the classic Mullins test in uniaxial tension: load to a
stretch of 2, unload to 1, load to 3, unload, load to 4, unload (:data:`PEAKS`), each branch
in :data:`POINTS` steps, the stresses given 1 % relative Gaussian noise (seed 0). It exists so
that the fit can be tested against known parameters; no result about a real material may be
drawn from it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from soft_tube_gym.cli import parser
from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import OGDEN_1972
from soft_tube_gym.tensile.stress import cyclic_stress

#: The softening the data are made with (chosen, not published): ``r = 2``,
#: ``m = 0.3 MJ/m^3``, ``beta = 0.1``.
DAMAGE = MullinsDamage(r=2.0, m_j_m3=3e5, beta=0.1)
#: The stretches each loading reaches before its unloading to 1.
PEAKS = (2.0, 3.0, 4.0)
#: Steps per branch (loading or unloading).
POINTS = 16
#: Relative noise on the stresses (standard deviation).
NOISE = 0.01
#: Where the data set is shipped.
SHIPPED = Path(__file__).with_name("data") / "synthetic_mullins_uniaxial.csv"


def path() -> tuple[np.ndarray, np.ndarray]:
    """The protocol's stretches in order and the cycle (1, 2, 3) each point belongs to."""
    lam, cycle = [], []
    for k, peak in enumerate(PEAKS, start=1):
        up = np.linspace(1.0, peak, POINTS + 1)[1:]
        down = np.linspace(peak, 1.0, POINTS + 1)[1:]
        lam += [*up, *down]
        cycle += [k] * (2 * POINTS)
    return np.array(lam), np.array(cycle)


def csv_text() -> str:
    """The data set as CSV text (the shipped file's content)."""
    lam, cycle = path()
    p, _ = cyclic_stress(OGDEN_1972, DAMAGE, "uniaxial", lam)
    rng = np.random.default_rng(0)
    p = p * (1.0 + NOISE * rng.standard_normal(p.size))
    lines = [
        "# SYNTHETIC loading-unloading data, for tests and examples only (not a measurement):",
        "# Ogden's 1972 fit of Treloar's rubber (R. W. Ogden, Proc. R. Soc. Lond. A 326, 565)",
        "# softened by Ogden and Roxburgh's model (Proc. R. Soc. Lond. A 455 (1999) 2861) with",
        f"# r = {DAMAGE.r:g}, m = {DAMAGE.m_j_m3:g} J/m^3, beta = {DAMAGE.beta:g} (chosen, not",
        "# published); uniaxial cycles to stretches 2, 3, 4, 1 % noise (seed 0). Made by",
        "# python -m soft_tube_gym.tensile.synthetic --out this-file",
        "mode,cycle,stretch,nominal_stress_kpa",
    ]
    lines += [
        f"uniaxial,{c},{x:.6f},{max(s, 0.0) / 1e3:.6f}"
        for c, x, s in zip(cycle, lam, p, strict=True)
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m soft_tube_gym.tensile.synthetic", __doc__)
    ap.add_argument("--out", type=Path, help="write the CSV here (default: print it)")
    args = ap.parse_args(argv)
    text = csv_text()
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
