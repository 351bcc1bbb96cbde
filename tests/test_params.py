"""Parameter dataclasses: validation and derived quantities."""

from __future__ import annotations

import dataclasses
import math

import pytest

from soft_tube_gym.physics import NeoHookean, TubeGeometry, TubeParams
from soft_tube_gym.physics import kernels as K


def test_defaults_are_the_papers_geometry() -> None:
    g = TubeGeometry()
    assert (g.inner_radius_m, g.outer_radius_m, g.length_m) == (10.21e-3, 14.43e-3, 90e-3)
    assert g.wall_thickness_m == pytest.approx(4.22e-3)
    assert g.mean_radius_m == pytest.approx(12.32e-3)
    assert TubeParams().density_kg_m3 == 1070.0


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        TubeGeometry().length_m = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"inner_radius_m": 0.0}, "inner_radius_m"),
        ({"outer_radius_m": -1e-3}, "outer_radius_m"),
        ({"length_m": float("inf")}, "length_m"),
        ({"length_m": float("nan")}, "length_m"),
        ({"inner_radius_m": 0.02, "outer_radius_m": 0.01}, "outer_radius_m must be > inner"),
        ({"inner_radius_m": 0.01, "outer_radius_m": 0.01}, "outer_radius_m must be > inner"),
        ({"length_m": None}, "length_m"),
    ],
)
def test_bad_geometry_raises(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TubeGeometry(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"damping_pa_s": 0.0}, "damping_pa_s"),
        ({"damping_pa_s": -3.0}, "damping_pa_s"),
        ({"density_kg_m3": float("nan")}, "density_kg_m3"),
        ({"material": "neo"}, "material"),
        ({"geometry": (1, 2, 3)}, "geometry"),
    ],
)
def test_bad_tube_params_raise(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TubeParams(**kwargs)


def test_error_names_the_value() -> None:
    with pytest.raises(ValueError, match=r"-2\.5"):
        TubeParams(density_kg_m3=-2.5)


def test_packed_layout() -> None:
    p = TubeParams(material=NeoHookean(mu_pa=1234.0), damping_pa_s=7.0)
    v = p.packed()
    g = p.geometry
    assert v.shape == (K.P_SIZE,)
    assert v[K.P_KIND] == 0 and v[K.P_C0] == 1234.0 and v[K.P_ETA] == 7.0
    assert v[K.P_AT] == pytest.approx(g.length_m * g.wall_thickness_m)
    assert v[K.P_AZ] == pytest.approx(2 * math.pi * g.mean_radius_m * g.wall_thickness_m)
    assert v[K.P_RI] == g.inner_radius_m and v[K.P_Z] == g.length_m


def test_replace_validates() -> None:
    p = TubeParams()
    assert p.replace(damping_pa_s=3.0).damping_pa_s == 3.0
    with pytest.raises(ValueError, match="damping_pa_s"):
        p.replace(damping_pa_s=-3.0)
