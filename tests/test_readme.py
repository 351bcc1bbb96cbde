"""The README's and the documentation pages' Python examples run and print what they say, and
their measured numbers are those of the result files."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the README and the documentation pages (bench.readme renders the blocks of all of them)
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
# a ```python block, optionally followed by a ```text block with its expected output
BLOCK = re.compile(r"```python\n(.*?)```(?:\n\n(?:(?!```).)*?```text\n(.*?)```)?", re.S)


def _blocks() -> list[tuple[str, str | None]]:
    return [(m.group(1), m.group(2)) for page in PAGES for m in BLOCK.finditer(page.read_text())]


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


GENERATED = re.compile(r"<!-- generated: [\w-]+ -->.*?<!-- /generated -->", re.S)


def test_readme_numbers_are_those_of_the_result_files() -> None:
    """Every measured number in the README and the pages is rendered from docs/results by
    bench.readme, each block on one page; hand-edited or stale numbers fail here (fix: rerun the
    command named beside them, then ``python -m bench.readme``)."""
    from bench import readme

    assert readme.pages() == PAGES and len(PAGES) >= 10
    texts = {page: page.read_text() for page in PAGES}
    where = readme.block_pages(texts)
    assert set(where) == set(readme.BLOCKS)
    assert {page: readme.stale_blocks(text) for page, text in texts.items() if
            readme.stale_blocks(text)} == {}  # fmt: skip
    # and the check can fail: one changed digit inside a block is caught
    text = texts[where["agents"]]
    i = text.index("<!-- generated: agents -->")
    j = text.index("0.", i)
    changed = text[:j] + ("1" if text[j] != "1" else "2") + text[j + 1 :]
    assert readme.stale_blocks(changed) == ["agents"]
    with pytest.raises(KeyError, match="more than one page"):
        readme.block_pages({**texts, ROOT / "copy.md": texts[where["agents"]]})


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_measured_number_outside_the_generated_blocks(page: Path) -> None:
    """Outside the generated blocks and code, the pages state only definitions and settings;
    the few computed numbers are checked against the code below."""
    text = GENERATED.sub("", page.read_text())
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    found = set(re.findall(r"(?<![\w.])\d+\.\d{2,}|\d{1,3},\d{3}", text))
    # versions (torch 2.13, gymnasium 0.28, Python 3.11), the paper's arXiv id, and settings:
    # the largest safely reachable stretch (checked below), a stretch limit, W_safe in J/m^3,
    # the paper's radii (mm), Ecoflex's specific gravity, the control period and horizons (s), the
    # unknown plant's measurement noise and wall-thickness spread (checked below)
    allowed = {"2.13", "0.28", "3.11", "2509.23623", "1.05", "7,900", "1.705", "10.21", "14.43",
               "1.07", "0.01", "0.05", "0.005", "0.15"}  # fmt: skip
    assert found <= allowed, sorted(found - allowed)


def test_computed_numbers_in_the_readme_match_the_code() -> None:
    import yaml

    from agents.controllers.baselines import StaticInverse
    from soft_tube_gym.physics.params import TubeParams

    text = "\n".join(page.read_text() for page in PAGES)
    lam = StaticInverse.build(TubeParams()).max_safe_stretch(7900.0)
    assert f"safe set is **{lam:.3f}**" in text and f"min(lam_t*, {lam:.3f})" in text
    gains = yaml.safe_load((README.parent / "agents" / "controllers" / "pid_gains.yml").read_text())
    assert f"`kp` =\n  {gains['kp'] / 1e3:.0f} kPa per unit stretch" in text
    from agents.evaluation.evaluate import SETTLE_S
    from agents.training.residual import DEFAULT_SCALE
    from soft_tube_gym.envs.config import SoftTubeConfig

    lo, hi = SoftTubeConfig().pressure_range_pa
    bound = DEFAULT_SCALE * (hi - lo) / 2
    assert f"(default: a\n  twentieth of the range's half-width, {bound:.0f} Pa)" in text
    assert DEFAULT_SCALE == 1 / 20 and f"at most {bound:.0f} Pa" in text
    assert f"target change: {SETTLE_S:g} s, two of the tube's time" in text
    from soft_tube_gym.tasks import TASKS

    noise = TASKS["SoftTubeUnknownPlant-v0"].kwargs["obs_noise_std"]
    assert f"one control step late with noise {noise:g}" in text
    spread = TASKS["SoftTubeUnknownPlant-v0"].kwargs["randomize"]["thickness"]
    assert f'"thickness": {spread:g}}}' in text and f"+-{spread:.0%}".replace("%", " %") in text


def test_result_files_are_not_ignored_by_git() -> None:
    """``results/`` in .gitignore used to match docs/results too: the README cited files that
    were never committed."""
    import shutil

    if shutil.which("git") is None or not (README.parent / ".git").exists():
        pytest.skip("not a git checkout")
    files = sorted((README.parent / "docs" / "results").glob("*.json"))
    assert files
    out = subprocess.run(
        ["git", "check-ignore", *map(str, files)], capture_output=True, text=True, cwd=README.parent
    )
    assert out.stdout == "", f"ignored by git: {out.stdout}"
