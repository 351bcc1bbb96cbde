"""Where a training run may write: the output folder's and resume's rules, as pure functions.

``train.py`` never overwrites a folder without ``--force``, resumes a checkpoint only into its
own run's folder or a new one, and never deletes the checkpoint it resumes. :func:`inspect`
reads what the file system says into a :class:`FolderState` (the only part that touches it);
:func:`resume_problem` and :func:`overwrite_plan` decide from that alone, so each rule is
tested directly (``tests/test_folder_rules.py``) rather than through whole training runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agents.training.config import run_folder


@dataclass(frozen=True)
class FolderState:
    """What a run's ``--out`` and ``--resume`` are on disk.

    :param out: the output folder.
    :param out_nonempty: ``out`` exists and holds something.
    :param resume: the checkpoint to resume (``None``: a new run).
    :param resume_is_file: ``resume`` exists as a file.
    :param run_dir: the run ``resume`` belongs to (:func:`agents.training.config.run_folder`).
    :param own_folder: ``out`` is that run's folder.
    :param finished: ``resume`` is a finished run's ``model.zip`` (resumed to evaluate it).
    :param comparison: ``resume`` is a checkpoint of the unshielded comparison.
    :param out_has_model: ``out`` holds a finished run's ``model.zip``.
    :param trained_steps: the control steps that model was trained for (``None``: unreadable).
    :param resume_inside_out: ``resume`` lies inside ``out``.
    :param out_is_run: ``out`` is a training run's folder (it holds the ``config.yaml`` a run
        writes first, with the run's ``algo`` and ``total_steps``): the only kind of folder
        ``--force`` empties.
    :param out_entries: a few of the names in ``out`` (for the message that refuses it).
    """

    out: Path
    out_nonempty: bool
    resume: Path | None = None
    resume_is_file: bool = False
    run_dir: Path | None = None
    own_folder: bool = False
    finished: bool = False
    comparison: bool = False
    out_has_model: bool = False
    trained_steps: int | None = None
    resume_inside_out: bool = False
    out_is_run: bool = False
    out_entries: tuple[str, ...] = ()


#: The keys of a run's saved config.yaml that mark a folder as a training run's.
RUN_CONFIG_KEYS = ("algo", "total_steps")


def is_run_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a training run's ``config.yaml`` (a YAML mapping with
    :data:`RUN_CONFIG_KEYS`), which ``train.py`` writes before anything else."""
    import yaml

    path = Path(folder) / "config.yaml"
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and all(key in data for key in RUN_CONFIG_KEYS)


def _entries(folder: Path, n: int = 4) -> tuple[str, ...]:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    return tuple(names[:n]) + (("...",) if len(names) > n else ())


def is_comparison(checkpoint: Path) -> bool:
    """Whether ``checkpoint`` is one of a run's unshielded comparison (``RUN/unshielded/...``)."""
    return run_folder(checkpoint) != Path(checkpoint).resolve().parent.parent


def inspect(
    out: Path, resume: Path | None, trained_steps: Callable[[Path], int | None]
) -> FolderState:
    """Read the state of ``out`` and ``resume`` from the file system.

    :param trained_steps: reads the steps of a saved model (called only when a checkpoint is
        resumed into its own run folder, which holds a ``model.zip``).
    """
    nonempty = out.is_dir() and any(out.iterdir())
    run, entries = (is_run_folder(out), _entries(out)) if nonempty else (False, ())
    if resume is None:
        return FolderState(out, nonempty, out_is_run=run, out_entries=entries)
    run_dir = run_folder(resume)
    own = out.resolve() == run_dir.resolve()
    finished = resume.name == "model.zip"
    comparison = is_comparison(resume)
    has_model = (out / "model.zip").is_file()
    extends = own and has_model and not finished and not comparison  # the only case it matters
    steps = trained_steps(out / "model.zip") if extends else None
    return FolderState(
        out, nonempty, resume, resume.is_file(), run_dir, own, finished, comparison, has_model,
        steps, resume.resolve().is_relative_to(out.resolve()), run, entries,
    )  # fmt: skip


def resume_problem(state: FolderState, total_steps: int, force: bool) -> str | None:
    """Why ``--resume`` cannot go ahead into ``--out`` (``None``: it can, or no resume).

    A finished model or a comparison checkpoint resumes only into its own run; resuming into
    a finished run up to at most the steps it already has would replace its model and metrics
    (``--force`` allows it); the checkpoint must exist.
    """
    if state.resume is None:
        return None
    resume, out = state.resume, state.out
    if not state.own_folder and (state.finished or state.comparison):
        what = (
            "a finished run's model"
            if state.finished
            else "a checkpoint of the unshielded comparison"
        )
        return (
            f"{str(resume)!r} is {what}; it resumes only into its own run folder "
            f"(--out {state.run_dir})"
        )
    if (
        state.own_folder
        and not state.finished
        and not state.comparison
        and state.out_has_model
        and not force
    ):
        done = state.trained_steps
        if done is None or total_steps <= done:  # not an extension of the finished run
            return (
                f"{str(out)!r} holds a finished run of {done} steps; resuming {str(resume)!r} "
                f"to {total_steps} steps would replace its model and metrics: pass --force, a "
                "larger --total-steps, or --out NEW"
            )
    if not state.resume_is_file:
        return f"checkpoint {str(resume)!r} does not exist"
    return None


def overwrite_plan(state: FolderState, force: bool) -> tuple[str | None, bool]:
    """``(why the run must not write into --out, or None; whether to empty it first)``.

    A non-empty folder other than the resumed run's own is overwritten only with ``--force``,
    only if it is a training run's folder (:func:`is_run_folder`: ``--force`` never empties a
    folder of the user's own files), and never when it holds the checkpoint being resumed.
    """
    if state.own_folder or not state.out_nonempty:
        return None, False
    out = state.out
    if not force and not state.out_is_run and not state.resume_inside_out:
        return (
            f"output folder {str(out)!r} holds files that no training run wrote "
            f"({', '.join(state.out_entries)}): choose another --out (--force empties only a "
            "run's folder)"
        ), False
    if not force:
        hint = "pass --force to overwrite" + (
            f", or resume into the run's own folder (--out {state.run_dir})"
            if state.resume is not None
            else " or --resume CHECKPOINT to continue"
        )
        return f"output folder {str(out)!r} exists and is not empty; {hint}", False
    if state.resume is not None and state.resume_inside_out:
        return (
            f"--force would delete {str(out)!r}, which holds the checkpoint to resume; choose "
            "another --out"
        ), False
    if not state.out_is_run:
        held = ", ".join(state.out_entries)
        return (
            f"--force empties only a training run's folder, and {str(out)!r} is not one (it "
            f"has no run's config.yaml; it holds {held}): choose another --out, or empty it "
            "yourself"
        ), False
    return None, True
