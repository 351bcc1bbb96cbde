"""Compile the kernels a run uses before it starts, and say how long it took.

numba compiles each kernel chain (:func:`soft_tube_gym.physics.kernels.chain`, one per set of
material kinds) on its first call and caches the machine code beside the sources, so only the
first run on a machine pays for it. ``scripts/venv-run`` calls this module once, when it builds
the environment, so that the README's commands start warm; after a ``pip install`` run it
yourself::

    python -m shields.warmup                       # the default material (Neo-Hookean)
    python -m shields.warmup --material ogden gent # others
    python -m shields.warmup --parallel            # also numba's threads (batches >= 256)

It steps the bare, the shielded and the batched shielded environment once each (the batched
bare one too), and the tube with a valve bare and shielded, which compiles, or loads from the
cache, everything those steps call.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import soft_tube_gym
from shields.wrapper import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
from soft_tube_gym.physics.kernels import PARALLEL_MIN_ROWS
from soft_tube_gym.physics.materials import MATERIALS


def warm_up(
    materials: Sequence[str] = ("neo_hookean",), parallel: bool = False, verbose: bool = False
) -> dict[str, float]:
    """Step each environment form once per material, compiling (or loading) its kernels.

    :param materials: names of :data:`soft_tube_gym.physics.materials.MATERIALS`.
    :param parallel: also the batched kernels on numba's threads (used from
        ``PARALLEL_MIN_ROWS`` tubes on).
    :param verbose: print each part's time as it finishes.
    :return: seconds per part, ``{"<material> <form>": s}``, and ``"total"``.
    """
    unknown = [m for m in materials if m not in MATERIALS]
    if unknown:
        raise ValueError(f"unknown material(s) {unknown}; choose from {sorted(MATERIALS)}")
    times: dict[str, float] = {}
    t_all = time.perf_counter()
    for name in materials:
        kw = {} if name == "neo_hookean" else {"material": name}
        n = PARALLEL_MIN_ROWS if parallel else 2
        forms: dict[str, Callable[..., Any]] = {
            "bare": lambda kw=kw: gym.make(soft_tube_gym.ENV_ID, **kw),
            "shielded": lambda kw=kw: MaterialSafetyShield(gym.make(soft_tube_gym.ENV_ID, **kw)),
            "batched": lambda kw=kw, n=n: SoftTubeVectorEnv(num_envs=n, **kw),
            "batched shielded": lambda kw=kw, n=n: VectorMaterialSafetyShield(
                SoftTubeVectorEnv(num_envs=n, **kw)
            ),
            "valve": lambda kw=kw: gym.make(soft_tube_gym.ENV_ID, valve=True, **kw),
            "valve shielded": lambda kw=kw: MaterialSafetyShield(
                gym.make(soft_tube_gym.ENV_ID, valve=True, **kw)
            ),
        }
        for form, make in forms.items():
            t = time.perf_counter()
            env = make()
            env.reset(seed=0)
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            env.close()
            times[f"{name} {form}"] = dt = time.perf_counter() - t
            if verbose:
                print(f"[warmup] {name} {form}: {dt:.1f} s", flush=True)
    times["total"] = time.perf_counter() - t_all
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m shields.warmup",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    ap.add_argument(
        "--material",
        nargs="+",
        default=["neo_hookean"],
        choices=sorted(MATERIALS),
        help="materials whose kernels to compile (default: neo_hookean)",
    )
    ap.add_argument("--parallel", action="store_true", help="also the multi-threaded kernels")
    args = ap.parse_args(argv)
    print(
        "[warmup] compiling the kernels (once per machine; later runs load them from the "
        "cache) ...",
        flush=True,
    )
    times = warm_up(args.material, args.parallel, verbose=True)
    print(f"[warmup] done in {times['total']:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
