"""The one check of user-given numbers: real, finite and, where asked, bounded.

Every validated dataclass and config of the package (tube parameters, materials, barriers, the
environment's config) calls :func:`real`, so each bad value gets the same one-line
``ValueError`` naming the field and the value it got.
"""

from __future__ import annotations

import math
from typing import Any, Literal

Bound = Literal["any", "positive", "non_negative"]
_WORDS = {"positive": "> 0", "non_negative": ">= 0"}


def real(name: str, value: Any, bound: Bound = "any") -> float:
    """``value`` as a finite float, or ``ValueError`` naming ``name`` and the value.

    :param name: what the user calls it, e.g. ``"TubeGeometry.inner_radius_m"``.
    :param value: the given value (any type; bools are refused as numbers).
    :param bound: ``"positive"`` (``> 0``), ``"non_negative"`` (``>= 0``) or ``"any"``.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if (bound == "positive" and x <= 0.0) or (bound == "non_negative" and x < 0.0):
        raise ValueError(f"{name} must be {_WORDS[bound]}, got {value!r}")
    return x


def from_mapping(cls: Any, value: Any, what: str, expected: str) -> Any:
    """``value`` if it is a ``cls`` already, else the dataclass ``cls`` built from the mapping
    ``value`` of its fields, a key it does not have refused by name (``what`` names the
    argument, e.g. ``"valve"``; ``expected`` says what it must be, for the error of a value
    that is neither)."""
    from collections.abc import Mapping
    from dataclasses import fields

    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"{what} must be {expected}, got {value!r}")
    names = [f.name for f in fields(cls) if f.init]
    unknown = sorted(set(value) - set(names))
    if unknown:
        raise ValueError(f"{what} has unknown keys {unknown}; its keys are {names}")
    return cls(**dict(value))
