"""``material.yml``: a fitted material as :mod:`soft_tube_gym.tensile.fit` writes it.

At least ``model`` (``neo-hookean``, ``mooney-rivlin``, ``gent`` or ``ogden``), ``parameters`` in
SI units (Neo-Hookean ``{mu}``, Mooney-Rivlin ``{c10, c01}``, Gent ``{mu, jm}``, Ogden
``{mu: [...], alpha: [...]}``, one value per term) and ``w_safe_j_m3``.
``gym.make("soft_tube_gym/SoftTube-v0", material_file="DIR/material.yml")`` builds the tube from
it, and the shield takes its ``W_safe``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import Gent, MooneyRivlin, NeoHookean, Ogden, StrainEnergy

#: model name -> (parameter names, builder)
BUILDERS: dict[str, tuple[tuple[str, ...], Any]] = {
    "neo-hookean": (("mu",), lambda mu: NeoHookean(mu_pa=mu)),
    "mooney-rivlin": (("c10", "c01"), lambda c10, c01: MooneyRivlin(c1_pa=c10, c2_pa=c01)),
    "gent": (("mu", "jm"), lambda mu, jm: Gent(mu_pa=mu, jm=jm)),
    "ogden": (("mu", "alpha"), lambda mu, alpha: Ogden(mu_pa=tuple(mu), alpha=tuple(alpha))),
}
#: models whose parameters are lists, one value per term
LISTS = {"ogden"}


@dataclass(frozen=True)
class MaterialFile:
    """A material read from a file: the strain energy and its ``W_safe`` (J/m^3), and the
    Mullins softening the fit found on loading-unloading data (or ``None``)."""

    material: StrainEnergy
    w_safe_j_m3: float
    path: str
    damage: MullinsDamage | None = None


def _finite(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def read_material_file(path: str | Path) -> MaterialFile:
    """Read and validate ``material.yml``; a bad file raises ``ValueError`` naming the key."""
    path = Path(path)
    where = f"material_file {str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{where} does not exist")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{where} is not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{where} must hold a mapping with model, parameters and w_safe_j_m3")
    missing = [k for k in ("model", "parameters", "w_safe_j_m3") if k not in doc]
    if missing:
        raise ValueError(f"{where} has no {', '.join(missing)}")
    model = doc["model"]
    if model not in BUILDERS:
        raise ValueError(f"{where}: model must be one of {list(BUILDERS)}, got {model!r}")
    names, build = BUILDERS[model]
    params = doc["parameters"]
    if not isinstance(params, dict) or set(params) != set(names):
        raise ValueError(
            f"{where}: {model} parameters must be exactly {list(names)} (SI units), got {params!r}"
        )
    values: list[Any] = []
    for name in names:
        v = params[name]
        if model in LISTS:
            if not isinstance(v, list) or not v or not all(_finite(x) for x in v):
                raise ValueError(
                    f"{where}: parameters.{name} must be a list of finite numbers (one per "
                    f"term), got {v!r}"
                )
            values.append([float(x) for x in v])
            continue
        if not _finite(v):
            raise ValueError(f"{where}: parameters.{name} must be a finite number, got {v!r}")
        values.append(float(v))
    w = doc["w_safe_j_m3"]
    if isinstance(w, bool) or not isinstance(w, int | float) or not (math.isfinite(w) and w > 0):
        raise ValueError(f"{where}: w_safe_j_m3 must be a finite number > 0, got {w!r}")
    try:
        material = build(*values)
    except ValueError as e:
        message = str(e)
        if model == "ogden":  # the object's names -> the file's keys
            message = message.replace("Ogden.mu_pa", "parameters.mu").replace(
                "Ogden.alpha", "parameters.alpha"
            )
        raise ValueError(f"{where}: {message}") from None
    damage = None
    if doc.get("damage") is not None:
        entry = doc["damage"]
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: damage must be a mapping with r, m_j_m3, beta")
        try:
            damage = MullinsDamage.of({k: entry.get(k) for k in ("r", "m_j_m3", "beta")})
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    return MaterialFile(material, float(w), str(path), damage)
