"""Time a new user's first run: a fresh clone, ``.venv`` built, the kernels compiled, the try.

``python -m bench.first_run [--json docs/results/first_run.json]``

Clones this checkout's ``HEAD`` into a temporary folder and runs the README's one-minute try
there through ``scripts/venv-run`` with no virtual environment yet, as on a fresh machine: the
wall time covers building ``.venv`` (``torch==2.13.0`` and the package with its extras, from the
machine's package index), compiling the kernels (``python -m shields.warmup``) and the try
itself (:data:`bench.main_job.SMOKE`). It then runs the try a second time in the same clone,
warm. Writes both times, and the warm-up's own report, with the command, the commit and the
machine. The README's "first run" numbers come from this file.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.main_job import SMOKE
from soft_tube_gym.results import ResultRecord

ROOT = Path(__file__).resolve().parent.parent


def _timed(command: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, str]:
    """``(wall time in s, stderr)`` of ``command``; raises if it fails."""
    t0 = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(
            f"{' '.join(command)} failed with exit code {done.returncode}:\n{done.stderr[-3000:]}"
        )
    return wall, done.stderr


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m bench.first_run",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--json", type=Path, default=Path("docs/results/first_run.json"))
    args = ap.parse_args(argv)
    record = ResultRecord.start("python -m bench.first_run", argv)  # before it runs
    with tempfile.TemporaryDirectory(prefix="soft-tube-first-run-") as tmp:
        clone = Path(tmp) / "soft-tube-gym"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        env = {k: v for k, v in os.environ.items() if k not in ("SOFT_TUBE_VENV", "VIRTUAL_ENV")}
        env["PATH"] = os.pathsep.join(
            p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p
        )
        command = ["bash", "scripts/venv-run", "python", "train.py", *SMOKE]
        command += ["--out", "results/smoke", "--no-progress"]
        print("[first-run] a fresh clone: building .venv, compiling, the try ...", flush=True)
        first, log = _timed(command, clone, env)
        print(f"[first-run] {first:.1f} s; again, warm ...", flush=True)
        warm, _ = _timed([*command, "--force"], clone, env)
    warmup = re.search(r"\[warmup\] done in ([\d.]+) s", log)
    doc = {
        "train_command": " ".join(
            ["bash scripts/venv-run python train.py", *SMOKE, "--out results/smoke --no-progress"]
        ),  # fmt: skip
        "first_s": first,
        "warm_s": warm,
        "warmup_s": float(warmup.group(1)) if warmup else None,
    }
    record.write(args.json, doc, with_machine=True, indent=2)
    print(f"first run {first:.1f} s (compile {doc['warmup_s']} s), warm {warm:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
