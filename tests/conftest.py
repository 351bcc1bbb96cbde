"""Shared fixtures and settings for the test suite."""

from __future__ import annotations

import importlib
import os
from types import ModuleType

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def require_extra(module: str, extra: str) -> ModuleType:
    """Import ``module`` of the optional extra ``extra``, or skip the calling test module.

    Where ``SOFT_TUBE_REQUIRE_EXTRAS`` is set (``.ci/run`` sets it, having installed every
    extra) a missing module fails instead: CI never passes by skipping.
    """
    if os.environ.get("SOFT_TUBE_REQUIRE_EXTRAS"):
        return importlib.import_module(module)
    return pytest.importorskip(
        module, reason=f"the {extra} extra (pip install -e '.[{extra}]') is not installed"
    )
