"""Videos of runs (tankctl.tools.see.video): an MP4 that decodes to the expected frame count
and size, a GIF fallback, the overlay cursor moving with time, and clear errors."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest
from PIL import Image

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, robot_for, with_method
from tankctl.tools.see.video import HEADER_H, PANEL_H, frame_times, video_of_runs
from tankctl.tools.see.visuals import robot_mjcf
from tankctl.tools.sim.loop import run

DURATION_S, FPS = 0.4, 10.0  # short runs: 0.4 s of the double pendulum study, 5 frames


@pytest.fixture(scope="module")
def runs():
    spec = load_spec("double_pendulum_paper")
    return {m: run(with_method(spec, m), "numeric", DURATION_S, False) for m in ("classical", "proposed")}


@pytest.fixture(scope="module")
def mjcf(runs):
    spec = next(iter(runs.values())).spec
    return robot_mjcf(robot_for(spec.robot), ["tip"])


def test_frame_times():
    assert np.allclose(frame_times(1.0, 10.0, 1.0), np.arange(11) / 10)
    assert np.allclose(frame_times(1.0, 10.0, 0.5), np.arange(21) / 20)  # slowed 2x: twice the frames
    with pytest.raises(TankctlError, match="fps"):
        frame_times(1.0, 0.0, 1.0)


def test_mp4_decodes_to_expected_frames(runs, mjcf, tmp_path):
    width, height = 320, 240
    res = video_of_runs(runs, mjcf, tmp_path / "dp", fps=FPS, width=width, height=height, progress=False,
                        poster_s=0.21)
    expected = len(frame_times(float(runs["classical"].t[-1]), FPS, 1.0))
    assert res.path == tmp_path / "dp.mp4" and res.frames == expected == 4  # t = 0, 0.1, 0.2, 0.3 (last sample 0.399 s)
    with av.open(str(res.path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == expected
    assert frames[0].shape == (HEADER_H + height + PANEL_H, 2 * width, 3)
    assert res.bytes == res.path.stat().st_size > 1000
    with Image.open(tmp_path / "dp.png") as poster:  # frame 2 (t = 0.2 s), lossless
        assert poster.size == (2 * width, HEADER_H + height + PANEL_H)
        assert np.abs(np.asarray(poster.convert("RGB")).astype(int) - frames[2]).mean() < 8  # vs H.264 (crf 23)
    # The cursor (red, drawn per frame) moves: consecutive frames differ in the panel.
    panel = slice(HEADER_H + height, None)
    assert np.abs(frames[-1][panel].astype(int) - frames[0][panel].astype(int)).max() > 100


def test_gif_fallback(runs, mjcf, tmp_path):
    res = video_of_runs({"proposed": runs["proposed"]}, mjcf, tmp_path / "dp", fps=FPS, speed=0.5,
                        width=160, height=120, encoder="gif")
    with Image.open(res.path) as gif:
        assert res.path.suffix == ".gif" and gif.n_frames == res.frames == 8  # slowed 2x


def test_unknown_encoder(runs, mjcf, tmp_path):
    with pytest.raises(TankctlError, match="valid encoders are: mp4, gif"):
        video_of_runs(runs, mjcf, Path(tmp_path / "x"), encoder="webm")


def test_simulate_video_cli(tmp_path, capsys):
    from tankctl.cli import main

    assert main(["simulate", "double_pendulum_paper", "--method", "proposed", "--duration", "0.2", "--video",
                 "--fps", "10", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "geometry per link: none (capsules)" in out and "video double_pendulum_paper_video.mp4: 2 frames" in out
    with av.open(str(tmp_path / "double_pendulum_paper_video.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) == 2
    assert main(["simulate", "double_pendulum_paper", "--video", "--fps", "0", "--out", str(tmp_path)]) == 2
    assert "video fps 0.0 and speed 1.0 must be positive" in capsys.readouterr().err
