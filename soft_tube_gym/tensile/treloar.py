"""Every model fitted to Treloar's 1944 data, for the README's table.

``python -m soft_tube_gym.tensile.treloar --out results/treloar [--json FILE] [--figures DIR]``

Fits each model of :data:`soft_tube_gym.tensile.fit.MODELS` to all three of Treloar's tests
jointly (relative residuals, ``W_safe`` at a uniaxial stretch of 2, as
``python -m soft_tube_gym.tensile.fit`` does), writes each one's ``material.yml``,
``fit.png`` and ``safe_set.png`` into ``OUT/<model>/``, and the records to ``--json FILE``
(the README's table comes from ``docs/results/materials.json``). ``--figures DIR`` copies the
Gent fit's figure there as ``treloar_fit.png``. Ogden is fitted with three terms, and the
records also hold a published fit for comparison: Ogden's 1972 three-term constants
(:data:`~soft_tube_gym.physics.materials.OGDEN_1972`), evaluated by the same stress code on
the same data.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from soft_tube_gym.cli import output_folder, parser
from soft_tube_gym.physics.materials import OGDEN_1972
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.results import ResultRecord
from soft_tube_gym.tensile.data import treloar
from soft_tube_gym.tensile.equilibrium import safe_reach
from soft_tube_gym.tensile.fit import (
    MODELS,
    OGDEN_TERMS,
    fit,
    parameter_lines,
    rms_relative_error,
    w_safe_at,
    write_outputs,
)


def published(data) -> dict:
    """Ogden's 1972 constants on these data: the errors and ``W_safe`` as for our fits."""
    w_safe = w_safe_at(OGDEN_1972, 2.0).w_safe_j_m3
    reach = safe_reach(TubeParams(material=OGDEN_1972), w_safe)
    return {
        "model": "ogden",
        "source": "R. W. Ogden, Proc. R. Soc. Lond. A 326 (1972) 565-584, three terms",
        "parameters": {"mu": list(OGDEN_1972.mu_pa), "alpha": list(OGDEN_1972.alpha)},
        "rms_relative_error": rms_relative_error(OGDEN_1972, data),
        "w_safe_j_m3": w_safe,
        "reach_in_default_tube": {"lam_t": reach.lam_t, "pressure_pa": reach.pressure_pa},
    }


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m soft_tube_gym.tensile.treloar", __doc__)
    ap.add_argument("--out", type=output_folder, default=Path("results/treloar"))
    ap.add_argument("--json", type=Path, help="also write the records to this file")
    ap.add_argument("--figures", type=Path, help="copy the Gent fit's figure into this folder")
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m soft_tube_gym.tensile.treloar", argv)  # before it runs
    data = treloar()
    rows = {}
    for model in MODELS:
        result = fit(data, model, "relative", terms=OGDEN_TERMS)
        rows[model] = write_outputs(args.out / model, result, w_safe_at(result.material, 2.0), data)
        errors = " / ".join(f"{100 * e:.1f} %" for e in result.rms_relative_error.values())
        print(f"{model}: relative RMS error {errors}")
        for line in parameter_lines(result):
            print("    " + line)
    ref = published(data)
    errors = " / ".join(f"{100 * e:.1f} %" for e in ref["rms_relative_error"].values())
    print(f"Ogden 1972 (published): relative RMS error {errors}")
    doc = {
        "modes": list(data.modes),
        "rows": rows,
        "published": {"ogden-1972": ref},
    }
    if args.json is not None:
        record.write(args.json, doc)
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "gent" / "fit.png", args.figures / "treloar_fit.png")
    print(f"wrote {args.out}/<model>/" + (f" and {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
