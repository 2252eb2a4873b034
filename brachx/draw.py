"""Side-view drawings of the robot (x-z projection of its geoms) with matplotlib.

No OpenGL is needed, so this works on any headless machine; offscreen MuJoCo
rendering is used for videos elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

_CORNERS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (monotone chain), counter-clockwise."""
    pts = sorted(map(tuple, points))

    def half(seq):
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def draw_geoms(ax, model: mujoco.MjModel, data: mujoco.MjData, alpha: float = 1.0) -> None:
    """Draw boxes and capsules of ``data``'s configuration on ``ax`` (x right, z up)."""
    for g in range(model.ngeom):
        gtype = model.geom_type[g]
        pos = data.geom_xpos[g]
        mat = data.geom_xmat[g].reshape(3, 3)
        rgba = model.geom_rgba[g].copy()
        rgba[3] *= alpha
        size = model.geom_size[g]
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            pts = pos + (_CORNERS * size) @ mat.T
            ax.add_patch(Polygon(_hull(pts[:, [0, 2]]), closed=True, fc=rgba, ec="k", lw=0.2))
        elif gtype in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
            axis = mat[:, 2] * size[1]
            a, b = pos - axis, pos + axis
            if np.hypot(*(b - a)[[0, 2]]) < 1e-9:  # seen end-on: a disc
                ax.add_patch(plt.Circle((pos[0], pos[2]), size[0], fc=rgba, ec="k", lw=0.3))
                continue
            # Draw a capsule as a polygon: the segment's outline plus round caps.
            d = (b - a)[[0, 2]]
            d = d / np.linalg.norm(d)
            ang = np.arctan2(d[1], d[0])
            th1 = np.linspace(ang + np.pi / 2, ang + 3 * np.pi / 2, 12)
            th2 = np.linspace(ang - np.pi / 2, ang + np.pi / 2, 12)
            cap_a = a[[0, 2]] + size[0] * np.stack([np.cos(th1), np.sin(th1)], 1)
            cap_b = b[[0, 2]] + size[0] * np.stack([np.cos(th2), np.sin(th2)], 1)
            ax.add_patch(Polygon(np.vstack([cap_a, cap_b]), closed=True, fc=rgba, ec="k", lw=0.2))


def save_snapshots(
    model: mujoco.MjModel,
    qpos_frames: Sequence[np.ndarray],
    path: Path,
    title: str = "",
    xlim: tuple[float, float] | None = None,
    zlim: tuple[float, float] | None = None,
) -> Path:
    """Overlay of configurations ``qpos_frames`` (later ones darker), saved as PNG."""
    data = mujoco.MjData(model)
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    n = len(qpos_frames)
    for i, qpos in enumerate(qpos_frames):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        draw_geoms(ax, model, data, alpha=0.25 + 0.75 * (i + 1) / n)
    ax.set_aspect("equal")
    if xlim:
        ax.set_xlim(*xlim)
    if zlim:
        ax.set_ylim(*zlim)
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
