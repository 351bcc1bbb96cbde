"""Every model fitted to Treloar's 1944 data, for the README's table.

``python -m soft_tube_gym.materials.treloar --out results/treloar [--json FILE] [--figures DIR]``

Fits each model of :data:`soft_tube_gym.materials.fit.MODELS` to all three of Treloar's tests
jointly (relative residuals, ``W_safe`` at a uniaxial stretch of 2, as
``python -m soft_tube_gym.materials.fit`` does), writes each one's ``material.yml``,
``fit.png`` and ``safe_set.png`` into ``OUT/<model>/``, and the records to ``--json FILE``
(the README's table comes from ``docs/results/materials.json``). ``--figures DIR`` copies the
Gent fit's figure there as ``treloar_fit.png``.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from soft_tube_gym.cli import parser
from soft_tube_gym.materials.data import treloar
from soft_tube_gym.materials.fit import MODELS, fit, w_safe_at, write_outputs


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m soft_tube_gym.materials.treloar", __doc__)
    ap.add_argument("--out", type=Path, default=Path("results/treloar"))
    ap.add_argument("--json", type=Path, help="also write the records to this file")
    ap.add_argument("--figures", type=Path, help="copy the Gent fit's figure into this folder")
    args = ap.parse_args(argv)
    data = treloar()
    rows = {}
    for model in MODELS:
        result = fit(data, model, "relative")
        rows[model] = write_outputs(args.out / model, result, w_safe_at(result.material, 2.0), data)
        errors = " / ".join(f"{100 * e:.1f} %" for e in result.rms_relative_error.values())
        params = ", ".join(f"{k} = {v:.6g}" for k, v in result.parameters.items())
        print(f"{model:14s} {params}; relative RMS error {errors}")
    doc = {
        "command": " ".join(["python -m soft_tube_gym.materials.treloar", *(argv or sys.argv[1:])]),
        "modes": list(data.modes),
        "rows": rows,
    }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "gent" / "fit.png", args.figures / "treloar_fit.png")
    print(f"wrote {args.out}/<model>/" + (f" and {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
