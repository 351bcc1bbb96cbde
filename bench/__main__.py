"""Benchmarks side by side, in one process: ``python -m bench --json FILE [--quick]``.

Prints a table and writes one JSON object (medians over repeats, after warm-up):

* ``paper_scenario_s``: the paper's 1 s scenario (10,000 shielded RK4 steps) with the project's
  shield; ``paper_scenario_native_s``: the same arithmetic as a plain C loop (``-O2``);
  ``paper_scenario_cvxpy_s``: each step's QP solved by CVXPY as in the paper (``--quick``:
  extrapolated from 1,000 steps); ``paper_substep_ns``; ratios.
* ``env_step_us``: one control step of shielded ``SoftTube-v0`` through ``gym.make``;
  ``pendulum_step_us``: ``Pendulum-v1`` through ``gym.make``; ``env_substeps_per_step``.
* ``vector_substeps_per_s``: shielded physics steps per second of the batched environment
  for N in 1, 64, 1024, 8192; ``vector_rss_mb``: resident memory added at N = 8192.
* ``ppo_steps_per_s_tube`` / ``ppo_steps_per_s_pendulum``: SB3 PPO training throughput on
  the shielded batched tube and on ``Pendulum-v1`` (SB3 ``DummyVecEnv``), same settings and
  number of environments.
* ``cold_start_s``: a fresh Python process with an empty numba cache, from the imports through
  the first step of the bare, the shielded and the batched shielded environment (each its
  first ``reset`` and ``step`` after construction); the parts as ``cold_start_parts_s``, and
  ``warm_start_s``, the same in a second process that loads the kernels from that cache.
* ``render_ms``: one ``rgb_array`` frame of shielded ``SoftTube-v0`` (``env.render()``, over
  300 steps of random actions); ``render_full_ms``: the same figure drawn in full each frame
  (what the renderer does without its cached background); ``render_speedup``;
  ``render_scenarios_ms``: the median frame under random actions shielded, and under the
  maximum pressure shielded and unshielded (the state runs away), and
  ``render_scenarios_worst_ms`` the slowest frame of each.

Benchmarks are not tests: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from soft_tube_gym.cli import program
from soft_tube_gym.results import ResultRecord, write_json


def _median_time(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def bench_paper(quick: bool) -> dict[str, float]:
    from bench import native
    from shields.scenario import (
        ALPHA,
        DT_S,
        S0,
        W_SAFE_J_M3,
        nominal_pressure,
        paper_shield,
        time_grid,
    )
    from soft_tube_gym.physics.params import TubeParams

    params = TubeParams()
    shield = paper_shield(params)
    u_nom = nominal_pressure(time_grid())
    ours = _median_time(lambda: shield.run(S0, u_nom), repeats=30, warmup=3)
    out: dict[str, float] = {"paper_scenario_s": ours, "paper_substep_ns": ours / u_nom.size * 1e9}
    if native.available():
        p = params.packed()
        check_native_agrees(shield, p, u_nom)
        nat = _median_time(
            lambda: native.shielded_run(p, W_SAFE_J_M3, ALPHA, ALPHA, S0, u_nom, DT_S), 30, 3
        )
        out["paper_scenario_native_s"] = nat
        out["paper_vs_native_ratio"] = ours / nat
    out.update(bench_cvxpy(params, u_nom, 1000 if quick else u_nom.size))
    out["cvxpy_vs_paper_speedup"] = out["paper_scenario_cvxpy_s"] / ours
    return out


def check_native_agrees(shield, p: np.ndarray, u_nom: np.ndarray) -> None:
    """Refuse to time a C loop whose trajectory is not the shield's: a baseline that computes
    something else (a stale parameter layout, say) would make the ratio meaningless."""
    from bench import native
    from shields.scenario import ALPHA, DT_S, S0, W_SAFE_J_M3

    ours = shield.run(S0, u_nom)
    traj, u, _ = native.shielded_run(p, W_SAFE_J_M3, ALPHA, ALPHA, S0, u_nom, DT_S)
    # the two agree to round-off (stretches ~1e-9 apart, pressures ~0.004 Pa in 6 kPa: the
    # order of the arithmetic differs); a wrong parameter is orders of magnitude beyond this
    d_lam = float(np.max(np.abs(traj[:, :2] - ours.states[:, :2])))
    d_u = float(np.max(np.abs(u - ours.u_safe)))
    if not (d_lam < 1e-7 and d_u < 1e-5 * float(np.max(np.abs(ours.u_safe)))):
        raise RuntimeError(
            f"the native baseline computes another trajectory than the shield: stretches "
            f"{d_lam:.3g} apart, pressures {d_u:.3g} Pa apart"
        )


def bench_cvxpy(params, u_nom: np.ndarray, steps: int) -> dict[str, float]:
    """The paper's method: one CVXPY QP per step (parameterised, so it is compiled once)."""
    import cvxpy as cp

    from shields.scenario import DT_S, S0, paper_shield
    from soft_tube_gym.physics.dynamics import rk4_step

    shield = paper_shield(params, sampled_data=False)
    u = cp.Variable()
    a, b, un = cp.Parameter(), cp.Parameter(), cp.Parameter()
    problem = cp.Problem(cp.Minimize(0.5 * cp.square(u - un)), [a * u <= b])
    s = S0.copy()
    t0 = time.perf_counter()
    for k in range(steps):
        st = shield.barrier_state(s)
        a.value, b.value, un.value = float(st.a[0]), float(st.b[0]), float(u_nom[k])
        problem.solve()
        s = rk4_step(params, s, float(u.value), DT_S)
    elapsed = time.perf_counter() - t0
    return {
        "paper_scenario_cvxpy_s": elapsed * u_nom.size / steps,
        "cvxpy_steps_timed": steps,
        "cvxpy_solver": problem.solver_stats.solver_name,
    }


def bench_env(quick: bool) -> dict[str, float]:
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401
    from shields import MaterialSafetyShield

    n = 2000 if quick else 10000
    rng = np.random.default_rng(0)

    def per_step(env: gym.Env, actions: np.ndarray) -> float:
        env.reset(seed=0)

        def run() -> None:
            for a in actions:
                _, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset()

        return _median_time(run, repeats=5, warmup=1) / len(actions) * 1e6

    tube = MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0"))
    tube_actions = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
    pend = gym.make("Pendulum-v1")
    pend_actions = rng.uniform(-2, 2, size=(n, 1)).astype(np.float32)
    out = {
        "env_step_us": per_step(tube, tube_actions),
        "pendulum_step_us": per_step(pend, pend_actions),
        "env_substeps_per_step": tube.unwrapped.substeps,
    }
    out["env_vs_pendulum_ratio"] = out["env_step_us"] / out["pendulum_step_us"]
    return out


def bench_vector(quick: bool) -> dict[str, Any]:
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401
    from shields import VectorMaterialSafetyShield

    rates: dict[str, float] = {}
    rss_added = float("nan")
    for n in (1, 64, 1024, 8192):
        gc.collect()
        before = _rss_mb()
        vec = VectorMaterialSafetyShield(
            gym.make_vec(
                "soft_tube_gym/SoftTube-v0", num_envs=n, vectorization_mode="vector_entry_point"
            )
        )
        vec.reset(seed=0)
        steps = max(5, min(200, 200_000 // n)) if not quick else max(3, min(50, 50_000 // n))
        actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, n, 1)).astype(np.float32)

        def run(vec=vec, actions=actions) -> None:
            for a in actions:
                vec.step(a)

        t = _median_time(run, repeats=3, warmup=1)
        rates[str(n)] = n * vec.unwrapped.substeps * steps / t
        if n == 8192:
            rss_added = _rss_mb() - before
        vec.close()
        del vec
    return {"vector_substeps_per_s": rates, "vector_rss_mb": rss_added}


def bench_ppo(quick: bool) -> dict[str, float]:
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    from agents.training.factory import make_vec_env

    torch.set_num_threads(1)
    n_envs = 8
    steps = 8192 if quick else 32768
    kwargs = dict(n_steps=256, batch_size=256, n_epochs=10, device="cpu", seed=0, verbose=0)

    def throughput(env) -> float:
        model = PPO("MlpPolicy", env, **kwargs)
        model.learn(2048)  # warm-up (compilation, first rollouts)
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - t0)

    tube = throughput(make_vec_env(n_envs, shield=True))
    pend = throughput(sb3_make_vec_env(lambda: gym.make("Pendulum-v1"), n_envs=n_envs, seed=0))
    return {
        "ppo_steps_per_s_tube": tube,
        "ppo_steps_per_s_pendulum": pend,
        "ppo_tube_vs_pendulum": tube / pend,
        "ppo_n_envs": n_envs,
    }


def _frames_ms(env: Any, steps: int, policy: Callable[[], np.ndarray]) -> list[float]:
    """Milliseconds of each ``env.render()`` over ``steps`` steps of ``policy`` (a new episode
    when one ends), after one frame that builds the figure."""
    env.reset(seed=0)
    env.render()
    times = []
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(policy())
        if term or trunc:
            env.reset()
        t0 = time.perf_counter()
        env.render()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def bench_render(quick: bool) -> dict[str, Any]:
    """One ``rgb_array`` frame in three scenarios: random actions under the shield (also drawn
    in full each frame, the baseline), and the maximum pressure with and without the shield
    (unshielded, the state runs away and leaves the axes until the episode ends)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401
    from shields import MaterialSafetyShield

    steps = 100 if quick else 300
    rng = np.random.default_rng(0)

    def make(shielded: bool) -> Any:
        env = gym.make("soft_tube_gym/SoftTube-v0", render_mode="rgb_array")
        return MaterialSafetyShield(env) if shielded else env

    def random_action() -> np.ndarray:
        return rng.uniform(-1, 1, size=1).astype(np.float32)

    def max_action() -> np.ndarray:
        return np.ones(1, dtype=np.float32)

    env = make(True)
    env.reset(seed=0)
    env.render()  # builds the figure once
    fast, full = [], []
    renderer = env.unwrapped._renderer
    for _ in range(steps):
        env.step(random_action())
        t0 = time.perf_counter()
        env.render()
        fast.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        renderer.draw_full()  # the baseline: every artist, a full draw
        full.append(time.perf_counter() - t0)
    env.close()
    scenarios = {"random_shielded": statistics.median(fast) * 1e3}
    worst = {"random_shielded": max(fast) * 1e3}
    for name, shielded in (("max_shielded", True), ("max_unshielded", False)):
        env = make(shielded)
        times = _frames_ms(env, steps, max_action)
        env.close()
        scenarios[name] = statistics.median(times)
        worst[name] = max(times)
    out: dict[str, Any] = {
        "render_ms": scenarios["random_shielded"],
        "render_full_ms": statistics.median(full) * 1e3,
        "render_scenarios_ms": scenarios,
        "render_scenarios_worst_ms": worst,
    }
    out["render_speedup"] = out["render_full_ms"] / out["render_ms"]
    return out


#: Run in a subprocess by :func:`bench_cold`: prints one JSON object of seconds per part.
_COLD_PROBE = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym
import numpy as np
import soft_tube_gym
from shields import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
out = {"import": time.perf_counter() - t0}
for name, make in (
    ("bare", lambda: gym.make(soft_tube_gym.ENV_ID)),
    ("shielded", lambda: MaterialSafetyShield(gym.make(soft_tube_gym.ENV_ID))),
    ("batched_shielded", lambda: VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=8))),
):
    t = time.perf_counter()
    env = make()
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    out[name] = time.perf_counter() - t
print(json.dumps(out))
"""


def bench_cold(quick: bool) -> dict[str, Any]:
    """A first run on a fresh machine: numba compiles every kernel the three steps call."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = []
        for _ in range(2):  # cold, then warm from the cache the first run wrote
            t = time.perf_counter()
            done = subprocess.run(
                [sys.executable, "-c", _COLD_PROBE], env=env, capture_output=True, text=True
            )
            wall = time.perf_counter() - t
            if done.returncode != 0:
                raise RuntimeError(f"the cold-start probe failed:\n{done.stderr[-2000:]}")
            runs.append((wall, json.loads(done.stdout.strip().splitlines()[-1])))
    (cold, parts), (warm, _) = runs
    return {"cold_start_s": cold, "cold_start_parts_s": parts, "warm_start_s": warm}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog=program("soft-tube-bench", "bench"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--json", type=Path, required=True, help="where to write the results")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and steps")
    ap.add_argument(
        "--only",
        nargs="+",
        choices=("cold", "paper", "env", "vector", "ppo", "render"),
        default=["cold", "paper", "env", "vector", "ppo", "render"],
    )
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m bench", argv)
    results: dict[str, Any] = record.document({"quick": args.quick}, with_machine=True)
    benches = {
        "cold": bench_cold,
        "paper": bench_paper,
        "env": bench_env,
        "vector": bench_vector,
        "ppo": bench_ppo,
        "render": bench_render,
    }
    for name in args.only:
        print(f"[bench] {name} ...", flush=True)
        results.update(benches[name](args.quick))
    write_json(args.json, results, indent=2)
    print(f"\n{'benchmark':<36s} {'value':>14s}")
    for key, value in results.items():
        if key in ("machine", "command", "commit"):
            continue
        if isinstance(value, dict):
            for k, v in value.items():
                print(f"{key + '[' + k + ']':<36s} {v:14.4g}")
        elif isinstance(value, float):
            print(f"{key:<36s} {value:14.4g}")
        else:
            print(f"{key:<36s} {value!s:>14s}")
    print(f"\nwrote {args.json}")
    return 0


def cli() -> None:
    """The installed command (see ``[project.scripts]``): :func:`main`, then exit."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
