"""Dynamics: the formulas of docs/model.md sections 3-4 term by term, equilibria, RK4 order,
batching, compiled kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import TUBES as PARAMS
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from soft_tube_gym.physics import (
    NeoHookean,
    Ogden,
    TubeParams,
    damping_force,
    drift,
    elastic_force,
    input_vector,
    mass_matrix,
    pressure_force,
    rk4_step,
    state_derivative,
)
from soft_tube_gym.physics import kernels as K
from soft_tube_gym.physics.statics import equilibrium

OGDEN_1972 = Ogden(mu_pa=(630e3, 1.2e3, -10e3), alpha=(1.3, 5.0, -2.0))


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([0.8, 0.85, -3.0, -1.0], [1.6, 1.15, 3.0, 1.0], size=(n, 4))


def test_neo_hookean_terms_equal_spec(rng: np.random.Generator) -> None:
    p = TubeParams(material=NeoHookean(mu_pa=9100.0), damping_pa_s=33.0, density_kg_m3=1070.0)
    ri, ro, z = 10.21e-3, 14.43e-3, 90e-3
    t, rm, mu, eta, rho = ro - ri, (ro + ri) / 2, 9100.0, 33.0, 1070.0
    s = _random_states(rng, 50)
    lt, lz, dlt, dlz = s.T
    lr = 1 / (lt * lz)
    fe = elastic_force(p, s[:, :2])
    np.testing.assert_allclose(fe[:, 0], mu * z * t * (lt**2 - lr**2), rtol=1e-13)
    np.testing.assert_allclose(fe[:, 1], mu * 2 * math.pi * rm * t * (lz**2 - lr**2), rtol=1e-13)
    fv = damping_force(p, s[:, 2:])
    np.testing.assert_allclose(fv[:, 0], eta * z * t * dlt, rtol=1e-14)
    np.testing.assert_allclose(fv[:, 1], eta * 2 * math.pi * rm * t * dlz, rtol=1e-14)
    m = mass_matrix(p)
    np.testing.assert_allclose(
        m,
        np.diag(
            [
                rho * math.pi * (ro**4 - ri**4) * z / (2 * ri),
                rho * math.pi / 3 * (ro**2 - ri**2) * z**2,
            ]
        ),
        rtol=1e-14,
    )
    fx = pressure_force(p, s[:, :2])
    np.testing.assert_allclose(fx[:, 0], 2 * math.pi * ri * lt * z * lz, rtol=1e-14)
    np.testing.assert_allclose(fx[:, 1], math.pi * ri**2 * lt**2, rtol=1e-14)
    # control-affine form
    f = drift(p, s)
    g = input_vector(p, s)
    minv = np.linalg.inv(m)
    np.testing.assert_allclose(f[:, :2], s[:, 2:])
    np.testing.assert_allclose(f[:, 2:], -(fv + fe) @ minv.T, rtol=1e-12)
    np.testing.assert_array_equal(g[:, :2], 0.0)
    np.testing.assert_allclose(g[:, 2:], fx @ minv.T, rtol=1e-13)


@pytest.mark.parametrize("name", list(PARAMS))
def test_other_models_use_area_projected_force(name: str, rng: np.random.Generator) -> None:
    p = PARAMS[name]
    lam = _random_states(rng, 30)[:, :2]
    grad = p.material.gradient(lam[:, 0], lam[:, 1])
    a_t, a_z = p.geometry.projected_areas_m2
    fe = elastic_force(p, lam)
    np.testing.assert_allclose(
        fe, np.stack([a_t * lam[:, 0] * grad[:, 0], a_z * lam[:, 1] * grad[:, 1]], -1)
    )


def _jacobian(p: TubeParams, s0: np.ndarray) -> np.ndarray:
    """Jacobian of the zero-input vector field by complex step (independent of any hand algebra)."""
    jac = np.empty((4, 4))
    for j in range(4):
        e = np.zeros(4, dtype=complex)
        e[j] = 1e-30j
        jac[:, j] = np.imag(drift(p, s0 + e)) / 1e-30
    return jac


@pytest.mark.parametrize("name", list(PARAMS))
def test_undeformed_state_is_asymptotically_stable_equilibrium(name: str) -> None:
    p = PARAMS[name]
    s0 = np.array([1.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(state_derivative(p, s0, 0.0), 0.0, atol=1e-12)
    eig = np.linalg.eigvals(_jacobian(p, s0))
    assert np.all(eig.real < 0), eig


@pytest.mark.parametrize("name", list(PARAMS))
@pytest.mark.parametrize("u", [300.0, 700.0])
def test_static_equilibrium_matches_root_solve(name: str, u: float) -> None:
    # the equilibrium does not depend on damping; a lighter one settles within the run
    p = PARAMS[name].replace(damping_pa_s=500.0)
    root, _, ier, msg = fsolve(
        lambda lam: elastic_force(p, lam) - pressure_force(p, lam) * u,
        [1.1, 1.0],
        xtol=1e-13,
        full_output=True,
    )
    assert ier == 1, msg
    np.testing.assert_allclose(elastic_force(p, root), pressure_force(p, root) * u, atol=1e-12)
    # the project's one statics solver (PID feedforward, safe reach) finds the same point
    lam_z, u_static = equilibrium(p, float(root[0]))
    assert lam_z == pytest.approx(root[1], rel=1e-10)
    assert u_static == pytest.approx(u, rel=1e-8)
    dt, n = 1e-4, 60_000  # 6 s: many damping time constants
    pk = p.packed()
    traj = K.chain(pk).rollout(pk, np.array([1.0, 1.0, 0.0, 0.0]), np.full(n, u), dt)
    np.testing.assert_allclose(traj[-1, :2], root, rtol=1e-8)
    np.testing.assert_allclose(traj[-1, 2:], 0.0, atol=1e-7)


def _rk4_error(p: TubeParams, dt: float, t_end: float, s0: np.ndarray, u: float) -> float:
    ref = solve_ivp(
        lambda t, s: state_derivative(p, s, u),
        (0.0, t_end),
        s0,
        method="DOP853",
        rtol=1e-13,
        atol=1e-14,
    ).y[:, -1]
    s = s0.copy()
    for _ in range(round(t_end / dt)):
        s = rk4_step(p, s, u, dt)
    return float(np.max(np.abs(s - ref)))


@pytest.mark.parametrize("name", list(PARAMS))
def test_rk4_converges_at_fourth_order(name: str) -> None:
    p = PARAMS[name]
    s0 = np.array([1.05, 0.98, 2.0, -0.5])
    t_end = 0.04
    errs = [_rk4_error(p, dt, t_end, s0, 1500.0) for dt in (1e-4, 5e-5, 2.5e-5)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    # The calibrated damping gives a fast overdamped mode (|lambda| ~ 6.5e3 1/s), so at the
    # paper's dt = 1e-4 (|lambda| dt ~ 0.65) RK4 is not yet in its asymptotic range: the ratio
    # approaches 16 from above as dt halves. Order 4 means the finest ratio is 2^(4 +- 0.2).
    assert 2**3.8 < ratios[1] < 2**4.2, (errs, ratios)
    assert abs(ratios[1] - 16.0) <= abs(ratios[0] - 16.0) + 0.5, (errs, ratios)


@pytest.mark.parametrize("name", list(PARAMS))
def test_batched_equals_looped(name: str, rng: np.random.Generator) -> None:
    p = PARAMS[name]
    s = _random_states(rng, 64)
    u = rng.uniform(-2000.0, 4000.0, size=64)
    batched = rk4_step(p, s, u, 1e-4)
    looped = np.stack([rk4_step(p, s[i], u[i], 1e-4) for i in range(64)])
    np.testing.assert_array_equal(batched, looped)
    for fn in (drift, input_vector):
        np.testing.assert_array_equal(fn(p, s), np.stack([fn(p, row) for row in s]))


@pytest.mark.parametrize("name", list(PARAMS))
def test_compiled_kernels_equal_reference(name: str, rng: np.random.Generator) -> None:
    p = PARAMS[name]
    pk = p.packed()
    s = _random_states(rng, 64)
    u = rng.uniform(-2000.0, 4000.0, size=64)
    ref = rk4_step(p, s, u, 1e-4)
    # the module's own kernels compile every material kind; a chain only this one's
    chain = K.chain(pk)
    assert chain.kinds == {int(pk[K.P_KIND])}
    single = np.stack([K.rk4_step(pk, s[i], u[i], 1e-4) for i in range(64)])
    out = np.empty_like(s)
    held = np.empty(64, dtype=K.HOLD_DTYPE)
    chain.hold_batch(pk[None, :], s, u, 1e-4, 1, np.inf, out, held)  # one physics step per row
    np.testing.assert_allclose(single, ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(out, single)  # the chain's arithmetic, to the last bit
    np.testing.assert_array_equal(
        np.stack([chain.rk4_step(pk, s[i], u[i], 1e-4) for i in range(64)]), single
    )
    for i in range(5):
        acc = K.acceleration(pk, K.State(*s[i]), u[i])
        np.testing.assert_allclose(acc, state_derivative(p, s[i], u[i])[2:], rtol=1e-12)
    # per-row parameters
    rows = np.stack([p.replace(damping_pa_s=10.0 + i).packed() for i in range(64)])
    chain.hold_batch(rows, s, u, 1e-4, 1, np.inf, out, held)
    for i in (0, 17, 63):
        expect = rk4_step(p.replace(damping_pa_s=10.0 + i), s[i], u[i], 1e-4)
        np.testing.assert_allclose(out[i], expect, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", list(PARAMS))
def test_control_affine_split_equals_reference(name: str, rng: np.random.Generator) -> None:
    """The kernels' one drift-and-gain (used by the physics and by every barrier) equals the
    NumPy reference's ``drift`` and ``input_vector``, and ``acceleration`` is ``f + g u``."""
    p = PARAMS[name]
    pk = p.packed()
    s = _random_states(rng, 32)
    f_ref, g_ref = drift(p, s)[:, 2:], input_vector(p, s)[:, 2:]
    for i in range(32):
        state = K.State(*s[i])
        _, gt, gz = K.energy_grad(pk, state.lt, state.lz)
        f_t, f_z, g_t, g_z = K.drift_and_gain(pk, state, gt, gz)
        np.testing.assert_allclose([f_t, f_z], f_ref[i], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose([g_t, g_z], g_ref[i], rtol=1e-13)
        u = 1234.5
        assert K.acceleration(pk, state, u) == (f_t + g_t * u, f_z + g_z * u)


def test_rollout_equals_repeated_steps(rng: np.random.Generator) -> None:
    p = TubeParams()
    u = rng.uniform(0, 3000, size=50)
    s = np.array([1.0, 1.0, 0.0, 0.0])
    traj = K.chain(p.packed()).rollout(p.packed(), s, u, 1e-4)
    for k in range(50):
        s = rk4_step(p, s, u[k], 1e-4)
        np.testing.assert_allclose(traj[k + 1], s, rtol=1e-13, atol=1e-13)
