"""Benchmarks: ``python -m bench --json FILE [--quick]`` (see ``bench/__main__.py``)."""

import sys


def command_line(prog: str, argv: list[str] | None) -> str:
    """The command that produced a result file, as the user typed it (``prog`` plus arguments)."""
    return " ".join([prog, *(argv if argv is not None else sys.argv[1:])])
