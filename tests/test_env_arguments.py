"""The environment's keyword arguments: bad values are refused by name, in one wording."""

from __future__ import annotations

import sys

import pytest


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"randomize": True}, ["randomize", "{'mu': 0.2, 'eta': (0.3, 3.0)}"]),
        ({"randomize": ["mu"]}, ["randomize", "mapping"]),
        ({"material_params": "x"}, ["material_params", "mu_pa"]),
        ({"material_params": {"foo": 1.0}}, ["material_params", "foo", "mu_pa"]),
        ({"material": "gent", "material_params": {"mu": 1.0}}, ["'mu'", "jm", "mu_pa"]),
        ({"geometry": {"radius": 1.0}}, ["geometry", "radius", "inner_radius_m"]),
    ],
)
def test_bad_make_keywords_are_named_with_their_valid_form(kwargs: dict, names: list) -> None:
    """Every gym.make keyword of a wrong type or with unknown keys gets a ValueError that names
    it and its valid form (was: a raw TypeError such as 'bool' object is not iterable)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401

    with pytest.raises(ValueError) as err:
        gym.make("soft_tube_gym/SoftTube-v0", **kwargs)
    for name in names:
        assert name in str(err.value), (name, str(err.value))


@pytest.mark.parametrize(
    "make",
    [
        "NeoHookean(mu_pa=v)",
        "MooneyRivlin(c1_pa=v, c2_pa=1.0)",
        "TubeGeometry(inner_radius_m=v)",
        "MaterialBarrier(w_safe_j_m3=v)",
        "SoftTubeConfig(w_safe_j_m3=v)",
    ],
)
@pytest.mark.parametrize(
    ("value", "words"),
    [
        (float("nan"), "must be finite, got nan"),
        (float("inf"), "must be finite, got inf"),
        (-1.0, "must be > 0, got -1.0"),
        (0.0, "must be > 0, got 0.0"),
        ("x", "must be a real number, got 'x'"),
        (True, "must be a real number, got True"),
    ],
)
def test_one_validator_words_every_bad_number_alike(make: str, value: object, words: str) -> None:
    """Materials, geometry, barriers and the environment's config share one check
    (soft_tube_gym.physics.validation.real): the same message names the field and the value."""
    from shields.barriers import MaterialBarrier  # noqa: F401
    from soft_tube_gym.envs.config import SoftTubeConfig  # noqa: F401
    from soft_tube_gym.physics import MooneyRivlin, NeoHookean, TubeGeometry  # noqa: F401

    field = make.split("(")[1].split("=")[0]
    with pytest.raises(ValueError) as err:
        eval(make, {**globals(), **locals(), "v": value})
    assert field in str(err.value) and str(err.value).endswith(words), str(err.value)


def test_bad_env_and_shield_arguments_are_refused_by_name(monkeypatch) -> None:
    """Found by a new user: an episode_s that is no whole number of control periods (was
    rounded silently), batched actions of the wrong size (a raw numpy reshape error), n_envs
    given twice with two values (one silently won), a single-env shield on a batched env (a
    bare TypeError), and installed commands that named themselves 'python -m ...'."""
    import numpy as np

    from agents.training.config import ConfigError, TrainConfig
    from shields import MaterialSafetyShield
    from soft_tube_gym.cli import program
    from soft_tube_gym.envs.config import SoftTubeConfig
    from soft_tube_gym.envs.vector import SoftTubeVectorEnv

    with pytest.raises(ValueError, match="whole number of control periods"):
        SoftTubeConfig(episode_s=0.015)
    assert SoftTubeConfig(episode_s=0.02).max_episode_steps == 2
    vec = SoftTubeVectorEnv(num_envs=3)
    vec.reset(seed=0)
    for bad in (np.zeros((1, 1)), 0.0, np.zeros((4, 1)), np.zeros((3, 2))):
        with pytest.raises(ValueError, match=r"shape \(3, 1\)"):
            vec.step(bad)
    vec.step(np.zeros(3))  # (N,) is a batch of scalar actions
    with pytest.raises(ConfigError, match="disagree"):
        TrainConfig(n_envs=4, hyperparams={"n_envs": 2}).validate()
    TrainConfig(n_envs=4, hyperparams={"n_envs": 4}).validate()
    with pytest.raises(TypeError, match="VectorMaterialSafetyShield"):
        MaterialSafetyShield(vec)
    monkeypatch.setattr(sys, "argv", ["/venv/bin/soft-tube-paper"])
    assert program("soft-tube-paper", "shields.paper") == "soft-tube-paper"
    monkeypatch.setattr(sys, "argv", ["/repo/shields/paper.py"])
    assert program("soft-tube-paper", "shields.paper") == "python -m shields.paper"


def test_names_a_new_user_mistyped_are_accepted_or_answered_with_the_closest() -> None:
    """The fit's spelling of a material works in gym.make; a misspelt material or a shield
    keyword given to SoftTubeShielded-v0 is refused with the closest valid names (a TypeError
    from the constructor named neither)."""
    import gymnasium as gym

    import soft_tube_gym

    env = gym.make(soft_tube_gym.ENV_ID, material="neo-hookean")
    assert type(env.unwrapped.params.material).__name__ == "NeoHookean"
    with pytest.raises(ValueError, match=r"got 'neohooke' \(did you mean 'neo_hookean'\?\)"):
        gym.make(soft_tube_gym.ENV_ID, material="neohooke")
    with pytest.raises(TypeError, match=r"argument 'alpha' \(did you mean 'alpha\d' or 'alpha\d'"):
        gym.make(soft_tube_gym.SHIELDED_ENV_ID, alpha=1000.0)
    with pytest.raises(TypeError, match=r"'alpah1' \(did you mean 'alpha1'"):
        gym.make_vec(
            soft_tube_gym.SHIELDED_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
            alpah1=1.0,
        )  # fmt: skip
    vec = gym.make_vec(
        soft_tube_gym.SHIELDED_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
        alpha1=1000.0, autoreset_mode="SameStep",
    )  # fmt: skip
    assert vec.unwrapped.num_envs == 2


def test_a_mistyped_keyword_of_the_bare_env_is_answered_with_the_closest() -> None:
    """Found by a new user: SoftTube-v0 (single, batched and sync-vectorised) answered a typo
    with Python's TypeError naming an internal class (SoftTubeConfig.__init__) and nothing
    close; a negative shield gain was named as MaterialBarrier's field."""
    import gymnasium as gym

    import soft_tube_gym
    from shields import MaterialSafetyShield

    with pytest.raises(
        TypeError, match=r"^SoftTube-v0 .* 'dampng_pa_s' \(did you mean 'damping_pa_s'"
    ):
        gym.make(soft_tube_gym.ENV_ID, dampng_pa_s=100.0)
    for mode in ("vector_entry_point", "sync"):
        with pytest.raises(TypeError, match=r"'matrial' \(did you mean 'material'") as err:
            gym.make_vec(soft_tube_gym.ENV_ID, num_envs=2, vectorization_mode=mode, matrial="gent")
        assert "SoftTubeConfig" not in str(err.value)
    env = gym.make(soft_tube_gym.ENV_ID, render_mode="rgb_array")  # the entry point's metadata
    assert env.render_mode == "rgb_array" and type(env.unwrapped).__name__ == "SoftTubeEnv"
    for name, value, words in [("alpha1", -5.0, "> 0"), ("alpha2", float("nan"), "finite")]:
        with pytest.raises(ValueError, match=rf"^{name} must be {words}, got"):
            MaterialSafetyShield(env.unwrapped, **{name: value})
