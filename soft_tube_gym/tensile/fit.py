"""Fit a strain-energy model to tensile data and choose ``W_safe`` as the paper does.

``python -m soft_tube_gym.tensile.fit --data FILE.csv --model MODEL [--w-safe-at STRETCH |
--divergence TOL] [--residuals relative|absolute] [--starts N] --out DIR [--force]``

* ``--model``: ``neo-hookean`` (``W = mu/2 (I1 - 3)``), ``mooney-rivlin``
  (``W = c10 (I1 - 3) + c01 (I2 - 3)``), ``gent`` (``W = -mu jm/2 ln(1 - (I1 - 3)/jm)``) or
  ``ogden`` with ``--terms N`` (1 to 4, default 3;
  ``W = sum_i mu_i/alpha_i (l1^alpha_i + l2^alpha_i + l3^alpha_i - 3)``).
* Fitting: :func:`scipy.optimize.least_squares` (trust-region reflective, within the physical
  bounds ``mu, c10 > 0``, ``c01 >= 0``, ``jm`` above the data's largest ``I1 - 3``) from
  ``--starts`` log-uniform starts around the small-strain modulus, all modes jointly. Ogden is
  fitted in each term's share of the shear modulus ``g_i = mu_i alpha_i / 2 > 0`` (Ogden's
  stability condition, as a bound) and ``alpha_i``, ``0.01 <= |alpha_i| <= 20``; its terms are
  interchangeable, so the fit runs ``--starts`` starts for each number of negative exponents
  (0 to N) and keeps the best.
  Residuals: relative (``(P - P_data) / P_data`` over the points with ``P_data > 0``; the
  default, so that small stretches count) or absolute (Pa). Standard errors from the
  Jacobian at the optimum, ``sqrt(diag(s^2 (J^T J)^-1))`` with ``s^2`` the residual variance.
* ``W_safe``: ``--w-safe-at STRETCH`` (the paper's choice, 2.0 by default): ``W`` of the fitted
  model in uniaxial tension at that stretch. ``--divergence TOL``: the first data stretch at
  which the model's stress departs from the data by more than ``TOL`` (relative, e.g. 0.1),
  ``W`` in the mode of that data; over several modes, the smallest such ``W``.
* **Loading-unloading data** (a ``cycle`` column, :mod:`soft_tube_gym.tensile.data`): the
  model is fitted to the primary loading (the virgin curve), then the Mullins softening's
  ``r``, ``m``, ``beta`` to the whole path with the model fixed (:func:`fit_damage`), with
  standard errors; ``material.yml`` gains a ``damage`` entry (what the environment's
  ``damage=`` takes) and ``DIR/cycles.png`` shows the paths against the virgin curve.
* Writes ``DIR/material.yml`` (model, SI parameters, standard errors, ``w_safe_j_m3`` with the
  stretch and mode it came from, the data file's SHA-256, the relative RMS error per mode),
  ``DIR/fit.png`` (data and fit per mode with the residuals and the ``W_safe`` point: the
  paper's Fig. 2a) and ``DIR/safe_set.png`` (the safe set in ``(lam_t, lam_z)``: its Fig. 2b),
  and prints a summary.
"""

from __future__ import annotations

import math
import sys
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from soft_tube_gym.cli import output_folder, parser
from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import MAX_OGDEN_TERMS, Ogden, StrainEnergy
from soft_tube_gym.tensile import stress
from soft_tube_gym.tensile.data import DataError, TensileData, load_csv
from soft_tube_gym.tensile.file import BUILDERS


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
    # fitted by _fit_ogden, in (g_i, alpha_i): see the module docstring
    "ogden": ModelSpec(*BUILDERS["ogden"], (), ()),
}

#: Ogden's default number of terms (Ogden's 1972 fit of Treloar's data has three).
OGDEN_TERMS = 3
#: least_squares' stopping tolerances for Ogden, tighter than scipy's 1e-8: its optimum lies
#: in a long, flat valley (a small negative exponent against a large modulus), where the
#: defaults stop 1e-4 short in cost
TOLERANCES = {"ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}
#: Bounds of ``|alpha_i|`` in the Ogden fit.
OGDEN_ALPHA_BOUNDS = (0.01, 20.0)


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
    :param parameters: the fitted parameters, SI (Pa; Gent's ``jm`` and Ogden's ``alpha``
        dimensionless); Ogden's ``mu`` and ``alpha`` are lists, one value per term.
    :param standard_errors: their standard errors, same units and shapes.
    :param material: the fitted strain energy.
    :param residuals: ``relative`` or ``absolute``.
    :param rms_relative_error: per mode, the RMS of ``(P - P_data) / P_data`` over ``P_data > 0``.
    :param cost: half the sum of squared residuals at the optimum.
    :param starts: how many starts were run.
    """

    model: str
    parameters: dict[str, Any]
    standard_errors: dict[str, Any]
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
    data: TensileData,
    build: Callable[[NDArray], StrainEnergy],
    stress_scale: float,
    relative: bool,
) -> Callable[[NDArray], NDArray]:
    """The residuals of the fit's variables ``x``: the model ``build(x)``'s stresses against
    the data, relative (over ``P_data > 0``) or absolute in units of ``stress_scale`` (Pa)."""
    blocks = []
    for mode, (lam, p) in data.modes.items():
        keep = p > 0 if relative else np.ones_like(p, bool)
        blocks.append((mode, lam[keep], p[keep]))

    def residuals(x: NDArray) -> NDArray:
        material = build(x)
        out = []
        for mode, lam, p in blocks:
            model = stress.nominal_stress(material, mode, lam)
            out.append((model - p) / p if relative else (model - p) / stress_scale)
        return np.concatenate(out)

    return residuals


def fit(
    data: TensileData,
    model: str,
    residuals: str = "relative",
    starts: int = 8,
    seed: int = 0,
    terms: int = OGDEN_TERMS,
) -> FitResult:
    """Fit ``model`` to ``data`` (all its modes jointly); see the module docstring.

    :param data: the tensile tests.
    :param model: ``neo-hookean``, ``mooney-rivlin``, ``gent`` or ``ogden``.
    :param residuals: ``relative`` or ``absolute``.
    :param starts: least-squares runs from different starts (the best is kept); for Ogden,
        per number of negative exponents.
    :param seed: seed of the starts.
    :param terms: Ogden's number of terms, 1 to 4 (ignored by the other models).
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
    if model == "ogden":
        return _fit_ogden(data, terms, residuals, starts, seed, mu0)
    # parameters are fitted in units of mu0 (Gent's jm in units of the data's I1 - 3)
    scale = np.array([mu0 if n != "jm" else max(_i1_max(data) - 3.0, 1e-6) for n in spec.names])
    low = np.array([b[0] for b in spec.bounds], float)
    high = np.array([b[1] for b in spec.bounds], float)
    if model == "gent":  # strictly above: W is infinite at I1 - 3 = jm
        low[1] = 1.0 + 1e-9
    fun = _residual_function(
        data, lambda x: spec.build(*(x * scale)), float(scale[0]), residuals == "relative"
    )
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
    errors = standard_errors(best.jac / scale, best.cost)  # d residual / d parameter, SI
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
        extra={"residual_count": int(best.fun.size)},
    )


@dataclass(frozen=True)
class DamageFit:
    """The softening fitted to loading-unloading data after the strain energy.

    :param damage: the fitted :class:`~soft_tube_gym.physics.damage.MullinsDamage`.
    :param standard_errors: of ``r``, ``m_j_m3`` (J/m^3) and ``beta``.
    :param rms_relative_error: per mode, over the whole path (``P_data > 0``), with the
        softening; ``virgin_rms_relative_error`` the same without it (the virgin curve alone).
    :param points: the path points fitted.
    """

    damage: MullinsDamage
    standard_errors: dict[str, float]
    rms_relative_error: dict[str, float]
    virgin_rms_relative_error: dict[str, float]
    points: int


#: The softening fit's bounds: ``r`` in ``(1, 1000]`` (r near 1: almost all the stiffness can
#: go), ``m`` positive, ``beta`` in ``[0, 10]``.
DAMAGE_BOUNDS = ((1.0 + 1e-6, 1e3), (1e-9, np.inf), (0.0, 10.0))


def fit_damage(
    material: StrainEnergy, data: TensileData, residuals: str = "relative", starts: int = 8,
    seed: int = 0,
) -> DamageFit:  # fmt: skip
    """Fit Ogden and Roxburgh's ``r``, ``m``, ``beta`` (docs/model.md section 14) to the
    loading-unloading paths of ``data`` (a file with a ``cycle`` column), the virgin
    ``material`` fixed (fitted first to the primary loading, :func:`fit`). The model's stress
    along each path is :func:`soft_tube_gym.tensile.stress.cyclic_stress`; residuals and
    standard errors as :func:`fit`'s. ``m`` is fitted in units of the largest virgin energy
    the paths reach.

    :raises ValueError: without cyclic data, or with no unloading point to fit.
    """
    from scipy.optimize import least_squares

    if not data.paths:
        raise ValueError(
            f"{data.source}: no loading-unloading paths to fit the softening to (a file with "
            "a cycle column)"
        )
    relative = residuals == "relative"
    blocks = []
    w_top = 0.0
    for mode, (lam, p, _) in data.paths.items():
        keep = p > 0 if relative else np.ones_like(p, bool)
        blocks.append((mode, lam, p, keep))
        w_top = max(w_top, float(stress.energy(material, mode, lam).max()))
    below = sum(int(np.sum(lam < np.maximum.accumulate(lam))) for _, lam, _, _ in blocks)
    if below == 0:
        raise ValueError(f"{data.source}: the paths never unload: nothing softens to fit")
    p_scale = max(float(np.abs(p).max()) for _, _, p, _ in blocks)
    scale = np.array([1.0, w_top, 1.0])

    def fun(x: NDArray) -> NDArray:
        d = MullinsDamage(x[0], x[1] * w_top, x[2])
        out = []
        for mode, lam, p, keep in blocks:
            model, _ = stress.cyclic_stress(material, d, mode, lam)
            r = (model - p)[keep]
            out.append(r / p[keep] if relative else r / p_scale)
        return np.concatenate(out)

    low = np.array([b[0] for b in DAMAGE_BOUNDS], float)
    high = np.array([b[1] for b in DAMAGE_BOUNDS], float)
    rng = np.random.default_rng(seed)
    best = None
    for k in range(starts):
        x0 = np.array([2.0, 0.2, 0.1]) * (1.0 if k == 0 else np.exp(rng.uniform(-1.0, 1.0, 3)))
        x0[0] = max(x0[0], 1.05)
        x0 = np.clip(x0, low + 1e-6, np.where(np.isfinite(high), high - 1e-6, np.inf))
        res = least_squares(fun, x0, bounds=(low, high), method="trf", x_scale="jac",
                            **TOLERANCES)  # fmt: skip
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    values = best.x * scale
    errors = standard_errors(best.jac / scale, best.cost)
    damage = MullinsDamage(*values)
    names = ("r", "m_j_m3", "beta")

    def rms(d: MullinsDamage | None) -> dict[str, float]:
        out = {}
        for mode, lam, p, _ in blocks:
            if d is None:
                model = stress.nominal_stress(material, mode, lam)
            else:
                model, _ = stress.cyclic_stress(material, d, mode, lam)
            keep = p > 0
            out[mode] = float(np.sqrt(np.mean(((model[keep] - p[keep]) / p[keep]) ** 2)))
        return out

    return DamageFit(
        damage=damage,
        standard_errors={k: float(v) for k, v in zip(names, errors, strict=True)},
        rms_relative_error=rms(damage),
        virgin_rms_relative_error=rms(None),
        points=int(best.fun.size),
    )


def standard_errors(jac: NDArray, cost: float) -> NDArray:
    """``sqrt(diag(s^2 (J^T J)^-1))`` with ``s^2 = 2 cost / (n - p)``, the residual variance;
    ``inf`` where the data do not determine them (no more residuals than parameters, or a
    singular ``J^T J``)."""
    n, p = jac.shape
    if n <= p:
        return np.full(p, np.inf)
    try:
        cov = (2 * cost / (n - p)) * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def _ogden_from(x: NDArray, mu0: float) -> Ogden:
    """The Ogden model of the fit's variables ``x = (g_1..g_N, alpha_1..alpha_N)``, ``g`` in
    units of ``mu0``: ``mu_i = 2 g_i mu0 / alpha_i``."""
    n = x.size // 2
    g, alpha = x[:n], x[n:]
    return Ogden(mu_pa=tuple(2 * g * mu0 / alpha), alpha=tuple(alpha))


def _fit_ogden(
    data: TensileData, terms: int, residuals: str, starts: int, seed: int, mu0: float
) -> FitResult:
    """The Ogden fit (see the module docstring); terms sorted by decreasing ``alpha``."""
    from scipy.optimize import least_squares

    if isinstance(terms, bool) or not isinstance(terms, int) or not 1 <= terms <= MAX_OGDEN_TERMS:
        raise ValueError(f"--terms must be an integer from 1 to {MAX_OGDEN_TERMS}, got {terms!r}")
    fun = _residual_function(data, lambda x: _ogden_from(x, mu0), mu0, residuals == "relative")

    a_lo, a_hi = OGDEN_ALPHA_BOUNDS
    rng = np.random.default_rng(seed)
    best = None
    for negative in range(terms + 1):
        sign = np.array([1.0] * (terms - negative) + [-1.0] * negative)
        low = np.concatenate([np.full(terms, 1e-9), np.where(sign > 0, a_lo, -a_hi)])
        high = np.concatenate([np.full(terms, np.inf), np.where(sign > 0, a_hi, -a_lo)])
        for k in range(starts):
            if k == 0:  # spread exponents, equal shares of the modulus
                size = np.linspace(2.0, 2.0 + 3.0 * (terms - 1), terms)
                share = np.full(terms, 1.0 / terms)
            else:
                size = np.exp(rng.uniform(np.log(0.5), np.log(10.0), terms))
                share = rng.uniform(0.05, 1.0, terms)
                share /= share.sum()
            x0 = np.clip(np.concatenate([share, sign * size]), low + 1e-9, high - 1e-9)
            with np.errstate(all="ignore"):
                res = least_squares(
                    fun, x0, bounds=(low, high), method="trf", x_scale="jac", **TOLERANCES
                )
            if np.isfinite(res.cost) and (best is None or res.cost < best.cost):
                best = res
    if best is None:
        raise ValueError("no Ogden fit converged to finite residuals")
    p = best.x.size
    g, alpha = best.x[:terms], best.x[terms:]
    mu = 2 * g * mu0 / alpha
    # standard errors of (mu_i, alpha_i): the Jacobian in (g, alpha) times d(g, alpha)/d(mu,
    # alpha), with g_i = mu_i alpha_i / (2 mu0)
    t = np.eye(p)
    t[:terms, :terms] = np.diag(alpha / (2 * mu0))
    t[:terms, terms:] = np.diag(mu / (2 * mu0))
    errors = standard_errors(best.jac @ t, best.cost)
    order = np.argsort(-alpha)
    mu, alpha, g, errors_mu, errors_alpha = (
        v[order] for v in (mu, alpha, g, errors[:terms], errors[terms:])
    )
    material = Ogden(mu_pa=tuple(mu), alpha=tuple(alpha))
    size = np.abs(alpha)
    at_bounds = np.flatnonzero(
        (g < 1e-6) | (np.abs(size - a_lo) < 1e-6) | (np.abs(size - a_hi) < 1e-6)
    )
    return FitResult(
        model="ogden",
        parameters={"mu": [float(v) for v in mu], "alpha": [float(v) for v in alpha]},
        standard_errors={
            "mu": [float(v) for v in errors_mu],
            "alpha": [float(v) for v in errors_alpha],
        },
        material=material,
        residuals=residuals,
        rms_relative_error=rms_relative_error(material, data),
        cost=float(best.cost),
        starts=starts * (terms + 1),
        extra={
            "terms": terms,
            "terms_at_bounds": [int(i) for i in at_bounds],
            "residual_count": int(best.fun.size),
        },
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


def w_safe_divergence(
    material: StrainEnergy, data: TensileData, tol: float, persist: int = 3
) -> WSafe:
    """``W_safe`` where the model's stress leaves the data: the first data stretch from which
    it departs by more than ``tol`` (relative) at ``persist`` consecutive points, ``W`` in that
    data's mode; over several modes the smallest.

    Requiring a run of points keeps a single scattered point from deciding: a tensile test's
    first points carry the largest relative error (Treloar's uniaxial stress at a stretch of
    1.01 departs 60 % from every fitted model, though the fits follow the next points).
    """
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"--divergence must be a relative tolerance > 0, got {tol!r}")
    if isinstance(persist, bool) or not isinstance(persist, int) or persist < 1:
        raise ValueError(f"--persist must be a positive number of points, got {persist!r}")
    found = []
    for mode, (lam, p) in data.modes.items():
        keep = p > 0
        rel = np.abs(stress.nominal_stress(material, mode, lam[keep]) - p[keep]) / p[keep]
        over = rel > tol
        for i in range(over.size - persist + 1):
            if over[i : i + persist].all():
                at = float(lam[keep][i])
                found.append((float(stress.energy(material, mode, at)), at, mode))
                break
    if not found:
        raise ValueError(
            f"the fitted model never departs from the data by more than {tol:g} (relative) at "
            f"{persist} consecutive points: give --w-safe-at STRETCH instead"
        )
    w, at, mode = min(found)
    rule = (
        f"first data stretch from which the stress departs by more than {tol:g} (relative) "
        f"at {persist} consecutive points"
    )
    return WSafe(w, at, mode, rule)


def material_record(result: FitResult, w_safe: WSafe, data: TensileData) -> dict[str, Any]:
    """The content of ``material.yml``."""
    from soft_tube_gym.physics.params import TubeParams
    from soft_tube_gym.tensile.equilibrium import safe_reach

    reach = safe_reach(TubeParams(material=result.material), w_safe.w_safe_j_m3)
    return {
        "model": result.model,
        "parameters": result.parameters,
        "units": {k: ("1" if k in ("jm", "alpha") else "Pa") for k in result.parameters},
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
            "reached": reach.reached,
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
    params = ", ".join(
        f"{k} = " + (f"[{', '.join(f'{x:.4g}' for x in v)}]" if isinstance(v, list) else f"{v:.4g}")
        for k, v in result.parameters.items()
    )
    title = f"{result.model} fit ({result.residuals} residuals): {params} (SI)"
    ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=9, loc="left")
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


def parameter_lines(result: FitResult) -> list[str]:
    """The fitted parameters with their standard errors, a line each (SI units)."""
    if result.model == "ogden":
        lines = []
        for i, (m, a) in enumerate(
            zip(result.parameters["mu"], result.parameters["alpha"], strict=True)
        ):
            em, ea = result.standard_errors["mu"][i], result.standard_errors["alpha"][i]
            bound = ""
            if i in result.extra.get("terms_at_bounds", []):
                lo, hi = OGDEN_ALPHA_BOUNDS
                bound = (
                    f"  (at a bound: |alpha| = {lo:g} or {hi:g}, or a vanishing share of "
                    "the modulus; fewer --terms may do)"
                )
            lines.append(
                f"term {i + 1}: mu = {m:.6g} Pa ± {em:.3g}, alpha = {a:.6g} ± {ea:.3g}{bound}"
            )
        return lines
    lines = []
    largest = max(result.parameters.values())
    for k, v in result.parameters.items():
        unit = "" if k == "jm" else " Pa"
        at_bound = "  (at its bound: the data want it <= 0)" if v < 1e-9 * largest else ""
        lines.append(f"{k:4s} = {v:.6g}{unit} ± {result.standard_errors[k]:.3g}{at_bound}")
    return lines


def plot_cycles(path: Path, material: StrainEnergy, damage: DamageFit, data: TensileData) -> None:
    """The loading-unloading paths: the data, the fitted softened path and the virgin curve,
    per mode, with the cycles in turn (docs/model.md section 14)."""
    from matplotlib.figure import Figure

    modes = list(data.paths)
    fig = Figure(figsize=(7.5, 4.8 * len(modes)))
    axes = np.atleast_1d(fig.subplots(len(modes), 1))
    d = damage.damage
    for ax, mode in zip(axes, modes, strict=True):
        lam, p, cycle = data.paths[mode]
        fine = np.concatenate(
            [np.linspace(a, b, 30, endpoint=False) for a, b in zip(lam[:-1], lam[1:], strict=True)]
            + [lam[-1:]]
        )
        model, _ = stress.cyclic_stress(material, d, mode, fine)
        top = np.linspace(1.0, lam.max(), 200)
        ax.plot(top, stress.nominal_stress(material, mode, top) / 1e3, "-", color="0.75", lw=4,
                label="virgin curve (fitted strain energy)", zorder=0)  # fmt: skip
        ax.plot(fine, model / 1e3, "-", color="C3", lw=1.3, label="softened model along the path")
        for k, c in enumerate(np.unique(cycle)):
            sel = cycle == c
            ax.plot(lam[sel], p[sel] / 1e3, "o", color=f"C{k}", ms=3.5, label=f"data, cycle {c}")
        title = (
            f"{mode}: r = {d.r:.4g}, m = {d.m_j_m3:.4g} J/m³, beta = {d.beta:.3g}; RMS relative "
            f"error {100 * damage.rms_relative_error[mode]:.1f} % (the virgin curve alone: "
            f"{100 * damage.virgin_rms_relative_error[mode]:.0f} %). Source: {data.source}"
        )
        ax.set_title("\n".join(textwrap.wrap(title, 95)), fontsize=9, loc="left")
        ax.set_xlabel("stretch in the loaded direction (-)")
        ax.set_ylabel("nominal stress (kPa)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


OUTPUTS = ("material.yml", "fit.png", "safe_set.png")
#: Written besides :data:`OUTPUTS` for loading-unloading data.
CYCLIC_OUTPUTS = ("cycles.png",)


def damage_record(damage: DamageFit) -> dict[str, Any]:
    """``material.yml``'s ``damage`` entry, the parameters exactly as the environment's
    ``damage=`` takes them, and its ``damage_fit`` entry: their standard errors and the fit's
    errors."""
    d = damage.damage
    return {
        "damage": {"r": d.r, "m_j_m3": d.m_j_m3, "beta": d.beta},
        "damage_fit": {
            "standard_errors": damage.standard_errors,
            "rms_relative_error": damage.rms_relative_error,
            "virgin_rms_relative_error": damage.virgin_rms_relative_error,
            "points": damage.points,
        },
    }


def write_outputs(
    out: Path, result: FitResult, w_safe: WSafe, data: TensileData,
    damage: DamageFit | None = None,
) -> dict:  # fmt: skip
    """Write :data:`OUTPUTS` (and, with ``damage``, :data:`CYCLIC_OUTPUTS`) into ``out``;
    returns the ``material.yml`` record."""
    out.mkdir(parents=True, exist_ok=True)
    record = material_record(result, w_safe, data)
    if damage is not None:
        record.update(damage_record(damage))
        plot_cycles(out / "cycles.png", result.material, damage, data)
    (out / "material.yml").write_text(yaml.safe_dump(record, sort_keys=False))
    plot_fit(out / "fit.png", result, w_safe, data)
    title = f"Safe set of the fitted {result.model}, W_safe = {w_safe.w_safe_j_m3:,.0f} J/m³"
    plot_safe_set(out / "safe_set.png", result.material, w_safe.w_safe_j_m3, title)
    return record


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m soft_tube_gym.tensile.fit", __doc__)
    ap.add_argument("--data", type=Path, required=True, help="tensile-data CSV")
    ap.add_argument(
        "--model",
        choices=list(MODELS),
        required=True,
        type=lambda name: name.replace("_", "-"),  # gym.make's spelling (neo_hookean) too
        help="the model to fit (gym.make's spelling, neo_hookean, works too)",
    )
    ap.add_argument(
        "--terms",
        type=int,
        help=f"Ogden's number of terms, 1 to {MAX_OGDEN_TERMS} (default {OGDEN_TERMS})",
    )
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--w-safe-at", type=float, help="uniaxial stretch for W_safe (default 2.0)")
    how.add_argument("--divergence", type=float, help="relative stress tolerance for W_safe")
    ap.add_argument(
        "--persist",
        type=int,
        help="with --divergence: consecutive points that must depart (default 3)",
    )
    ap.add_argument("--residuals", choices=("relative", "absolute"), default="relative")
    ap.add_argument("--starts", type=int, default=8, help="least-squares starts (default 8)")
    ap.add_argument("--out", type=output_folder, required=True, help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite earlier outputs in --out")
    args = ap.parse_args(argv)
    try:  # everything that can be wrong is found before anything is written
        data = load_csv(args.data)
        earlier = [n for n in (*OUTPUTS, *CYCLIC_OUTPUTS) if (args.out / n).exists()]
        if earlier and not args.force:
            raise ValueError(f"{args.out} already holds {', '.join(earlier)}; pass --force")
        if args.terms is not None and args.model != "ogden":
            raise ValueError(f"--terms applies to --model ogden only, not {args.model}")
        if args.persist is not None and args.divergence is None:
            raise ValueError("--persist applies with --divergence TOL only")
        terms = OGDEN_TERMS if args.terms is None else args.terms
        result = fit(data, args.model, args.residuals, args.starts, terms=terms)
        damage = (
            fit_damage(result.material, data, args.residuals, args.starts) if data.paths else None
        )
        if args.divergence is not None:
            persist = 3 if args.persist is None else args.persist
            w_safe = w_safe_divergence(result.material, data, args.divergence, persist)
        else:
            w_safe = w_safe_at(result.material, 2.0 if args.w_safe_at is None else args.w_safe_at)
    except (DataError, ValueError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    record = write_outputs(args.out, result, w_safe, data, damage)
    fitted = result.extra.get("residual_count", data.n_points)
    on = " on the virgin curve (the primary loading)" if data.paths else ""
    print(
        f"{result.model} fit to {data.source} ({fitted} points fitted of {data.n_points}"
        f"{on}, {result.residuals} residuals):"
    )
    if not all(np.all(np.isfinite(np.asarray(v, float))) for v in result.standard_errors.values()):
        print(
            "  note: some standard errors are undetermined (inf): the data have no more "
            "fitted points than the model has parameters, or parameters that trade off exactly"
        )
    for line in parameter_lines(result):
        print("  " + line)
    for mode, rms in result.rms_relative_error.items():
        print(f"  RMS relative error, {mode}: {100 * rms:.1f} %")
    print(
        f"  W_safe = {w_safe.w_safe_j_m3:.6g} J/m^3 at stretch {w_safe.stretch:g} "
        f"({w_safe.mode}; {w_safe.rule})"
    )
    reach = record["reach_in_default_tube"]
    if not reach["reached"]:
        print(
            f"  in the default tube, W_safe is not reached at rest up to lam_t = "
            f"{reach['lam_t']:.4g} ({reach['pressure_pa'] / 1e3:.4g} kPa): the shield will "
            "hardly act on this tube"
        )
    elif reach["limit_point_first"]:
        print(
            f"  in the default tube, the static curve folds back (the limit point) at lam_t = "
            f"{reach['lam_t']:.4g} and {reach['pressure_pa'] / 1e3:.4g} kPa before W reaches "
            "W_safe: above that pressure the tube runs away until the shield stops it"
        )
    else:
        print(
            f"  in the default tube, W_safe is reached at rest at lam_t = {reach['lam_t']:.4g} "
            f"with {reach['pressure_pa'] / 1e3:.4g} kPa: pressure_range_pa must reach it"
        )
    covered = data.modes.get(w_safe.mode)
    if covered is None or w_safe.stretch > covered[0].max():
        print(
            f"  note: W_safe is extrapolated: the data have no {w_safe.mode} point at stretch "
            f"{w_safe.stretch:g} or beyond"
        )
    if damage is not None:
        d, se = damage.damage, damage.standard_errors
        print(
            f"softening (Mullins, Ogden-Roxburgh) fitted to the whole loading-unloading path "
            f"({damage.points} points), the strain energy fixed:"
        )
        print(f"  r = {d.r:.6g} ± {se['r']:.3g}")
        print(f"  m = {d.m_j_m3:.6g} J/m^3 ± {se['m_j_m3']:.3g}")
        print(f"  beta = {d.beta:.6g} ± {se['beta']:.3g}")
        for mode, rms in damage.rms_relative_error.items():
            print(
                f"  RMS relative error over the path, {mode}: {100 * rms:.1f} % (the virgin "
                f"curve alone: {100 * damage.virgin_rms_relative_error[mode]:.0f} %)"
            )
    written = (*OUTPUTS, *(CYCLIC_OUTPUTS if damage is not None else ()))
    print(f"  wrote {', '.join(written)} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
