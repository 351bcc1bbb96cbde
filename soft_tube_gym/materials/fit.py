"""Fit a strain-energy model to tensile data and choose ``W_safe`` as the paper does.

``python -m soft_tube_gym.materials.fit --data FILE.csv --model MODEL [--w-safe-at STRETCH |
--divergence TOL] [--residuals relative|absolute] [--starts N] --out DIR [--force]``

* ``--model``: ``neo-hookean`` (``W = mu/2 (I1 - 3)``), ``mooney-rivlin``
  (``W = c10 (I1 - 3) + c01 (I2 - 3)``) or ``gent`` (``W = -mu jm/2 ln(1 - (I1 - 3)/jm)``).
* Fitting: :func:`scipy.optimize.least_squares` (trust-region reflective, within the physical
  bounds ``mu, c10 > 0``, ``c01 >= 0``, ``jm`` above the data's largest ``I1 - 3``) from
  ``--starts`` log-uniform starts around the small-strain modulus, all modes jointly.
  Residuals: relative (``(P - P_data) / P_data`` over the points with ``P_data > 0``; the
  default, so that small stretches count) or absolute (Pa). Standard errors from the
  Jacobian at the optimum, ``sqrt(diag(s^2 (J^T J)^-1))`` with ``s^2`` the residual variance.
* ``W_safe``: ``--w-safe-at STRETCH`` (the paper's choice, 2.0 by default): ``W`` of the fitted
  model in uniaxial tension at that stretch. ``--divergence TOL``: the first data stretch at
  which the model's stress departs from the data by more than ``TOL`` (relative, e.g. 0.1),
  ``W`` in the mode of that data; over several modes, the smallest such ``W``.
* Writes ``DIR/material.yml`` (model, SI parameters, standard errors, ``w_safe_j_m3`` with the
  stretch and mode it came from, the data file's SHA-256, the relative RMS error per mode),
  ``DIR/fit.png`` (data and fit per mode with the residuals and the ``W_safe`` point: the
  paper's Fig. 2a) and ``DIR/safe_set.png`` (the safe set in ``(lam_t, lam_z)``: its Fig. 2b),
  and prints a summary.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from soft_tube_gym.cli import parser
from soft_tube_gym.materials import stress
from soft_tube_gym.materials.data import DataError, TensileData, load_csv
from soft_tube_gym.materials.file import BUILDERS
from soft_tube_gym.physics.materials import StrainEnergy


@dataclass(frozen=True)
class ModelSpec:
    """A fittable model: parameter names (SI), how to build it, and its bounds."""

    names: tuple[str, ...]
    build: Callable[..., StrainEnergy]
    #: (low, high) per parameter, in units of its scale (the small-strain modulus estimate;
    #: Gent's jm: the data's largest I1 - 3, so its low bound 1 keeps W finite on the data)
    bounds: tuple[tuple[float, float], ...]
    #: start values in units of the modulus estimate (Gent's jm: of the data's I1 - 3)
    start: tuple[float, ...]


MODELS: dict[str, ModelSpec] = {
    "neo-hookean": ModelSpec(*BUILDERS["neo-hookean"], ((0, np.inf),), (1.0,)),
    "mooney-rivlin": ModelSpec(*BUILDERS["mooney-rivlin"], ((0, np.inf), (0, np.inf)), (0.4, 0.1)),
    "gent": ModelSpec(*BUILDERS["gent"], ((0, np.inf), (1, np.inf)), (1.0, 3.0)),
}


@dataclass(frozen=True)
class WSafe:
    """The critical strain energy and where it came from."""

    w_safe_j_m3: float
    stretch: float
    mode: str
    rule: str


@dataclass(frozen=True)
class FitResult:
    """A fitted model.

    :param model: the model's name (a key of :data:`MODELS`).
    :param parameters: the fitted parameters, SI (Pa; Gent's ``jm`` dimensionless).
    :param standard_errors: their standard errors, same units.
    :param material: the fitted strain energy.
    :param residuals: ``relative`` or ``absolute``.
    :param rms_relative_error: per mode, the RMS of ``(P - P_data) / P_data`` over ``P_data > 0``.
    :param cost: half the sum of squared residuals at the optimum.
    :param starts: how many starts were run.
    """

    model: str
    parameters: dict[str, float]
    standard_errors: dict[str, float]
    material: StrainEnergy
    residuals: str
    rms_relative_error: dict[str, float]
    cost: float
    starts: int
    extra: dict[str, Any] = field(default_factory=dict)


def modulus_estimate(data: TensileData) -> float:
    """A small-strain shear modulus (Pa) from the data's first loaded points: near
    ``lam = 1`` every mode's ``P ~ k mu (lam - 1)``, with ``k = 3`` (uniaxial), ``6``
    (equibiaxial) and ``4`` (pure shear); the median over modes."""
    slopes = {"uniaxial": 3.0, "equibiaxial": 6.0, "pure_shear": 4.0}
    estimates = []
    for mode, (lam, p) in data.modes.items():
        loaded = (p > 0) & (lam > 1)
        if loaded.any():
            i = np.flatnonzero(loaded)[: max(1, min(3, loaded.sum()))]
            estimates.append(float(np.median(p[i] / (slopes[mode] * (lam[i] - 1)))))
    if not estimates:
        raise DataError(f"{data.source}: no point with stretch > 1 and stress > 0 to fit")
    return float(np.median(estimates))


def _i1_max(data: TensileData) -> float:
    return max(float(stress.invariants(m, lam)[0].max()) for m, (lam, _) in data.modes.items())


def _residual_function(
    data: TensileData, spec: ModelSpec, scale: NDArray, relative: bool
) -> Callable[[NDArray], NDArray]:
    blocks = []
    for mode, (lam, p) in data.modes.items():
        keep = p > 0 if relative else np.ones_like(p, bool)
        blocks.append((mode, lam[keep], p[keep]))

    def residuals(x: NDArray) -> NDArray:
        material = spec.build(*(x * scale))
        out = []
        for mode, lam, p in blocks:
            model = stress.nominal_stress(material, mode, lam)
            out.append((model - p) / p if relative else (model - p) / scale[0])
        return np.concatenate(out)

    return residuals


def fit(
    data: TensileData,
    model: str,
    residuals: str = "relative",
    starts: int = 8,
    seed: int = 0,
) -> FitResult:
    """Fit ``model`` to ``data`` (all its modes jointly); see the module docstring.

    :param data: the tensile tests.
    :param model: ``neo-hookean``, ``mooney-rivlin`` or ``gent``.
    :param residuals: ``relative`` or ``absolute``.
    :param starts: least-squares runs from different starts (the best is kept).
    :param seed: seed of the starts.
    """
    from scipy.optimize import least_squares

    if model not in MODELS:
        raise ValueError(f"model must be one of {list(MODELS)}, got {model!r}")
    if residuals not in ("relative", "absolute"):
        raise ValueError(f"residuals must be 'relative' or 'absolute', got {residuals!r}")
    if not isinstance(starts, int) or starts < 1:
        raise ValueError(f"--starts must be a positive integer, got {starts!r}")
    spec = MODELS[model]
    mu0 = modulus_estimate(data)
    # parameters are fitted in units of mu0 (Gent's jm in units of the data's I1 - 3)
    scale = np.array([mu0 if n != "jm" else max(_i1_max(data) - 3.0, 1e-6) for n in spec.names])
    low = np.array([b[0] for b in spec.bounds], float)
    high = np.array([b[1] for b in spec.bounds], float)
    if model == "gent":  # strictly above: W is infinite at I1 - 3 = jm
        low[1] = 1.0 + 1e-9
    fun = _residual_function(data, spec, scale, residuals == "relative")
    rng = np.random.default_rng(seed)
    best = None
    for k in range(starts):
        x0 = np.array(spec.start, float) * (1.0 if k == 0 else np.exp(rng.uniform(-1.5, 1.5)))
        x0 = np.clip(x0, low + 1e-6, np.where(np.isfinite(high), high - 1e-6, np.inf))
        res = least_squares(fun, x0, bounds=(low, high), method="trf", x_scale="jac")
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    values = best.x * scale
    n, p = best.fun.size, values.size
    s2 = 2 * best.cost / max(n - p, 1)
    jac = best.jac / scale  # d residual / d parameter, physical units
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
        errors = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        errors = np.full(p, np.inf)
    material = spec.build(*values)
    return FitResult(
        model=model,
        parameters={k: float(v) for k, v in zip(spec.names, values, strict=True)},
        standard_errors={k: float(v) for k, v in zip(spec.names, errors, strict=True)},
        material=material,
        residuals=residuals,
        rms_relative_error=rms_relative_error(material, data),
        cost=float(best.cost),
        starts=starts,
    )


def rms_relative_error(material: StrainEnergy, data: TensileData) -> dict[str, float]:
    """Per mode, the RMS of ``(P - P_data) / P_data`` over the points with ``P_data > 0``."""
    out = {}
    for mode, (lam, p) in data.modes.items():
        keep = p > 0
        rel = (stress.nominal_stress(material, mode, lam[keep]) - p[keep]) / p[keep]
        out[mode] = float(np.sqrt(np.mean(rel**2))) if keep.any() else float("nan")
    return out


def w_safe_at(material: StrainEnergy, stretch: float) -> WSafe:
    """``W_safe`` as the paper chose it: ``W`` in uniaxial tension at ``stretch``."""
    if not (math.isfinite(stretch) and stretch > 1):
        raise ValueError(f"--w-safe-at must be a stretch > 1, got {stretch!r}")
    w = float(stress.energy(material, "uniaxial", stretch))
    if not (math.isfinite(w) and w > 0):
        raise ValueError(
            f"W of the fitted {type(material).__name__} in uniaxial tension at stretch "
            f"{stretch:g} is {w!r} (past the model's limiting stretch): give a smaller "
            "--w-safe-at, or --divergence TOL"
        )
    return WSafe(w, float(stretch), "uniaxial", f"W in uniaxial tension at stretch {stretch:g}")


def w_safe_divergence(material: StrainEnergy, data: TensileData, tol: float) -> WSafe:
    """``W_safe`` at the first data stretch where the model's stress departs from the data by
    more than ``tol`` (relative), in that data's mode; over several modes the smallest."""
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"--divergence must be a relative tolerance > 0, got {tol!r}")
    found = []
    for mode, (lam, p) in data.modes.items():
        keep = p > 0
        rel = np.abs(stress.nominal_stress(material, mode, lam[keep]) - p[keep]) / p[keep]
        over = np.flatnonzero(rel > tol)
        if over.size:
            at = float(lam[keep][over[0]])
            found.append((float(stress.energy(material, mode, at)), at, mode))
    if not found:
        raise ValueError(
            f"the fitted model never departs from the data by more than {tol:g} (relative): "
            "give --w-safe-at STRETCH instead"
        )
    w, at, mode = min(found)
    rule = f"first data stretch where the stress departs by more than {tol:g} (relative)"
    return WSafe(w, at, mode, rule)


def material_record(result: FitResult, w_safe: WSafe, data: TensileData) -> dict[str, Any]:
    """The content of ``material.yml``."""
    from soft_tube_gym.materials.equilibrium import safe_reach
    from soft_tube_gym.physics.params import TubeParams

    reach = safe_reach(TubeParams(material=result.material), w_safe.w_safe_j_m3)
    return {
        "model": result.model,
        "parameters": result.parameters,
        "units": {k: ("1" if k == "jm" else "Pa") for k in result.parameters},
        "standard_errors": result.standard_errors,
        "w_safe_j_m3": w_safe.w_safe_j_m3,
        "w_safe": {"stretch": w_safe.stretch, "mode": w_safe.mode, "rule": w_safe.rule},
        "shear_modulus_pa": float(result.material.shear_modulus_pa),
        "fit": {
            "residuals": result.residuals,
            "starts": result.starts,
            "rms_relative_error": result.rms_relative_error,
        },
        "data": {"source": data.source, "sha256": data.sha256, "points": data.n_points},
        # the static equilibrium on the safe boundary in the paper's tube (the default
        # geometry): pressure_range_pa must reach this pressure for the shield to matter
        "reach_in_default_tube": {
            "lam_t": reach.lam_t,
            "lam_z": reach.lam_z,
            "pressure_pa": reach.pressure_pa,
            "limit_point_first": reach.limited,
        },
    }


def plot_fit(path: Path, result: FitResult, w_safe: WSafe, data: TensileData) -> None:
    """Data and fit per mode, the relative residuals, the ``W_safe`` point (Fig. 2a)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 6.5))
    ax, axr = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.2))
    for i, (mode, (lam, p)) in enumerate(data.modes.items()):
        x = np.linspace(1.0, lam.max(), 200)
        c = f"C{i}"
        ax.plot(lam, p / 1e3, "o", color=c, ms=4, label=f"{mode} data")
        ax.plot(x, stress.nominal_stress(result.material, mode, x) / 1e3, "-", color=c,
                label=f"{mode} fit")  # fmt: skip
        keep = p > 0
        rel = (stress.nominal_stress(result.material, mode, lam[keep]) - p[keep]) / p[keep]
        axr.plot(lam[keep], 100 * rel, "o-", color=c, ms=3, lw=0.8)
    at = stress.nominal_stress(result.material, w_safe.mode, w_safe.stretch) / 1e3
    ax.plot([w_safe.stretch], [at], "k*", ms=14, label=f"W_safe = {w_safe.w_safe_j_m3:,.0f} J/m³")
    ax.set_ylabel("nominal stress (kPa)")
    params = ", ".join(f"{k} = {v:.4g}" for k, v in result.parameters.items())
    ax.set_title(f"{result.model} fit ({result.residuals} residuals): {params} (SI)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axr.axhline(0, color="k", lw=0.8)
    axr.set_ylabel("relative error (%)")
    axr.set_xlabel("stretch in the loaded direction (-)")
    axr.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_safe_set(path: Path, material: StrainEnergy, w_safe: float, title: str) -> None:
    """The safe set ``W(lam_t, lam_z) <= W_safe`` for the fitted material (Fig. 2b)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 5.2))
    ax = fig.subplots()
    lt, lz = np.meshgrid(np.linspace(0.5, 3.0, 300), np.linspace(0.5, 2.5, 240))
    with np.errstate(all="ignore"):
        ratio = material.energy(lt, lz) / w_safe
    ratio = np.where(np.isfinite(ratio), ratio, 1e9)
    ax.contourf(lt, lz, ratio, levels=[0, 1, np.inf], colors=["#cfe8cf", "#f4cccc"])
    ax.contour(lt, lz, ratio, levels=[1.0], colors="k", linewidths=1.5)
    ax.plot([1], [1], "ko", ms=5)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(color="#cfe8cf", label=r"safe, $W \leq W_{safe}$"),
            Patch(color="#f4cccc", label=r"unsafe, $W > W_{safe}$"),
            Line2D([], [], color="k", lw=1.5, label=r"boundary $W = W_{safe}$"),
            Line2D([], [], color="k", marker="o", ls="", ms=5, label="rest (1, 1)"),
        ],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.15),
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    ax.set_xlabel(r"$\lambda_\theta$ (circumferential stretch)")
    ax.set_ylabel(r"$\lambda_z$ (axial stretch)")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


OUTPUTS = ("material.yml", "fit.png", "safe_set.png")


def write_outputs(out: Path, result: FitResult, w_safe: WSafe, data: TensileData) -> dict:
    """Write :data:`OUTPUTS` into ``out``; returns the ``material.yml`` record."""
    out.mkdir(parents=True, exist_ok=True)
    record = material_record(result, w_safe, data)
    (out / "material.yml").write_text(yaml.safe_dump(record, sort_keys=False))
    plot_fit(out / "fit.png", result, w_safe, data)
    title = f"Safe set of the fitted {result.model}, W_safe = {w_safe.w_safe_j_m3:,.0f} J/m³"
    plot_safe_set(out / "safe_set.png", result.material, w_safe.w_safe_j_m3, title)
    return record


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m soft_tube_gym.materials.fit", __doc__)
    ap.add_argument("--data", type=Path, required=True, help="tensile-data CSV")
    ap.add_argument("--model", choices=list(MODELS), required=True)
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--w-safe-at", type=float, help="uniaxial stretch for W_safe (default 2.0)")
    how.add_argument("--divergence", type=float, help="relative stress tolerance for W_safe")
    ap.add_argument("--residuals", choices=("relative", "absolute"), default="relative")
    ap.add_argument("--starts", type=int, default=8, help="least-squares starts (default 8)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite earlier outputs in --out")
    args = ap.parse_args(argv)
    try:  # everything that can be wrong is found before anything is written
        data = load_csv(args.data)
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} is a file, not a folder")
        earlier = [n for n in OUTPUTS if (args.out / n).exists()]
        if earlier and not args.force:
            raise ValueError(f"{args.out} already holds {', '.join(earlier)}; pass --force")
        result = fit(data, args.model, args.residuals, args.starts)
        if args.divergence is not None:
            w_safe = w_safe_divergence(result.material, data, args.divergence)
        else:
            w_safe = w_safe_at(result.material, 2.0 if args.w_safe_at is None else args.w_safe_at)
    except (DataError, ValueError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    record = write_outputs(args.out, result, w_safe, data)
    print(f"{result.model} fit to {data.source} ({data.n_points} points, {result.residuals}):")
    for k, v in result.parameters.items():
        unit = "" if k == "jm" else " Pa"
        at_bound = (
            "  (at its bound: the data want it <= 0)"
            if v < 1e-9 * max(result.parameters.values())
            else ""
        )
        print(f"  {k:4s} = {v:.6g}{unit} ± {result.standard_errors[k]:.3g}{at_bound}")
    for mode, e in result.rms_relative_error.items():
        print(f"  RMS relative error, {mode}: {100 * e:.1f} %")
    print(
        f"  W_safe = {w_safe.w_safe_j_m3:.6g} J/m^3 at stretch {w_safe.stretch:g} "
        f"({w_safe.mode}; {w_safe.rule})"
    )
    reach = record["reach_in_default_tube"]
    print(
        f"  in the default tube, W_safe is reached at rest at lam_t = {reach['lam_t']:.4g} "
        f"with {reach['pressure_pa'] / 1e3:.4g} kPa: pressure_range_pa must reach it"
        + (" (the limit point comes first)" if reach["limit_point_first"] else "")
    )
    covered = data.modes.get(w_safe.mode)
    if covered is None or w_safe.stretch > covered[0].max():
        print(
            f"  note: W_safe is extrapolated: the data have no {w_safe.mode} point at stretch "
            f"{w_safe.stretch:g} or beyond"
        )
    print(f"  wrote {', '.join(OUTPUTS)} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
