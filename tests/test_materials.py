"""Strain-energy models: gradients and Hessians against complex-step differentiation."""

from __future__ import annotations

import numpy as np
import pytest

from soft_tube_gym.physics import (
    Gent,
    MooneyRivlin,
    NeoHookean,
    Ogden,
    StrainEnergy,
    TubeParams,
    invariants,
)
from soft_tube_gym.physics import kernels as K

MODELS: list[StrainEnergy] = [
    NeoHookean(mu_pa=7900.0),
    MooneyRivlin(c1_pa=3000.0, c2_pa=800.0),
    Gent(mu_pa=7900.0, jm=8.0),
    # Ogden's 1972 three-term constants for Treloar's rubber, scaled to the default modulus
    Ogden(mu_pa=(630e3, 1.2e3, -10e3), alpha=(1.3, 5.0, -2.0)).with_shear_modulus(7900.0),
    Ogden(mu_pa=(7900.0,), alpha=(2.0,)),
]
H = 1e-30  # complex-step size: no subtractive cancellation, so derivatives are exact to ~1e-15


def _random_stretches(rng: np.random.Generator, n: int, model: StrainEnergy) -> np.ndarray:
    lam = rng.uniform([0.6, 0.6], [2.2, 1.6], size=(4 * n, 2))
    if isinstance(model, Gent):  # keep inside the Gent limit I1 - 3 < Jm
        i1, _ = invariants(lam[:, 0], lam[:, 1])
        lam = lam[i1 - 3.0 < 0.9 * model.jm]
    return lam[:n]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_gradient_matches_complex_step(model: StrainEnergy, rng: np.random.Generator) -> None:
    lam = _random_stretches(rng, 200, model)
    grad = model.gradient(lam[:, 0], lam[:, 1])
    cs_t = np.imag(model.energy(lam[:, 0] + 1j * H, lam[:, 1])) / H
    cs_z = np.imag(model.energy(lam[:, 0], lam[:, 1] + 1j * H)) / H
    np.testing.assert_allclose(grad[:, 0], cs_t, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(grad[:, 1], cs_z, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_hessian_matches_complex_step_of_gradient(
    model: StrainEnergy, rng: np.random.Generator
) -> None:
    lam = _random_stretches(rng, 200, model)
    hess = model.hessian(lam[:, 0], lam[:, 1])
    d_dt = np.imag(model.gradient(lam[:, 0] + 1j * H, lam[:, 1])) / H
    d_dz = np.imag(model.gradient(lam[:, 0], lam[:, 1] + 1j * H)) / H
    np.testing.assert_allclose(hess[:, :, 0], d_dt, rtol=1e-11, atol=1e-8)
    np.testing.assert_allclose(hess[:, :, 1], d_dz, rtol=1e-11, atol=1e-8)
    np.testing.assert_allclose(hess[:, 0, 1], hess[:, 1, 0], rtol=1e-14)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_hessian_matches_central_differences(model: StrainEnergy, rng: np.random.Generator) -> None:
    """A second, independent reference: real central differences of W."""
    lam = _random_stretches(rng, 50, model)
    e = 1e-4
    a, b = lam[:, 0], lam[:, 1]
    w = model.energy
    fd_tt = (w(a + e, b) - 2 * w(a, b) + w(a - e, b)) / e**2
    fd_tz = (w(a + e, b + e) - w(a + e, b - e) - w(a - e, b + e) + w(a - e, b - e)) / (4 * e**2)
    hess = model.hessian(a, b)
    np.testing.assert_allclose(hess[:, 0, 0], fd_tt, rtol=1e-5)
    np.testing.assert_allclose(hess[:, 0, 1], fd_tz, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_compiled_energy_grad_hess_equal_reference(
    model: StrainEnergy, rng: np.random.Generator
) -> None:
    lam = _random_stretches(rng, 100, model)
    w, g, h = model.derivatives(lam[:, 0], lam[:, 1])
    p = TubeParams(material=model).packed()
    for i, (a, b) in enumerate(lam):
        out = K.energy_grad_hess(p, a, b)
        ref = (w[i], g[i, 0], g[i, 1], h[i, 0, 0], h[i, 0, 1], h[i, 1, 1])
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(K.energy_grad(p, a, b), ref[:3], rtol=1e-12, atol=1e-9)


def test_neo_hookean_matches_spec_formulas(rng: np.random.Generator) -> None:
    mu = 7900.0
    model = NeoHookean(mu_pa=mu)
    a, b = rng.uniform(0.7, 2.0, size=(2, 100))
    lam_r = 1 / (a * b)
    np.testing.assert_allclose(model.energy(a, b), mu / 2 * (a**2 + b**2 + lam_r**2 - 3))
    g = model.gradient(a, b)
    np.testing.assert_allclose(g[:, 0], mu * (a - 1 / (a**3 * b**2)))
    np.testing.assert_allclose(g[:, 1], mu * (b - 1 / (a**2 * b**3)))
    h = model.hessian(a, b)
    np.testing.assert_allclose(h[:, 0, 0], mu * (1 + 3 / (a**4 * b**2)))
    np.testing.assert_allclose(h[:, 0, 1], mu * 2 / (a**3 * b**3))
    np.testing.assert_allclose(h[:, 1, 1], mu * (1 + 3 / (a**2 * b**4)))


def test_models_share_small_strain_modulus() -> None:
    """Mooney-Rivlin with C2 = 0 and Gent with a huge Jm reduce to Neo-Hookean."""
    a, b = np.array([1.3, 0.9]), np.array([0.95, 1.2])
    nh = NeoHookean(mu_pa=7900.0)
    np.testing.assert_allclose(MooneyRivlin(3950.0, 0.0).energy(a, b), nh.energy(a, b))
    np.testing.assert_allclose(Gent(7900.0, 1e9).energy(a, b), nh.energy(a, b), rtol=1e-8)
    assert MooneyRivlin(3000.0, 950.0).shear_modulus_pa == pytest.approx(7900.0)
    assert MooneyRivlin(3000.0, 950.0).with_shear_modulus(3950.0).shear_modulus_pa == 3950.0


def test_ogden_reduces_to_neo_hookean_and_mooney_rivlin(rng: np.random.Generator) -> None:
    """Ogden with alpha = 2 is Neo-Hookean; with (2, -2) it is Mooney-Rivlin with
    ``C1 = mu_1/2`` and ``C2 = -mu_2/2`` (an independent closed form of the same W)."""
    a, b = rng.uniform(0.7, 2.0, size=(2, 50))
    nh = NeoHookean(mu_pa=7900.0)
    og = Ogden(mu_pa=(7900.0,), alpha=(2.0,))
    for x, y in zip(og.derivatives(a, b), nh.derivatives(a, b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-9)
    mr = Ogden(mu_pa=(6000.0, -1900.0), alpha=(2.0, -2.0))
    ref = MooneyRivlin(c1_pa=3000.0, c2_pa=950.0)
    for x, y in zip(mr.derivatives(a, b), ref.derivatives(a, b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-11, atol=1e-8)
    assert mr.shear_modulus_pa == pytest.approx(ref.shear_modulus_pa)
    scaled = mr.with_shear_modulus(3950.0)
    assert scaled.shear_modulus_pa == pytest.approx(3950.0) and scaled.alpha == mr.alpha


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_kirchhoff_stresses_match_complex_step(
    model: StrainEnergy, rng: np.random.Generator
) -> None:
    """``l_i dW/dl_i`` of the principal-stretch form, against complex steps of ``W``; and
    ``principal_energy`` agrees with the tube form at ``l3 = 1/(l1 l2)``."""
    lam = _random_stretches(rng, 100, model)
    l1, l2 = lam[:, 0], lam[:, 1]
    l3 = 1.0 / (l1 * l2)
    tau = model.kirchhoff(l1, l2, l3)
    w = model.principal_energy
    steps = [
        np.imag(w(l1 + 1j * H, l2, l3)) / H * l1,
        np.imag(w(l1, l2 + 1j * H, l3)) / H * l2,
        np.imag(w(l1, l2, l3 + 1j * H)) / H * l3,
    ]
    for t, ref in zip(tau, steps, strict=True):
        np.testing.assert_allclose(t, ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(w(l1, l2, l3), model.energy(l1, l2), rtol=1e-12, atol=1e-9)


def test_gent_beyond_its_limit_is_infinite_not_silent() -> None:
    g = Gent(mu_pa=7900.0, jm=1.0)
    assert np.isinf(g.energy(3.0, 1.0))
    assert np.isnan(g.gradient(3.0, 1.0)).all()
    out = K.energy_grad_hess(TubeParams(material=g).packed(), 3.0, 1.0)
    assert np.isinf(out[0]) and np.isnan(out[1:]).all()


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: NeoHookean(mu_pa=0.0), "mu_pa"),
        (lambda: NeoHookean(mu_pa=-1.0), "mu_pa"),
        (lambda: NeoHookean(mu_pa=float("nan")), "mu_pa"),
        (lambda: MooneyRivlin(c1_pa=1.0, c2_pa=-1.0), "c2_pa"),
        (lambda: MooneyRivlin(c1_pa=float("inf"), c2_pa=1.0), "c1_pa"),
        (lambda: Gent(mu_pa=1.0, jm=0.0), "jm"),
        (lambda: NeoHookean(mu_pa="soft"), "mu_pa"),
        (lambda: Ogden(mu_pa=(1.0,), alpha=(-2.0,)), "stability"),
        (lambda: Ogden(mu_pa=(1.0, 2.0), alpha=(2.0,)), "as many terms"),
        (lambda: Ogden(mu_pa=(), alpha=()), "1 to 4 terms"),
        (lambda: Ogden(mu_pa=(1.0,) * 5, alpha=(2.0,) * 5), "1 to 4 terms"),
        (lambda: Ogden(mu_pa=(1.0,), alpha=(float("nan"),)), r"alpha\[0\]"),
        (lambda: Ogden(mu_pa=(1.0,), alpha=(0.0,)), "stability"),
    ],
)
def test_bad_material_parameters_raise(factory, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        factory()
