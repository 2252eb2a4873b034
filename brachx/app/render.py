"""Pictures of an episode: offscreen MuJoCo video, joint-angle plot, motion trail.

* :func:`render_video` renders ``qpos_traj`` (T, nq) with :class:`mujoco.Renderer`
  from a side camera (looking along +y, so +x is to the right and +z up) that
  follows the robot's centre of mass in x, subsamples it to ``fps`` and writes
  an mp4 (imageio-ffmpeg) or, without ffmpeg, a gif (Pillow).
* :func:`motion_trail` draws the robot at ``n_frames`` instants of a swing,
  overlaid and fading from light to dark (the paper's Fig. 6), with matplotlib
  from :func:`mujoco.mj_kinematics`: no OpenGL needed.
* :func:`plot_joints` plots (q1, q2) against the reference.

Every file is written to a temporary name beside its target and renamed into
place, so a failed call leaves nothing half-written.

Offscreen OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is
first imported.  :func:`gl_backend` respects a ``MUJOCO_GL`` the user set;
otherwise it probes EGL, then OSMesa, each in a subprocess (a failed backend
can poison PyOpenGL in the probing process), and installs the first that
works in this process.  With none it raises :class:`RenderError`, whose
one-line message says how to install one (``bash setup.sh`` does it).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

# Must precede ``import mujoco`` anywhere in the process to take effect there; when
# mujoco is already imported, :func:`gl_backend` swaps the GL context class instead.
_USER_GL = os.environ.get("MUJOCO_GL", "").strip().lower()

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from brachx.utils.files import atomic_path  # noqa: E402

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = (
    "run `bash setup.sh` (it apt-installs libegl1, libgl1-mesa-dri and libosmesa6 when missing)"
    " or set MUJOCO_GL to a working backend"
)


class RenderError(RuntimeError):
    """Offscreen rendering is impossible here (no GL backend) or its output failed."""


class Camera(NamedTuple):
    """Side camera: looks along +y at height ``lookat_z``, following the robot in x."""

    distance: float = 1.7  # from the look-at point [m]
    elevation: float = -5.0  # [deg]; 0 = horizontal, negative looks down
    lookat_z: float | None = None  # [m]; None = the mean height of the bars minus 0.35 m
    fovy: float | None = None  # vertical field of view [deg]; None = the model's
    smooth: float = 0.15  # time constant of the x tracking [s] (0 = rigid)
    headlight: float = 0.55  # diffuse strength of the camera's headlight [-] (ambient 0.6x that)


SIDE_CAMERA = Camera()


# --- GL backend -----------------------------------------------------------------------

_PROBE = (
    "import os, sys; os.environ['MUJOCO_GL'] = sys.argv[1]; import mujoco;"
    'm = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><geom size=".1"/>'
    "</worldbody></mujoco>'); r = mujoco.Renderer(m, 8, 8); r.render(); r.close()"
)


@functools.cache
def _probe(backend: str) -> str:
    """'' if ``backend`` renders in a fresh process, else the last line of its error."""
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)  # fork + exec: safe
            out = subprocess.run(
                [sys.executable, "-c", _PROBE, backend],
                capture_output=True,
                text=True,
                timeout=60,
                env=env,
            )
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"{type(err).__name__}: {err}"
    if out.returncode == 0:
        return ""
    main_error = out.stderr.split("Exception ignored in")[0]  # drop the __del__ noise after it
    lines = [ln for ln in main_error.strip().splitlines() if ln.strip() and ln[0] != " "]
    return lines[-1][:200] if lines else f"exit code {out.returncode}"


def _install(backend: str) -> None:
    """Make ``backend`` this process's GL context, before or after ``import mujoco``."""
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    from mujoco import gl_context

    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:  # glfw and others: whatever mujoco chose at import
        return
    gl_context.GLContext = GLContext  # mujoco.Renderer reads this attribute


@functools.cache
def gl_backend() -> str:
    """The offscreen GL backend in use ('egl' or 'osmesa', or the user's MUJOCO_GL).

    Raises :class:`RenderError` (one line, with the fix) if none works.
    """
    if _USER_GL:
        err = _probe(_USER_GL)
        if err:
            raise RenderError(
                f"MUJOCO_GL={_USER_GL} cannot render offscreen ({err}); {INSTALL_HINT}"
            )
        _install(_USER_GL)
        return _USER_GL
    errors = []
    for backend in BACKENDS:
        err = _probe(backend)
        if not err:
            _install(backend)
            return backend
        errors.append(f"{backend}: {err}")
    raise RenderError(
        f"no OpenGL backend for offscreen rendering ({'; '.join(errors)}); {INSTALL_HINT}"
    )


def _save_fig(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


# --- video ----------------------------------------------------------------------------


def has_ffmpeg() -> bool:
    """Whether imageio can write mp4 (the imageio-ffmpeg package and its binary)."""
    try:
        import imageio_ffmpeg

        return Path(imageio_ffmpeg.get_ffmpeg_exe()).is_file()
    except Exception:  # ImportError, or RuntimeError when the binary is missing
        return False


def frame_indices(n_steps: int, dt: float, fps: float) -> np.ndarray:
    """Indices into a (T, ...) trajectory sampled every ``dt`` [s] for a ``fps`` video."""
    if n_steps < 1:
        raise ValueError("empty trajectory")
    duration = (n_steps - 1) * dt
    times = np.arange(0.0, duration + 1e-9, 1.0 / fps)
    return np.minimum(np.round(times / dt).astype(int), n_steps - 1)


def _robot_com_x(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """x of the centre of mass of everything below the world body [m]."""
    mass = m.body_mass[1:]
    return float(mass @ d.xipos[1:, 0] / mass.sum())


def _bar_height(m: mujoco.MjModel) -> float:
    zs = [m.geom_pos[g, 2] for g in range(m.ngeom) if (m.geom(g).name or "").startswith("bar")]
    return float(np.mean(zs)) if zs else float(m.stat.center[2])


def render_frames(
    m: mujoco.MjModel,
    qpos_traj: np.ndarray,
    width: int = 640,
    height: int = 480,
    camera: Camera = SIDE_CAMERA,
    dt: float | None = None,
) -> Iterator[np.ndarray]:
    """Yield one (height, width, 3) uint8 image per row of ``qpos_traj`` (T, nq).

    The camera's x follows the robot's centre of mass through a first-order
    filter with time constant ``camera.smooth`` [s]; rows are ``dt`` apart
    (default ``m.opt.timestep``) for that filter.
    """
    gl_backend()
    qpos_traj = np.asarray(qpos_traj, np.float64)
    if qpos_traj.ndim != 2 or qpos_traj.shape[1] != m.nq:
        raise ValueError(f"qpos_traj must be (T, {m.nq}), got {qpos_traj.shape}")
    m = _render_model(m, width, height, camera)
    dt = float(m.opt.timestep) if dt is None else dt
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation, cam.distance = 90.0, camera.elevation, camera.distance
    z = _bar_height(m) - 0.35 if camera.lookat_z is None else camera.lookat_z
    renderer = mujoco.Renderer(m, height, width)
    try:
        x = None
        for qpos in qpos_traj:
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            target = _robot_com_x(m, d)
            a = 1.0 if x is None or camera.smooth <= 0 else min(1.0, dt / camera.smooth)
            x = target if x is None else x + a * (target - x)
            cam.lookat[:] = (x, 0.0, z)
            renderer.update_scene(d, camera=cam)
            _add_backdrop(renderer.scene, x, z)
            yield renderer.render()
    finally:
        renderer.close()


def _add_backdrop(scene: mujoco.MjvScene, x: float, z: float) -> None:
    """A light wall behind the bars (the model has no skybox), so the robot reads well."""
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        mujoco.mjtGeom.mjGEOM_BOX,
        np.array([6.0, 0.01, 3.0]),
        np.array([x, 0.6, z]),
        np.eye(3).ravel(),
        np.array([0.78, 0.8, 0.84, 1.0], np.float32),
    )
    scene.ngeom += 1


def _render_model(m: mujoco.MjModel, width: int, height: int, camera: Camera) -> mujoco.MjModel:
    """A copy of ``m`` with a framebuffer of at least width x height and the camera's lighting."""
    import copy

    m = copy.copy(m)
    m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
    m.vis.global_.offheight = max(height, m.vis.global_.offheight)
    if camera.fovy is not None:
        m.vis.global_.fovy = camera.fovy
    m.vis.headlight.diffuse[:] = camera.headlight
    m.vis.headlight.ambient[:] = 0.6 * camera.headlight
    m.vis.headlight.active = 1
    return m


def render_video(
    m: mujoco.MjModel,
    qpos_traj: np.ndarray,
    path: str | os.PathLike,
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    camera: Camera = SIDE_CAMERA,
    dt: float | None = None,
) -> Path:
    """Render ``qpos_traj`` (T, nq), rows ``dt`` [s] apart (default ``m.opt.timestep``), to a video.

    Writes ``path`` as mp4 when imageio-ffmpeg is installed, otherwise the
    same name with suffix ``.gif``; returns the path written.  Width and
    height should be multiples of 16 for mp4.  Raises :class:`RenderError`
    if no offscreen GL backend works (nothing is written then).
    """
    import imageio.v2 as imageio

    if not fps > 0 or width < 16 or height < 16:
        raise ValueError(f"need fps > 0 and a size of at least 16x16, got {fps}, {width}x{height}")
    path = Path(path)
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
    gl_backend()  # fail before creating anything
    dt = float(m.opt.timestep) if dt is None else float(dt)
    qpos_traj = np.asarray(qpos_traj)
    idx = frame_indices(len(qpos_traj), dt, fps)
    mp4 = path.suffix.lower() == ".mp4" and has_ffmpeg()
    if not mp4:
        path = path.with_suffix(".gif")
    # The tracking filter runs on the sampled frames, so its step is the frame period.
    frames = render_frames(
        m,
        qpos_traj[idx],
        width,
        height,
        camera,
        dt=float(np.mean(np.diff(idx)) * dt) if len(idx) > 1 else dt,
    )
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # imageio-ffmpeg starts ffmpeg with subprocess (fork + exec at once), which JAX's
        # fork warning flags although the child runs no Python.
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        if mp4:
            writer = imageio.get_writer(
                tmp,
                format="FFMPEG",
                fps=fps,
                codec="libx264",
                quality=7,
                macro_block_size=16,
                ffmpeg_log_level="error",
            )
        else:
            writer = imageio.get_writer(tmp, format="GIF", duration=1000.0 / fps, loop=0)
        with writer:
            for frame in frames:
                writer.append_data(frame)
    return path


# --- drawings (matplotlib, no GL) -----------------------------------------------------


def _outline(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> np.ndarray | None:
    """x-z outline (k, 2) of geom ``g`` seen along y, or None for an end-on disc / other type."""
    from scipy.spatial import ConvexHull

    t = m.geom_type[g]
    pos, mat, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        pts = (pos + (corners * size) @ mat.T)[:, [0, 2]]
        return pts[ConvexHull(pts).vertices]
    if t in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        half = (mat[:, 2] * size[1])[[0, 2]]
        if np.hypot(*half) < 1e-9:
            return None
        ang = np.arctan2(half[1], half[0])
        th = np.linspace(-np.pi / 2, np.pi / 2, 10)
        a, b = pos[[0, 2]] - half, pos[[0, 2]] + half
        cap_b = b + size[0] * np.stack([np.cos(ang + th), np.sin(ang + th)], 1)
        cap_a = a + size[0] * np.stack([np.cos(ang + np.pi + th), np.sin(ang + np.pi + th)], 1)
        return np.vstack([cap_b, cap_a])
    return None


def _draw_robot(ax, m: mujoco.MjModel, d: mujoco.MjData, color, alpha: float, z: float) -> None:
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == 0:  # world: bars and floor are drawn once
            continue
        out = _outline(m, d, g)
        if out is None and m.geom_type[g] in (
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            mujoco.mjtGeom.mjGEOM_SPHERE,
        ):
            ax.add_patch(
                Circle(
                    d.geom_xpos[g, [0, 2]], m.geom_size[g, 0], fc=color, alpha=alpha, lw=0, zorder=z
                )
            )
        elif out is not None:
            ax.add_patch(
                Polygon(out, closed=True, fc=color, ec="k", lw=0.15, alpha=alpha, zorder=z)
            )


def motion_trail(
    m: mujoco.MjModel,
    qpos_traj: np.ndarray,
    path: str | os.PathLike,
    n_frames: int = 8,
    title: str = "",
    trace_sites: Sequence[str] = ("grasp_a", "grasp_b"),
) -> Path:
    """Fig.-6-style PNG: the robot at ``n_frames`` evenly spaced rows of ``qpos_traj`` (T, nq).

    Earlier instants are drawn lighter and behind later ones; the paths of
    ``trace_sites`` over the whole trajectory are drawn as thin lines and the
    bars as discs.  Returns ``path``.
    """
    qpos_traj = np.asarray(qpos_traj, np.float64)
    if qpos_traj.ndim != 2 or qpos_traj.shape[1] != m.nq or len(qpos_traj) == 0:
        raise ValueError(f"qpos_traj must be (T, {m.nq}) with T >= 1, got {qpos_traj.shape}")
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    d = mujoco.MjData(m)
    idx = np.unique(np.linspace(0, len(qpos_traj) - 1, n_frames).round().astype(int))
    fig, ax = plt.subplots(figsize=(8, 5), dpi=150)
    cmap = plt.get_cmap("Blues")
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    sites = [m.site(s).id for s in trace_sites if s in [m.site(i).name for i in range(m.nsite)]]
    paths = np.zeros((len(sites), len(qpos_traj), 2))
    for i, qpos in enumerate(qpos_traj):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        paths[:, i] = d.site_xpos[sites][:, [0, 2]]
    for k, i in enumerate(idx):
        frac = (k + 1) / len(idx)
        d.qpos[:] = qpos_traj[i]
        mujoco.mj_kinematics(m, d)
        _draw_robot(ax, m, d, cmap(0.3 + 0.65 * frac), alpha=0.2 + 0.8 * frac, z=2 + k)
        pts = d.xpos[1:, [0, 2]]
        lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
    for p, c in zip(paths, ("tab:red", "tab:green"), strict=False):
        ax.plot(p[:, 0], p[:, 1], color=c, lw=0.8, ls="--", zorder=1.5)
    lo, hi = (
        np.minimum(lo, paths.reshape(-1, 2).min(0)),
        np.maximum(hi, paths.reshape(-1, 2).max(0)),
    )
    for g in range(m.ngeom):
        name = m.geom(g).name or ""
        xz = m.geom_pos[g, [0, 2]]
        if name.startswith("bar") and lo[0] - 0.1 <= xz[0] <= hi[0] + 0.1:  # bars near the robot
            ax.add_patch(
                Circle(xz, m.geom_size[g, 0], fc=m.geom_rgba[g, :3], ec="k", lw=0.5, zorder=50)
            )
            lo, hi = np.minimum(lo, xz - 0.05), np.maximum(hi, xz + 0.05)
    pad = 0.08
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    span = (hi - lo) + 2 * pad
    fig.set_size_inches(8.0, float(np.clip(8.0 * span[1] / span[0] + 0.8, 2.5, 9.0)))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title or f"motion trail: {len(idx)} instants, light = earlier")
    fig.tight_layout()
    return _save_fig(fig, Path(path))


def plot_joints(
    t: np.ndarray,
    q: np.ndarray,
    ref_t: np.ndarray,
    ref_q: np.ndarray,
    path: str | os.PathLike,
    events: Sequence[float] = (),
    title: str = "",
) -> Path:
    """Joint angles q (T, 2) [rad] at times t (T,) [s] against the reference (ref_t, ref_q (N, 2)).

    Plotted in degrees; ``events`` (times [s], e.g. hand swaps) are drawn as
    vertical lines.  NaN in ``ref_q`` leaves gaps.  Returns ``path``.
    """
    t, q, ref_t, ref_q = (np.asarray(a, np.float64) for a in (t, q, ref_t, ref_q))
    if q.shape != (len(t), 2) or ref_q.shape != (len(ref_t), 2):
        raise ValueError(f"need q (T, 2) and ref_q (N, 2), got {q.shape} and {ref_q.shape}")
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), dpi=120, sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, np.degrees(q[:, j]), color="tab:blue", lw=1.2, label="simulation")
        ax.plot(ref_t, np.degrees(ref_q[:, j]), color="k", lw=1.0, ls="--", label="reference")
        for e in events:
            ax.axvline(e, color="0.6", lw=0.7, ls=":")
        ax.set_ylabel(f"q{j + 1} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "joint angles in the holding frame")
    fig.tight_layout()
    return _save_fig(fig, Path(path))
