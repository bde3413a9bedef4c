"""Headless rendering of Panda runs (dspolicy.robot.render): frames, PNG files and GIFs.

Needs an OpenGL context (``MUJOCO_GL=egl``, set by tests/conftest.py); skipped without one.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import PandaSim, panda_asset_dir

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

from PIL import Image  # noqa: E402

X0 = np.array([0.5, 0.0, 0.45])
W, H = 64, 48  # small frames: software rendering is slow


@pytest.fixture(scope="module")
def sim():
    sim = PandaSim("bucket")
    try:
        mujoco.Renderer(sim.model, height=H, width=W).close()
    except Exception as exc:  # noqa: BLE001 - any failure to get a GL context
        pytest.skip(f"no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}")
    return sim


@pytest.fixture(scope="module")
def moving_run(sim):
    """0.4 s of the tool moving 16 cm sideways: 4 recorded postures (every 100 ms), all different.

    Few frames: software rendering takes about 0.4 s a frame, whatever its size.
    """
    sim.reset(x0=X0)
    res = sim.run(lambda t: X0 + [0.0, 0.4 * t, 0.0], duration=0.4, k_p=1000.0, record_every=100)
    assert res["stable"] and len(res["qpos_frames"]) == 4 and res["frame_dt"] == pytest.approx(0.1)
    return res


def test_render_frames_show_the_postures(sim, moving_run):
    from dspolicy.robot.render import render_frames

    q = moving_run["qpos_frames"]
    frames = render_frames(sim, q[[0, -1]], width=W, height=H)
    assert frames.shape == (2, H, W, 3) and frames.dtype == np.uint8
    assert np.abs(frames[0].astype(int) - frames[1]).sum() > 0  # the arm moved
    assert frames[0].std() > 10  # not a blank image


@pytest.mark.slow  # 4 frames rendered in software
def test_render_run_writes_pngs_and_gif(sim, moving_run, tmp_path):
    from dspolicy.robot.render import render_frames, render_run

    paths = render_run(sim, moving_run, tmp_path / "out", fps=5, width=W, height=H, name="reach", speedup=2.0)
    # 4 postures 100 ms apart at 5 frames per simulated second: every 2nd one
    assert [os.path.basename(p) for p in paths["png"]] == ["reach_0000.png", "reach_0001.png"]
    for p in paths["png"]:
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size == (W, H)
    # the PNGs are the rendered frames, pixel for pixel (the rendering is deterministic)
    with Image.open(paths["png"][1]) as im:
        png = np.asarray(im.convert("RGB"))
    np.testing.assert_array_equal(png, render_frames(sim, moving_run["qpos_frames"][[2]], width=W, height=H)[0])
    assert paths["gif"] == os.path.join(tmp_path / "out", "reach.gif")
    with Image.open(paths["gif"]) as gif:
        assert gif.n_frames == 2 and gif.size == (W, H)
        assert gif.info["duration"] == 100  # 1000 / (fps * speedup) ms
    only_gif = render_run(sim, moving_run, tmp_path / "g", fps=5, width=W, height=H, png=False)
    assert only_gif["png"] == [] and os.listdir(tmp_path / "g") == ["run.gif"]


def test_write_gif_keeps_the_first_seconds(sim, moving_run, tmp_path):
    from dspolicy.robot.render import write_gif

    path = str(tmp_path / "start.gif")
    assert write_gif(sim, moving_run, path, fps=10, seconds=0.1, width=W, height=H) == path
    with Image.open(path) as gif:
        assert gif.n_frames == 2  # the postures at 0 and 100 ms
        assert gif.info["duration"] == 100


def test_render_run_without_frames_raises(sim, tmp_path):
    from dspolicy.robot.render import render_run

    with pytest.raises(ValueError, match="no recorded frames"):
        render_run(sim, {"qpos_frames": np.zeros((0, sim.model.nq)), "frame_dt": 0.05}, tmp_path)
