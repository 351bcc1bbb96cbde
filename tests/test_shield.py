"""HOCBFShield: sampled-data safety, several barriers, input bounds, compiled run vs step loop.

Safety is always judged on the NumPy reference: the next state is re-integrated with
``soft_tube_gym.physics.dynamics.rk4_step`` and ``h``, ``psi1`` are recomputed there from the
strain-energy model, never taken from the shield's compiled kernels alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from shields import HOCBFShield, MaterialBarrier, MaxStretchBarrier, Status
from shields.qp import FAILURE
from shields.scenario import (
    ALPHA,
    DT_S,
    S0,
    W_SAFE_J_M3,
    nominal_pressure,
    paper_shield,
    run_paper_scenario,
    time_grid,
)
from soft_tube_gym.physics import TubeParams, rk4_step, state_derivative

pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error")

PARAMS = TubeParams()
MAT = PARAMS.material
CS = 1e-30
FD = 1e-7
# float round-off allowed when the NumPy reference re-evaluates a margin the shield drove to ~0
H_TOL = 1e-12 * W_SAFE_J_M3
PSI1_TOL = 1e-6


def h_material(s: np.ndarray) -> np.ndarray:
    """``W_safe - W`` from the NumPy model, for one state or a batch."""
    s = np.asarray(s)
    return W_SAFE_J_M3 - MAT.energy(s[..., 0], s[..., 1])


def psi1_material(s: np.ndarray, a1: float = ALPHA) -> np.ndarray:
    """``h' + a1 h`` with ``h'`` the complex-step derivative of ``h`` along the flow."""
    s = np.asarray(s, dtype=float)
    v = state_derivative(PARAMS, s, 0.0)  # h' does not depend on u
    hd = np.imag(h_material(s + 1j * CS * v)) / CS
    return hd + a1 * h_material(s)


def boundary_radius(theta: float, level: float = 1.0) -> float:
    """Distance from ``[1, 1]`` along ``theta`` to ``W = level W_safe`` (W grows along a ray)."""
    d = np.array([math.cos(theta), math.sin(theta)])
    r_max = min([(0.3 - 1.0) / x for x in d if x < 0] + [4.0])
    return brentq(lambda r: MAT.energy(1 + r * d[0], 1 + r * d[1]) - level * W_SAFE_J_M3, 0, r_max)


@st.composite
def states_near_boundary(draw) -> np.ndarray:
    """States in C1 ∩ C2 just inside ``W = W_safe``, on every side of the safe set, whose rate
    leaves ``psi1`` a little above 0 (the hard case) with a random tangential speed."""
    theta = draw(st.floats(0.0, 2 * math.pi))
    gap = 10.0 ** draw(st.floats(-9.0, -2.0))  # relative distance inside the boundary
    r = boundary_radius(theta) * (1 - gap)
    lam = 1 + r * np.array([math.cos(theta), math.sin(theta)])
    g = MAT.gradient(lam[0], lam[1])
    h = float(W_SAFE_J_M3 - MAT.energy(lam[0], lam[1]))
    tangent = np.array([-g[1], g[0]]) / np.linalg.norm(g)
    psi1 = 10.0 ** draw(st.floats(-6.0, 4.0))
    # h' = -g . v = psi1 - a1 h  along the normal, plus any tangential speed
    v = draw(st.floats(-8.0, 8.0)) * tangent + (ALPHA * h - psi1) * g / (g @ g)
    return np.array([lam[0], lam[1], v[0], v[1]])


def _in_c1_c2(s: np.ndarray) -> bool:
    return bool(h_material(s) >= 0 and psi1_material(s) >= 0)


def _assert_next_state_safe(shield: HOCBFShield, s: np.ndarray, u_nom: float) -> Status:
    nxt, res = shield.step(s, u_nom)
    ref = rk4_step(PARAMS, s, res.u, shield.dt)  # NumPy reference integration
    np.testing.assert_allclose(nxt, ref, rtol=1e-13, atol=1e-13)
    assert h_material(ref) >= -H_TOL, (s, u_nom, res)
    assert psi1_material(ref) >= -PSI1_TOL, (s, u_nom, res)
    ev = shield.barrier_state(nxt)  # and the shield's own view of it, exactly
    assert ev.h[0] >= 0 and ev.psi1[0] >= 0, (s, u_nom, res, ev)
    return res.status


@settings(max_examples=250, suppress_health_check=[HealthCheck.filter_too_much])
@given(s=states_near_boundary(), u_nom=st.floats(-2e4, 2e4))
def test_sampled_data_shield_keeps_next_state_in_c1_c2_near_boundary(
    s: np.ndarray, u_nom: float
) -> None:
    assume(_in_c1_c2(s))
    _assert_next_state_safe(HOCBFShield(PARAMS, sampled_data=True), s, u_nom)


@settings(max_examples=150, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    lam_t=st.floats(0.55, 1.75),
    lam_z=st.floats(0.6, 1.7),
    dlam_t=st.floats(-15.0, 15.0),
    dlam_z=st.floats(-5.0, 5.0),
    u_nom=st.floats(-2e4, 2e4),
)
def test_sampled_data_shield_keeps_next_state_in_c1_c2_in_a_box(
    lam_t: float, lam_z: float, dlam_t: float, dlam_z: float, u_nom: float
) -> None:
    s = np.array([lam_t, lam_z, dlam_t, dlam_z])
    assume(_in_c1_c2(s))
    _assert_next_state_safe(HOCBFShield(PARAMS, sampled_data=True), s, u_nom)


def test_near_boundary_states_need_the_sampled_data_check(rng: np.random.Generator) -> None:
    """The hard states are real: the plain HOCBF-QP lets many of them leave C1 ∩ C2 in one step,
    on the stretched and on the compressed side; the sampled-data shield lets none."""
    plain = HOCBFShield(PARAMS, sampled_data=False)
    shield = HOCBFShield(PARAMS, sampled_data=True)
    left = {"stretched": 0, "compressed": 0}
    corrected = {"stretched": 0, "compressed": 0}
    for _ in range(600):
        theta = rng.uniform(0, 2 * math.pi)
        r = boundary_radius(theta) * (1 - 10 ** rng.uniform(-9, -3))
        lam = 1 + r * np.array([math.cos(theta), math.sin(theta)])
        g = MAT.gradient(lam[0], lam[1])
        h = float(h_material(np.array([*lam, 0, 0])))
        v = rng.uniform(-8, 8) * np.array([-g[1], g[0]]) / np.linalg.norm(g)
        v += (ALPHA * h - 10 ** rng.uniform(-6, 2)) * g / (g @ g)
        s = np.array([*lam, *v])
        if not _in_c1_c2(s):
            continue
        # compressed side: more pressure lowers W there (the row bounds u from below)
        side = "compressed" if shield.barrier_state(s).a[0] < 0 else "stretched"
        u_nom = rng.uniform(-2e4, 2e4)
        nxt = rk4_step(PARAMS, s, plain.project(s, u_nom).u, DT_S)
        left[side] += not (h_material(nxt) >= 0 and psi1_material(nxt) >= 0)
        status = _assert_next_state_safe(shield, s, u_nom)
        corrected[side] += Status.SAMPLED_CORRECTED in status
    assert left["stretched"] > 10 and left["compressed"] > 10, left
    assert corrected["stretched"] > 10 and corrected["compressed"] > 10, corrected


def test_compressed_side_correction_raises_the_pressure() -> None:
    """Below the rest length more pressure means less strain energy: the correction must go up.

    A state found by random search (h = 0.061 J/m^3, psi1 = 106 J/m^3/s): the sampled-data check
    used to search only downwards, fail, and return a pressure of about -6e23 Pa."""
    s = np.array([0.55536236, 1.59148986, -1.97427381, -4.38387573])
    u_nom = -4171.788167177972
    assert _in_c1_c2(s)
    plain = HOCBFShield(PARAMS, sampled_data=False).project(s, u_nom)
    nxt = rk4_step(PARAMS, s, plain.u, DT_S)
    assert not (h_material(nxt) >= 0 and psi1_material(nxt) >= 0)  # the hold would leave C2
    res = HOCBFShield(PARAMS).project(s, u_nom)
    assert res.status == Status.ACTIVE | Status.SAMPLED_CORRECTED
    assert plain.u < res.u < plain.u + 0.05 * abs(plain.u)  # a small correction, upwards
    _assert_next_state_safe(HOCBFShield(PARAMS), s, u_nom)


def test_paper_scenario_dips_without_sampled_data_and_not_with_it() -> None:
    plain = run_paper_scenario(form="correct", sampled_data=False)
    safe = run_paper_scenario(form="correct", sampled_data=True)
    for run in (plain, safe):  # run.h is the barrier of the recorded states
        np.testing.assert_allclose(run.h, h_material(run.states), rtol=1e-12, atol=1e-9)
    h_plain, h_safe = h_material(plain.states), h_material(safe.states)
    # the continuous-time HOCBF with the input held for dt: a small dip below zero
    assert -10.0 < h_plain.min() < 0.0, h_plain.min()
    assert np.sum(h_plain < 0) > 10
    # the sampled-data check removes it, on h and on psi1
    assert h_safe.min() >= 0.0, h_safe.min()
    assert psi1_material(safe.states).min() >= -PSI1_TOL
    assert np.sum(safe.status & Status.SAMPLED_CORRECTED) > 0
    assert not np.any(safe.status & FAILURE)
    # the correction is small next to the pressure it corrects, and brief (at the sharp drop)
    diff = np.abs(safe.u_safe - plain.u_safe)
    assert diff.max() < 0.05 * plain.u_safe.max(), diff.max()
    assert np.sum(diff > 1.0) < 100
    # both are the dynamics under the applied input (NumPy reference)
    for run in (plain, safe):
        nxt = rk4_step(PARAMS, run.states[:-1], run.u_safe, DT_S)
        np.testing.assert_allclose(run.states[1:], nxt, rtol=1e-12, atol=1e-12)


def test_paper_form_leaves_the_safe_set() -> None:
    run = run_paper_scenario(form="paper", sampled_data=False)
    assert h_material(run.states).min() < -10.0  # far worse than the sampled-data dip


# --- several barriers -------------------------------------------------------------------------


def _h_any(barrier, s):
    if isinstance(barrier, MaterialBarrier):
        return barrier.w_safe_j_m3 - MAT.energy(s[0], s[1])
    return barrier.max_stretch - s[{"lam_t": 0, "lam_z": 1}[barrier.stretch]]


def _psi2_ref(barrier, s: np.ndarray, u: float) -> tuple[float, float]:
    """Correct-form ``psi2`` by complex step and central difference along the flow."""

    def hd(x):
        v = state_derivative(PARAMS, x, u)
        return float(np.imag(_h_any(barrier, x + 1j * CS * v)) / CS)

    v = state_derivative(PARAMS, s, u)
    hdd = (hd(s + FD * v) - hd(s - FD * v)) / (2 * FD)
    a1, a2 = barrier.alpha1, barrier.alpha2
    h, hdot = float(np.real(_h_any(barrier, s))), hd(s)
    scale = abs(hdd) + (a1 + a2) * abs(hdot) + a1 * a2 * abs(h)
    return hdd + (a1 + a2) * hdot + a1 * a2 * h, scale


TWO = (MaterialBarrier(), MaxStretchBarrier("lam_z", 1.05))


def _on_material_boundary(lam_z: float, gap: float) -> float:
    return brentq(lambda x: MAT.energy(x, lam_z) - (1 - gap) * W_SAFE_J_M3, 1.0, 3.0)


@pytest.mark.parametrize(
    ("state", "binding"),
    [
        # near W = W_safe, inflating fast; lam_z far below its limit and at rest
        (lambda: [_on_material_boundary(1.0, 1e-3), 1.0, 0.5, 0.0], 0),
        (lambda: [_on_material_boundary(0.95, 1e-2), 0.95, 3.0, -0.2], 0),
        # lam_z at its limit and growing; W far below W_safe
        (lambda: [1.1, 1.0499, 0.2, 0.2], 1),
        (lambda: [1.3, 1.0495, 0.0, 1.0], 1),
    ],
)
@pytest.mark.parametrize("u_nom", [8000.0, 2e4])
def test_two_barriers_projection_meets_both_rows(state, binding: int, u_nom: float) -> None:
    s = np.array(state(), dtype=float)
    shield = HOCBFShield(PARAMS, TWO, sampled_data=False)
    res = shield.project(s, u_nom)
    assert res.status == Status.ACTIVE
    refs = [_psi2_ref(b, s, res.u) for b in TWO]
    for i, (psi2, scale) in enumerate(refs):
        assert psi2 >= -1e-9 * scale, (i, psi2, scale)
    psi2_b, scale_b = refs[binding]
    psi2_o, scale_o = refs[1 - binding]
    assert abs(psi2_b) <= 1e-9 * scale_b  # this row is the active one ...
    assert psi2_o > 1e-3 * scale_o  # ... and the other one has room
    # each barrier alone: the binding one alone gives the same input, the other a larger one
    alone = [HOCBFShield(PARAMS, (b,), sampled_data=False).project(s, u_nom).u for b in TWO]
    assert alone[binding] == pytest.approx(res.u, rel=1e-12)
    assert alone[1 - binding] > res.u
    # the shield's h is the smaller barrier, psi2 the per-barrier rows
    ev = shield.barrier_state(s)
    np.testing.assert_allclose(ev.h, [_h_any(b, s) for b in TWO], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("stretch", "limit"), [("lam_z", 1.01), ("lam_t", 1.4)])
def test_tight_stretch_limit_and_material_barrier_hold_in_paper_scenario(
    stretch: str, limit: float
) -> None:
    barriers = (
        MaterialBarrier(W_SAFE_J_M3, ALPHA, ALPHA),
        MaxStretchBarrier(stretch, limit, ALPHA, ALPHA),
    )
    shield = HOCBFShield(PARAMS, barriers, dt=DT_S, sampled_data=True)
    run = shield.run(S0, nominal_pressure(time_grid()))
    states = run.states
    np.testing.assert_allclose(
        states[1:], rk4_step(PARAMS, states[:-1], run.u_safe, DT_S), rtol=1e-12, atol=1e-12
    )
    h_mat = h_material(states)
    h_str = limit - states[:, {"lam_t": 0, "lam_z": 1}[stretch]]
    assert h_mat.min() >= 0.0, h_mat.min()
    assert h_str.min() >= 0.0, h_str.min()
    np.testing.assert_allclose(run.h, np.minimum(h_mat, h_str), rtol=1e-12, atol=1e-9)
    assert h_str.min() < 1e-3  # the limit is reached: it binds, the test is not vacuous
    assert not np.any(run.status & FAILURE)
    # the nominal run would violate it
    free = run_paper_scenario()
    assert (limit - free.states[:, {"lam_t": 0, "lam_z": 1}[stretch]]).min() < 0


# --- input bounds -----------------------------------------------------------------------------


@settings(max_examples=150, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    s=states_near_boundary(),
    u_nom=st.floats(-3e4, 3e4),
    sampled=st.booleans(),
)
def test_bounded_shield_never_leaves_the_bounds(s: np.ndarray, u_nom: float, sampled: bool) -> None:
    shield = HOCBFShield(PARAMS, u_min=0.0, u_max=20000.0, sampled_data=sampled)
    nxt, res = shield.step(s, u_nom)
    assert 0.0 <= res.u <= 20000.0, res
    np.testing.assert_allclose(nxt, rk4_step(PARAMS, s, res.u, DT_S), rtol=1e-13, atol=1e-13)
    if Status.INFEASIBLE in res.status:  # the slack is the violation of the row
        ev = shield.barrier_state(s)
        assert res.slack == pytest.approx(float(np.max(ev.a * res.u - ev.b)), rel=1e-12)
        assert res.slack > 0


def test_bounded_run_stays_in_bounds_and_clipping_is_not_infeasibility() -> None:
    t = time_grid()
    u_nom = 25000.0 * np.sin(4 * np.pi * t)
    shield = HOCBFShield(PARAMS, u_min=0.0, u_max=20000.0)
    run = shield.run(S0, u_nom)
    assert run.u_safe.min() >= 0.0 and run.u_safe.max() <= 20000.0
    assert np.all(run.u_safe[u_nom < 0] == 0.0)
    assert h_material(run.states).min() >= 0.0
    # clipping a negative nominal pressure to u_min = 0 is an active, feasible projection
    assert not np.any(run.status & Status.INFEASIBLE)
    res = shield.project(S0, -5000.0)
    assert (res.u, res.status, res.slack) == (0.0, Status.ACTIVE, 0.0)


def test_bound_conflicting_with_the_barrier_is_reported() -> None:
    """On the boundary and inflating, with u_min far above the pressure the barrier allows."""
    s = np.array([_on_material_boundary(1.0, 1e-4), 1.0, 3.0, 0.0])
    shield = HOCBFShield(PARAMS, u_min=5000.0, u_max=20000.0, sampled_data=False)
    res = shield.project(s, 10000.0)
    assert res.u == 5000.0
    psi2, _ = _psi2_ref(MaterialBarrier(), s, 5000.0)
    assert psi2 < 0
    assert res.slack == pytest.approx(-psi2, rel=1e-8)
    assert res.status == Status.INFEASIBLE
    # with the sampled-data check the bounds must hold the backup pressure, 0 Pa
    with pytest.raises(ValueError, match=r"must contain 0 Pa.*\(0.0, 20000.0\)"):
        HOCBFShield(PARAMS, u_min=5000.0, u_max=20000.0)


# --- compiled run == Python loop; OSQP == closed form ----------------------------------------


@pytest.mark.parametrize("sampled", [True, False])
def test_run_equals_loop_of_steps(sampled: bool) -> None:
    shield = paper_shield(PARAMS, sampled_data=sampled)
    u_nom = nominal_pressure(time_grid())
    run = shield.run(S0, u_nom)
    s = S0.copy()
    for k in range(u_nom.size):
        nxt, res = shield.step(s, u_nom[k])
        assert res.u == pytest.approx(run.u_safe[k], rel=1e-12, abs=1e-12), k
        assert int(res.status) == int(run.status[k]), k
        assert res.slack == run.slack[k]
        np.testing.assert_allclose(nxt, run.states[k + 1], rtol=1e-12, atol=1e-12)
        s = nxt
    assert np.array_equal(run.u_nom, u_nom)


def test_osqp_solver_gives_the_closed_form_inputs() -> None:
    u_nom = nominal_pressure(time_grid())
    cf = paper_shield(PARAMS)
    osqp = HOCBFShield(PARAMS, cf.barriers, dt=DT_S, solver="osqp")
    run = cf.run(S0, u_nom)
    s = S0.copy()
    n_active = 0
    for k in range(4000):  # through the activation at ~0.1 s and well into the plateau
        nxt, res = osqp.step(s, u_nom[k])
        ref = cf.project(s, u_nom[k])  # the same state, the other solver
        assert abs(res.u - ref.u) <= 1e-6 * max(abs(ref.u), 1.0), (k, res, ref)
        assert abs(res.u - run.u_safe[k]) <= 1e-6 * max(abs(run.u_safe[k]), 1.0), k
        n_active += ref.status != Status.INACTIVE
        s = nxt
    assert n_active > 2000
    np.testing.assert_allclose(s, run.states[4000], rtol=1e-6, atol=1e-6)


def test_the_old_name_of_barrier_state_still_works_and_says_it_is_renamed() -> None:
    shield = HOCBFShield(TubeParams())
    s = np.array([1.2, 1.0, 0.1, 0.0])
    with pytest.warns(DeprecationWarning, match="renamed barrier_state"):
        old = shield.evaluate(s)
    new = shield.barrier_state(s)
    assert np.array_equal(old.h, new.h) and np.array_equal(old.b, new.b)
