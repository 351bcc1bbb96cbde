"""Train and evaluate an agent on SoftTube-v0 under the material-safety shield.

    python train.py [--config FILE] [--algo ALGO] [--no-shield] [--total-steps N] ...

The README's command from a checkout. The run itself is :mod:`agents.training.run` (installed as
``soft-tube-train``); ``python train.py --help`` lists every option and config key.
"""

from agents.training.run import cli

if __name__ == "__main__":
    cli()
