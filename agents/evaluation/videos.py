"""Videos of the tube: the paper's scenario, and a trained agent with and without the shield.

``python -m agents.evaluation.videos --out DIR [--run results/main] [--episode 0] [--no-mp4]
[--force]``

Writes into ``DIR``:

* ``paper.mp4`` / ``paper.gif``: the paper's 1 s scenario under the HOCBF-QP
  (``shields.scenario.run_paper_scenario``), shown 4x slower than real time (the shield acts
  for 0.4 s: a frame every 2.5 ms of the run);
* ``agent.mp4`` / ``agent.gif``: held-out episode ``--episode`` (seed ``100000 + episode``,
  the evaluation's) of the run's agent under the shield, beside the same agent's unshielded
  twin (``RUN/model.zip`` and ``RUN/unshielded/model.zip``, as ``train.py`` writes them) on the
  same targets;
* ``agent_frame.png``: one frame of that episode.

MP4s play at 100 frames per second (the agent's in real time: the control rate); GIFs at 25
frames per second, every fourth frame, since browsers slow faster GIFs down. A folder that
holds earlier videos is refused unless ``--force``. MP4 needs the ``video`` extra
(``pip install -e ".[video]"``: imageio with its ffmpeg); ``--no-mp4`` writes only the GIFs
(Pillow, which matplotlib brings).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from soft_tube_gym.cli import output_folder

#: Frames per second of the MP4s (the control rate: real time) and of the GIFs.
MP4_FPS = 100
GIF_FPS = 25
#: The paper's scenario is shown this many times slower than real time.
PAPER_SLOWDOWN = 4
#: What the command writes.
OUTPUTS = ("paper.mp4", "paper.gif", "agent.mp4", "agent.gif", "agent_frame.png")


def check_writer() -> None:
    """Refuse, before any work, an MP4 request without the ``video`` extra."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise VideoError(
            "MP4 needs the video extra: pip install -e '.[video]' (imageio and "
            "imageio-ffmpeg), or pass --no-mp4 for the GIFs only"
        ) from None


def write_mp4(path: Path, frames: list[np.ndarray], fps: int = MP4_FPS) -> None:
    """H.264 MP4 of ``frames`` (imageio with imageio-ffmpeg)."""
    import imageio.v2 as imageio

    with imageio.get_writer(
        path, fps=fps, codec="libx264", macro_block_size=2, quality=7, pixelformat="yuv420p"
    ) as writer:
        for frame in frames:
            writer.append_data(frame)


def write_gif(path: Path, frames: list[np.ndarray], scale: float = 1.0) -> None:
    """GIF at :data:`GIF_FPS` (every ``MP4_FPS / GIF_FPS``-th frame), scaled by ``scale``."""
    from PIL import Image

    from soft_tube_gym.envs.render import save_gif

    step = MP4_FPS // GIF_FPS
    picked = frames[::step]
    if scale != 1.0:
        h, w = picked[0].shape[:2]
        size = (round(w * scale), round(h * scale))
        picked = [np.asarray(Image.fromarray(f).resize(size, Image.LANCZOS)) for f in picked]
    save_gif(picked, str(path), fps=GIF_FPS)


def paper_frames() -> list[np.ndarray]:
    """The paper's scenario, :data:`PAPER_SLOWDOWN` times slower than real time at
    :data:`MP4_FPS` (a frame every 25th RK4 step of 0.1 ms)."""
    from shields.scenario import DT_S, run_paper_scenario
    from soft_tube_gym.envs.render import FrameData, TubeRenderer
    from soft_tube_gym.physics.params import TubeParams

    params = TubeParams()
    run = run_paper_scenario(params)
    every = round(1.0 / (MP4_FPS * PAPER_SLOWDOWN * DT_S))
    renderer = TubeRenderer(
        params.material,
        params.geometry,
        7900.0,
        (-10e3, 10e3),
        title="The paper's scenario: u_nom = 10 sin(2 pi t) kPa for t < 0.5 s, under the "
        f"HOCBF-QP shield ({PAPER_SLOWDOWN}x slow motion)",
        show_target=False,
    )
    frames = []
    for i in range(0, len(run.u_nom) + 1, every):
        k = min(i, len(run.u_nom) - 1)  # the input applied over the step from state i
        data = FrameData(
            lam_t=float(run.states[i, 0]),
            lam_z=float(run.states[i, 1]),
            time_s=i * DT_S,
            target=None,
            pressure_applied_pa=float(run.u_safe[k]),
            pressure_nominal_pa=float(run.u_nom[k]),
            h_j_m3=float(run.h[i]),
            shielded=True,
            intervening=bool(abs(run.u_safe[k] - run.u_nom[k]) > 1e-6),
        )
        frames.append(renderer.draw(data, run.states[: i + 1 : 5, :2]))
    renderer.close()
    return frames


class VideoError(ValueError):
    """A bad request, refused before any work."""


def _load_run(run: Path) -> tuple[dict[str, Any], Path, Path]:
    """The run's config and its two models; refused (:class:`VideoError`) if any is missing."""
    config = run / "config.yaml"
    shielded, unshielded = run / "model.zip", run / "unshielded" / "model.zip"
    missing = [str(p) for p in (config, shielded, unshielded) if not p.is_file()]
    if missing:
        raise VideoError(
            f"{run} is not a finished train.py run with its unshielded comparison (missing "
            f"{', '.join(missing)}); run the main job first (bash scripts/venv-run python "
            "train.py) or pass --run DIR"
        )
    return yaml.safe_load(config.read_text()) or {}, shielded, unshielded


def agent_frames(run: Path, episode: int) -> list[np.ndarray]:
    """Held-out episode ``episode`` of the run's agent, shielded (left) and not (right)."""
    import gymnasium as gym

    import soft_tube_gym  # noqa: F401
    from agents.evaluation.evaluate import HELDOUT_SEED, ModelPolicy
    from agents.training.factory import LABELS, load_model
    from agents.training.residual import DEFAULT_SCALE
    from agents.training.scheduled import DEFAULT_KP_SPAN, action_wrapper
    from shields import MaterialSafetyShield

    cfg, shielded_zip, unshielded_zip = _load_run(run)
    algo, env_kwargs, shield_kwargs = (
        cfg.get("algo", "ppo"),
        cfg.get("env") or {},
        (cfg.get("shield_kwargs") or {}),
    )
    label = LABELS.get(algo, algo.upper())
    sides = []
    for zip_file, shield in ((shielded_zip, True), (unshielded_zip, False)):
        env = gym.make("soft_tube_gym/SoftTube-v0", render_mode="rgb_array", **env_kwargs)
        if shield:
            env = MaterialSafetyShield(env, **shield_kwargs)
        wrap = action_wrapper(
            cfg.get("action", "absolute"), cfg.get("residual_scale", DEFAULT_SCALE),
            cfg.get("kp_span", DEFAULT_KP_SPAN),
        )  # fmt: skip
        if wrap is not None:  # the agent acts through the tuned PID
            env = wrap(env)
        sides.append((load_model(algo, zip_file), env, shield))
    frames_by_side: list[list[np.ndarray]] = []
    for model, env, shield in sides:
        obs, _ = env.reset(seed=HELDOUT_SEED + episode)
        title = f"{label} {'shielded' if shield else 'unshielded'}, held-out episode {episode}"
        frames = [env.unwrapped.render_frame(title=title)]
        policy = ModelPolicy(model)  # a new episode: a recurrent model's memory starts again
        while True:
            action = policy(obs)
            obs, _, term, trunc, _ = env.step(action)
            frames.append(env.unwrapped.render_frame())
            if term or trunc:
                break
        env.close()
        frames_by_side.append(frames)
    n = max(len(f) for f in frames_by_side)
    padded = [f + [f[-1]] * (n - len(f)) for f in frames_by_side]  # an ended episode holds
    return [np.concatenate(pair, axis=1) for pair in zip(*padded, strict=True)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m agents.evaluation.videos",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=output_folder, required=True, help="folder for the videos")
    ap.add_argument(
        "--run", type=Path, default=Path("results/main"), help="a finished train.py run"
    )
    ap.add_argument(
        "--episode",
        type=int,
        default=0,
        help="which held-out episode (0 to the run's eval_episodes - 1)",
    )
    ap.add_argument("--no-mp4", action="store_true", help="write the GIFs only")
    ap.add_argument("--force", action="store_true", help="overwrite earlier videos in --out")
    args = ap.parse_args(argv)
    try:  # everything checked before any work
        if not args.no_mp4:
            check_writer()
        cfg, _, _ = _load_run(args.run)
        n = int(cfg.get("eval_episodes", 20))
        if not 0 <= args.episode < n:
            raise VideoError(
                f"--episode must be one of the run's {n} held-out episodes (0 to {n - 1}), "
                f"got {args.episode}"
            )
        earlier = [name for name in OUTPUTS if (args.out / name).exists()]
        if earlier and not args.force:
            raise VideoError(
                f"{args.out} already holds {', '.join(earlier)}; pass --force to overwrite"
            )
    except VideoError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:  # with --force: nothing of an earlier run is left beside the new one
        (args.out / name).unlink(missing_ok=True)

    written = []
    print("[videos] the paper's scenario ...", flush=True)
    frames = paper_frames()
    write_gif(args.out / "paper.gif", frames)
    written.append("paper.gif")
    if not args.no_mp4:
        write_mp4(args.out / "paper.mp4", frames)
        written.append("paper.mp4")
    print(f"[videos] {args.run}: held-out episode {args.episode}, shielded and not ...", flush=True)
    frames = agent_frames(args.run, args.episode)
    write_gif(args.out / "agent.gif", frames)
    written.append("agent.gif")
    if not args.no_mp4:
        write_mp4(args.out / "agent.mp4", frames)
        written.append("agent.mp4")
    from PIL import Image

    Image.fromarray(frames[len(frames) // 2]).save(args.out / "agent_frame.png")
    written.append("agent_frame.png")
    print(f"[videos] wrote {', '.join(written)} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
