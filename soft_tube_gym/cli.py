"""The name of the command the user ran, for ``usage:`` lines, errors and hints."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def program(installed: str, module: str) -> str:
    """``installed`` (for example ``soft-tube-paper``) when the user ran the installed entry
    point (see ``[project.scripts]``), else ``python -m module``."""
    launched = Path(sys.argv[0] if sys.argv else "").name
    return installed if launched == installed else f"python -m {module}"


def parser(prog: str, doc: str | None) -> argparse.ArgumentParser:
    """A command's parser whose ``--help`` is its module docstring, kept as written."""
    return argparse.ArgumentParser(
        prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
