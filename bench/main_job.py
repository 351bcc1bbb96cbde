"""Time the README's main job and keep what it measured.

``python -m bench.main_job [--out results/main] [--json docs/results/main_job.json]
[--figures docs/figures]``
``python -m bench.main_job --smoke --out results/smoke --json docs/results/smoke_job.json``

Runs ``train.py --out OUT --force --no-progress`` (the README's first command, inside the
environment this command runs in) as a child process, measures its wall time (s), and writes
one JSON object: the command, the commit, the wall time and the run's ``metrics.json``. With
``--figures DIR`` it copies the run's figures there under the names the README shows
(``learning.png``, ``train_violations.png``, ``eval_episode.png``). The README's main-job
numbers and figures come from these files. ``OUT/model.zip`` is the model the soak and
randomised-plant runs load. ``--smoke`` times the README's one-minute try instead (its flags:
:data:`SMOKE`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from soft_tube_gym.results import ResultRecord

#: The run's figure -> the README's name for it.
FIGURES = {
    "learning.png": "learning.png",
    "violations.png": "train_violations.png",
    "eval_episode.png": "eval_episode.png",
}


#: The README's one-minute try: train.py's flags besides --out.
SMOKE = ("--total-steps", "4096", "--eval-episodes", "2", "--no-compare-unshielded")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m bench.main_job",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, default=Path("results/main"), help="train.py's --out")
    ap.add_argument("--json", type=Path, default=Path("docs/results/main_job.json"))
    ap.add_argument("--figures", type=Path, help="copy the run's figures into this folder")
    ap.add_argument("--smoke", action="store_true", help="time the one-minute try instead")
    args = ap.parse_args(argv)
    if args.smoke and args.figures is not None:
        ap.error("--figures applies to the main job, not --smoke")
    record = ResultRecord.start("python -m bench.main_job", argv)  # before it runs
    # the run of the README's `python train.py`, through the installed module it calls
    flags = [*SMOKE] if args.smoke else []
    command = [
        sys.executable,
        "-m",
        "agents.training.run",
        *flags,
        "--out",
        str(args.out),
        "--force",
    ]
    command.append("--no-progress")
    t0 = time.perf_counter()
    code = subprocess.call(command)
    wall = time.perf_counter() - t0
    if code != 0:
        print(f"bench.main_job: the training run failed with exit code {code}", file=sys.stderr)
        return code
    metrics = json.loads((args.out / "metrics.json").read_text())
    doc = {
        "train_command": " ".join(
            ["python train.py", *flags, "--out", str(args.out), "--force", "--no-progress"]
        ),
        "wall_s": wall,
        "metrics": metrics,
    }
    record.write(args.json, doc, with_machine=True, indent=2)
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        for src, dst in FIGURES.items():
            shutil.copyfile(args.out / src, args.figures / dst)
    print(f"main job: {wall:.1f} s; wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
