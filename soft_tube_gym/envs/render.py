"""Rendering: the tube inflating, coloured by ``W / W_safe``, beside the safe-set plot."""

from __future__ import annotations

import numpy as np

from soft_tube_gym.physics.materials import StrainEnergy


class TubeRenderer:
    """Draws frames with matplotlib (Agg for ``rgb_array``; a window for ``human``)."""

    def __init__(self, material: StrainEnergy, w_safe: float, human: bool = False) -> None:
        import matplotlib

        if not human:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        self._plt = plt
        self.material, self.w_safe, self.human = material, w_safe, human
        if human:
            plt.ion()
            self.fig = plt.figure(figsize=(8, 4), dpi=80)
        else:
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(8, 4), dpi=80)
            FigureCanvasAgg(self.fig)
        self.ax_tube, self.ax_set = self.fig.subplots(1, 2)
        lt, lz = np.meshgrid(np.linspace(0.6, 2.6, 200), np.linspace(0.6, 1.6, 150))
        self._grid = (lt, lz, material.energy(lt, lz) / w_safe)
        self.cmap = matplotlib.colormaps["RdYlGn_r"]

    def draw(
        self, state: np.ndarray, target: float, trail: list[tuple[float, float]], t: float
    ) -> np.ndarray:
        lt, lz = float(state[0]), float(state[1])
        ratio = float(self.material.energy(lt, lz) / self.w_safe) if lt > 0 and lz > 0 else 9.9
        ax = self.ax_tube
        ax.clear()
        r_out, r_in, length = 1.0 * lt, 0.7 * lt, 3.0 * lz
        color = self.cmap(min(ratio, 1.2) / 1.2)
        for side in (-1, 1):
            ax.fill_between([0, length], side * r_in, side * r_out, color=color, ec="k")
        ax.axhline(1.0 * target, color="b", ls="--", lw=1, label=r"target $\lambda_\theta^*$")
        ax.axhline(-1.0 * target, color="b", ls="--", lw=1)
        ax.set_xlim(-0.2, 5.2)
        ax.set_ylim(-2.8, 2.8)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:.2f} s   W/W_safe = {ratio:.2f}")
        ax.legend(loc="upper right", fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
        ax = self.ax_set
        ax.clear()
        glt, glz, gr = self._grid
        ax.contourf(glt, glz, gr, levels=[0, 1, 100], colors=["#cfe8cf", "#f4cccc"])
        ax.contour(glt, glz, gr, levels=[1.0], colors="k")
        tr = np.asarray(trail)
        ax.plot(tr[:, 0], tr[:, 1], "C0-", lw=1)
        ax.plot([lt], [lz], "o", color=color, mec="k", ms=8)
        ax.axvline(target, color="b", ls="--", lw=1)
        ax.set_xlabel(r"$\lambda_\theta$")
        ax.set_ylabel(r"$\lambda_z$")
        ax.set_title("state on the safe set")
        self.fig.tight_layout()
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._plt.pause(1e-3)
        return frame

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


def save_gif(frames: list[np.ndarray], path: str, fps: int = 25) -> None:
    """Write ``rgb_array`` frames as an animated GIF (Pillow ships with matplotlib)."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif needs at least one frame, got none")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
