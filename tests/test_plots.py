"""Plots: the modules never switch matplotlib's backend, and still write figures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_plot_modules_do_not_switch_the_matplotlib_backend() -> None:
    """They used to call matplotlib.use("Agg") at import, which broke render_mode="human"
    when imported first."""
    code = (
        "import matplotlib\n"
        "matplotlib.use('svg')\n"
        "import shields.plots, agents.evaluation.plots\n"
        "print(matplotlib.get_backend())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={}
    )
    assert out.stdout.strip() == "svg"


def test_plots_still_write_figures(tmp_path: Path) -> None:
    from shields import plots
    from soft_tube_gym.physics import TubeParams

    plots.plot_safe_set(tmp_path / "s.png", TubeParams().material, 7900.0)
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
