"""Figures of a training run: learning curves, cumulative violations, one evaluation episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from agents.callbacks import TrainingHistory
from agents.evaluate import EpisodeTrace


def _smooth(y: list[float], k: int = 10) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.size < k:
        return y
    return np.convolve(y, np.ones(k) / k, mode="valid")


def plot_learning(path: Path, runs: dict[str, TrainingHistory]) -> None:
    """Episode return and episode tracking RMSE against training steps."""
    fig = Figure(figsize=(10, 3.8))
    axs = fig.subplots(1, 2)
    for label, h in runs.items():
        if not h.episode_returns:
            continue
        x = np.asarray(h.episode_end_steps)
        k = min(10, len(x))
        axs[0].plot(x[k - 1 :], _smooth(h.episode_returns, k), label=label)
        axs[1].plot(x[k - 1 :], _smooth(h.episode_rmse, k), label=label)
    axs[0].set_ylabel("episode return (smoothed)")
    axs[1].set_ylabel(r"episode RMSE of $\lambda_\theta$ (smoothed)")
    for ax in axs:
        ax.set_xlabel("training steps (control steps)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no episode finished yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_violations(path: Path, runs: dict[str, TrainingHistory]) -> None:
    """Cumulative physics steps with ``h < 0`` over training, per run."""
    fig = Figure(figsize=(6, 3.8))
    ax = fig.subplots()
    for label, h in runs.items():
        ax.plot(h.log_steps, h.cumulative_unsafe_physics_steps, label=label)
    ax.set_xlabel("training steps (control steps)")
    ax.set_ylabel("cumulative physics steps with h < 0")
    ax.set_title("Safety violations during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_episode(path: Path, trace: EpisodeTrace, title: str) -> None:
    """Target and ``lam_t``; nominal and safe pressure; ``h`` with the barrier."""
    fig = Figure(figsize=(7, 7))
    axs = fig.subplots(3, 1, sharex=True)
    t = np.asarray(trace.t)
    axs[0].step(t, trace.target, "k--", where="post", lw=1, label=r"target $\lambda_\theta^*$")
    axs[0].plot(t, trace.lam_t, "C0", label=r"$\lambda_\theta$")
    axs[0].set_ylabel("stretch (-)")
    axs[1].plot(t, np.asarray(trace.u_nom) / 1000, "--", color="0.4", label=r"$u^{nom}$ (policy)")
    axs[1].plot(t, np.asarray(trace.u_safe) / 1000, "C3", label=r"$u^{safe}$ (applied, mean)")
    axs[1].set_ylabel("pressure (kPa)")
    axs[2].plot(t, np.asarray(trace.h) / 1000, "C2", label="h(s)")
    axs[2].axhline(0, color="k", ls="--", lw=1, label="barrier")
    axs[2].set_ylabel(r"h (kJ/m$^3$)")
    axs[2].set_xlabel("time (s)")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
