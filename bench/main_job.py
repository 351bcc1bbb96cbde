"""Time the README's main job and keep what it measured.

``python -m bench.main_job [--out results/main] [--json docs/results/main_job.json]
[--figures docs/figures]``

Runs ``train.py --out OUT --force --no-progress`` (the README's first command, inside the
environment this command runs in) as a child process, measures its wall time (s), and writes
one JSON object: the command, the commit, the wall time and the run's ``metrics.json``. With
``--figures DIR`` it copies the run's figures there under the names the README shows
(``learning.png``, ``train_violations.png``, ``eval_episode.png``). The README's main-job
numbers and figures come from these files. ``OUT/model.zip`` is the model the soak and
randomised-plant runs load.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from agents.experiments import git_commit
from bench import command_line

#: The run's figure -> the README's name for it.
FIGURES = {
    "learning.png": "learning.png",
    "violations.png": "train_violations.png",
    "eval_episode.png": "eval_episode.png",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.main_job",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, default=Path("results/main"), help="train.py's --out")
    ap.add_argument("--json", type=Path, default=Path("docs/results/main_job.json"))
    ap.add_argument("--figures", type=Path, help="copy the run's figures into this folder")
    args = ap.parse_args(argv)
    commit = git_commit()
    # the run of the README's `python train.py`, through the installed module it calls
    command = [sys.executable, "-m", "agents.run", "--out", str(args.out), "--force"]
    command.append("--no-progress")
    t0 = time.perf_counter()
    code = subprocess.call(command)
    wall = time.perf_counter() - t0
    if code != 0:
        print(f"bench.main_job: the training run failed with exit code {code}", file=sys.stderr)
        return code
    metrics = json.loads((args.out / "metrics.json").read_text())
    doc = {
        "command": command_line("python -m bench.main_job", argv),
        "train_command": f"python train.py --out {args.out} --force --no-progress",
        "commit": commit,
        "wall_s": wall,
        "metrics": metrics,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=2) + "\n")
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        for src, dst in FIGURES.items():
            shutil.copyfile(args.out / src, args.figures / dst)
    print(f"main job: {wall:.1f} s; wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
