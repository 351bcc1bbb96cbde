"""Property tests across random actions, materials, parameters and gains (hypothesis)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from conftest import DEPTH_MATERIALS, DEPTHS, depth_settings
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield

#: ``gym.make`` material arguments of each kind
MATERIAL_ARGS = {
    "neo_hookean": {},
    "mooney_rivlin": {"c1_pa": 5000.0, "c2_pa": 1500.0},
    "gent": {"mu_pa": 14000.0, "jm": 4.0},
    "ogden": {"mu_pa": [10000.0, -200.0], "alpha": [1.5, -3.0]},
}


@DEPTHS
def test_env_never_returns_non_finite_values(depth: str) -> None:
    @depth_settings(depth, 25, 8)
    @given(
        material=st.sampled_from([(k, MATERIAL_ARGS[k]) for k in DEPTH_MATERIALS[depth]]),
        shielded=st.booleans(),
        seed=st.integers(0, 2**16),
        alpha=st.floats(200.0, 5000.0),
        mu_frac=st.floats(0.0, 0.3),
        actions=st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=40, max_size=40),
    )
    def check(material, shielded, seed, alpha, mu_frac, actions) -> None:
        name, params = material
        env = gym.make(
            "soft_tube_gym/SoftTube-v0",
            material=name,
            material_params=params,
            randomize={"mu": mu_frac},
        )
        if shielded:
            env = MaterialSafetyShield(env, alpha1=alpha, alpha2=alpha, model_params="plant")
        obs, _ = env.reset(seed=seed)
        assert np.all(np.isfinite(obs))
        for a in actions:
            obs, r, term, trunc, info = env.step(np.array([a], np.float32))
            assert np.all(np.isfinite(obs)) and np.isfinite(r)
            assert env.observation_space.contains(obs)
            if shielded:
                assert info["cost"] == 0.0
            if term or trunc:
                obs, _ = env.reset()

    check()


def _boundary_state(material, w_safe, angle, depth, rates, alpha1):
    """A state inside C1 and C2 near the boundary: stretches on a ray from rest where
    W = (1 - depth) W_safe, rates scaled down until psi1 = h' + a1 h >= 0."""
    direction = np.array([np.cos(angle), np.sin(angle)])
    lo, hi = 0.0, 1.0
    # widen the bracket until W passes W_safe, keeping both stretches positive
    while material.energy(*(1.0 + hi * direction)) < w_safe and hi < 8.0:
        if min(1.0 + 2.0 * hi * direction) <= 0.05:
            break
        hi *= 2.0
    target = (1.0 - depth) * w_safe
    for _ in range(80):  # bisection on the ray for W = target
        mid = 0.5 * (lo + hi)
        if material.energy(*(1.0 + mid * direction)) < target:
            lo = mid
        else:
            hi = mid
    lam = 1.0 + lo * direction
    h = w_safe - float(material.energy(*lam))
    v = np.asarray(rates, dtype=float)
    hd = -float(material.gradient(*lam) @ v)
    if hd + alpha1 * h < 0:  # h' too negative: scale the rates into C2
        v = v * (alpha1 * h / -hd) * 0.999
    return np.array([lam[0], lam[1], v[0], v[1]])


@DEPTHS
def test_shielded_step_keeps_c1_and_c2_invariant_for_random_models(depth: str) -> None:
    """Forward invariance of the shielded physics across materials, parameters and gains: from
    a state in C1 and C2 the next RK4 state is in C1 and C2 (sampled-data check on). Each
    material of the depth is drawn for certain (a loop, not a sampled strategy)."""
    for material in DEPTH_MATERIALS[depth]:
        _invariance(material, examples=15 if depth == "long" else 8)


def _invariance(material: str, examples: int) -> None:
    @settings(max_examples=examples, deadline=None)
    @given(
        mu=st.floats(8e3, 2.5e4),
        eta=st.floats(500.0, 2e4),
        radius_scale=st.floats(0.9, 1.1),
        alpha=st.floats(300.0, 5000.0),
        angle=st.floats(-0.6 * np.pi, 0.9 * np.pi),
        inset=st.floats(0.0, 0.02),
        rates=st.tuples(st.floats(-20.0, 20.0), st.floats(-5.0, 5.0)),
        u_nom=st.floats(-2e4, 2e4),
    )
    def check(mu, eta, radius_scale, alpha, angle, inset, rates, u_nom) -> None:
        from shields import HOCBFShield, MaterialBarrier
        from soft_tube_gym.physics import (
            Gent,
            MooneyRivlin,
            NeoHookean,
            Ogden,
            TubeGeometry,
            TubeParams,
        )
        from soft_tube_gym.physics.dynamics import rk4_step

        model = {
            "neo_hookean": NeoHookean(mu),
            "mooney_rivlin": MooneyRivlin(0.4 * mu, 0.1 * mu),
            "gent": Gent(mu, 6.0),
            "ogden": Ogden((0.9 * mu, 0.02 * mu, -0.05 * mu), (1.3, 5.0, -2.0)),
        }[material]
        g = TubeGeometry()
        params = TubeParams(
            geometry=TubeGeometry(
                g.inner_radius_m * radius_scale, g.outer_radius_m * radius_scale, g.length_m
            ),
            material=model,
            damping_pa_s=eta,
        )
        w_safe = 7900.0
        shield = HOCBFShield(params, (MaterialBarrier(w_safe, alpha, alpha),))
        s = _boundary_state(model, w_safe, angle, inset, rates, alpha)
        st0 = shield.barrier_state(s)
        # the property's premise, by the shield's own arithmetic (the ray search used NumPy's)
        assume(st0.h[0] >= 0 and st0.psi1[0] >= 0)
        res = shield.project(s, u_nom)
        nxt = rk4_step(params, s, res.u, 1e-4)  # the NumPy reference integrates the plant
        after = shield.barrier_state(nxt)
        assert after.h[0] >= 0.0, (res, after)
        assert after.psi1[0] >= -1e-6 * w_safe, (res, after)

    check()
