"""agents.training.folder_rules: where a run may write, tested directly (the whole-run tests of
tests/test_agents.py check the same rules through train.py, in the long step)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.training.folder_rules import (
    FolderState,
    inspect,
    is_run_folder,
    overwrite_plan,
    resume_problem,
)


def _run(tmp: Path, name: str = "run", model: bool = True) -> Path:
    """A run folder as train.py leaves it: config, a checkpoint, and the final model."""
    run = tmp / name
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("algo: ppo\ntotal_steps: 2048\n")
    (run / "checkpoints" / "step_2048.zip").write_text("checkpoint")
    (run / "unshielded" / "checkpoints").mkdir(parents=True)
    (run / "unshielded" / "checkpoints" / "step_2048.zip").write_text("checkpoint")
    if model:
        (run / "model.zip").write_text("model")
    return run


def test_a_new_run_writes_a_new_or_empty_folder_and_overwrites_only_with_force(
    tmp_path: Path,
) -> None:
    fresh = inspect(tmp_path / "new", None, lambda z: None)
    assert fresh == FolderState(tmp_path / "new", False)
    assert resume_problem(fresh, 100, False) is None
    assert overwrite_plan(fresh, False) == (None, False)
    run = _run(tmp_path)
    taken = inspect(run, None, lambda z: pytest.fail("no model is read for a new run"))
    problem, clear = overwrite_plan(taken, force=False)
    assert "exists and is not empty; pass --force to overwrite" in problem and not clear
    assert "--resume CHECKPOINT" in problem
    assert overwrite_plan(taken, force=True) == (None, True)


def test_a_checkpoint_resumes_into_its_own_run_or_a_new_folder(tmp_path: Path) -> None:
    run = _run(tmp_path, model=False)
    ckpt = run / "checkpoints" / "step_2048.zip"
    own = inspect(run, ckpt, lambda z: pytest.fail("no model.zip in the run"))
    assert own.own_folder and own.run_dir == run.resolve() and own.resume_inside_out
    assert resume_problem(own, 4096, False) is None
    assert overwrite_plan(own, False) == (None, False)  # its own folder is never emptied
    elsewhere = inspect(tmp_path / "other", ckpt, lambda z: None)
    assert not elsewhere.own_folder and resume_problem(elsewhere, 4096, False) is None
    assert overwrite_plan(elsewhere, False) == (None, False)
    missing = inspect(run, run / "checkpoints" / "step_9.zip", lambda z: None)
    assert "does not exist" in resume_problem(missing, 4096, False)


def test_force_never_deletes_the_checkpoint_it_resumes(tmp_path: Path) -> None:
    run = _run(tmp_path, model=False)
    inner = run / "unshielded"  # a non-empty folder that holds the checkpoint
    state = inspect(inner, run / "unshielded" / "checkpoints" / "step_2048.zip", lambda z: None)
    assert state.comparison and state.run_dir == run.resolve()
    # a comparison checkpoint resumes only into its own run
    assert "resumes only into its own run folder" in resume_problem(state, 4096, True)
    other = inspect(run / "checkpoints", run / "checkpoints" / "step_2048.zip", lambda z: None)
    assert other.out_nonempty and other.resume_inside_out and not other.own_folder
    problem, clear = overwrite_plan(other, force=True)
    assert "--force would delete" in problem and not clear
    problem, _ = overwrite_plan(other, force=False)
    assert f"resume into the run's own folder (--out {run.resolve()})" in problem


@pytest.mark.parametrize(
    ("done", "total", "force", "refused"),
    [
        (2048, 2048, False, True),  # no longer than the finished run: would replace it
        (4096, 2048, False, True),
        (None, 8192, False, True),  # an unreadable final model: never replaced silently
        (2048, 4096, False, False),  # training the finished run longer
        (4096, 2048, True, False),  # --force allows it
    ],
)
def test_an_earlier_checkpoint_never_silently_replaces_a_finished_run(
    tmp_path: Path, done: int | None, total: int, force: bool, refused: bool
) -> None:
    run = _run(tmp_path)
    read: list[Path] = []

    def steps(z: Path) -> int | None:
        read.append(z)
        return done

    state = inspect(run, run / "checkpoints" / "step_2048.zip", steps)
    assert read == [run / "model.zip"] and state.trained_steps == done
    problem = resume_problem(state, total, force)
    assert (problem is not None) == refused
    if refused:
        assert f"holds a finished run of {done} steps" in problem and "--force" in problem


def test_a_finished_model_resumes_only_into_its_own_run(tmp_path: Path) -> None:
    run = _run(tmp_path)
    model = run / "model.zip"
    own = inspect(
        run, model, lambda z: pytest.fail("a finished model evaluates, it trains no more")
    )
    assert own.finished and resume_problem(own, 100, False) is None
    away = inspect(tmp_path / "elsewhere", model, lambda z: None)
    problem = resume_problem(away, 100, False)
    assert "is a finished run's model; it resumes only into its own run folder" in problem


def test_force_empties_only_a_training_runs_folder(tmp_path: Path) -> None:
    """A new user's ``--out . --force`` (or any folder of their own files) was emptied without a
    word: --force now clears only a folder holding a run's config.yaml."""
    mine = tmp_path / "mine"
    (mine / "sub").mkdir(parents=True)
    (mine / "precious.txt").write_text("a thesis")
    state = inspect(mine, None, lambda z: None)
    assert state.out_nonempty and not state.out_is_run
    problem, clear = overwrite_plan(state, force=False)
    assert not clear and "holds files that no training run wrote" in problem
    assert "--force" in problem and "pass --force" not in problem
    problem, clear = overwrite_plan(state, force=True)
    assert not clear and "empties only a training run's folder" in problem
    assert "precious.txt, sub/" in problem
    (mine / "config.yaml").write_text("learning_rate: 0.1\n")  # someone else's config
    assert not is_run_folder(mine) and overwrite_plan(inspect(mine, None, lambda z: None), True)[0]
    (mine / "config.yaml").write_text("{not: yaml")
    assert not is_run_folder(mine)
    assert (mine / "precious.txt").read_text() == "a thesis"  # the rules never delete
    assert is_run_folder(_run(tmp_path)) and not is_run_folder(tmp_path / "absent")
