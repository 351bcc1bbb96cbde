"""Figures of the paper's study: safe set, the four-panel run, trajectory over the safe set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from shields.shield import ShieldedRun
from soft_tube_gym.physics.materials import StrainEnergy

#: The margin's definition, on every axis that shows it.
H_LABEL = r"margin $h = W_{safe} - W$"
LAM_T_RANGE = (0.6, 2.6)
LAM_Z_RANGE = (0.6, 1.6)


def _safe_set_axes(ax: Axes, material: StrainEnergy, w_safe: float) -> None:
    lt, lz = np.meshgrid(np.linspace(*LAM_T_RANGE, 400), np.linspace(*LAM_Z_RANGE, 300))
    ratio = material.energy(lt, lz) / w_safe
    ax.contourf(lt, lz, np.where(ratio <= 1, 1.0, np.nan), levels=[0.5, 1.5], colors=["#cfe8cf"])
    ax.contourf(lt, lz, np.where(ratio > 1, 1.0, np.nan), levels=[0.5, 1.5], colors=["#f4cccc"])
    cs = ax.contour(lt, lz, ratio, levels=[0.25, 0.5, 0.75], colors="0.6", linewidths=0.6)
    ax.clabel(cs, fmt=lambda v: f"W/W_safe = {v:g}", fontsize=7)
    ax.contour(lt, lz, ratio, levels=[1.0], colors="k", linewidths=1.6)
    ax.plot([], [], "k-", label=r"boundary $W = W_{safe}$")
    ax.set_xlabel(r"$\lambda_\theta$ (circumferential stretch)")
    ax.set_ylabel(r"$\lambda_z$ (axial stretch)")
    ax.text(1.2, 1.3, "safe\n$W \\leq W_{safe}$", ha="center", va="center", fontsize=9)
    ax.text(2.35, 1.45, "unsafe\n$W > W_{safe}$", ha="center", va="center", fontsize=9)


def _legend_below(fig: Figure, ax: Axes) -> None:
    """The legend under the axes, where it covers no data."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))


def plot_safe_set(path: Path, material: StrainEnergy, w_safe: float) -> None:
    """The safe set ``W(lam_t, lam_z) <= W_safe`` and its boundary."""
    fig = Figure(figsize=(5.5, 4.2))
    ax = fig.subplots()
    _safe_set_axes(ax, material, w_safe)
    ax.set_title(f"Material-safe set, $W_{{safe}}$ = {w_safe / 1000:g} kJ/m$^3$")
    _legend_below(fig, ax)
    fig.savefig(path, dpi=130)


def plot_run(path: Path, t: np.ndarray, run: ShieldedRun, title: str) -> None:
    """Four panels: stretches, stretch rates, nominal vs safe pressure, ``h`` with barrier."""
    fig = Figure(figsize=(8, 8.5))
    axs = fig.subplots(4, 1, sharex=True)
    s = run.states[:-1]
    axs[0].plot(t, s[:, 0], label=r"$\lambda_\theta$")
    axs[0].plot(t, s[:, 1], label=r"$\lambda_z$")
    axs[0].set_ylabel("stretch (-)")
    axs[1].plot(t, s[:, 2], label=r"$\dot\lambda_\theta$")
    axs[1].plot(t, s[:, 3], label=r"$\dot\lambda_z$")
    axs[1].set_ylabel("stretch rate (1/s)")
    axs[2].plot(t, run.u_nom / 1000, "--", color="0.4", label=r"$u^{nom}$")
    axs[2].plot(t, run.u_safe / 1000, color="C3", label=r"$u^{safe}$")
    axs[2].set_ylabel("pressure (kPa)")
    axs[3].plot(t, run.h[:-1] / 1000, color="C2", label="h")
    axs[3].axhline(0.0, color="k", ls="--", lw=1, label="barrier h = 0")
    axs[3].set_ylabel(f"{H_LABEL}\n(kJ/m$^3$)")
    axs[3].set_xlabel("time (s)")
    for ax in axs:  # right of the axes: a legend never covers a curve
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        ax.grid(alpha=0.3)
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_trajectory(
    path: Path, material: StrainEnergy, w_safe: float, runs: dict[str, ShieldedRun]
) -> None:
    """Trajectories over the safe set; circle marks the start, star the end."""
    fig = Figure(figsize=(5.5, 4.2))
    ax = fig.subplots()
    _safe_set_axes(ax, material, w_safe)
    for i, (label, run) in enumerate(runs.items()):
        s = run.states
        ax.plot(s[:, 0], s[:, 1], color=f"C{i}", lw=1.4, label=label)
        ax.plot(s[0, 0], s[0, 1], "o", color=f"C{i}", ms=7, mec="k")
        ax.plot(s[-1, 0], s[-1, 1], "*", color=f"C{i}", ms=12, mec="k")
    ax.set_title("Trajectory over the safe set (o start, * end)")
    _legend_below(fig, ax)
    fig.savefig(path, dpi=130)


def plot_form_comparison(path: Path, t: np.ndarray, runs: dict[str, ShieldedRun]) -> None:
    """``h`` near the boundary under each form: the paper's literal one leaves the safe set."""
    fig = Figure(figsize=(10, 4.6))
    axs = fig.subplots(1, 2)
    for i, (label, run) in enumerate(runs.items()):
        axs[0].plot(
            t, run.h[:-1], color=f"C{i}", label=f"{label} (min h = {run.h.min():.3g} J/m$^3$)"
        )
        axs[1].plot(t, run.u_safe / 1000, color=f"C{i}", label=label)
    axs[0].axhline(0.0, color="k", ls="--", lw=1)
    axs[0].set_ylim(-1.5 * max(1.0, -min(r.h.min() for r in runs.values())), 300)
    axs[0].set_ylabel(f"{H_LABEL} (J/m$^3$),\nzoom on the barrier")
    axs[1].set_ylabel(r"applied pressure $u^{safe}$ (kPa)")
    for ax in axs:
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    axs[0].set_title("The paper's printed constraint lets h < 0")
    axs[1].set_title("The pressure each form applies")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
