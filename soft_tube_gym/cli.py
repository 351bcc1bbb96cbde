"""The name of the command the user ran, for ``usage:`` lines, errors and hints."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def program(installed: str, module: str) -> str:
    """``installed`` (for example ``soft-tube-paper``) when the user ran the installed entry
    point (see ``[project.scripts]``), else ``python -m module``."""
    launched = Path(sys.argv[0] if sys.argv else "").name
    return installed if launched == installed else f"python -m {module}"


def parser(prog: str, doc: str | None) -> argparse.ArgumentParser:
    """A command's parser whose ``--help`` is its module docstring, kept as written."""
    return argparse.ArgumentParser(
        allow_abbrev=False,
        prog=prog,
        description=doc,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def output_folder_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot become a command's output folder, or ``None`` if it can.

    Checked before any work, and leaving nothing behind: ``path`` must be a folder or not exist
    yet, no part of it may be a file, and its nearest existing folder must let a folder be
    created in it (tried with a temporary folder that is removed at once). It may not be empty
    text, the current folder, a folder containing it, or the home folder: a run's folder can be
    emptied by ``--force``.

    :param path: the ``--out`` the user gave.
    """
    if str(path).strip() == "":
        return "it is empty: name a folder, e.g. results/run"
    path = Path(path)
    here = Path.cwd().resolve()
    resolved = path.resolve()
    if here.is_relative_to(resolved) or resolved == Path.home().resolve():
        where = "the current folder" if resolved == here else (
            "the home folder" if resolved == Path.home().resolve() else
            f"a folder that contains the current one ({str(here)!r})"
        )  # fmt: skip
        return (
            f"{str(path)!r} is {where}: a command's outputs go into a folder of their own, "
            "e.g. results/run"
        )
    if path.is_file():
        return f"{str(path)!r} is a file, not a folder"
    probe = path
    while not probe.is_dir():
        if probe.exists() or probe.is_symlink():  # a file (or a dangling link) on the way
            return f"{str(path)!r} is inside {str(probe)!r}, which is not a folder"
        if probe.parent == probe:
            break
        probe = probe.parent
    try:
        tempfile.TemporaryDirectory(dir=probe, prefix=".soft-tube-probe-").cleanup()
    except OSError as e:
        return (
            f"cannot create {str(path)!r}: no folder can be made in {str(probe)!r} ({e.strerror})"
        )
    return None


def output_folder(text: str) -> Path:
    """An argparse ``type`` for ``--out``: the folder, refused at parse time (usage line, exit 2)
    when :func:`output_folder_problem` finds it unusable."""
    problem = output_folder_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)
