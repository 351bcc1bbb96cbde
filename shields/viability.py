"""The shield's certified viable set: states from which the bounded actuator can keep the tube
safe for ever (docs/model.md section 9).

The HOCBF rows and the one-step sampled-data check keep the next state in ``C1 ∩ C2``, but with
bounded pressure ``C1 ∩ C2`` is not control invariant: a lightly damped tube moving fast can be
inside it and still overshoot ``W_safe`` whatever pressure is applied. The shield therefore
also requires every next state to be **viable under a backup policy** (Gurriet et al. 2020;
Chen, Jankovic, Santillo and Ames 2021): zero pressure, held, integrated with the same RK4
step as the plant, must keep every barrier ``h >= 0`` until the tube enters a terminal set
that zero pressure keeps for ever. The terminal set is a sublevel set of

    V(s) = W(lam) + sum_i m_i dlam_i^2 / (2 lam_i),    m_i = M_i / A_i   (J/m^3),

which, under zero pressure, changes at the rate
``dV/dt = -sum_i (dlam_i^2 / lam_i) (eta + m_i dlam_i / (2 lam_i))``: it falls wherever no
stretch contracts faster than ``2 eta lam_i / m_i``. :func:`terminal_level` picks the largest
level ``c`` such that on ``{V <= c}`` that rate condition holds with a factor of two to spare
(``c <= 0.5 * 2 eta^2 lam_i,min / m_i``), every barrier holds (``W <= c <= W_safe``, stretches
below their limits), for every plant the shield has to cover.

This module computes the set's two numbers once per shield; the compiled kernels
(:func:`shields.kernels.backup_margin`) run the rollouts.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shields import kernels as SK
from soft_tube_gym.physics.params import TubeParams

#: The rate condition's factor of safety on ``{V <= c}`` (see the module docstring).
RATE_FRACTION = 0.5
#: The backup rollout's horizon in slowest decay times of the tube at rest (see
#: :func:`backup_horizon_s`).
HORIZON_DECAY_TIMES = 20.0
#: The backup rollout's horizon is kept within these bounds, s.
HORIZON_RANGE_S = (0.05, 5.0)
#: The smallest terminal level the shield accepts, as a fraction of ``W_safe``: below it the
#: terminal set is little more than the rest state, every backup rollout has to decay the
#: tube almost to rest, and a control step takes seconds (measured: 9 to 13 s at 10 Pa s on
#: the calibrated tube, whose level is 0.4 % of ``W_safe``). Such a tube is refused by name
#: (:func:`terminal_level`): on the calibrated tube, damping below about 22 Pa s.
MIN_LEVEL_FRACTION = 0.02


class DampingTooSmall(ValueError):
    """Too little damping for a useful viable set: the terminal level would be under
    :data:`MIN_LEVEL_FRACTION` of ``W_safe``.

    :param damping_pa_s: the damping of the plant checked, Pa s.
    :param needed_pa_s: the least damping that gives the tube a large enough level, Pa s.
    :param level_j_m3: the level this damping allows, J/m^3.
    :param w_safe_j_m3: ``W_safe`` of the barrier (after robust margins), J/m^3.
    """

    def __init__(
        self, damping_pa_s: float, needed_pa_s: float, level_j_m3: float, w_safe_j_m3: float
    ) -> None:
        self.damping_pa_s = damping_pa_s
        self.needed_pa_s = needed_pa_s
        super().__init__(
            f"damping_pa_s={damping_pa_s:.4g} is too small for the shield to certify a viable "
            f"set on this tube: zero pressure would be known to keep it safe only with V <= "
            f"{level_j_m3:.3g} J/m^3, under {MIN_LEVEL_FRACTION:.0%} of W_safe = "
            f"{w_safe_j_m3:.4g} J/m^3 (control steps would take seconds). Use damping_pa_s >= "
            f"{math.ceil(needed_pa_s * 100) / 100:.4g} (or a smaller w_safe_j_m3)"
        )


@dataclass(frozen=True)
class ViableSet:
    """The certified viable set of one shield: the states whose zero-pressure rollout keeps
    every barrier ``h >= 0`` until it reaches ``V <= level_j_m3`` within ``horizon_s``.

    :param level_j_m3: the terminal level ``c`` of ``V`` in J/m^3 (> 0).
    :param horizon_s: the longest backup rollout, s (a state whose rollout has not reached the
        terminal set by then counts as not viable).
    :param backup_pa: the backup pressure, Pa (zero: the only one for which ``V`` is a
        Lyapunov function).
    """

    level_j_m3: float
    horizon_s: float
    backup_pa: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.level_j_m3) and self.level_j_m3 > 0):
            raise ValueError(f"ViableSet.level_j_m3 must be finite and > 0, got {self.level_j_m3}")
        if not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ValueError(f"ViableSet.horizon_s must be finite and > 0, got {self.horizon_s}")

    def margin(
        self,
        params: TubeParams,
        barriers_packed: np.ndarray,
        state: Sequence[float] | np.ndarray,
        dt: float,
        lo: float = -math.inf,
        hi: float = math.inf,
    ) -> float:
        """The viability margin of ``state`` (:func:`shields.kernels.backup_margin`): ``>= 0``
        inside the set (the smallest barrier value along the backup rollout), negative or
        ``-inf`` outside."""
        s = np.asarray(state, dtype=np.float64).reshape(4)
        b = SK._unpack(SK.bounds_record(lo, hi, dt, True, self.level_j_m3, self.horizon_s)[0])
        p = params.packed()
        return float(SK.chain(p).backup_margin(p, barriers_packed, SK.State(*s), b))


def _stretch_grid(params: TubeParams, span: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The strain energy ``W`` (J/m^3) on a log-spaced grid of ``(lam_t, lam_z)`` in
    ``[e^-span, e^span]^2``, flattened, with the grid's stretches ``(2, n*n)``."""
    x = np.linspace(-span, span, n)
    lt, lz = np.meshgrid(np.exp(x), np.exp(x), indexing="ij")
    with np.errstate(all="ignore"):
        w = np.asarray(params.material.energy(lt, lz), dtype=np.float64)
    w = np.where(np.isfinite(w), w, np.inf)
    return w.ravel(), np.stack([lt.ravel(), lz.ravel()])


def _sublevel_extent(
    params: TubeParams, c_max: float, span: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the sublevel sets ``{W <= c}``, the sorted energies of a grid of stretches and, for
    each, the smallest and largest ``lam_t`` and ``lam_z`` over the grid points of lower
    energy, widened by one grid step (so that the bounds are outer bounds between the grid
    points). Without ``span`` (the grid's half-width in log-stretch) the grid grows until the
    set ``{W <= c_max}`` stays off its edge; with it, a set that reaches the edge has (about)
    the edge's stretch as its extent, which only makes a limit below the edge fail sooner."""
    n = 401
    fixed = span is not None
    span = 2.0 if span is None else span
    for _ in range(6):
        w, lam = _stretch_grid(params, span, n)
        step = 2.0 * span / (n - 1)
        inside = w <= c_max
        edge = np.abs(np.log(lam[:, inside])).max(initial=0.0) >= span - 1.5 * step
        if fixed or not edge:
            break
        span *= 1.5
    order = np.argsort(w, kind="stable")
    ws = w[order]
    lo = np.minimum.accumulate(lam[:, order], axis=1) * math.exp(-step)
    hi = np.maximum.accumulate(lam[:, order], axis=1) * math.exp(step)
    return ws, lo, hi


def terminal_level(
    plants: Sequence[TubeParams], barriers_packed: np.ndarray, fraction: float = RATE_FRACTION
) -> float:
    """The largest level ``c`` (J/m^3) of ``V`` whose sublevel set is a terminal set of the
    zero-pressure backup for every plant in ``plants``: on it every barrier holds and no
    stretch can contract fast enough for ``V`` to grow (see the module docstring). Computed
    once per distinct tube and barriers (cached).

    :param plants: the shield's models: one, or the corners of a randomised range.
    :param barriers_packed: the barriers ``(m, B_SIZE)`` (:attr:`HOCBFShield.packed_barriers`).
    :param fraction: the rate condition's factor of safety (default 0.5).
    :raises ValueError: if no level of at least :data:`MIN_LEVEL_FRACTION` of ``W_safe``
        exists (too little damping for the tube), or a barrier excludes the rest state.
    """
    B = np.ascontiguousarray(barriers_packed, dtype=np.float64)
    return _terminal_level(tuple(plants), B.tobytes(), B.shape, float(fraction))


@functools.lru_cache(maxsize=256)
def _terminal_level(
    plants: tuple[TubeParams, ...], packed: bytes, shape: tuple[int, ...], fraction: float
) -> float:
    B = np.frombuffer(packed, dtype=np.float64).reshape(shape)
    c_max = math.inf
    for row in B:
        if row[SK.B_KIND] == SK.BARRIER_MATERIAL:
            # below W_safe by twice the kernels' round-off allowance: in the terminal set every
            # barrier holds with that allowance to spare
            c_max = min(c_max, float(row[SK.B_LEVEL]) * (1.0 - 2.0 * SK.VIABILITY_ROUNDOFF))
        elif not row[SK.B_LAM_MAX] > 1.0:
            raise ValueError(
                f"a stretch limit of {row[SK.B_LAM_MAX]!r} excludes the rest state (stretch 1): "
                "no viable set contains it"
            )
    if not c_max > 0:
        raise ValueError(f"W_safe must be > 0 J/m^3 for a viable set, got {c_max!r}")
    if not math.isfinite(c_max):  # stretch barriers only: bound V by the first one's reach
        c_max = 10.0 * min(p.material.shear_modulus_pa for p in plants)
    best = c_max
    for params in plants:
        g = params.geometry
        m = np.array(params.mass_diag_kg_m) / np.array(g.projected_areas_m2)
        eta = params.damping_pa_s
        ws, lo, _ = _sublevel_extent(params, c_max)
        # each stretch limit on a grid of its own, fine enough for a limit near 1 (the
        # coarse grid's step, 1 % in stretch, would exceed a limit of 1.01 at once)
        limits = []
        for row in B:
            if row[SK.B_KIND] == SK.BARRIER_MAX_STRETCH:
                lim = row[SK.B_LAM_MAX] - 2.0 * SK.VIABILITY_ROUNDOFF * (row[SK.B_LAM_MAX] - 1)
                fine = _sublevel_extent(params, c_max, span=min(2.0, 3.0 * math.log(lim)))
                limits.append((int(row[SK.B_LEVEL]), lim, fine[0], fine[2]))

        def rate_ok(c: float, ws=ws, lo=lo, m=m, eta=eta) -> bool:
            k = int(np.searchsorted(ws, c, side="right")) - 1
            return k < 0 or not np.any(c > fraction * 2.0 * eta**2 * lo[:, k] / m)

        def limits_ok(c: float, limits=limits) -> bool:
            for i, lim, fws, fhi in limits:
                j = int(np.searchsorted(fws, c, side="right")) - 1
                if j >= 0 and fhi[i, j] > lim:
                    return False
            return True

        # the rate condition first: where it binds, the damping is what is too small
        rate_level = _largest(rate_ok, c_max)
        if rate_level < MIN_LEVEL_FRACTION * c_max:

            def enough(e: float, ws=ws, lo=lo, m=m) -> bool:
                k = int(np.searchsorted(ws, MIN_LEVEL_FRACTION * c_max, side="right")) - 1
                return k < 0 or bool(
                    np.all(MIN_LEVEL_FRACTION * c_max <= fraction * 2.0 * e**2 * lo[:, k] / m)
                )

            a, b = eta, eta  # the least damping with a level of MIN_LEVEL_FRACTION W_safe
            while not enough(b):
                b *= 2.0
            for _ in range(50):
                mid = 0.5 * (a + b)
                a, b = (a, mid) if enough(mid) else (mid, b)
            raise DampingTooSmall(eta, b, rate_level, c_max)
        level = _largest(lambda c, r=rate_level: c <= r and limits_ok(c), rate_level)
        if not level > 0:
            raise ValueError("the stretch limits leave no terminal set around rest")
        best = min(best, level)
    return float(best)


def _largest(ok, c_max: float) -> float:
    """The largest ``c`` in ``(0, c_max]`` with ``ok(c)``, for a predicate true below some
    level and false above it (bisection on ``log c``); 0 if even ``1e-12 c_max`` fails."""
    if ok(c_max):
        return c_max
    a, b = c_max * 1e-12, c_max
    if not ok(a):
        return 0.0
    for _ in range(60):
        mid = math.sqrt(a * b)
        if ok(mid):
            a = mid
        else:
            b = mid
    return a


@functools.lru_cache(maxsize=256)
def _horizon_s(plants: tuple[TubeParams, ...]) -> float:
    return backup_horizon_s(plants, cached=False)


def backup_horizon_s(plants: Sequence[TubeParams], cached: bool = True) -> float:
    """The longest backup rollout, s: :data:`HORIZON_DECAY_TIMES` times the slowest decay time
    at rest under zero pressure (the real part of the slowest eigenvalue of the linearised
    dynamics), over ``plants``, within :data:`HORIZON_RANGE_S`."""
    if cached:
        return _horizon_s(tuple(plants))
    from soft_tube_gym.physics.stability import jacobian

    slowest = math.inf
    for params in plants:
        eig = np.linalg.eigvals(jacobian(params, np.array([1.0, 1.0, 0.0, 0.0]), 0.0))
        slowest = min(slowest, float(np.min(-eig.real)))
    lo, hi = HORIZON_RANGE_S
    if not slowest > 0:
        return hi
    return float(min(max(HORIZON_DECAY_TIMES / slowest, lo), hi))


def viable_set(plants: Sequence[TubeParams], barriers_packed: np.ndarray) -> ViableSet:
    """The :class:`ViableSet` certified for ``plants`` (the shield's model, or the corners of a
    randomised range) and the barriers ``(m, B_SIZE)``."""
    return ViableSet(terminal_level(plants, barriers_packed), backup_horizon_s(plants))


def require_backup_in_bounds(lo: float, hi: float, name: str = "input_bounds") -> None:
    """Refuse bounds that exclude the backup pressure (0 Pa), naming ones that work."""
    if not lo <= 0.0 <= hi:
        raise ValueError(
            f"{name}=({lo!r}, {hi!r}) Pa must contain 0 Pa: the shield's backup, the pressure "
            "it can always fall back to, is zero pressure (the only input under which it can "
            f"certify that the tube comes to rest safely). Use for example "
            f"({min(lo, 0.0)!r}, {max(hi, 0.0)!r})"
        )
