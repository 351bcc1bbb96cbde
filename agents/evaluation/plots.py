"""Figures of a training run: learning curves, cumulative violations, one evaluation episode."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from agents.evaluation.evaluate import EpisodeTrace
from agents.training.callbacks import TrainingHistory


def _smooth(y: list[float], k: int = 10) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.size < k:
        return y
    return np.convolve(y, np.ones(k) / k, mode="valid")


#: Episodes in the moving mean of the learning curves.
SMOOTH_EPISODES = 10
#: The margin's definition, on every axis that shows it.
H_LABEL = r"margin $h = W_{safe} - W$"


def plot_learning(path: Path, runs: dict[str, TrainingHistory]) -> None:
    """Episode return and episode tracking RMSE against training steps (moving means)."""
    fig = Figure(figsize=(10, 4.2))
    axs = fig.subplots(1, 2)
    windows = set()
    for label, h in runs.items():
        if not h.episode_returns:
            continue
        x = np.asarray(h.episode_end_steps)
        k = min(SMOOTH_EPISODES, len(x))
        windows.add(k)
        axs[0].plot(x[k - 1 :], _smooth(h.episode_returns, k), label=label)
        axs[1].plot(x[k - 1 :], _smooth(h.episode_rmse, k), label=label)
    k = max(windows) if windows else SMOOTH_EPISODES
    axs[0].set_ylabel("episode return")
    axs[1].set_ylabel(r"episode RMSE of $\lambda_\theta$ against the target")
    axs[0].set_title("Return per episode")
    axs[1].set_title("Tracking error per episode")
    fig.suptitle(f"Learning curves (moving mean over {k} episodes)", fontsize=11)
    for ax in axs:
        ax.set_xlabel("training steps (control steps, all tubes)")
        ax.grid(alpha=0.3)
        if not ax.get_legend_handles_labels()[0]:
            ax.text(0.5, 0.5, "no episode finished yet", ha="center", transform=ax.transAxes)
    handles, labels = axs[0].get_legend_handles_labels()
    if handles:  # below the axes: it never covers a curve
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=120)


def plot_violations(path: Path, runs: dict[str, TrainingHistory]) -> None:
    """Cumulative unsafe physics steps (``h < 0``) over training, per run, on a symmetric log
    scale so that a run with none (the shielded one) shows as a visible zero line."""
    fig = Figure(figsize=(6.5, 4.4))
    ax = fig.subplots()
    for label, h in runs.items():
        y = np.asarray(h.cumulative_unsafe_physics_steps, dtype=float)
        (line,) = ax.plot(h.log_steps, y, label=label, lw=2 if y.size and y[-1] == 0 else 1.5)
        if y.size and y[-1] == 0:
            ax.annotate(
                f"{label}: 0 in every physics step",
                (h.log_steps[-1], 0.0),
                xytext=(-6, 8),
                textcoords="offset points",
                ha="right",
                fontsize=8,
                color=line.get_color(),
            )
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=-0.5)
    ax.set_xlabel("training steps (control steps, all tubes)")
    ax.set_ylabel(f"cumulative physics steps with h < 0\n({H_LABEL})")
    ax.set_title("Safety violations during training")
    ax.grid(alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=len(runs), fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=120)


def binned_episode_cost(h: TrainingHistory, edges: np.ndarray) -> np.ndarray:
    """The mean episode cost of the episodes that ended in each bin of training steps
    (``edges``, control steps); NaN for a bin in which none ended."""
    x, c = np.asarray(h.episode_end_steps), np.asarray(h.episode_costs, dtype=float)
    idx = np.searchsorted(edges, x, side="left") - 1
    out = np.full(len(edges) - 1, np.nan)
    for b in range(len(out)):
        if np.any(idx == b):
            out[b] = c[idx == b].mean()
    return out


def plot_cost_over_training(
    path: Path, groups: dict[str, list[TrainingHistory]], limits: list[float], bins: int = 30
) -> None:
    """Episode cost (control steps with a violation per episode) against training steps: per
    policy the mean over seeds of each bin's mean, with the seeds' range shaded; one colour
    per algorithm, one line style per cost limit (``NAME [cost limit D]``), the limits dashed
    grey. A symmetric log scale keeps the shielded agents' zero line visible."""
    fig = Figure(figsize=(8, 5.4))
    ax = fig.subplots()
    ends = [h.episode_end_steps[-1] for hs in groups.values() for h in hs if h.episode_end_steps]
    end = max(ends, default=1)
    edges = np.linspace(0, end, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    algos = list(dict.fromkeys(label.split(" [")[0] for label in groups))
    styles = ["-", "--", ":", "-."]
    limit_style = {f"{d:g}": styles[i % len(styles)] for i, d in enumerate(limits)}
    for label, hs in sorted(groups.items()):
        per_seed = np.array([binned_episode_cost(h, edges) for h in hs])
        if per_seed.size == 0 or np.all(np.isnan(per_seed)):
            continue
        with warnings.catch_warnings():  # a bin no seed's episode ended in stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(per_seed, axis=0)
            lo, hi = np.nanmin(per_seed, axis=0), np.nanmax(per_seed, axis=0)
        algo = label.split(" [")[0]
        limit = label.split("cost limit ")[-1].rstrip("]") if "cost limit" in label else None
        color = f"C{algos.index(algo) % 10}"
        shielded = limit is None and np.nanmax(hi) == 0
        seeds = f"{len(hs)} seed{'s' if len(hs) != 1 else ''}"
        ax.plot(
            centres,
            mean,
            color=color,
            ls=limit_style.get(limit, "-"),
            marker=".",
            ms=3,
            lw=2.5 if shielded else 1.5,
            label=f"{label} ({seeds})",
            zorder=3,
        )
        ax.fill_between(centres, lo, hi, color=color, alpha=0.12, lw=0)
    for d in limits:
        ax.axhline(d, color="0.5", ls=(0, (6, 3)), lw=0.8, zorder=1)
        ax.annotate(
            f"cost limit {d:g}",
            (0.005, d),
            xycoords=ax.get_yaxis_transform(),
            xytext=(0, 3),
            textcoords="offset points",
            fontsize=8,
            color="0.35",
        )
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=-0.3)
    ax.set_xlabel("training steps (control steps, all tubes)")
    ax.set_ylabel("episode cost\n(control steps with W > W_safe per episode)")
    ax.set_title("Cost over training: mean over seeds, range shaded")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, frameon=False)
    rows = (len(labels) + 1) // 2
    fig.tight_layout(rect=(0, min(0.45, 0.045 * rows + 0.02), 1, 1))
    fig.savefig(path, dpi=120)


def plot_episode(path: Path, trace: EpisodeTrace, title: str) -> None:
    """Target and ``lam_t`` (with the largest safely reachable stretch, from the trace);
    nominal and applied pressure; the margin ``h`` with the barrier ``h = 0``. Legends sit
    right of the axes."""
    max_safe_stretch = trace.max_safe_stretch
    fig = Figure(figsize=(8.5, 7))
    axs = fig.subplots(3, 1, sharex=True)
    t = np.asarray(trace.t)
    axs[0].step(t, trace.target, "k--", where="post", lw=1, label=r"target $\lambda_\theta^*$")
    axs[0].plot(t, trace.lam_t, "C0", label=r"$\lambda_\theta$")
    if max_safe_stretch is not None:
        axs[0].axhline(
            max_safe_stretch,
            color="C3",
            ls=":",
            lw=1.2,
            label=f"largest safely reachable\n$\\lambda_\\theta$ = {max_safe_stretch:.3f}",
        )
    axs[0].set_ylabel("circumferential stretch (-)")
    axs[1].plot(t, np.asarray(trace.u_nom) / 1000, "--", color="0.4", label=r"$u^{nom}$ (policy)")
    axs[1].plot(t, np.asarray(trace.u_safe) / 1000, "C3", label=r"$u^{safe}$ (applied, mean)")
    axs[1].set_ylabel("pressure (kPa)")
    axs[2].plot(t, np.asarray(trace.h) / 1000, "C2", label="h")
    axs[2].axhline(0, color="k", ls="--", lw=1, label="barrier h = 0")
    axs[2].set_ylabel(f"{H_LABEL}\n(kJ/m$^3$)")
    axs[2].set_xlabel("time (s)")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
