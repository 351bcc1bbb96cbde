"""Rendering: the tube to scale, its state on the safe set, and the pressures the shield sets.

One figure is built once. Its static parts (axes, the undeformed outline, the ``W = W_safe``
boundary, the colour key) are drawn into a cached background. Each frame restores that
background and draws only the parts that move, so a frame costs a few milliseconds instead of
a full matplotlib draw (``python -m bench`` reports ``render_ms``). The axes grow, with one full
redraw, whenever the state would leave them, so the state is always in view, unsafe or not;
they grow geometrically (each widening at least triples the span), so a runaway state costs a
few full redraws, not one a frame.

The drawing is a pure function of a :class:`FrameData` (the environment builds one from its
state; :mod:`agents.evaluation.videos` builds them for the paper's scenario), so frames are
reproducible
and the renderer has no knowledge of the environment or of the shield.

The longitudinal section follows the model's homogeneous kinematics (``docs/model.md``
section 1): the mean radius is ``lam_t R_m``, the wall thickness ``t / (lam_t lam_z)`` (the
radial stretch, by incompressibility) and the length ``lam_z Z``; the enclosed wall volume is
the undeformed one.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from soft_tube_gym.physics.materials import StrainEnergy
from soft_tube_gym.physics.params import TubeGeometry

#: Colour key range of ``W / W_safe`` (the wall saturates at the top colour beyond it).
RATIO_MAX = 1.5
#: matplotlib backends that draw no window.
_NON_INTERACTIVE = ("agg", "pdf", "ps", "svg", "cairo", "pgf", "template")


@dataclass(frozen=True)
class FrameData:
    """What one frame shows.

    :param lam_t: circumferential stretch.
    :param lam_z: axial stretch.
    :param time_s: time since the episode began, s.
    :param target: the target ``lam_t*`` (``None``: no target, e.g. the paper's scenario).
    :param pressure_applied_pa: the pressure applied to the tube (mean over the step), Pa.
    :param pressure_nominal_pa: the pressure the policy asked for, Pa.
    :param h_j_m3: the margin ``h = W_safe - W``, J/m^3.
    :param shielded: whether a safety filter sets the applied pressure.
    :param intervening: whether it changed the nominal pressure in this step.
    """

    lam_t: float
    lam_z: float
    time_s: float
    target: float | None
    pressure_applied_pa: float
    pressure_nominal_pa: float
    h_j_m3: float
    shielded: bool = False
    intervening: bool = False


class TubeRenderer:
    """Draws :class:`FrameData` with matplotlib: into an array (``rgb_array``) or a window
    (``human``).

    :param material: the strain-energy model (for the ``W = W_safe`` boundary and the colours).
    :param geometry: the undeformed tube, m.
    :param w_safe: the critical strain energy, J/m^3.
    :param pressure_range_pa: ``(low, high)`` of the pressure gauge, Pa.
    :param human: draw into a window instead of an array.
    :param title: a line above the figure (for example which policy acts).
    :param dpi: pixels per inch of the 8 x 4.5 inch figure (100: 800 x 450 pixels).
    :param show_target: whether the frames have a target (its legend entries).
    """

    def __init__(
        self,
        material: StrainEnergy,
        geometry: TubeGeometry,
        w_safe: float,
        pressure_range_pa: tuple[float, float],
        human: bool = False,
        title: str | None = None,
        dpi: int = 100,
        show_target: bool = True,
    ) -> None:
        import matplotlib

        self.material, self.geometry, self.w_safe, self.human = material, geometry, w_safe, human
        self.pressure_range_kpa = (pressure_range_pa[0] / 1e3, pressure_range_pa[1] / 1e3)
        self.cmap = matplotlib.colormaps["RdYlGn_r"]
        self._norm = matplotlib.colors.Normalize(0.0, RATIO_MAX)
        if human:
            import matplotlib.pyplot as plt

            backend = str(matplotlib.get_backend())
            if backend.lower() in _NON_INTERACTIVE:
                warnings.warn(
                    f"render_mode='human': matplotlib's backend {backend!r} cannot open a "
                    "window, so frames are drawn but not shown (unset MPLBACKEND, or set an "
                    "interactive one such as TkAgg, on a machine with a display)",
                    stacklevel=3,
                )
            self._plt = plt
            plt.ion()
            self.fig = plt.figure(figsize=(8, 4.5), dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(8, 4.5), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self._title = title
        self.show_target = show_target
        self.reset_view()

    def reset_view(self) -> None:
        """Back to the default stretch ranges (a new episode): they widen during an episode
        to keep the state in view, and never narrow within one."""
        ranges = ([0.8, 2.2], [0.8, 1.4])
        if (
            getattr(self, "_lt_range", None) != ranges[0]
            or getattr(self, "_lz_range", None) != ranges[1]
        ):
            self._lt_range, self._lz_range = ranges
            self._build()

    # --- layout (static) -----------------------------------------------------------------------
    def _build(self) -> None:
        from matplotlib.cm import ScalarMappable
        from matplotlib.lines import Line2D
        from matplotlib.patches import Rectangle

        fig = self.fig
        fig.clear()
        g = self.geometry
        rm, t, z = self._mm(g.mean_radius_m), self._mm(g.wall_thickness_m), self._mm(g.length_m)
        self._rm, self._t, self._z = rm, t, z
        top = 0.86 if self._title else 0.9
        if self._title:
            fig.suptitle(self._title, fontsize=10, y=0.985)
        self.ax_tube = fig.add_axes((0.06, 0.16, 0.24, top - 0.16))
        cax = fig.add_axes((0.31, 0.16, 0.012, top - 0.16))
        self.ax_set = fig.add_axes((0.46, 0.16, 0.3, top - 0.16))
        self.ax_p = fig.add_axes((0.86, 0.16, 0.08, top - 0.16))

        # the tube standing on its axis, to scale (mm): radius across, axial position up
        ax = self.ax_tube
        lt_hi, lz_hi = self._lt_range[1], self._lz_range[1]
        r_hi = lt_hi * rm + t / 2
        # equal scale in a box of fixed size (so the layout never jumps): the limits fill it
        box = ax.get_position()
        w_in, h_in = box.width * fig.get_figwidth(), box.height * fig.get_figheight()
        mm_per_in = max(2.16 * r_hi / w_in, 1.06 * z * lz_hi / h_in)
        half = mm_per_in * w_in / 2
        bottom = -0.03 * z * lz_hi
        ax.set_xlim(-half, half)
        ax.set_ylim(bottom, bottom + mm_per_in * h_in)
        ax.set_title("the tube, to scale", fontsize=9)
        ax.set_xlabel("radius (mm)", fontsize=8)
        ax.set_ylabel("axial position (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ri0, ro0 = self._mm(g.inner_radius_m), self._mm(g.outer_radius_m)
        # drawn over the wall each frame (it would hide a background one where they overlap)
        self._outline = [
            ax.add_patch(
                Rectangle((x0, 0), ro0 - ri0, z, fill=False, ls="--", lw=0.8, ec="0.4", zorder=3,
                          animated=True)
            )
            for x0 in (ri0, -ro0)
        ]  # fmt: skip
        ax.axvline(0.0, color="0.7", lw=0.5, zorder=0)
        self._wall: list[Rectangle] = [
            Rectangle((0, 0), 1, 1, ec="none", animated=True, zorder=2) for _ in (0, 1)
        ]
        for patch in self._wall:
            ax.add_patch(patch)
        self._target_lines = [
            ax.add_line(Line2D([], [], color="b", ls=":", lw=1.2, animated=True, zorder=4))
            for _ in (0, 1)
        ]
        self._time_text = ax.text(
            0.03, 0.985, "", transform=ax.transAxes, va="top", fontsize=7, animated=True
        )
        ax.legend(
            handles=[
                Line2D([], [], color="0.4", ls="--", lw=0.8, label="undeformed"),
                *(
                    [Line2D([], [], color="b", ls=":", lw=1.2, label="target radius")]
                    if self.show_target
                    else []
                ),
            ],
            loc="upper center",
            bbox_to_anchor=(0.5, -0.13),
            ncol=2,
            fontsize=6.5,
            frameon=False,
            handlelength=1.5,
            columnspacing=0.8,
        )
        cb = fig.colorbar(ScalarMappable(self._norm, self.cmap), cax=cax)
        cb.set_ticks([0, 0.5, 1.0, 1.5])
        cb.ax.axhline(1.0, color="k", lw=1.2)
        cb.ax.tick_params(labelsize=7)
        cb.set_label("wall colour: $W / W_{safe}$", fontsize=8, labelpad=2)

        # the state on the safe set
        ax = self.ax_set
        lt0, lt1 = self._lt_range
        lz0, lz1 = self._lz_range
        ax.set_xlim(lt0, lt1)
        ax.set_ylim(lz0, lz1)
        glt, glz = np.meshgrid(np.linspace(lt0, lt1, 160), np.linspace(lz0, lz1, 120))
        ratio = self.material.energy(glt, glz) / self.w_safe
        ax.contourf(glt, glz, ratio, levels=[0, 1, np.inf], colors=["#d9eed9", "#f6d5d5"])
        ax.contour(glt, glz, ratio, levels=[1.0], colors="k", linewidths=1.0)
        ax.set_xlabel(r"$\lambda_\theta$ (circumferential stretch)", fontsize=8)
        ax.set_ylabel(r"$\lambda_z$ (axial stretch)", fontsize=8)
        ax.set_title("state on the safe set", fontsize=9)
        ax.tick_params(labelsize=7)
        (self._trail_line,) = ax.plot([], [], "C0-", lw=1.0, animated=True)
        (self._state_dot,) = ax.plot([], [], "o", mec="k", ms=7, animated=True, zorder=5)
        self._target_v = ax.axvline(np.nan, color="b", ls=":", lw=1.2, animated=True)
        ax.legend(
            handles=[
                Line2D([], [], color="k", lw=1.0, label=r"$W = W_{safe}$"),
                Line2D([], [], color="C0", lw=1.0, label="trail"),
                *(
                    [Line2D([], [], color="b", ls=":", lw=1.2, label="target")]
                    if self.show_target
                    else []
                ),
            ],
            loc="lower center",
            bbox_to_anchor=(0.5, 1.06),
            ncol=3,
            fontsize=7,
            frameon=False,
            handlelength=1.5,
        )

        # the pressures and the margin
        ax = self.ax_p
        lo, hi = self.pressure_range_kpa
        ax.set_xlim(-0.6, 1.6)
        ax.set_ylim(lo, hi)
        ax.set_xticks([0, 1], ["nominal", "applied"], fontsize=7, rotation=90)
        ax.set_ylabel("pressure (kPa)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title("shield", fontsize=9)
        self._bars: list[Rectangle] = [
            Rectangle((-0.35, 0), 0.7, 0, fc="0.75", ec="k", animated=True),
            Rectangle((0.65, 0), 0.7, 0, fc="C0", ec="k", animated=True),
        ]
        for patch in self._bars:
            ax.add_patch(patch)
        # per-frame text is short and plain: glyphs are the costliest part of a frame
        self.fig.text(0.66, 0.025, "margin h = W_safe - W (J/m³):", ha="right", fontsize=8)
        self._h_text = self.fig.text(0.665, 0.025, "", ha="left", fontsize=8, animated=True)
        self._flag = self.fig.text(0.99, 0.025, "", ha="right", fontsize=8, weight="bold",
                                   animated=True)  # fmt: skip
        self._animated = [
            *self._wall,
            *self._outline,
            *self._target_lines,
            self._time_text,
            self._trail_line,
            self._state_dot,
            self._target_v,
            *self._bars,
            self._h_text,
            self._flag,
        ]
        # drawn in z-order, as a full draw would (sorted() is stable: ties keep this order)
        self._animated.sort(key=lambda a: a.get_zorder())
        canvas: Any = self.fig.canvas  # an Agg canvas (or an interactive one built on it)
        canvas.draw()  # the animated artists are left out of the background
        self._background = canvas.copy_from_bbox(self.fig.bbox)

    @staticmethod
    def _mm(metres: float) -> float:
        return metres * 1e3

    def _in_view(self, lam_t: float, lam_z: float, target: float | None) -> bool:
        """Widen the stretch ranges (and return False) if the state or target is outside."""
        ok = True
        for value, rng in ((lam_t, self._lt_range), (lam_z, self._lz_range)):
            if not np.isfinite(value):
                continue
            # widened geometrically: a margin of 30 % of the value, and at least three times
            # the span, so that a state running away costs a few full redraws, not one a frame
            span = rng[1] - rng[0]
            if value < rng[0] + 0.02 * span:
                rng[0], ok = max(min(value / 1.3, rng[1] - 3.0 * span), 1e-3), False
            if value > rng[1] - 0.02 * span:
                rng[1], ok = max(value * 1.3, rng[0] + 3.0 * span), False
        if target is not None and np.isfinite(target) and target > self._lt_range[1]:
            self._lt_range[1], ok = target + 0.1, False
        return ok

    # --- one frame ---------------------------------------------------------------------------
    def draw(self, frame: FrameData, trail: np.ndarray) -> np.ndarray:
        """Draw one frame; returns it as an ``(H, W, 3)`` uint8 array.

        :param frame: what to show.
        :param trail: the ``(lam_t, lam_z)`` points so far, shape ``(n, 2)``.
        """
        lt, lz = float(frame.lam_t), float(frame.lam_z)
        if not self._in_view(lt, lz, frame.target):
            self._build()
        valid = lt > 0 and lz > 0 and np.isfinite(lt) and np.isfinite(lz)
        ratio = float(self.material.energy(lt, lz)) / self.w_safe if valid else np.inf
        colour = self.cmap(self._norm(min(ratio, RATIO_MAX)))
        rm, t, z = self._rm, self._t, self._z
        if valid:
            r_mean, wall, length = lt * rm, t / (lt * lz), lz * z
            ri, ro = r_mean - wall / 2, r_mean + wall / 2
        else:
            ri = ro = length = 0.0
        right, left = self._wall
        right.set_bounds(ri, 0.0, ro - ri, length)
        left.set_bounds(-ro, 0.0, ro - ri, length)
        for patch in self._wall:
            patch.set_facecolor(colour)
        if frame.target is not None:
            y = [0.0, max(length, z)]
            self._target_lines[0].set_data([frame.target * rm] * 2, y)
            self._target_lines[1].set_data([-frame.target * rm] * 2, y)
            self._target_v.set_xdata([frame.target, frame.target])
        else:
            for line in self._target_lines:
                line.set_data([], [])
            self._target_v.set_xdata([np.nan, np.nan])
        # plain text (mathtext costs about 2 ms a frame)
        self._time_text.set_text(f"t = {frame.time_s:.2f} s\nW/W_safe {ratio:.2f}")
        tr = np.asarray(trail, dtype=float).reshape(-1, 2)
        self._trail_line.set_data(tr[:, 0], tr[:, 1])
        self._state_dot.set_data([lt], [lz])
        self._state_dot.set_markerfacecolor(colour)
        nominal, applied = frame.pressure_nominal_pa / 1e3, frame.pressure_applied_pa / 1e3
        self._bars[0].set_height(nominal)
        self._bars[1].set_height(applied)
        self._h_text.set_text(f"{frame.h_j_m3:,.1f}")
        if frame.shielded:
            self._flag.set_text("shield: INTERVENING" if frame.intervening else "shield: idle")
            self._flag.set_color("C3" if frame.intervening else "0.35")
        else:
            self._flag.set_text("no shield: UNSAFE" if ratio > 1 else "no shield")
            self._flag.set_color("C3" if ratio > 1 else "0.35")
        canvas: Any = self.fig.canvas  # Agg's methods, which FigureCanvasBase does not declare
        canvas.restore_region(self._background)
        for artist in self._animated:
            self.fig.draw_artist(artist)
        if self.human:
            canvas.blit(self.fig.bbox)
            canvas.flush_events()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def draw_full(self) -> np.ndarray:
        """The last frame again, every artist in one full matplotlib draw, in z-order: the
        plain reference that the blitted :meth:`draw` is tested and benchmarked against (the
        cached background is not touched)."""
        for artist in self._animated:
            artist.set_animated(False)
        canvas: Any = self.fig.canvas
        try:
            canvas.draw()
            return np.asarray(canvas.buffer_rgba())[..., :3].copy()
        finally:
            for artist in self._animated:
                artist.set_animated(True)

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


def save_gif(frames: list[np.ndarray], path: str, fps: int = 25) -> None:
    """Write ``rgb_array`` frames as an animated GIF (Pillow ships with matplotlib).

    Browsers show GIF frames of under 20 ms for 100 ms, so keep ``fps <= 50``.
    """
    from PIL import Image

    if not frames:
        raise ValueError("save_gif needs at least one frame, got none")
    if not 0 < fps <= 50:
        raise ValueError(f"save_gif: fps must be in (0, 50] (browsers slow faster GIFs), got {fps}")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
