"""soft_tube_gym.results: the one way a command records a result (command, commit, JSON)."""

from __future__ import annotations

import ast
import json
import subprocess
from pathlib import Path

import pytest

from soft_tube_gym.results import (
    TREE,
    ResultRecord,
    atomic_write,
    command_line,
    git_commit,
    in_tree,
    write_json,
)

ROOT = Path(__file__).resolve().parents[1]


def test_a_record_names_the_command_and_the_commit_first(tmp_path: Path) -> None:
    record = ResultRecord.start("python -m bench.soak", ["--json", "x.json"])
    assert record.command == "python -m bench.soak --json x.json"
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    assert record.commit.split("+")[0] == head  # the checkout's commit (+dirty if edited)
    path = record.write(tmp_path / "deep" / "r.json", {"rows": {"a": 1.5}}, with_machine=True)
    doc = json.loads(path.read_text())
    assert list(doc)[:3] == ["command", "commit", "machine"] and doc["rows"] == {"a": 1.5}
    assert doc["machine"]["cores"] >= 1
    with pytest.raises(ValueError, match=r"\['commit'\]"):
        record.document({"commit": "mine"})
    assert command_line("python -m bench", []) == "python -m bench"  # [] is no arguments


def test_a_path_inside_the_tree_is_recorded_relative_to_it(tmp_path: Path) -> None:
    """A command run from a checkout elsewhere (a worktree in a temporary folder) records
    its paths inside that tree as any clone would run them; other arguments are kept."""
    tree = tmp_path / "wt"
    (tree / "docs" / "results").mkdir(parents=True)
    out = tree / "docs" / "results" / "b.json"
    assert in_tree(str(out), tree) == "docs/results/b.json"
    assert in_tree(f"--json={out}", tree) == "--json=docs/results/b.json"
    for kept in ("docs/results/b.json", str(tmp_path / "elsewhere.json"), "--agents", "0.1"):
        assert in_tree(kept, tree) == kept
    inside = TREE / "docs" / "results" / "benchmark.json"
    line = command_line("python -m agents.evaluation.benchmark", ["--json", str(inside)])
    assert line == "python -m agents.evaluation.benchmark --json docs/results/benchmark.json"


def test_only_code_changes_make_a_tree_dirty(tmp_path: Path) -> None:
    """A command that runs after another has rewritten docs/results or docs/figures still
    records a clean commit; a change to any other tracked file is ``+dirty``."""

    def git(*args: str) -> None:
        subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args],
                       cwd=tmp_path, check=True, capture_output=True)  # fmt: skip

    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "figures").mkdir()
    (tmp_path / "pkg").mkdir()
    for name in ("docs/results/r.json", "docs/figures/f.png", "pkg/code.py", "docs/page.md"):
        (tmp_path / name).write_text("0")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "start")
    clean = git_commit(tmp_path / "pkg")
    assert clean != "unknown" and not clean.endswith("+dirty")
    (tmp_path / "docs/results/r.json").write_text("1")
    (tmp_path / "docs/figures/f.png").write_text("1")
    assert git_commit(tmp_path / "pkg") == clean
    (tmp_path / "docs/page.md").write_text("1")
    assert git_commit(tmp_path / "pkg") == clean + "+dirty"


def test_outside_a_checkout_the_commit_is_unknown(tmp_path: Path) -> None:
    assert git_commit(tmp_path) == "unknown"


def test_a_failed_write_leaves_the_earlier_result_whole(tmp_path: Path) -> None:
    path = write_json(tmp_path / "r.json", {"n": 1})
    with pytest.raises(TypeError):
        write_json(path, {"n": object()})  # not JSON: fails half-way through
    assert json.loads(path.read_text()) == {"n": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary file left


def test_atomic_write_serves_savers_that_append_their_suffix(tmp_path: Path) -> None:
    """The checkpoints' writes go through the same helper: a saver that appends ``.pkl`` to a
    name without it (SB3's ``save_replay_buffer``) still lands on the path, and an interrupt
    during a write leaves the earlier file and no temporary one."""

    def sb3_like(path: Path) -> None:
        path = Path(path)
        if path.suffix != ".pkl":
            path = path.with_name(path.name + ".pkl")
        path.write_bytes(b"new")

    target = tmp_path / "step.buffer.pkl"
    target.write_bytes(b"old")

    def interrupted(tmp: Path) -> None:
        tmp.write_bytes(b"ha")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, interrupted)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == [target.name]
    atomic_write(target, sb3_like)
    assert target.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == [target.name]


def test_no_command_assembles_its_own_provenance() -> None:
    """The commands that record results (bench, experiments, compare_shields, the paper's,
    treloar, ...) all go through ResultRecord: nothing else reads the commit or writes a
    ``"command"`` key."""
    offenders = []
    for package in ("agents", "bench", "shields", "soft_tube_gym"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path == ROOT / "soft_tube_gym" / "results.py":
                continue
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Dict) and any(
                    isinstance(k, ast.Constant) and k.value in ("command", "commit")
                    for k in node.keys
                ):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
                if isinstance(node, ast.Constant) and node.value == "rev-parse":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} (git)")
    assert not offenders, offenders
    users = [
        p
        for p in (ROOT / "agents").rglob("*.py")
        if "ResultRecord" in p.read_text() or "write_json" in p.read_text()
    ]
    assert len(users) >= 4  # experiments, compare_shields, nmpc, diagnose
