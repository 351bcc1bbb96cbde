"""agents.videos: the paper's scenario and a trained agent, as MP4 and GIF."""

from __future__ import annotations

import sys

import pytest
import yaml
from conftest import require_extra
from PIL import Image

import agents.run as train
from agents import videos


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A tiny finished train.py run with its unshielded comparison."""
    folder = tmp_path_factory.mktemp("videos")
    conf = folder / "cfg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "total_steps": 64,
                "n_envs": 2,
                "eval_episodes": 1,
                "progress": False,
                "hyperparams": {"n_steps": 32, "batch_size": 32, "n_epochs": 1},
                "env": {"episode_s": 0.5},
            }
        )
    )
    run = folder / "run"
    assert train.main(["--config", str(conf), "--out", str(run)]) == 0
    return run


def test_videos_of_the_paper_and_of_an_agent_shielded_and_not(finished_run, tmp_path) -> None:
    require_extra("imageio_ffmpeg", "video")
    import imageio.v2 as imageio

    out = tmp_path / "videos"
    assert videos.main(["--out", str(out), "--run", str(finished_run)]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"paper.mp4", "paper.gif", "agent.mp4", "agent.gif", "agent_frame.png"}
    # the paper's 1 s at one frame per 10 ms: 101 frames, 26 in the GIF (every fourth)
    with imageio.get_reader(out / "paper.mp4") as reader:
        assert reader.get_meta_data()["fps"] == 100
        assert reader.count_frames() == 101
    with Image.open(out / "paper.gif") as gif:
        assert gif.n_frames == 26 and gif.info["duration"] == 40 and gif.size == (800, 450)
    # the agent: a 0.5 s episode (51 frames), shielded beside unshielded, the GIF at half size
    with imageio.get_reader(out / "agent.mp4") as reader:
        assert reader.count_frames() == 51
        assert reader.get_data(0).shape == (450, 1600, 3)
    with Image.open(out / "agent.gif") as gif:
        assert gif.n_frames == 13 and gif.size == (800, 225)
    with Image.open(out / "agent_frame.png") as frame:
        assert frame.size == (1600, 450)


def test_gifs_only_without_the_video_extra(finished_run, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    with pytest.raises(SystemExit, match="MP4 needs the video extra"):
        videos.main(["--out", str(tmp_path / "a"), "--run", str(finished_run)])
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    assert videos.main(["--out", str(out), "--run", str(finished_run), "--no-mp4"]) == 0
    assert {p.suffix for p in out.iterdir()} == {".gif", ".png"}


def test_a_run_without_its_models_is_refused_before_anything_is_written(tmp_path) -> None:
    with pytest.raises(SystemExit, match="is not a finished train.py run"):
        videos.main(["--out", str(tmp_path / "v"), "--run", str(tmp_path), "--no-mp4"])
    assert not (tmp_path / "v").exists()
