"""Recorded results: the JSON files in ``docs/results/`` that the README's numbers come from.

Every command that records a result (``python -m bench``, ``agents.evaluation.experiments``,
``shields.paper --json``, ...) writes it through :class:`ResultRecord`: the command as the user
typed it and the commit of the code that ran (read when the command starts, with ``+dirty``
when tracked files differ from it) come first, then the command's own fields. The file is
replaced atomically, so an interrupted command never leaves half a result where a whole one
was.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The tree this package runs from (a clone, or a worktree of one).
TREE = Path(__file__).resolve().parents[1]


def in_tree(arg: str, tree: Path = TREE) -> str:
    """``arg`` with an absolute path inside ``tree`` written relative to it (also as the
    value of ``--option=PATH``): a result recorded from a checkout elsewhere (a worktree in a
    temporary folder) names the command as it runs in any clone."""
    prefix, sep, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    path = Path(value)
    if not path.is_absolute():
        return arg
    try:
        rel = path.resolve().relative_to(tree.resolve())
    except ValueError:
        return arg
    return f"{prefix}{sep}{rel.as_posix()}"


def command_line(prog: str, argv: list[str] | None) -> str:
    """The command that produced a result file, as the user typed it (``prog`` plus arguments;
    ``argv=None``: this process's own arguments), paths inside this tree relative to it
    (:func:`in_tree`)."""
    return " ".join([prog, *(in_tree(a) for a in (argv if argv is not None else sys.argv[1:]))])


#: Where the result commands write (the recorded JSON and the figures): changes there are
#: results, not code, so they do not make a tree ``+dirty``; one command's output must not
#: mark the next command's result as made by changed code.
RESULT_FOLDERS = ("docs/results", "docs/figures")


def git_commit(cwd: Path | None = None) -> str:
    """The commit of the working tree (short hash), with ``+dirty`` if tracked files other than
    the recorded results (:data:`RESULT_FOLDERS`) have changed; ``"unknown"`` outside a git
    checkout."""
    excluded = [f":(top,exclude){folder}" for folder in RESULT_FOLDERS]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True, cwd=cwd,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ":/", *excluded],
            capture_output=True, text=True, check=True, cwd=cwd,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def machine() -> dict[str, Any]:
    """What a timing depends on: the CPU, the number of cores, Python's, NumPy's and numba's
    versions and numba's threads."""
    import numba
    import numpy as np

    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
    }


def describe_machine(m: Mapping[str, Any]) -> str:
    """``a 2-core x86_64 machine (Python 3.11.7)``, from a :func:`machine` record."""
    return f"a {m['cores']}-core {m['cpu']} machine (Python {m['python']})"


def temporary_beside(path: Path) -> Path:
    """The temporary name :func:`atomic_write` writes ``path`` under first: ``.tmp_<pid>_<name>``
    in the same folder (a rename within a folder is atomic), the suffix kept (SB3's savers
    append theirs to a name without it)."""
    path = Path(path)
    return path.with_name(f".tmp_{os.getpid()}_{path.name}")


def atomic_write(path: Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` to :func:`temporary_beside` ``path``, then rename it onto ``path`` (its
    folder created): an interrupted write never leaves half a file where a whole one was, and
    the temporary file is removed if ``write`` fails. Returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_beside(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path, doc: Mapping[str, Any], indent: int = 1) -> Path:
    """Write ``doc`` as JSON to ``path`` with :func:`atomic_write`."""
    text = json.dumps(doc, indent=indent) + "\n"
    return atomic_write(path, lambda tmp: tmp.write_text(text))


@dataclass(frozen=True)
class ResultRecord:
    """The provenance of one command's recorded result.

    Make it when the command starts (:meth:`start`: the commit of the code that runs, before
    anything can change the tree), then :meth:`write` the result.

    :param command: the command as typed, e.g. ``python -m bench --json docs/results/bench.json``.
    :param commit: the commit of the code that ran (``abc1234``, ``abc1234+dirty`` or
        ``unknown``).
    """

    command: str
    commit: str

    @classmethod
    def start(cls, prog: str, argv: list[str] | None) -> ResultRecord:
        """The record of ``prog`` run with ``argv`` (``None``: this process's arguments)."""
        return cls(command_line(prog, argv), git_commit())

    def document(self, fields: Mapping[str, Any], with_machine: bool = False) -> dict[str, Any]:
        """``{"command", "commit"[, "machine"], **fields}`` (the fields may not reuse those
        keys)."""
        head: dict[str, Any] = {"command": self.command, "commit": self.commit}
        if with_machine:
            head["machine"] = machine()
        clash = sorted(set(head) & set(fields))
        if clash:
            raise ValueError(f"a result's fields may not be named {clash} (the record's own)")
        return {**head, **fields}

    def write(
        self,
        path: Path,
        fields: Mapping[str, Any],
        *,
        with_machine: bool = False,
        indent: int = 1,
    ) -> Path:
        """Write :meth:`document` of ``fields`` to ``path`` (atomically); returns ``path``."""
        return write_json(path, self.document(fields, with_machine), indent)
