"""Refusing unknown configuration keys by name, with the closest valid one."""

from __future__ import annotations

import difflib
from typing import Any


class ConfigError(ValueError):
    """A configuration that cannot be run; the message says what is wrong."""


def check_keys(section: str, given: dict[str, Any], valid: set[str], hints: dict | None = None):
    """Refuse a key of ``section`` that is not in ``valid``, naming the closest valid one;
    ``hints`` maps keys that must not be given to why (a phrase that follows the key)."""
    for key in given:
        if hints and key in hints:
            raise ConfigError(f"{section}: {key!r} {hints[key]}")
        if key not in valid:
            close = difflib.get_close_matches(str(key), sorted(valid), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"{section} has unknown keys [{key!r}]{hint}; valid keys: {sorted(valid)}"
            )
