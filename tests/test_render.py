"""Rendering (soft_tube_gym.envs.render): to scale, in view, the shield shown, both modes."""

from __future__ import annotations

import math
import os

import gymnasium as gym
import matplotlib
import numpy as np
import pytest

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield
from soft_tube_gym.envs.render import RATIO_MAX, FrameData, TubeRenderer
from soft_tube_gym.physics.params import TubeParams

ENV_ID = "soft_tube_gym/SoftTube-v0"


def _episode(shielded: bool, pressure: float, steps: int = 300):
    """Frames of an episode at a constant action, with the renderer after each one."""
    env = gym.make(ENV_ID, render_mode="rgb_array")
    if shielded:
        env = MaterialSafetyShield(env)
    env.reset(seed=0)
    for _ in range(steps):
        *_, term, trunc, info = env.step(np.array([pressure], np.float32))
        yield env, env.render(), info
        if term or trunc:
            return


def _inside(ax, x: float, y: float) -> bool:
    (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
    return x0 <= x <= x1 and y0 <= y <= y1


@pytest.mark.parametrize(("shielded", "pressure"), [(True, 1.0), (False, 0.7)])
def test_frames_keep_the_state_and_the_tube_in_view_even_when_unsafe(shielded, pressure):
    """The state used to leave the axes once the tube left the safe set."""
    unsafe, n = 0, 0
    for env, frame, info in _episode(shielded, pressure):
        n += 1
        assert frame.shape == (450, 800, 3) and frame.dtype == np.uint8
        r = env.unwrapped._renderer
        lt, lz = env.unwrapped.state[:2]
        assert _inside(r.ax_set, lt, lz), (lt, lz, r.ax_set.get_xlim(), r.ax_set.get_ylim())
        for patch in r._wall:  # the whole wall is inside the tube's axes
            x, y, w, h = patch.get_x(), patch.get_y(), patch.get_width(), patch.get_height()
            assert _inside(r.ax_tube, x, y) and _inside(r.ax_tube, x + w, y + h)
        unsafe += info["strain_energy"] > env.unwrapped.w_safe
    assert n > 10
    assert (unsafe == 0) if shielded else (unsafe > 3)  # the unshielded tube left the safe set


def test_the_tube_is_drawn_to_scale_with_an_incompressible_wall() -> None:
    """The wall used to thicken as the tube inflated (hard-coded radii). Now: mean radius
    lam_t R_m, thickness t / (lam_t lam_z), length lam_z Z, so the wall keeps its volume."""
    p = TubeParams()
    g = p.geometry
    r = TubeRenderer(p.material, g, 7900.0, (-2000.0, 8000.0))
    volume0 = math.pi * (g.outer_radius_m**2 - g.inner_radius_m**2) * g.length_m * 1e9  # mm^3
    for lt, lz in [(1.0, 1.0), (1.4, 0.95), (1.7, 0.88), (2.5, 1.3), (0.9, 1.1)]:
        r.draw(FrameData(lt, lz, 0.0, None, 0.0, 0.0, 0.0), np.array([[lt, lz]]))
        right = r._wall[0]
        ri, ro, length = right.get_x(), right.get_x() + right.get_width(), right.get_height()
        assert math.pi * (ro**2 - ri**2) * length == pytest.approx(volume0, rel=1e-12)
        assert (ri + ro) / 2 == pytest.approx(lt * g.mean_radius_m * 1e3, rel=1e-12)
        assert length == pytest.approx(lz * g.length_m * 1e3, rel=1e-12)
        t = g.wall_thickness_m * 1e3
        assert ro - ri == pytest.approx(t / (lt * lz), rel=1e-12)
        if lt * lz > 1:
            assert ro - ri < t  # the wall thins as the tube inflates
        left = r._wall[1]
        assert (left.get_x(), left.get_width()) == pytest.approx((-ro, ro - ri))
        # coloured by W / W_safe, computed independently
        ratio = float(p.material.energy(lt, lz)) / 7900.0
        want = matplotlib.colormaps["RdYlGn_r"](min(ratio, RATIO_MAX) / RATIO_MAX)
        assert right.get_facecolor() == pytest.approx(want)


def test_the_shield_panel_shows_the_env_s_own_pressures_margin_and_intervention() -> None:
    seen = {"INTERVENING": 0, "idle": 0}
    for env, _, info in _episode(True, 1.0, steps=60):
        r = env.unwrapped._renderer
        nominal, applied = r._bars
        assert nominal.get_visible()
        assert nominal.get_height() == pytest.approx(info["pressure_command"] / 1e3)
        assert applied.get_height() == pytest.approx(info["pressure_mean"] / 1e3)
        assert r._h_text.get_text() == f"{info['h']:,.1f}"
        flag = r._flag.get_text()
        assert flag == ("shield: INTERVENING" if info["intervention"] else "shield: idle")
        seen[flag.split()[-1]] += 1
    assert seen["INTERVENING"] > 0 and seen["idle"] > 0
    for env, _, info in _episode(False, 0.7, steps=5):
        r = env.unwrapped._renderer
        # without a shield the applied pressure is the nominal one: both bars, equal
        assert r._bars[0].get_height() == pytest.approx(info["pressure_command"] / 1e3)
        assert r._bars[1].get_height() == pytest.approx(info["pressure_mean"] / 1e3)
        assert r._flag.get_text() in ("no shield", "no shield: UNSAFE")


def test_blitted_frames_match_a_full_redraw() -> None:
    """The fast path (cached background, moving parts drawn over it) against a plain full
    draw of the same figure with every artist drawn in z-order."""
    p = TubeParams()
    r = TubeRenderer(p.material, p.geometry, 7900.0, (-2000.0, 8000.0))
    trail = np.c_[np.linspace(1.0, 1.6, 50), np.linspace(1.0, 0.95, 50)]
    for data in (
        FrameData(1.6, 0.95, 1.23, 1.5, 1500.0, 6000.0, 3.5, True, True),
        FrameData(1.2, 1.02, 0.5, 1.8, 4000.0, 4000.0, 2500.0, True, False),
        FrameData(1.9, 1.1, 2.0, 1.3, 7000.0, 7000.0, -900.0, False, False),
    ):
        fast = r.draw(data, trail)
        full = r.draw_full()
        assert all(a.get_animated() for a in r._animated)  # the fast path is restored
        differ = np.any(fast != full, axis=2).mean()
        assert differ < 2e-4, differ  # anti-aliased edges may composite a shade apart


def test_a_runaway_state_costs_a_few_full_redraws_not_one_a_frame(monkeypatch) -> None:
    """The axes grew by 30 % each time the state left them, so a runaway state (maximum
    pressure, unshielded) redrew the whole figure nearly every frame (86 ms a frame)."""
    r = TubeRenderer(TubeParams().material, TubeParams().geometry, 7900.0, (-2000.0, 8000.0))
    builds = []
    build = r._build
    monkeypatch.setattr(r, "_build", lambda: (builds.append(1), build())[1])
    n = 300
    lam_t = np.geomspace(1.0, 4.5, n) ** 1.5  # 1 to about 9.5, faster and faster
    for k in range(n):
        frame = FrameData(lam_t[k], 1.0 + 0.3 * k / n, k * 0.01, 1.2, 8e3, 8e3, -1e4, False, False)
        r.draw(frame, np.stack([lam_t[: k + 1], np.ones(k + 1)], axis=1))
        (x0, x1), (y0, y1) = r.ax_set.get_xlim(), r.ax_set.get_ylim()
        assert x0 <= lam_t[k] <= x1 and y0 <= 1.0 + 0.3 * k / n <= y1
    # the state's range grows about 9.5-fold: each widening at least triples the span
    assert 1 <= len(builds) <= 4, len(builds)


def test_a_new_episode_starts_from_the_default_axes() -> None:
    """The axes widened by a runaway episode used to stay wide for every later episode."""
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    r = env.unwrapped._renderer
    default = (r.ax_set.get_xlim(), r.ax_set.get_ylim(), r.ax_tube.get_xlim())
    tube_box = r.ax_tube.get_position().bounds
    while True:
        *_, term, trunc, _ = env.step(np.array([0.8], np.float32))
        env.render()
        if term or trunc:
            break
    assert r.ax_set.get_xlim()[1] > default[0][1]  # widened to keep the state in view
    assert r.ax_tube.get_position().bounds == tube_box  # the panel itself never moves
    env.reset(seed=1)
    env.render()
    assert (r.ax_set.get_xlim(), r.ax_set.get_ylim(), r.ax_tube.get_xlim()) == default


def test_render_fps_is_the_control_rate_so_videos_play_in_real_time() -> None:
    assert gym.make(ENV_ID).metadata["render_fps"] == 100
    env = gym.make(ENV_ID, control_period_s=0.02)
    assert env.metadata["render_fps"] == 50
    assert type(env.unwrapped).metadata["render_fps"] == 100  # the class is not changed


def test_a_randomized_episode_draws_its_own_material_s_safe_set() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array", randomize={"mu": 0.3})
    env.reset(seed=1)
    env.render()
    first = env.unwrapped._renderer
    env.reset(seed=2)
    env.render()
    second = env.unwrapped._renderer
    assert second is not first and second.material == env.unwrapped.params.material


@pytest.mark.filterwarnings("ignore:render_mode='human'")
def test_human_mode_returns_none() -> None:
    """Gymnasium's API: ``human`` draws and returns None (it used to return an array)."""
    env = gym.make(ENV_ID, render_mode="human")
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    assert env.render() is None
    env.close()


def test_human_mode_warns_when_no_window_can_open(monkeypatch) -> None:
    """With a non-interactive backend (Agg) the window never appeared, and nothing said so."""
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "get_backend", lambda: "agg")
    monkeypatch.setattr(matplotlib, "get_backend", lambda: "agg")
    p = TubeParams()
    with pytest.warns(UserWarning, match="backend 'agg' cannot open a window"):
        TubeRenderer(p.material, p.geometry, 7900.0, (-2000.0, 8000.0), human=True).close()


@pytest.mark.skipif(not os.environ.get("DISPLAY"), reason="no display for a window")
def test_human_mode_opens_a_window() -> None:
    import matplotlib.pyplot as plt

    if matplotlib.get_backend().lower() == "agg":
        pytest.skip("a non-interactive backend (MPLBACKEND=Agg) is selected")
    env = gym.make(ENV_ID, render_mode="human")
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    assert plt.get_fignums() and env.render() is None
    env.close()
