"""The shield's guarantee at the edges, judged by an integrator independent of the compiled kernels.

The claim (see :class:`shields.HOCBFShield`): from a state in ``C1 ∩ C2``, with the sampled-data
check on, every next state has ``h >= 0`` and is physically valid unless that physics step
reports a failure flag (``SAMPLED_FAILED`` or ``INVALID_STATE``); and with finite input bounds,
where the nominal input (clipped to the bounds) keeps the tube safe, the shielded run is safe
too. Every next state here is re-integrated with the NumPy reference
(:func:`soft_tube_gym.physics.rk4_step`) and ``h`` is recomputed from the strain-energy model.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import pytest
from conftest import DEPTH_MATERIALS, DEPTHS, depth_settings
from hypothesis import HealthCheck, assume, given
from hypothesis import strategies as st

from shields import HOCBFShield, MaterialBarrier, Status
from shields.kernels import State, barrier_margin
from shields.qp import FAILURE
from shields.shield import default_bounds_pa, pressure_scale_pa
from soft_tube_gym.physics import TubeParams, rk4_step, state_derivative
from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import Gent, MooneyRivlin, NeoHookean, Ogden
from soft_tube_gym.physics.params import TubeGeometry

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

INF = math.inf
REST = np.array([1.0, 1.0, 0.0, 0.0])


def valid(s: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(s)) and s[0] > 0 and s[1] > 0)


def h_ref(params: TubeParams, w_safe: float, s: np.ndarray) -> float:
    """``W_safe - W`` from the NumPy model (NaN for a state that is not physically valid)."""
    if not valid(s):
        return math.nan
    with np.errstate(all="ignore"):
        return float(w_safe - params.material.energy(s[0], s[1]))


def in_c1_c2(params: TubeParams, barrier: MaterialBarrier, s: np.ndarray) -> bool:
    """``h >= 0`` and ``psi1 = h' + a1 h >= 0``, ``h'`` by complex step along the flow."""
    if not valid(s):
        return False
    h = h_ref(params, barrier.w_safe_j_m3, s)
    v = state_derivative(params, s, 0.0)
    cs = 1e-30
    with np.errstate(all="ignore"):
        z = s + 1j * cs * v
        hd = float(np.imag(barrier.w_safe_j_m3 - params.material.energy(z[0], z[1])) / cs)
    return bool(h >= 0 and hd + barrier.alpha1 * h >= 0)


def histories(params: TubeParams, w_max0: float, states: np.ndarray) -> np.ndarray | float:
    """A damaged tube's history before each step of a run whose states are ``states``
    ``(n + 1, 4)``: ``w_max0``, then the largest virgin ``W`` of the states reached so far
    (the start state not included, as the kernels count it); 0 without damage."""
    if params.damage is None:
        return 0.0
    with np.errstate(all="ignore"):
        w = params.material.energy(states[1:-1, 0], states[1:-1, 1])
    w = np.where(np.isfinite(w), w, w_max0)
    return np.maximum.accumulate(np.concatenate([[w_max0], np.maximum(w, w_max0)]))


def reference_next_states(
    params: TubeParams, states: np.ndarray, u: np.ndarray, dt: float, w_max: Any = 0.0
):
    """Each applied input re-integrated with NumPy from the shield's own state before it
    (``w_max``: a damaged tube's history before each step, :func:`histories`)."""
    with np.errstate(all="ignore"):
        return rk4_step(params, states, u, dt, w_max)  # broadcasts over the (n, 4) states


def h_refs(params: TubeParams, w_safe: float, states: np.ndarray) -> np.ndarray:
    """:func:`h_ref` of each row of ``states`` (n, 4)."""
    ok = np.all(np.isfinite(states), axis=1) & (states[:, 0] > 0) & (states[:, 1] > 0)
    safe = np.where(ok[:, None], states, 1.0)
    with np.errstate(all="ignore"):
        h = w_safe - params.material.energy(safe[:, 0], safe[:, 1])
    return np.where(ok, h, np.nan)


def unshielded_is_safe(params, w_safe, s0, u_nom, lo, hi, dt, w_max0: float = 0.0) -> bool:
    """The nominal run, clipped to the bounds, integrated with NumPy: valid and h >= 0 (a
    damaged tube's history starting at ``w_max0``)."""
    s = s0.copy()
    hist = w_max0
    for u in np.clip(u_nom, lo, hi):
        with np.errstate(all="ignore"):
            s = rk4_step(params, s, u, dt, hist)
        h = h_ref(params, w_safe, s)
        if not (h >= 0.0):
            return False
        hist = max(hist, w_safe - h)
    return True


# --- strategies ---------------------------------------------------------------------------------


@st.composite
def tubes(draw, kinds: tuple[str, ...] = DEPTH_MATERIALS["long"]) -> TubeParams:
    """The materials ``kinds`` (all four by default), moduli from 1 kPa to 1 MPa, light to
    heavy damping; Ogden with 1 to 3 terms of random exponents, each of the sign that keeps it
    stable."""
    mu = 10.0 ** draw(st.floats(3.0, 6.0))
    kind = draw(st.sampled_from(kinds))
    if kind == "neo_hookean":
        material = NeoHookean(mu_pa=mu)
    elif kind == "mooney_rivlin":
        f = draw(st.floats(0.0, 0.9))
        material = MooneyRivlin(c1_pa=0.5 * mu * (1 - f), c2_pa=0.5 * mu * f)
    elif kind == "gent":
        material = Gent(mu_pa=mu, jm=draw(st.floats(0.5, 50.0)))
    else:
        n = draw(st.integers(1, 3))
        alpha = [draw(st.floats(0.5, 6.0)) * draw(st.sampled_from([1.0, -1.0])) for _ in range(n)]
        weight = [draw(st.floats(0.05, 1.0)) for _ in range(n)]
        mu_i = [w / a for w, a in zip(weight, alpha, strict=True)]  # mu_i alpha_i = w > 0
        material = Ogden(mu_pa=mu_i, alpha=alpha).with_shear_modulus(mu)
    eta_scale = 10.0 ** draw(st.floats(-3.0, 0.0))  # eta / mu in s
    geometry = TubeGeometry() if draw(st.booleans()) else TubeGeometry(5e-3, 6.5e-3, 0.03)
    return TubeParams(geometry=geometry, material=material, damping_pa_s=mu * eta_scale)


@st.composite
def damages(draw, mu: float) -> MullinsDamage | None:
    """No damage (half the cases), or Ogden and Roxburgh's softening with ``r`` from 1.05
    (up to 95 % softer) to 20, ``m`` from 1e-3 to 10 of the modulus and ``beta`` in [0, 1]."""
    if draw(st.booleans()):
        return None
    return MullinsDamage(
        r=draw(st.floats(1.05, 20.0)),
        m_j_m3=mu * 10.0 ** draw(st.floats(-3.0, 1.0)),
        beta=draw(st.floats(0.0, 1.0)),
    )


@st.composite
def nominal_inputs(draw, p_scale: float, n: int) -> np.ndarray:
    """Adversarial nominal pressures: constant, bang-bang every physics step, chirps, random
    walks, each with random spikes up to 1e9 Pa."""
    amp = p_scale * 10.0 ** draw(st.floats(-1.0, 2.0))
    kind = draw(st.sampled_from(["constant", "bang_bang", "chirp", "walk"]))
    k = np.arange(n)
    if kind == "constant":
        u = np.full(n, amp * draw(st.sampled_from([-1.0, 1.0])))
    elif kind == "bang_bang":
        period = draw(st.integers(1, 50))
        u = amp * np.where((k // period) % 2 == 0, 1.0, -1.0)
    elif kind == "chirp":
        f0, f1 = 10.0 ** draw(st.floats(0.0, 3.0)), 10.0 ** draw(st.floats(0.0, 3.5))
        t = k * 1e-4
        u = amp * np.sin(2 * np.pi * (f0 + (f1 - f0) * t / (2 * t[-1] + 1e-12)) * t)
    else:
        seed = draw(st.integers(0, 2**31 - 1))
        u = amp * np.cumsum(np.random.default_rng(seed).normal(size=n)) / math.sqrt(n)
    n_spikes = draw(st.integers(0, 3))
    for _ in range(n_spikes):
        u[draw(st.integers(0, n - 1))] = draw(st.sampled_from([-1.0, 1.0])) * 10.0 ** draw(
            st.floats(4.0, 9.0)
        )
    return u


@st.composite
def shield_cases(draw, kinds: tuple[str, ...] = DEPTH_MATERIALS["long"]):
    params = draw(tubes(kinds))
    mu = params.material.shear_modulus_pa
    damage = draw(damages(mu))
    params = params.replace(damage=damage)
    w_safe = mu * 10.0 ** draw(st.floats(-4.0, 1.0))
    # a used tube: a history from nothing to twice W_safe (a tube once pushed past the limit)
    w_max0 = 0.0 if damage is None else w_safe * draw(st.sampled_from([0.0, 0.3, 1.0, 2.0]))
    barrier = MaterialBarrier(
        w_safe_j_m3=w_safe,
        alpha1=10.0 ** draw(st.floats(0.0, 5.0)),
        alpha2=10.0 ** draw(st.floats(0.0, 5.0)),
    )
    p = pressure_scale_pa(params)
    bounds = draw(st.sampled_from(["default", "random", "none"]))
    if bounds == "default":
        lo, hi = default_bounds_pa(params)
    elif bounds == "random":
        lo = -p * 10.0 ** draw(st.floats(-2.0, 1.0))
        hi = p * 10.0 ** draw(st.floats(-1.0, 1.5))
    else:
        lo, hi = -INF, INF
    n = 300
    u_nom = draw(nominal_inputs(p, n))
    if draw(st.booleans()):
        s0 = REST.copy()
    else:  # a random state, kept if it is in C1 ∩ C2
        s0 = np.array(
            [
                draw(st.floats(0.5, 2.5)),
                draw(st.floats(0.5, 2.0)),
                draw(st.floats(-30.0, 30.0)),
                draw(st.floats(-10.0, 10.0)),
            ]
        )
    return params, barrier, lo, hi, s0, u_nom, w_max0


#: Examples of the property test (``SOFT_TUBE_GUARANTEE_EXAMPLES=5000`` for a long fuzz).
EXAMPLES = int(os.environ.get("SOFT_TUBE_GUARANTEE_EXAMPLES", "60"))


def accepted_shield(params, barrier, lo, hi, dt) -> HOCBFShield:
    """The shield, for a configuration the API accepts: a physics step at which RK4 is
    unstable on the tube, too little damping to certify a viable set, or bounds without the
    backup's 0 Pa are refused by name (tests/test_viability.py), and not in the promise."""
    try:
        return HOCBFShield(params, (barrier,), u_min=lo, u_max=hi, dt=dt)
    except ValueError as err:
        refused = ("too long for RK4", "too small for the shield", "must contain 0 Pa")
        assert any(r in str(err) for r in refused), err
        assume(False)
        raise


@DEPTHS
def test_shielded_run_is_safe_or_says_so_and_never_worse_than_no_shield(depth: str) -> None:
    @depth_settings(
        depth,
        EXAMPLES,
        12,
        suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
    )
    @given(case=shield_cases(DEPTH_MATERIALS[depth]))
    def check(case) -> None:
        params, barrier, lo, hi, s0, u_nom, w_max0 = case
        assume(in_c1_c2(params, barrier, s0))
        dt = 1e-4
        shield = accepted_shield(params, barrier, lo, hi, dt)
        run = shield.run(s0, u_nom, w_max0)
        assert np.all((run.u_safe >= lo) & (run.u_safe <= hi))
        hist = histories(params, w_max0, run.states)
        ref = reference_next_states(params, run.states[:-1], run.u_safe, dt, hist)
        w_safe = barrier.w_safe_j_m3
        tol = 1e-9 * w_safe
        failed = (run.status & FAILURE) != 0
        h_all = h_refs(params, w_safe, ref)
        # clause 1: an unsafe, non-physical or non-finite next state is always reported (the
        # guarantee is not claimed after a reported failure)
        upto = int(np.argmax(failed)) if failed.any() else len(u_nom)
        bad = np.flatnonzero(~(h_all[:upto] >= -tol))
        assert bad.size == 0, (bad[0], h_all[bad[0]], Status(int(run.status[bad[0]])))
        # the shield's states are the dynamics under the applied input (where RK4 is not already
        # amplifying round-off: rates beyond 1e6 1/s mean a step far past its stability limit)
        calm = np.all(np.abs(ref[:upto]) < 1e6, axis=1)
        np.testing.assert_allclose(
            run.states[1 : upto + 1][calm], ref[:upto][calm], rtol=1e-9, atol=1e-9
        )
        # clause 2: with finite bounds, never worse than the nominal input: where the nominal run
        # stays safe, so does the shielded one, at every physics step (after a failure too)
        if math.isfinite(lo) and math.isfinite(hi):
            if unshielded_is_safe(params, w_safe, s0, u_nom, lo, hi, dt, w_max0):
                worst = int(np.nanargmin(h_all)) if np.isfinite(h_all).any() else 0
                assert np.all(h_all >= -tol), (worst, h_all[worst], Status(int(run.status[worst])))

    check()


# --- the cases found by the independent fuzz ---------------------------------------------------


def test_non_physical_next_state_is_never_called_safe() -> None:
    """A step across lam = 0 lands on a mirror state with finite W: never safe (was reported
    SAMPLED_CORRECTED with h = +7894 J/m^3)."""
    s0 = [1.4973486903827222, 0.5422020806240802, -0.039806766537891745, -0.10589410962441052]
    shield = HOCBFShield(TubeParams(), u_min=-INF, u_max=INF)  # the paper's setting: no bounds
    p, B = shield.params.packed(), shield.packed_barriers
    k = shield._k  # the shield's kernels (compiled for its material only)
    assert k.next_margin(p, B, State(*s0), -234152739.9107692, 1e-4) == -INF  # the mirror state
    run = shield.run(s0, np.array([-234152739.9107692, 0.0, 0.0]))
    for k in range(3):
        nxt = run.states[k + 1]
        if not valid(nxt):
            assert Status.INVALID_STATE in Status(int(run.status[k]))
            assert math.isnan(run.h[k + 1])
        elif not Status(int(run.status[k])) & FAILURE:
            assert h_ref(shield.params, 7900.0, nxt) >= 0
    assert run.states[1, 0] > 0 and run.states[1, 1] > 0  # the search avoids the mirror


@pytest.mark.long
def test_nan_next_state_is_a_failure_and_h_min_shows_it() -> None:
    """An RK4 stage across the Gent limit gives finite stretches and NaN rates: a failure,
    and ``run.h`` NaN there, so ``run.h.min()`` does not hide it (was +inf / a margin)."""
    params = TubeParams(
        geometry=TubeGeometry(0.0045358, 0.0046884, 0.0220896),
        material=Gent(mu_pa=887368.27, jm=0.98548),
        damping_pa_s=2.3318,
        density_kg_m3=2315.7,
    )
    barrier = MaterialBarrier(2275255.36, 17.8086, 121.4843)
    # RK4 is unstable on this tube at this step: the sampled-data check (its viable set)
    # refuses it by name, and the plain QP still reports the invalid state
    with pytest.raises(ValueError, match="too long for RK4"):
        HOCBFShield(params, (barrier,), u_min=-INF, u_max=119412.7, dt=1.13165e-4)
    shield = HOCBFShield(
        params, (barrier,), u_min=-INF, u_max=119412.7, dt=1.13165e-4, sampled_data=False
    )
    run = shield.run([1.22479, 0.55645, 3.73742, 2.34583], np.array([1533.63]))
    status = Status(int(run.status[0]))
    assert not valid(run.states[1])
    assert Status.INVALID_STATE in status and status & FAILURE, status
    assert math.isnan(run.h[1]) and math.isnan(run.h.min())
    assert barrier_margin(math.nan, 1.0, 10.0) == -INF
    assert barrier_margin(5.0, math.nan, 10.0) == -INF


def _alternating(n: int, amp: float = 500.0) -> np.ndarray:
    return amp * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)


def test_small_gains_never_turn_a_harmless_input_unsafe() -> None:
    """alpha1 = alpha2 = 1 1/s, +-500 Pa alternating every physics step from rest: harmless
    without a shield (h >= 7899.99 J/m^3). Near rest the input's effect on h'' vanishes and the
    QP asked for pressures up to 1.9e21 Pa (h -> -inf in 30 steps). Now the shield alone is
    bounded by default and falls back to the checked nominal input."""
    params = TubeParams()
    u_nom = _alternating(3000)
    assert unshielded_is_safe(params, 7900.0, REST, u_nom, -INF, INF, 1e-4)
    barrier = MaterialBarrier(7900.0, alpha1=1.0, alpha2=1.0)
    shield = HOCBFShield(params, (barrier,))
    lo, hi = default_bounds_pa(params)
    assert (shield.u_min, shield.u_max) == (lo, hi)
    run = shield.run(REST, u_nom)
    assert np.all((run.u_safe >= lo) & (run.u_safe <= hi))
    ref = reference_next_states(params, run.states[:-1], run.u_safe, 1e-4)
    assert min(h_ref(params, 7900.0, s) for s in ref) >= 0.0
    assert not np.any(run.status & FAILURE)
    assert np.any(run.status & Status.FALLBACK_NOMINAL)  # loss of authority was detected
    # with the environment's bounds: no step is left INFEASIBLE (734 were)
    env_bounds = HOCBFShield(params, (barrier,), u_min=-2000.0, u_max=8000.0)
    run = env_bounds.run(REST, u_nom)
    assert not np.any(run.status & (Status.INFEASIBLE | FAILURE))
    assert np.any(run.status & Status.FALLBACK_NOMINAL)


def test_unbounded_is_an_explicit_opt_in() -> None:
    shield = HOCBFShield(TubeParams(), u_min=-INF, u_max=INF)
    assert (shield.u_min, shield.u_max) == (-INF, INF)
    lo, hi = default_bounds_pa(TubeParams())
    assert lo == pytest.approx(-pressure_scale_pa(TubeParams())) and hi == pytest.approx(-2 * lo)
    assert -6000 < lo < -5500 and 11_000 < hi < 12_000  # the paper tube: -5.8 .. 11.6 kPa


@pytest.mark.parametrize("u_nom", [6e6, 2e7, 1e9])
@pytest.mark.parametrize("alpha", [1.0, 2500.0])
def test_sampled_data_search_is_robust_to_the_input_scale(u_nom: float, alpha: float) -> None:
    """From rest with MPa-scale nominal pressures and no bounds, the search used to give up
    (SAMPLED_FAILED, returning -7e7 Pa). Now it finds the same safe input at every scale."""
    barrier = MaterialBarrier(7900.0, alpha, alpha)
    shield = HOCBFShield(TubeParams(), (barrier,), u_min=-INF, u_max=INF)
    nxt, res = shield.step(REST, u_nom)
    assert not res.status & FAILURE, res
    assert in_c1_c2(TubeParams(), barrier, rk4_step(TubeParams(), REST, res.u, 1e-4))
    edge = shield.step(REST, 1e10)[1]  # the largest input whose next state is safe
    assert not edge.status & FAILURE
    assert res.u == pytest.approx(edge.u, rel=1e-6)
    assert 0 < res.u < u_nom and Status.SAMPLED_CORRECTED in res.status


def test_statuses_are_flags_and_none_is_lost() -> None:
    """An infeasible QP whose input neither the sampled-data check nor the viability check
    can save reports both (the old ``max(status, ...)`` kept only one): a state just inside
    the boundary, expanding at 300 1/s, outside the viable set."""
    from scipy.optimize import brentq

    mat = TubeParams().material
    lam = brentq(lambda x: mat.energy(x, 1.0) - (1 - 1e-4) * 7900.0, 1.0, 3.0)
    s = np.array([lam, 1.0, 300.0, 0.0])
    shield = HOCBFShield(TubeParams(), u_min=0.0, u_max=20000.0)
    assert shield.viability_margin(s) < 0
    res = shield.project(s, 10000.0)
    assert res.status == Status.INFEASIBLE | Status.SAMPLED_FAILED | Status.BACKUP
    assert Status.INFEASIBLE in res.status and res.status & FAILURE


def test_osqp_run_honours_the_solver(monkeypatch) -> None:
    """``run(..., solver="osqp")`` solves every projection with OSQP (it used to run the
    compiled closed form): with the compiled loop disabled it still runs, and agrees."""
    from shields import kernels as SK
    from shields.scenario import nominal_pressure, paper_shield, time_grid

    u_nom = nominal_pressure(time_grid())[:1500]
    closed = paper_shield(TubeParams()).run(REST, u_nom)
    osqp = HOCBFShield(
        TubeParams(), paper_shield(TubeParams()).barriers, u_min=-INF, u_max=INF, solver="osqp"
    )

    def boom(*args, **kwargs):
        raise AssertionError("the OSQP run used the compiled closed-form loop")

    monkeypatch.setattr(SK, "run_shielded", boom)
    monkeypatch.setattr(SK, "project", boom)
    run = osqp.run(REST, u_nom)
    assert np.sum(run.status & Status.ACTIVE) > 400  # the shield acts from about 0.103 s
    np.testing.assert_allclose(run.u_safe, closed.u_safe, rtol=1e-6, atol=1e-3)
    np.testing.assert_array_equal(run.status, closed.status)
    assert osqp.step(REST, 5000.0)[1].solver_status == "solved"
