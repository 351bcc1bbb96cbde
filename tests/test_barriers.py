"""Barrier rows of the HOCBF shield against an independent, derivative-free reference.

The reference never uses the hand-derived gradient, Hessian or acceleration formulas of the
compiled kernels: ``h`` comes from the NumPy strain-energy model (or the stretch itself),
``h' = dh/dt`` is the complex-step directional derivative of ``h`` along the NumPy vector field
``s' = state_derivative(params, s, u)``, and ``h''`` is a central finite difference of ``h'``
along the same field. Then ``psi2 = h'' + (a1 + a2) h' + a1 a2 h`` (docs/model.md section 6)
must equal ``b - a u`` of the compiled row, for the correct form; ``h'' + a2 (h' + a1 h)`` for
the paper's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from shields import HOCBFShield, MaterialBarrier, MaxStretchBarrier
from soft_tube_gym.physics import (
    Gent,
    MooneyRivlin,
    NeoHookean,
    Ogden,
    TubeParams,
    invariants,
    state_derivative,
)

OGDEN_1972 = Ogden(mu_pa=(630e3, 1.2e3, -10e3), alpha=(1.3, 5.0, -2.0))
PARAMS = {
    "neo_hookean": TubeParams(),
    "mooney_rivlin": TubeParams(material=MooneyRivlin(c1_pa=3000.0, c2_pa=950.0)),
    "gent": TubeParams(material=Gent(mu_pa=7900.0, jm=6.0)),
    # Ogden's 1972 three-term ratios (Treloar's rubber) at the default modulus
    "ogden": TubeParams(material=OGDEN_1972.with_shear_modulus(7900.0)),
}
CS = 1e-30  # complex step: exact first derivatives
FD = 1e-7  # time step (s) of the central difference of h' along the flow (error ~1e-12 rel.)
STRETCH_INDEX = {"lam_t": 0, "lam_z": 1}


def h_ref(barrier: MaterialBarrier | MaxStretchBarrier, params: TubeParams, s: np.ndarray):
    """The barrier from its definition; ``s`` may be complex."""
    if isinstance(barrier, MaterialBarrier):
        return barrier.w_safe_j_m3 - params.material.energy(s[0], s[1])
    return barrier.max_stretch - s[STRETCH_INDEX[barrier.stretch]]


def h_dot_ref(barrier, params: TubeParams, s: np.ndarray, u: float) -> float:
    """``dh/dt`` along the flow: complex step of ``h`` in the direction ``s'``."""
    v = state_derivative(params, s, u)
    return float(np.imag(h_ref(barrier, params, s + 1j * CS * v)) / CS)


def h_ddot_ref(barrier, params: TubeParams, s: np.ndarray, u: float) -> float:
    """``d^2h/dt^2`` with ``u`` held: central difference of ``h'`` along ``s'``."""
    v = state_derivative(params, s, u)
    return (
        h_dot_ref(barrier, params, s + FD * v, u) - h_dot_ref(barrier, params, s - FD * v, u)
    ) / (2 * FD)


def psi2_ref(barrier, params: TubeParams, s: np.ndarray, u: float) -> tuple[float, float]:
    """``(psi2, scale)`` for the barrier's form; ``scale`` bounds the terms' magnitudes."""
    a1, a2 = barrier.alpha1, barrier.alpha2
    h = float(np.real(h_ref(barrier, params, s)))
    hd = h_dot_ref(barrier, params, s, u)
    hdd = h_ddot_ref(barrier, params, s, u)
    scale = abs(hdd) + (a1 + a2) * abs(hd) + a1 * a2 * abs(h)
    if barrier.form == "paper":
        return hdd + a2 * (hd + a1 * h), scale
    return hdd + (a1 + a2) * hd + a1 * a2 * h, scale


def make_barrier(kind: str, form: str, a1: float, a2: float, level: float):
    if kind == "material":
        return MaterialBarrier(w_safe_j_m3=level * 1e4, alpha1=a1, alpha2=a2, form=form)
    return MaxStretchBarrier(kind, max_stretch=0.9 + level, alpha1=a1, alpha2=a2, form=form)


states = st.tuples(
    st.floats(0.7, 1.8),  # lam_t
    st.floats(0.8, 1.3),  # lam_z
    st.floats(-5.0, 5.0),  # dlam_t, 1/s
    st.floats(-5.0, 5.0),  # dlam_z, 1/s
).map(np.array)
gains = st.floats(50.0, 5000.0)


def _valid(params: TubeParams, s: np.ndarray) -> bool:
    if isinstance(params.material, Gent):  # keep well inside the Gent limit I1 - 3 < Jm
        i1, _ = invariants(s[0], s[1])
        return float(i1) - 3.0 < 0.9 * params.material.jm
    return True


@pytest.mark.parametrize("kind", ["material", "lam_t", "lam_z"])
@pytest.mark.parametrize("name", list(PARAMS))
@settings(max_examples=40, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    s=states,
    u=st.floats(-2e4, 2e4),
    a1=gains,
    a2=gains,
    level=st.floats(0.05, 1.5),
)
def test_row_matches_derivative_free_reference(
    name: str, kind: str, s: np.ndarray, u: float, a1: float, a2: float, level: float
) -> None:
    params = PARAMS[name]
    assume(_valid(params, s))
    correct = make_barrier(kind, "correct", a1, a2, level)
    paper = make_barrier(kind, "paper", a1, a2, level)
    ev_c = HOCBFShield(params, (correct,), sampled_data=False).barrier_state(s)
    ev_p = HOCBFShield(params, (paper,), sampled_data=False).barrier_state(s)
    # h, h' and psi1 at the state
    h = float(np.real(h_ref(correct, params, s)))
    hd = h_dot_ref(correct, params, s, u)
    assert ev_c.h[0] == pytest.approx(h, rel=1e-12, abs=1e-9)
    assert ev_c.h_dot[0] == pytest.approx(hd, rel=1e-10, abs=1e-9)
    assert ev_c.psi1[0] == pytest.approx(hd + a1 * h, rel=1e-10, abs=1e-6)
    # psi2 = b - a u, for both forms, at u and at a second input (checks a and b separately)
    for u_i in (u, -0.5 * u + 3000.0):
        for ev, barrier in ((ev_c, correct), (ev_p, paper)):
            ref, scale = psi2_ref(barrier, params, s, u_i)
            got = ev.b[0] - ev.a[0] * u_i
            assert abs(got - ref) <= 1e-9 * scale, (barrier.form, got, ref, scale)
    # both forms share the input coefficient; they differ by exactly a1 h' (the erratum)
    assert ev_c.a[0] == ev_p.a[0]
    assert ev_c.b[0] - ev_p.b[0] == pytest.approx(a1 * hd, rel=1e-9, abs=1e-6 * a1)


def test_input_coefficient_is_minus_du_of_h_ddot() -> None:
    """``a = -d h''/du``: independent of the form and of the gains (one fixed state)."""
    s = np.array([1.3, 1.05, 0.7, -0.2])
    for params in PARAMS.values():
        for barrier in (MaterialBarrier(), MaxStretchBarrier("lam_t", 1.4)):
            a = HOCBFShield(params, (barrier,), sampled_data=False).barrier_state(s).a[0]
            slope = h_ddot_ref(barrier, params, s, 1000.0) - h_ddot_ref(barrier, params, s, 0.0)
            assert a == pytest.approx(-slope / 1000.0, rel=1e-7)
            assert a > 0  # more pressure inflates: it lowers both barriers here


@pytest.mark.parametrize("name", list(PARAMS))
def test_evaluate_is_w_safe_minus_w_on_random_states(name: str, rng: np.random.Generator) -> None:
    params = PARAMS[name]
    shield = HOCBFShield(params, (MaterialBarrier(w_safe_j_m3=7900.0, alpha1=1234.0),))
    for _ in range(50):
        s = rng.uniform([0.75, 0.85, -4.0, -2.0], [1.7, 1.2, 4.0, 2.0])
        if not _valid(params, s):
            continue
        ev = shield.barrier_state(s)
        w = float(params.material.energy(s[0], s[1]))
        hd = h_dot_ref(shield.barriers[0], params, s, 0.0)
        assert ev.h[0] == pytest.approx(7900.0 - w, rel=1e-13, abs=1e-10)
        assert ev.psi1[0] == pytest.approx(hd + 1234.0 * (7900.0 - w), rel=1e-11, abs=1e-7)


def test_neo_hookean_row_equals_spec_formula() -> None:
    """docs/model.md section 6's constraint written out with its own dW and d2W (Neo-Hookean)."""
    mu, eta, rho = 11000.0, 700.0, 1070.0
    params = TubeParams(material=NeoHookean(mu_pa=mu), damping_pa_s=eta, density_kg_m3=rho)
    ri, ro, z = 10.21e-3, 14.43e-3, 90e-3
    t, rm = ro - ri, (ro + ri) / 2
    m = np.array(
        [rho * math.pi * (ro**4 - ri**4) * z / (2 * ri), rho * math.pi / 3 * (ro**2 - ri**2) * z**2]
    )
    a1, a2, ws = 2500.0, 2500.0, 7900.0
    shield = HOCBFShield(params, (MaterialBarrier(ws, a1, a2),))
    for s in ([1.5, 1.0, 2.0, 0.1], [1.1, 0.9, -1.0, 0.5], [0.8, 1.2, 0.3, -0.4]):
        lt, lz, dlt, dlz = s
        lr = 1 / (lt * lz)
        dw = mu * np.array([lt - 1 / (lt**3 * lz**2), lz - 1 / (lt**2 * lz**3)])
        d2w = mu * np.array(
            [
                [1 + 3 / (lt**4 * lz**2), 2 / (lt**3 * lz**3)],
                [2 / (lt**3 * lz**3), 1 + 3 / (lt**2 * lz**4)],
            ]
        )
        fe = mu * np.array([z * t * (lt**2 - lr**2), 2 * math.pi * rm * t * (lz**2 - lr**2)])
        fv = eta * np.array([z * t * dlt, 2 * math.pi * rm * t * dlz])
        fext = np.array([2 * math.pi * ri * lt * z * lz, math.pi * ri**2 * lt**2])
        dlam = np.array([dlt, dlz])
        h = ws - mu / 2 * (lt**2 + lz**2 + lr**2 - 3)
        hd = -dw @ dlam
        a_spec = dw @ (fext / m)
        b_spec = -dlam @ d2w @ dlam + dw @ ((fv + fe) / m) + (a1 + a2) * hd + a1 * a2 * h
        ev = shield.barrier_state(s)
        assert ev.a[0] == pytest.approx(a_spec, rel=1e-12)
        assert ev.b[0] == pytest.approx(b_spec, rel=1e-11)


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: MaterialBarrier(w_safe_j_m3=0.0), "MaterialBarrier.w_safe_j_m3"),
        (lambda: MaterialBarrier(w_safe_j_m3=-5.0), "MaterialBarrier.w_safe_j_m3"),
        (lambda: MaterialBarrier(w_safe_j_m3=float("nan")), "MaterialBarrier.w_safe_j_m3"),
        (lambda: MaterialBarrier(w_safe_j_m3=float("inf")), "MaterialBarrier.w_safe_j_m3"),
        (lambda: MaterialBarrier(w_safe_j_m3="high"), "MaterialBarrier.w_safe_j_m3"),
        (lambda: MaterialBarrier(alpha1=0.0), "MaterialBarrier.alpha1"),
        (lambda: MaterialBarrier(alpha1=float("inf")), "MaterialBarrier.alpha1"),
        (lambda: MaterialBarrier(alpha2=-2500.0), "MaterialBarrier.alpha2"),
        (lambda: MaterialBarrier(alpha2=None), "MaterialBarrier.alpha2"),
        (lambda: MaterialBarrier(form="literal"), "MaterialBarrier.form"),
        (lambda: MaxStretchBarrier("lam_r", 1.1), "MaxStretchBarrier.stretch"),
        (lambda: MaxStretchBarrier("z", 1.1), "MaxStretchBarrier.stretch"),
        (lambda: MaxStretchBarrier("lam_z", 0.0), "MaxStretchBarrier.max_stretch"),
        (lambda: MaxStretchBarrier("lam_z", float("nan")), "MaxStretchBarrier.max_stretch"),
        (lambda: MaxStretchBarrier("lam_t", 1.4, alpha1=-1.0), "MaxStretchBarrier.alpha1"),
        (lambda: MaxStretchBarrier("lam_t", 1.4, alpha2=0.0), "MaxStretchBarrier.alpha2"),
        (lambda: MaxStretchBarrier("lam_t", 1.4, form="Paper"), "MaxStretchBarrier.form"),
    ],
)
def test_bad_barrier_parameters_raise_naming_the_field(factory, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        factory()


def test_valid_barriers_keep_their_values() -> None:
    b = MaterialBarrier(w_safe_j_m3=5000, alpha1=10, alpha2=20, form="paper")
    assert (b.w_safe_j_m3, b.alpha1, b.alpha2, b.form) == (5000.0, 10.0, 20.0, "paper")
    assert isinstance(b.w_safe_j_m3, float)
    m = MaxStretchBarrier("lam_t", 2)
    assert (m.stretch, m.max_stretch, m.alpha1, m.alpha2, m.form) == (
        "lam_t",
        2.0,
        2500.0,
        2500.0,
        "correct",
    )


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
        ({"u_min": float("nan")}, "u_min"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("inf")}, "dt"),
        ({"solver": "cvxpy"}, "solver"),
        ({"barriers": ()}, "barriers"),
    ],
)
def test_bad_shield_arguments_raise(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        HOCBFShield(TubeParams(), **kwargs)
    with pytest.raises(ValueError, match="params"):
        HOCBFShield(object())  # type: ignore[arg-type]
