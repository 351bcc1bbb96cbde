"""Train and evaluate an agent under the material-safety shield (the README's main job).

The agents issue has not landed yet, so there is no agent to train. Until then this command
runs the most complete real thing the project does: the paper's shielded scenario with the
calibrated tube, writing its trajectory, parameters, summary and figures to ``--out``.

    python train.py [--out DIR] [--force]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shields import paper


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite existing outputs")
    args = ap.parse_args(argv)
    print(
        "train.py: agents are not implemented yet (agents issue); running the paper's "
        "shielded scenario instead."
    )
    return paper.main(["--out", str(args.out), *(["--force"] if args.force else [])])


if __name__ == "__main__":
    sys.exit(main())
