"""Calibrate ``mu`` and ``eta``, which the paper does not state, to what its text reports.

``python -m shields.calibrate [--write] [--json FILE]``

Least squares (``scipy.optimize.least_squares``) in ``(log mu, log eta)`` over three
quantitative features of the paper's shielded run (docs/model.md section 11), each a dimensionless
residual:

* ``peak``: (peak safe pressure - 6 kPa) / 6 kPa ("follows the nominal one up to about 6 kPa");
* ``plateau``: (plateau pressure - 1.5 kPa) / 1.5 kPa ("the pressure drop from 6 kPa to
  1.5 kPa", the pressure that holds the tube on the boundary);
* ``order_of_magnitude``: log10(range of dlam_t / range of dlam_z) - 1 ("the circumferential
  states change about an order of magnitude more than the axial ones"), weighted 0.5.

The qualitative features (shield inactive before 0.5 s, axial stretch decreasing while active,
still settling at 1 s, ``h >= 0``) are checked on the result and printed. ``rho`` is the
datasheet density and is not fitted. A coarse grid seeds the solver, so the result does not
depend on a hand-picked start. ``--write`` puts the result into the data file the package
reads, ``soft_tube_gym/physics/calibration.json`` (never into source).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from shields.scenario import run_paper_scenario, scenario_features
from soft_tube_gym.physics.materials import NeoHookean
from soft_tube_gym.physics.params import CALIBRATION_FILE, TubeParams
from soft_tube_gym.results import ResultRecord, write_json

TARGET_PEAK_PA = 6000.0
TARGET_PLATEAU_PA = 1500.0
WEIGHT_ORDER = 0.5


def residuals(mu_pa: float, eta_pa_s: float) -> dict[str, float]:
    """The feature residuals of the paper's scenario at ``(mu, eta)``."""
    params = TubeParams(material=NeoHookean(mu_pa=mu_pa), damping_pa_s=eta_pa_s)
    f = scenario_features(run_paper_scenario(params))
    if not math.isfinite(f.plateau_pressure_pa):  # shield never active: far from the paper
        return {"peak": 10.0, "plateau": 10.0, "order_of_magnitude": 10.0}
    return {
        "peak": (f.peak_safe_pressure_pa - TARGET_PEAK_PA) / TARGET_PEAK_PA,
        "plateau": (f.plateau_pressure_pa - TARGET_PLATEAU_PA) / TARGET_PLATEAU_PA,
        "order_of_magnitude": WEIGHT_ORDER
        * (math.log10(f.circumferential_to_axial_rate_range) - 1.0),
    }


def _vector(x: np.ndarray) -> np.ndarray:
    return np.array(list(residuals(math.exp(x[0]), math.exp(x[1])).values()))


def calibrate() -> dict[str, Any]:
    """Grid seed, then least squares; returns the fit, its residuals and the checks."""
    grid = [(mu, eta) for mu in np.geomspace(5e3, 4e4, 7) for eta in np.geomspace(3e2, 3e4, 9)]
    costs = [float(np.sum(_vector(np.log([mu, eta])) ** 2)) for mu, eta in grid]
    mu0, eta0 = grid[int(np.argmin(costs))]
    fit = least_squares(_vector, np.log([mu0, eta0]), diff_step=1e-3, xtol=1e-10, ftol=1e-12)
    mu, eta = (float(v) for v in np.exp(fit.x))
    mu, eta = float(f"{mu:.4g}"), float(f"{eta:.4g}")  # the stored defaults, 4 digits
    res = residuals(mu, eta)
    feats = scenario_features(
        run_paper_scenario(TubeParams(material=NeoHookean(mu_pa=mu), damping_pa_s=eta))
    )
    return {
        "mu_pa": mu,
        "eta_pa_s": eta,
        "seed": {"mu_pa": mu0, "eta_pa_s": eta0},
        "residuals": res,
        "features": feats.as_dict(),
        "checks": feats.checks,
    }


def write_calibration(result: dict, path: Path = CALIBRATION_FILE) -> None:
    """Write ``result`` as the calibration data file the package reads (JSON; never source)."""
    data = {
        "source": "python -m shields.calibrate --write",
        "mu_pa": result["mu_pa"],
        "eta_pa_s": result["eta_pa_s"],
        "residuals": {k: round(v, 6) for k, v in result["residuals"].items()},
    }
    write_json(Path(path), data, indent=2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m shields.calibrate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--write", action="store_true", help="write the result into the package's calibration.json"
    )
    ap.add_argument("--json", type=Path, help="also write the result as JSON to this file")
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m shields.calibrate", argv)  # before it runs
    result = calibrate()
    print(f"mu  = {result['mu_pa']:.6g} Pa")
    print(f"eta = {result['eta_pa_s']:.6g} Pa*s")
    for k, v in result["residuals"].items():
        print(f"  residual {k:<20s} {v:+.4f}")
    for k, v in result["checks"].items():
        print(f"  feature  {k:<34s} {'ok' if v else 'NOT MET'}")
    if args.json:
        record.write(args.json, result, indent=2)
    if args.write:
        try:
            write_calibration(result)
        except OSError as e:
            print(
                f"error: cannot write {CALIBRATION_FILE} ({e}); keep the result with --json FILE",
                file=sys.stderr,
            )
            return 2
        print(f"wrote {CALIBRATION_FILE}")
    return 0 if all(result["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
