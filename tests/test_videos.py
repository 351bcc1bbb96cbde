"""agents.evaluation.videos: the paper's scenario and a trained agent, as MP4 and GIF."""

from __future__ import annotations

import sys

import pytest
import yaml
from conftest import require_extra
from PIL import Image

import agents.training.run as train
from agents.evaluation import videos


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


@pytest.mark.long
def test_videos_of_the_paper_and_of_an_agent_shielded_and_not(
    finished_run, tmp_path, capsys
) -> None:
    require_extra("imageio_ffmpeg", "video")
    import imageio.v2 as imageio

    out = tmp_path / "videos"
    assert videos.main(["--out", str(out), "--run", str(finished_run)]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"paper.mp4", "paper.gif", "agent.mp4", "agent.gif", "agent_frame.png"}
    # the paper's 1 s, 4x slow motion at 100 fps: 401 frames, 101 in the GIF (every fourth)
    with imageio.get_reader(out / "paper.mp4") as reader:
        assert reader.get_meta_data()["fps"] == 100
        assert reader.count_frames() == 401
    with Image.open(out / "paper.gif") as gif:
        assert gif.n_frames == 101 and gif.info["duration"] == 40 and gif.size == (800, 450)
    # the agent in real time: a 0.5 s episode (51 frames), shielded beside unshielded
    with imageio.get_reader(out / "agent.mp4") as reader:
        assert reader.count_frames() == 51
        assert reader.get_data(0).shape == (450, 1600, 3)
    with Image.open(out / "agent.gif") as gif:
        assert gif.n_frames == 13 and gif.size == (1600, 450)
    # earlier videos are not overwritten without --force; with it, none is left stale
    assert videos.main(["--out", str(out), "--run", str(finished_run), "--no-mp4"]) == 2
    assert "already holds paper.mp4" in capsys.readouterr().err
    argv = ["--out", str(out), "--run", str(finished_run), "--no-mp4", "--force"]
    assert videos.main(argv) == 0
    assert "wrote paper.gif, agent.gif, agent_frame.png to" in capsys.readouterr().out
    assert {p.suffix for p in out.iterdir()} == {".gif", ".png"}
    with Image.open(out / "agent_frame.png") as frame:
        assert frame.size == (1600, 450)


@pytest.mark.long
def test_gifs_only_without_the_video_extra(finished_run, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    assert videos.main(["--out", str(tmp_path / "a"), "--run", str(finished_run)]) == 2
    assert "MP4 needs the video extra" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    assert videos.main(["--out", str(out), "--run", str(finished_run), "--no-mp4"]) == 0
    assert {p.suffix for p in out.iterdir()} == {".gif", ".png"}


def test_bad_requests_are_refused_before_anything_is_written(
    finished_run, tmp_path, capsys
) -> None:
    out = str(tmp_path / "v")
    assert videos.main(["--out", out, "--run", str(tmp_path), "--no-mp4"]) == 2
    assert "is not a finished train.py run" in capsys.readouterr().err
    # the run evaluated 1 held-out episode: only episode 0 is one of them
    assert videos.main(["--out", out, "--run", str(finished_run), "--episode", "1"]) == 2
    assert "one of the run's 1 held-out episodes (0 to 0), got 1" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()
