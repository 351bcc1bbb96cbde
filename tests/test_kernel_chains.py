"""Kernel chains (soft_tube_gym.physics._specialize): the kernels compiled for the material kinds
a run uses. Each chain must compute what the module's own (all-kinds) kernels compute, to the
last bit, and nothing for a kind it was not compiled for."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from conftest import TUBES as PARAMS

from shields import kernels as SK
from soft_tube_gym.envs import task
from soft_tube_gym.physics import kernels as PK
from soft_tube_gym.physics._specialize import specialize
from soft_tube_gym.physics.params import TubeParams


@pytest.mark.parametrize("name", list(PARAMS))
def test_a_chain_computes_its_kind_exactly_as_the_module(name: str) -> None:
    """The energy of every kind, from its own chain and from a chain of all four, equals the
    module's own kernel bit for bit at random stretches."""
    p = PARAMS[name].packed()
    own, every = PK.chain(p), PK.chain(*(q.packed() for q in PARAMS.values()))
    assert own.kinds == {int(p[PK.P_KIND])} and every.kinds == {0, 1, 2, 3}
    rng = np.random.default_rng(7)
    for a, b in rng.uniform([0.7, 0.8], [2.2, 1.3], size=(50, 2)):
        ref = PK.strain_energy(p, a, b)
        assert math.isfinite(ref)
        assert own.strain_energy(p, a, b) == ref
        assert every.strain_energy(p, a, b) == ref


def test_a_kind_a_chain_was_not_compiled_for_gives_nan() -> None:
    """Never another material's energy: a Neo-Hookean chain given Ogden parameters answers
    NaN, which the physics treats as an invalid state."""
    neo = PK.chain(PARAMS["neo_hookean"].packed())
    ogden = PARAMS["ogden"].packed()
    assert math.isfinite(PK.strain_energy(ogden, 1.3, 1.0))
    assert math.isnan(neo.strain_energy(ogden, 1.3, 1.0))


def test_chains_are_memoised_named_apart_and_pickle() -> None:
    p = TubeParams().packed()
    sk = SK.chain(p)
    assert SK.chain(p, p) is sk  # the plant's and the model's kinds, as a set
    assert sk.functions["rk4_step"] is PK.chain(p).rk4_step  # the physics chain, shared
    assert sk.shielded_hold.py_func.__qualname__ == "shielded_hold__k0"
    rows = np.stack([p, PARAMS["gent"].packed()])
    both = task.chain(rows)
    assert both.kinds == {0, 2} and both.task_step.py_func.__qualname__ == "task_step__k02"
    assert pickle.loads(pickle.dumps(sk)) is sk
    with pytest.raises(AttributeError, match="no kernel 'nope'"):
        _ = sk.nope


def test_bad_kinds_are_refused_by_name() -> None:
    p = TubeParams().packed()
    p[PK.P_KIND] = 7.0
    with pytest.raises(ValueError, match="unknown material kind code 7.0"):
        PK.chain(p)
    with pytest.raises(ValueError, match="at least one material kind"):
        specialize(PK, (), PK.KIND_FLAGS)


def test_environments_bind_their_chain_once() -> None:
    """The default integrators, of the env and of the vector env, hold the environment's own
    chain (no lookup per step), compute what the plain function computes bit for bit, are
    restored by ``set_*_integrator(None)`` and pickle (SubprocVecEnv)."""
    import gymnasium as gym

    import soft_tube_gym
    from shields import VectorMaterialSafetyShield
    from soft_tube_gym.envs.soft_tube import HoldIntegrator, SubstepResult, hold_integrator
    from soft_tube_gym.envs.vector import BatchResult, SoftTubeVectorEnv, hold_batch_integrator

    env = gym.make(soft_tube_gym.ENV_ID, material=PARAMS["gent"].material).unwrapped
    env.reset(seed=0)
    bound = env._integrator
    assert isinstance(bound, HoldIntegrator) and bound.kernels is env._task
    assert env._task.kinds == {int(PARAMS["gent"].packed()[PK.P_KIND])}
    s = np.array([1.1, 0.98, 0.3, -0.1])
    args = (env._packed, s, 1500.0, 1e-4, 100, 1e4)
    assert bound(*args).state.tolist() == hold_integrator(*args).state.tolist()
    assert env.set_substep_integrator(lambda *a: None) is None  # the default reads as None
    assert env.set_substep_integrator(None) is not None and env._integrator is bound
    assert pickle.loads(pickle.dumps(bound)).kernels is bound.kernels

    vec = SoftTubeVectorEnv(num_envs=3)
    vec.reset(seed=0)
    assert vec._integrator.kernels is vec._task
    U = np.array([0.0, 900.0, 1800.0])
    mine = vec._integrator(vec._P, vec.states, U, 1e-4, 100, 1e4)
    plain = hold_batch_integrator(vec._P, vec.states, U, 1e-4, 100, 1e4)
    assert all(np.array_equal(a, b) for a, b in zip(mine[:6], plain[:6], strict=True))
    shielded = VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=3))
    assert shielded._kernels is SK.chain(vec._P)
    # both batch integrators return the named record, in the single form's field order
    theirs = shielded._integrate(vec._P, vec.states, U, 1e-4, 100, 1e4)
    for result in (mine, theirs):
        assert isinstance(result, BatchResult) and result.states.shape == (3, 4)
    assert BatchResult._fields[1:6] == SubstepResult._fields[1:6]
    assert set(theirs.extras["shield"]) >= {"u_nom", "u_safe", "status"}
