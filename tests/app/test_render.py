"""Offscreen video, motion trail and joint plot (tiny sizes)."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from brachx.app import render
from brachx.robot import mjcf

PNG = b"\x89PNG\r\n\x1a\n"


def _gl_or_skip() -> str:
    try:
        return render.gl_backend()
    except render.RenderError as err:
        pytest.skip(f"no offscreen GL backend even after setup.sh: {err}")


def _swing_states(m, n: int) -> np.ndarray:
    """(n, nq) states: the start posture with the elbow and wrist swept."""
    q = np.tile(m.key("start").qpos, (n, 1))
    elbow = mjcf.joint_qpos_index(m, "elbow")
    wrist = mjcf.joint_qpos_index(m, "wrist_a")
    q[:, elbow] = np.linspace(-1.5, 1.5, n)
    q[:, wrist] = np.linspace(-0.8, 0.8, n)
    return q


def _no_temp_files(folder) -> bool:
    return not any(p.name.startswith(".") for p in folder.iterdir())


def test_frame_indices_subsample_to_fps():
    idx = render.frame_indices(1000, 0.002, 30.0)  # 1.998 s at 30 fps
    assert len(idx) == 60 and idx[0] == 0 and idx[-1] <= 999
    assert np.all(np.diff(idx) >= 16) and np.all(np.diff(idx) <= 17)
    assert list(render.frame_indices(10, 0.1, 10.0)) == list(range(10))


def test_video_of_ten_frames(full_model, tmp_path):
    _gl_or_skip()
    qs = _swing_states(full_model, 10)
    path = render.render_video(
        full_model, qs, tmp_path / "v.mp4", fps=10.0, width=160, height=128, dt=0.1
    )
    assert path.exists() and path.stat().st_size > 1000 and _no_temp_files(tmp_path)
    if path.suffix == ".mp4":
        reader = imageio.get_reader(path, format="FFMPEG")
        assert reader.count_frames() == 10
        frame = reader.get_data(5)
        reader.close()
    else:
        frames = imageio.mimread(path)
        assert len(frames) == 10
        frame = frames[5]
    assert frame.shape[:2] == (128, 160)
    assert frame.std() > 5, "the frame should show something, not a flat colour"


def test_gif_without_ffmpeg(full_model, tmp_path, monkeypatch):
    _gl_or_skip()
    monkeypatch.setattr(render, "has_ffmpeg", lambda: False)
    path = render.render_video(
        full_model,
        _swing_states(full_model, 3),
        tmp_path / "v.mp4",
        fps=10,
        width=64,
        height=48,
        dt=0.1,
    )
    assert path.name == "v.gif" and len(imageio.mimread(path)) == 3
    assert not (tmp_path / "v.mp4").exists() and _no_temp_files(tmp_path)


def test_video_without_gl_fails_cleanly(full_model, tmp_path, monkeypatch):
    def no_gl():
        raise render.RenderError("no OpenGL backend for offscreen rendering (test)")

    monkeypatch.setattr(render, "gl_backend", no_gl)
    with pytest.raises(render.RenderError, match="no OpenGL"):
        render.render_video(full_model, _swing_states(full_model, 3), tmp_path / "v.mp4")
    assert list(tmp_path.iterdir()) == []


def test_motion_trail_and_joint_plot(full_model, tmp_path):
    qs = _swing_states(full_model, 12)
    trail = render.motion_trail(full_model, qs, tmp_path / "trail.png", n_frames=5)
    assert trail.read_bytes()[:8] == PNG and trail.stat().st_size > 10_000
    image = imageio.imread(trail)
    assert image.shape[1] > 800 and image[..., :3].std() > 10
    t = np.linspace(0, 1, 50)
    q = np.stack([np.sin(t), np.cos(t)], 1)
    plot = render.plot_joints(t, q, t, q + 0.05, tmp_path / "joints.png", events=[0.5])
    assert plot.read_bytes()[:8] == PNG
    assert _no_temp_files(tmp_path)
    with pytest.raises(ValueError, match="qpos_traj"):
        render.motion_trail(full_model, qs[:, :5], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_replay_writes_video_plot_and_trail(tmp_path):
    import json
    import subprocess
    import sys

    _gl_or_skip()
    out = subprocess.run(
        [sys.executable, "-m", "brachx.replay", f"--out={tmp_path}", "--seconds=0.3",
         "--fps=10", "--width=160", "--height=128"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((tmp_path / "replay.json").read_text())
    assert summary["steps"] == 150 and summary["finite"] and summary["video_frames"] == 3
    assert Path(summary["video"]).stat().st_size > 1000
    for name in ("joints.png", "trail.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    assert _no_temp_files(tmp_path)


def test_flight_replay_catches_the_bar_beyond_reach_and_writes_its_pictures(tmp_path):
    """``python -m brachx.replay --flight 0.75``: the nominal robot's move, planned and run in
    MuJoCo C, tracked within a few degrees, caught and still held a second after its hold."""
    import json

    from brachx.app import replay

    pytest.importorskip("casadi", reason="the IPOPT plan keeps this test short")
    assert replay.main([f"--out={tmp_path}", "--flight=0.75", "--no-video"]) == 0
    s = json.loads((tmp_path / "replay.json").read_text())
    assert s["solver"] == "ipopt" and s["finite"] and s["holds_reached"] == 1
    assert s["hand_b_to_target_bar_m"] < 0.02  # on its bar (radius 2 cm) at the end
    assert max(s["move_tracking_rmse_deg"]) < 3.0  # measured 0.69 and 0.68 deg
    # the bar carries the hanging robot (measured 27.5 N against 21.6 N of weight, swinging)
    # and more at the catch (109 N)
    assert 0.8 * s["weight_n"] < s["hang_force_n"] < 3 * s["weight_n"]
    assert s["catch_peak_force_n"] > s["hang_force_n"]
    for name in ("joints.png", "trail.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    assert _no_temp_files(tmp_path)


@pytest.mark.parametrize(
    "gap, words", [("2.5", "beyond any flight"), ("nan", "--flight must be a finite gap")]
)
def test_flight_replay_refuses_a_gap_no_move_crosses(tmp_path, capsys, gap, words):
    from brachx.app import replay

    out = tmp_path / "out"
    assert replay.main([f"--out={out}", f"--flight={gap}", "--no-video"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
    assert not out.exists()
