"""The README's Python examples run, and print what the README says they print."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
# a ```python block, optionally followed by a ```text block with its expected output
BLOCK = re.compile(r"```python\n(.*?)```(?:\n\n(?:(?!```).)*?```text\n(.*?)```)?", re.S)


def _blocks() -> list[tuple[str, str | None]]:
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(README.read_text())]


def test_the_readme_has_python_examples_with_their_output() -> None:
    blocks = _blocks()
    assert len(blocks) >= 1 and blocks[0][1] is not None


@pytest.mark.parametrize("index", range(len(_blocks())))
def test_readme_python_block_runs_and_prints_what_it_claims(index: int) -> None:
    code, expected = _blocks()[index]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=README.parent
    )
    assert out.returncode == 0, out.stderr[-2000:]
    if expected is not None:
        assert out.stdout.strip().splitlines() == expected.strip().splitlines()
