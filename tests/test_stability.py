"""RK4's stability check (soft_tube_gym.physics.stability) against the integrator itself."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from soft_tube_gym.physics.dynamics import rk4_step, state_derivative
from soft_tube_gym.physics.materials import OGDEN_1972, NeoHookean
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.stability import check_rk4, jacobian, rk4_amplification


def test_amplification_is_one_rk4_step_of_a_linear_mode() -> None:
    for z in (-0.5, -2.7, -2.8, 1j * 2.5, -1 + 2j):
        # one RK4 step of y' = (z / dt) y from y = 1 with dt = 1
        k1 = z
        k2 = z * (1 + k1 / 2)
        k3 = z * (1 + k2 / 2)
        k4 = z * (1 + k3)
        assert rk4_amplification(z) == pytest.approx(1 + (k1 + 2 * k2 + 2 * k3 + k4) / 6)


def test_jacobian_matches_central_differences() -> None:
    p = TubeParams()
    s, u = np.array([1.4, 0.97, 0.3, -0.1]), 3000.0
    j = jacobian(p, s, u)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        fd = (state_derivative(p, s + e, u) - state_derivative(p, s - e, u)) / (2 * h)
        np.testing.assert_allclose(j[:, k], fd, rtol=1e-6, atol=1e-6 * np.abs(j).max())


@pytest.mark.parametrize("model", ["neo_hookean", "ogden"])
@pytest.mark.parametrize("stiffness", [1.0, 25.0, 1000.0])
def test_the_verdict_is_what_rk4_does(stiffness: float, model: str) -> None:
    """At the step the check calls stable the tube settles from a kick; at 1.5 times its
    stable step it blows up: the check predicts the integrator, not a bound on paper (for
    Ogden, the 1972 constants' ratios at the same modulus)."""
    base = TubeParams()
    mu = base.material.mu_pa * stiffness
    material = NeoHookean(mu_pa=mu) if model == "neo_hookean" else OGDEN_1972.with_shear_modulus(mu)
    p = dataclasses.replace(base, material=material)
    w_safe = 7900.0 * stiffness
    rest = [(np.array([1.0, 1.0, 0.0, 0.0]), 0.0)]  # the modes of the kicked state
    dt = check_rk4(p, 1e-4, w_safe, 8000.0 * stiffness, points=rest).stable_dt_s
    for factor, stable in ((0.9, True), (1.5, False)):
        s = np.array([1.0, 1.0, 1e-3, -1e-3])  # a small kick at rest
        for _ in range(3000):
            s = rk4_step(p, s, 0.0, factor * dt)
            if not np.all(np.isfinite(s)) or np.abs(s).max() > 1e6:
                break
        settled = bool(np.all(np.isfinite(s)) and np.abs(s - [1, 1, 0, 0]).max() < 1e-3)
        assert settled is stable, (stiffness, factor)


def test_the_default_tube_and_a_25x_stiffer_one_are_stable_at_the_default_step() -> None:
    base = TubeParams()
    assert check_rk4(base, 1e-4, 7900.0, 8000.0).stable
    stiff = dataclasses.replace(base, material=NeoHookean(mu_pa=base.material.mu_pa * 25))
    assert check_rk4(stiff, 1e-4, 7900.0 * 25, 8000.0 * 25).stable


def test_the_environment_refuses_an_unstable_step_naming_one_that_works() -> None:
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401

    with pytest.raises(ValueError, match=r"too long for RK4 on this tube.*physics_dt_s <= ") as e:
        gym.make("soft_tube_gym/SoftTube-v0", physics_dt_s=1e-3)
    n = int(str(e.value).split("control_period_s / ")[1].split()[0])
    env = gym.make("soft_tube_gym/SoftTube-v0", physics_dt_s=0.01 / n)  # the step it names
    env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(np.array([0.3], np.float32))
    assert np.all(np.isfinite(obs))


def test_a_w_safe_near_the_gent_limit_is_refused_naming_w_safe_and_one_that_works() -> None:
    """A W_safe past where Gent stiffens was refused as a step too long for RK4, naming a
    step of 1e-15 s: the boundary, not the step, is the problem, so the message names
    w_safe_j_m3 and the largest value that steps at this physics_dt_s (which then works)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401

    gent = {"material": "gent", "material_params": {"mu_pa": 7900.0, "jm": 6.0}}
    with pytest.raises(ValueError, match=r"w_safe_j_m3=1e\+06 J/m\^3 puts the safe-set boundary"):
        gym.make("soft_tube_gym/SoftTube-v0", w_safe_j_m3=1e6, **gent)
    try:
        gym.make("soft_tube_gym/SoftTube-v0", w_safe_j_m3=1e6, **gent)
    except ValueError as e:
        named = float(str(e).split("Use w_safe_j_m3 <= ")[1].split()[0])
    assert 1e4 < named < 1e6
    env = gym.make("soft_tube_gym/SoftTube-v0", w_safe_j_m3=0.99 * named, **gent)  # it works
    env.reset(seed=0)
    # a step that is too long at rest is still named as a step
    with pytest.raises(ValueError, match=r"physics_dt_s=0.01 s is too long for RK4"):
        gym.make("soft_tube_gym/SoftTube-v0", physics_dt_s=0.01)
