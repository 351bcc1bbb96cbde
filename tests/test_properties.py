"""Property tests across random actions, materials, parameters and gains (hypothesis)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield

MATERIALS = st.sampled_from(
    [
        ("neo_hookean", {}),
        ("mooney_rivlin", {"c1_pa": 5000.0, "c2_pa": 1500.0}),
        ("gent", {"mu_pa": 14000.0, "jm": 4.0}),
    ]
)


@settings(max_examples=25, deadline=None)
@given(
    material=MATERIALS,
    shielded=st.booleans(),
    seed=st.integers(0, 2**16),
    alpha=st.floats(200.0, 5000.0),
    mu_frac=st.floats(0.0, 0.3),
    actions=st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=40, max_size=40),
)
def test_env_never_returns_non_finite_values(
    material, shielded, seed, alpha, mu_frac, actions
) -> None:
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
