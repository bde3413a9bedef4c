"""Headless rendering of a :meth:`PandaSim.run` result: PNG frames and a GIF.

Set ``MUJOCO_GL=egl`` (or ``osmesa``) before MuJoCo is first imported for
headless rendering; :func:`render_run` sets ``egl`` if nothing is set and
MuJoCo is not imported yet.  Resolution and frame rate are kept modest
(320x240, 20 fps by default) because software rendering is slow.
"""

from __future__ import annotations

import io
import os
import sys

if "mujoco" not in sys.modules:
    os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from .._io import atomic_write  # noqa: E402


def _camera():
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = [0.3, 0.0, 0.2]
    cam.distance = 1.9
    cam.azimuth = 135.0
    cam.elevation = -25.0
    return cam


def render_frames(sim, qpos_frames, *, width=320, height=240, camera=None):
    """RGB frames (F, height, width, 3) uint8 of the given joint postures."""
    m = sim.model
    d = mujoco.MjData(m)
    cam = _camera() if camera is None else camera
    out = []
    renderer = mujoco.Renderer(m, height=height, width=width)
    try:
        for q in qpos_frames:
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            out.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.array(out)


def _run_frames(sim, result, fps, width, height, seconds=None):
    """Rendered frames of ``result`` at ``fps`` frames per simulated second (the first ``seconds``)."""
    qf = np.asarray(result["qpos_frames"])
    if seconds is not None:
        qf = qf[: int(seconds / result["frame_dt"]) + 1]
    stride = max(1, round(1.0 / (fps * result["frame_dt"])))
    qf = qf[::stride]
    if len(qf) == 0:
        raise ValueError("the result has no recorded frames")
    return render_frames(sim, qf, width=width, height=height)


def _save_gif(frames, path, fps, speedup):
    # identical consecutive frames (the arm at rest) become one frame shown for their summed time: Pillow
    # would merge them itself and drop their time, shortening the animation
    step = round(1000 / (fps * speedup))
    kept, durations = [], []
    for f in frames:
        if kept and np.array_equal(f, kept[-1]):
            durations[-1] += step
        else:
            kept.append(f)
            durations.append(step)
    imgs = [Image.fromarray(f) for f in kept]
    buf = io.BytesIO()
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:], duration=durations, loop=0)
    atomic_write(path, buf.getvalue())


def write_gif(sim, result, path, *, fps=2, speedup=1.0, seconds=None, width=320, height=240):
    """Write a GIF of a run to ``path`` and return ``path``.

    ``fps`` frames per simulated second (from ``result["qpos_frames"]``),
    played ``speedup`` times faster than simulated time; ``seconds`` keeps
    only the start of the run.
    """
    _save_gif(_run_frames(sim, result, fps, width, height, seconds), path, fps, speedup)
    return path


def render_run(sim, result, out_dir, *, fps=20, width=320, height=240, png=True, gif=True, name="run",
               speedup=1.0):
    """Write PNG frames and a GIF of a run to ``out_dir``; returns the written paths.

    Frames are taken from ``result["qpos_frames"]`` (recorded every
    ``frame_dt`` seconds) and subsampled to ``fps`` frames per simulated
    second; the GIF plays ``speedup`` times faster than simulated time.
    """
    os.makedirs(out_dir, exist_ok=True)
    frames = _run_frames(sim, result, fps, width, height)
    paths = {"png": [], "gif": None}
    if png:
        for i, f in enumerate(frames):
            p = os.path.join(out_dir, f"{name}_{i:04d}.png")
            buf = io.BytesIO()
            Image.fromarray(f).save(buf, format="PNG")
            atomic_write(p, buf.getvalue())
            paths["png"].append(p)
    if gif:
        p = os.path.join(out_dir, f"{name}.gif")
        _save_gif(frames, p, fps, speedup)
        paths["gif"] = p
    return paths
