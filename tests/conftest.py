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


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--long",
        action="store_true",
        help="run only the long checks (marked long): .ci/run's second pytest step",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "long: a long check (whole commands on real data), run by `python -m pytest --long`, "
        "a separate step of .ci/run, so that the README's test command stays under 5 minutes",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The README's `python -m pytest` runs every test but the long ones; `--long` runs those."""
    long_only = config.getoption("--long")
    keep = [i for i in items if (i.get_closest_marker("long") is not None) == long_only]
    if len(keep) != len(items):
        config.hook.pytest_deselected(items=[i for i in items if i not in keep])
        items[:] = keep


#: One tube of each material kind (``from conftest import TUBES``): the fingerprint's, so that
#: the tests and ``python -m bench.fingerprint`` exercise the same four tubes.
from bench.fingerprint import TUBES  # noqa: E402, F401 - re-exported to the tests

#: The two depths of a property test (``@DEPTHS`` and a ``depth`` argument): the README's suite
#: runs ``"fast"``, a few examples on the calibrated material only, whose kernels the set-up
#: compiled; the long step (``pytest --long``) runs ``"long"``, every material and the full
#: count. One body, two runs: nothing the long run checks is missing from the fast one's code.
DEPTHS = pytest.mark.parametrize(
    "depth",
    [pytest.param("fast", id="fast"), pytest.param("long", id="long", marks=pytest.mark.long)],
)
#: The material kinds each depth draws from.
DEPTH_MATERIALS = {
    "fast": ("neo_hookean",),
    "long": ("neo_hookean", "mooney_rivlin", "gent", "ogden"),
}


def depth_settings(depth: str, long: int, fast: int, **kwargs: object) -> settings:
    """Hypothesis settings for a property test at ``depth``: ``long`` examples in the long
    step, ``fast`` in the README's suite; no deadline (the kernels compile on first use)."""
    return settings(max_examples=long if depth == "long" else fast, deadline=None, **kwargs)


def single_with_autoreset(env: object, seed: int, actions: np.ndarray, mode: object) -> np.ndarray:
    """The observations one tube's environment gives under ``actions`` (one per step) when
    its episodes restart as a vector env's ``autoreset_mode`` restarts them (``from conftest
    import single_with_autoreset``): ``SAME_STEP`` resets in the step that ends an episode,
    ``NEXT_STEP`` in the step after, whose action is ignored. The reset's observation first."""
    from gymnasium.vector import AutoresetMode

    o, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
    expect, done = [o], False
    for a in actions:
        if done and mode == AutoresetMode.NEXT_STEP:  # this step resets, action ignored
            o, _ = env.reset()  # type: ignore[attr-defined]
            done = False
        else:
            o, _, term, trunc, _ = env.step(a)  # type: ignore[attr-defined]
            done = term or trunc
            if done and mode == AutoresetMode.SAME_STEP:
                o, _ = env.reset()  # type: ignore[attr-defined]
                done = False
        expect.append(o)
    return np.array(expect)


def batched_observations(venv: object, seeds: list[int], actions: np.ndarray) -> np.ndarray:
    """A vector env's observations under ``actions`` (shape ``(steps, n, k)``) from a reset
    with ``seeds``: shape ``(steps + 1, n, ...)``, the reset's first."""
    obs, _ = venv.reset(seed=seeds)  # type: ignore[attr-defined]
    got = [obs]
    for a in actions:
        got.append(venv.step(a)[0])  # type: ignore[attr-defined]
    return np.array(got)
