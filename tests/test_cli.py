"""The commands as a new user meets them: unusable output folders, abbreviated flags, the
README's own commands on a fresh clone, and the small sweep to try first."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from soft_tube_gym.cli import output_folder, output_folder_problem

ROOT = Path(__file__).resolve().parents[1]
#: the README and the documentation pages, where the commands are shown
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_output_folder_problems_are_found_without_writing(tmp_path: Path) -> None:
    (tmp_path / "model.zip").write_text("not a folder")
    assert output_folder_problem(tmp_path / "new" / "deep") is None
    assert output_folder_problem(tmp_path) is None
    assert "is a file" in output_folder_problem(tmp_path / "model.zip")
    inside = output_folder_problem(tmp_path / "model.zip" / "run")
    assert inside is not None and "model.zip" in inside and "not a folder" in inside
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # nothing left behind
    if Path("/proc/self").is_dir():  # Linux: no folder can be made in /proc, even by root
        assert "no folder can be made in '/proc'" in output_folder_problem(Path("/proc/nope/run"))
    with pytest.raises(Exception, match="is a file"):
        output_folder(str(tmp_path / "model.zip"))


def test_the_current_folder_and_home_are_never_an_output_folder(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    for text in ("", " ", ".", str(tmp_path), str(tmp_path.parent), "/", str(Path.home())):
        assert output_folder_problem(text) is not None, text
        with pytest.raises(Exception, match="folder"):
            output_folder(text)
    assert output_folder_problem("results/run") is None


def test_train_force_keeps_a_folder_of_the_users_own_files(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    """Found by a new user: ``--out . --force`` deleted the current folder's files, then
    crashed. Refused now in one line, exit 2, every file kept, for ``.`` and for a folder of
    the user's own."""
    from agents.training.run import main

    (tmp_path / "precious.txt").write_text("a thesis")
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path)):
        assert main(["--out", out, "--force", "--total-steps", "64"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "current folder" in err, err
    inner = tmp_path / "sub"
    (inner / "notes.md").write_text("notes")
    assert main(["--out", str(inner), "--force", "--total-steps", "64", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not one" in err and "notes.md" in err, err
    assert (tmp_path / "precious.txt").read_text() == "a thesis"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious.txt", "sub"]
    assert [p.name for p in inner.iterdir()] == ["notes.md"]


@pytest.mark.parametrize("where", ["file", "proc"])
def test_train_refuses_an_unusable_out_in_one_line(where: str, tmp_path: Path, capsys) -> None:
    """Was a traceback and exit 1 (found by a new user): now one line and exit 2, before any
    work and with nothing written."""
    from agents.training.run import main

    if where == "proc" and not Path("/proc/self").is_dir():
        pytest.skip("no /proc on this system")
    (tmp_path / "model.zip").write_text("a finished run's model")
    out = tmp_path / "model.zip" / "run" if where == "file" else Path("/proc/nope/run")
    assert main(["--out", str(out), "--total-steps", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("train.py: error: --out: "), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


def test_an_abbreviated_flag_is_refused(tmp_path: Path, capsys) -> None:
    """``--total-step`` was taken for ``--total-steps`` (argparse's abbreviations)."""
    from agents.training.run import main

    with pytest.raises(SystemExit) as e:
        main(["--total-step", "10", "--out", str(tmp_path / "run")])
    assert e.value.code == 2
    assert "unrecognized arguments: --total-step" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def _parser_calls() -> list[tuple[str, int, ast.Call]]:
    calls = []
    for package in ("agents", "bench", "shields", "soft_tube_gym"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "ArgumentParser"
                ):
                    calls.append((str(path.relative_to(ROOT)), node.lineno, node))
    return calls


def test_every_command_refuses_abbreviations() -> None:
    calls = _parser_calls()
    assert len(calls) >= 15  # the walk found the project's commands
    loose = [
        f"{path}:{line}"
        for path, line, call in calls
        if not any(
            k.arg == "allow_abbrev" and isinstance(k.value, ast.Constant) and k.value.value is False
            for k in call.keywords
        )
    ]
    assert not loose, f"argparse parsers without allow_abbrev=False: {loose}"


def _readme_outputs() -> list[tuple[str, str, bool]]:
    """``(flag, path, has --force)`` for every output flag in the pages' bash blocks."""
    text = "\n".join(page.read_text() for page in PAGES)
    found = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for cmd in block.replace("\\\n", " ").splitlines():
            for flag in ("--out", "--log-folder", "-f", "-tb"):
                for m in re.finditer(rf"(?<!\S){re.escape(flag)}\s+(\S+)", cmd):
                    found.append((flag, m.group(1), "--force" in cmd))
    return found


def test_the_readme_commands_write_where_a_fresh_clone_has_nothing() -> None:
    """The README's video command wrote into ``docs/videos``, which the repository holds, and so
    failed on a fresh clone; rl-zoo3's left an untracked ``logs/``. Every folder a README
    command writes is ignored by git (``results/``), or the command says ``--force``."""
    outputs = _readme_outputs()
    assert len(outputs) >= 10 and any(f == "-f" for f, _, _ in outputs)
    paths = [p for _, p, force in outputs if not force]
    ignored = subprocess.run(
        ["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True
    ).stdout.split()
    assert sorted(set(paths) - set(ignored)) == []


def test_the_small_sweep_is_small_and_valid() -> None:
    from agents.training.sweep import load_sweep, trials

    small = load_sweep(ROOT / "sweeps" / "smoke.yml")
    points = trials(small)
    assert len(points) == 2 and {p["shield"] for p in points} == {True, False}
    assert small["trial"]["total_steps"] <= 5000
    assert len(trials(load_sweep(ROOT / "sweeps" / "example.yml"))) == 12


def test_the_readme_names_no_unnamed_machine() -> None:
    """ "this 2-core machine" named no machine a reader has: the times say which they ran on."""
    text = "\n".join(page.read_text() for page in PAGES)
    assert "this 2-core machine" not in text and "this machine" not in text
    assert re.search(r"on a 2-core \S+ machine \(Python 3\.\d+\.\d+\)", text)


def test_videos_refuses_an_unusable_out_at_parse_time(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    done = subprocess.run(
        [sys.executable, "-m", "agents.evaluation.videos", "--out", str(tmp_path / "f" / "v")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    assert "argument --out: " in done.stderr and "not a folder" in done.stderr
    assert "Traceback" not in done.stderr


def test_every_module_the_pages_tell_you_to_run_exists() -> None:
    """After agents/ was grouped, the pages named commands whose modules had moved: every
    ``python -m MODULE`` in a bash block, and every "today" spelling of a recorded command,
    names a module that exists."""
    import importlib.util

    text = "\n".join(page.read_text() for page in PAGES)
    shown = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        shown += re.findall(r"python -m ([\w.]+)", block)
    shown += re.findall(r"today `python -m ([\w.]+)", text)
    assert len(shown) >= 20 and any("agents.evaluation" in m for m in shown)
    for module in sorted(set(shown)):
        if module.split(".")[0] in ("rl_zoo3", "sphinx", "pytest", "pip"):
            continue
        assert importlib.util.find_spec(module) is not None, module
