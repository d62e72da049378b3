"""Rendering and video: steady framing, trails per episode, a clear error without a display, files."""

from __future__ import annotations

import numpy as np
import pytest

import auv_env
from auv_env.cli import main


def test_rgb_frames_keep_their_framing_and_show_the_motion():
    env = auv_env.parallel_env("multi_obstacle", render_mode="rgb_array")
    env.reset(seed=0)
    frames = []
    for _ in range(30):
        env.step({a: np.zeros(6, dtype=np.float32) for a in env.agents})
        frames.append(env.render())
    assert all(f.shape == frames[0].shape and f.dtype == np.uint8 for f in frames)
    view = env._view
    limits = [view.top.get_xlim(), view.top.get_ylim()]
    env.step({a: np.zeros(6, dtype=np.float32) for a in env.agents})
    env.render()
    assert [view.top.get_xlim(), view.top.get_ylim()] == limits  # no jitter while the fleet stays in view
    assert not np.array_equal(frames[0], frames[-1])  # the AUVs moved
    # axis labels, ticks and title sit at the same pixels: the rows outside the plots are identical
    assert np.array_equal(frames[0][-20:], frames[-1][-20:])
    env.reset(seed=1)
    assert env._view._history == []  # a new episode starts without the old trails
    env.close()


def test_human_mode_without_a_display_says_so_once(recwarn):
    import matplotlib

    assert matplotlib.get_backend().lower() == "agg"  # the test machines have no display
    env = auv_env.parallel_env("formation", render_mode="human")
    env.reset(seed=0)
    assert env.render() is None and env.render() is None  # PettingZoo's render_test wants None
    messages = [str(w.message) for w in recwarn if "needs a display" in str(w.message)]
    assert len(messages) == 1 and "render_mode='rgb_array'" in messages[0]


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_simulate_writes_a_video(tmp_path, suffix):
    import imageio.v2 as imageio

    path = tmp_path / f"run{suffix}"
    assert main(["simulate", "formation", "--duration", "2", "--quiet", "--no-figures", "--out",
                 str(tmp_path), "--video", str(path), "--fps", "10"]) == 0  # fmt: skip
    reader = imageio.get_reader(path)
    count = reader.count_frames() if suffix == ".mp4" else len(imageio.mimread(path))
    assert count == 21  # one per control step, the initial state included
    assert reader.get_data(0).shape[:2] == (480, 800)
    if suffix == ".mp4":
        assert reader.get_meta_data()["fps"] == 10.0
    assert (path.stat().st_mode & 0o777) == (tmp_path.joinpath("metrics.json").stat().st_mode & 0o777)


def test_video_rejects_an_unknown_format(tmp_path, capsys):
    argv = ["simulate", "formation", "--duration", "1", "--quiet", "--no-figures", "--out", str(tmp_path)]
    assert main([*argv, "--video", str(tmp_path / "run.avi")]) == 2
    assert "give a .mp4 or .gif path" in capsys.readouterr().err
    assert not (tmp_path / "run.avi").exists()
