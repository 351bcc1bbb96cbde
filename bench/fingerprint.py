"""A fingerprint of the kernels' numbers, for changes that must not move them by a bit.

``python -m bench.fingerprint [--materials all|default]``

Hashes (SHA-256, first 16 hex digits) the raw bytes of, in order:

* the paper's 1 s scenario (states, applied pressure, status, slack, ``h``) on every material of
  :data:`TUBES` (the paper's shield and gains);
* 3,000 control steps of shielded ``SoftTube-v0`` under seeded random actions, for each
  material, and for the calibrated tube with 500 Pa s of damping (observations, rewards,
  ``W`` and the applied pressure);
* 500 unshielded control steps of each material at the maximum pressure (the state runs away
  and the episode ends: the invalid-state paths);
* 20 steps of the batched shielded environment with 2,048 tubes (numba's threads).

Run it before and after a change to the kernels (each tree with its own cache) and compare the
printed line: equal digits mean every number above is unchanged to the last bit on this
machine. It is a check between two trees on one machine, not a pinned constant: another CPU
may round differently.
"""

from __future__ import annotations

import argparse
import hashlib

import gymnasium as gym
import numpy as np

import soft_tube_gym
from shields import MaterialSafetyShield, VectorMaterialSafetyShield
from shields.scenario import run_paper_scenario
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
from soft_tube_gym.physics.materials import OGDEN_1972, Gent, MooneyRivlin
from soft_tube_gym.physics.params import TubeParams

#: One tube per material kind (the test suite's ``TUBES``).
TUBES = {
    "neo_hookean": TubeParams(),
    "mooney_rivlin": TubeParams(material=MooneyRivlin(c1_pa=3000.0, c2_pa=950.0)),
    "gent": TubeParams(material=Gent(mu_pa=7900.0, jm=6.0)),
    "ogden": TubeParams(material=OGDEN_1972.with_shear_modulus(7900.0)),
}


def _feed(h: hashlib._Hash, *arrays: object) -> None:
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())


def _episode(h: hashlib._Hash, env: gym.Env, steps: int, policy: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    _feed(h, obs)
    for _ in range(steps):
        if policy == "max":
            a = np.ones(1, dtype=np.float32)
        else:
            a = rng.uniform(-1, 1, size=1).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        _feed(h, obs, r, info.get("strain_energy", np.nan), info.get("pressure", np.nan))
        if term or trunc:
            obs, _ = env.reset()
            _feed(h, obs)


def fingerprint(materials: list[str]) -> str:
    """The digest of every run above for ``materials`` (names in :data:`TUBES`)."""
    h = hashlib.sha256()
    for name in materials:
        run = run_paper_scenario(TUBES[name])
        _feed(h, run.states, run.u_safe, run.status, run.slack, run.h)
        material = TUBES[name].material
        env = MaterialSafetyShield(gym.make(soft_tube_gym.ENV_ID, material=material))
        _episode(h, env, 3000, "random", 1)
        _episode(h, gym.make(soft_tube_gym.ENV_ID, material=material), 500, "max", 2)
    damped = gym.make(soft_tube_gym.ENV_ID, damping_pa_s=500.0)
    _episode(h, MaterialSafetyShield(damped), 3000, "random", 3)
    vec = VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=2048))
    obs, _ = vec.reset(seed=4)
    rng = np.random.default_rng(4)
    _feed(h, obs)
    for _ in range(20):
        obs, r, term, trunc, info = vec.step(rng.uniform(-1, 1, size=(2048, 1)).astype(np.float32))
        _feed(h, obs, r, term, trunc)
    return h.hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m bench.fingerprint",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--materials",
        choices=("all", "default"),
        default="all",
        help="every material kind (default), or the calibrated tube only",
    )
    args = ap.parse_args(argv)
    materials = list(TUBES) if args.materials == "all" else ["neo_hookean"]
    print(f"fingerprint ({', '.join(materials)}): {fingerprint(materials)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
