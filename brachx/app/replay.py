"""Replay a brachiation episode in MuJoCo C and write its video, joint plot and motion trail.

``python -m brachx.replay --run WORKDIR --cell NAME --episode I --out DIR`` instead replays
episode I of a cell of an eval or Table 1 run in MJX and in MuJoCo C
(:mod:`brachx.app.replay_episode`).

``python -m brachx.replay --out DIR --flight GAP`` replays one ricochetal move over a gap of
``GAP`` m beyond reach (:func:`run_flight`): its joints against the move's reference, the
trail of the swing and the flight arc up to the catch, and the video.

``python -m brachx.replay --out DIR [--seconds S] [--grasp teacher|regressor]
[--grasp-checkpoint DIR] [--no-video]`` runs the shipped reference with the PD
swing controller (paper Eq. 7) and writes into ``DIR``:

* ``episode.mp4`` (``episode.gif`` without imageio-ffmpeg): offscreen MuJoCo
  render from a side camera that follows the robot;
* ``joints.png``: (q1, q2) in the holding frame against the reference;
* ``trail.png``: the first swing drawn at several instants, fading (Fig. 6);
* ``replay.json``: what was run and what was written.

The pieces are separate so another swing controller plugs in:
:func:`run_episode` takes any ``swing_fn(obs (5,), ctrl) -> elbow torque`` (see
:func:`brachx.control.brachiation.observe`), and :func:`write_outputs` takes any
trajectory.  With no OpenGL backend the plots are still written and the video
step fails with a one-line message (exit 3); ``--no-video`` skips it.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from brachx.app import cli
from brachx.utils.errors import CheckpointError, InputError, one_line
from brachx.utils.files import write_json_atomic
from brachx.utils.paths import CHECKPOINTS_DIR

EXIT_NO_VIDEO = 3
DEFAULT_CHECKPOINT = CHECKPOINTS_DIR / "grasp_net"  # the shipped grasp regressor
DEFAULT_GAIL = CHECKPOINTS_DIR / "gail"  # the shipped GAIL policy
CATCH_SHOWN = 0.3  # a flight replay's outputs end this long after the move's planned catch [s]


class Trajectory(NamedTuple):
    """A recorded episode (row i is the state after control step i)."""

    qpos: np.ndarray  # (T, nq) [m | rad]
    phase: np.ndarray  # (T,) int: SWING, HOLD, RELEASE (brachiation constants)
    swing: np.ndarray  # (T,) int: index of the current swing
    holding: np.ndarray  # (T,) int: 0 hand A holds, 1 hand B holds
    dt: float  # time between rows [s]


def robot_for(seconds: float, swing_period: float):
    """The default robot with enough bars for ``seconds`` of swings of ``swing_period`` [s]."""
    from brachx.robot.config import default_robot

    cfg = default_robot()
    swings = int(np.ceil(seconds / swing_period)) + 1
    return cfg.replace(bar_count=max(cfg.bar_count, cfg.first_bar + 2 + swings))


def run_episode(
    m: Any,
    cfg: Any,
    seconds: float,
    grasp_fn: Callable,
    swing_fn: Callable | None = None,
    ref: Any = None,
    gains: Any = None,
    qpos0: np.ndarray | None = None,
    on_step: Callable | None = None,
) -> Trajectory:
    """``seconds`` of brachiation in MuJoCo C from hand A's closed grip on bar ``first_bar``.

    ``swing_fn(obs (5,), ctrl) -> elbow torque [N m]`` defaults to the PD tracker of
    ``ref`` (default: the shipped reference) with ``gains`` (default gains); ``on_step``
    reads each step's ``MjData`` (:func:`brachx.control.brachiation.c_episode`).
    """
    from brachx.control import brachiation, grasp, pd

    ref = pd.load_reference() if ref is None else ref
    gains = brachiation.default_gains() if gains is None else gains
    swing_fn = brachiation.pd_swing(ref, gains) if swing_fn is None else swing_fn
    qpos0 = grasp.closed_start_qpos(cfg) if qpos0 is None else qpos0
    n = int(round(seconds / m.opt.timestep))
    qs, phases = brachiation.c_episode(
        m, swing_fn, gains, grasp_fn, qpos0, n, cfg.first_bar + 1, on_step
    )
    ph = np.array([p[:3] for p in phases], int).reshape(-1, 3)
    return Trajectory(qs, ph[:, 0], ph[:, 1], ph[:, 2], float(m.opt.timestep))


def joint_series(m: Any, traj: Trajectory, ref: Any, ref_b: Any = None) -> dict[str, np.ndarray]:
    """Holding-frame q (T, 2) of the trajectory, the reference at each row's swing time, events.

    ``ref_b``: the reference of the swings in which hand B holds (default: ``ref``); a
    ``ref`` with a leading swing axis (a course's plans) gives every swing its own.
    Returns t (T,), q (T, 2), ref_q (T, 2) [rad] and swap_t (k,) [s], the times
    at which the holding hand changed.
    """
    import jax
    import jax.numpy as jnp

    from brachx.control import brachiation, pd

    lay = brachiation.layout(m)
    frame = jax.jit(
        jax.vmap(lambda qp, h: brachiation.holding_frame(lay, qp, jnp.zeros(m.nv), h)[0])
    )
    q = np.asarray(frame(jnp.asarray(traj.qpos, jnp.float32), jnp.asarray(traj.holding)))
    t = (np.arange(len(traj.qpos)) + 1) * traj.dt
    starts = np.r_[0, np.flatnonzero(np.diff(traj.swing) != 0) + 1]
    start_t = np.zeros(int(traj.swing.max()) + 1 if len(traj.swing) else 1)
    for i in starts:
        start_t[traj.swing[i]] = t[i] - traj.dt if i == 0 else t[i]
    t_swing = t - start_t[traj.swing]
    ts = jnp.asarray(t_swing, jnp.float32)
    at = jax.jit(jax.vmap(lambda r, tk: pd.reference_at(r, tk)[0][:2], in_axes=(None, 0)))
    if np.ndim(ref.t) == 2:  # one plan per swing (a course): each row reads its swing's
        k = jnp.asarray(np.clip(traj.swing, 0, np.shape(ref.t)[0] - 1))
        pick = lambda kk, tk: pd.reference_at(jax.tree.map(lambda a: a[kk], ref), tk)[0][:2]  # noqa: E731
        ref_q = np.asarray(jax.jit(jax.vmap(pick))(k, ts), np.float64)
    else:
        ref_q = np.asarray(at(ref, ts), np.float64)
    if ref_b is not None:
        ref_q = np.where(traj.holding[:, None] == 1, np.asarray(at(ref_b, ts), np.float64), ref_q)
    swap = np.flatnonzero(np.diff(traj.holding) != 0) + 1
    return {"t": t, "q": q, "ref_q": ref_q, "swap_t": t[swap]}


def tracking_rmse_deg(js: dict[str, np.ndarray]) -> list[float]:
    """RMS of (q1, q2) - reference of a :func:`joint_series` [deg], the difference wrapped
    to [-pi, pi) (q1 passes pi in a flight)."""
    err = np.mod(js["q"] - js["ref_q"] + np.pi, 2 * np.pi) - np.pi
    return np.degrees(np.sqrt(np.mean(err**2, axis=0))).tolist()


def head(traj: Trajectory, rows: int) -> Trajectory:
    """The first ``rows`` rows of ``traj``."""
    return traj._replace(
        **{f: getattr(traj, f)[:rows] for f in ("qpos", "phase", "swing", "holding")}
    )


def first_swing(traj: Trajectory, margin: float = 0.1) -> slice:
    """Rows of swing 0 up to ``margin`` [s] into its hold (all of it if it never holds)."""
    from brachx.control import brachiation

    hold = np.flatnonzero((traj.swing == 0) & (traj.phase == brachiation.HOLD))
    end = len(traj.qpos) if len(hold) == 0 else int(hold[0] + margin / traj.dt)
    return slice(0, min(end, len(traj.qpos)))


def write_outputs(
    m: Any,
    traj: Trajectory,
    ref: Any,
    out: str | os.PathLike,
    video: bool = True,
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    trail_frames: int = 8,
    label: str = "PD swing",
    ref_b: Any = None,
    seconds: float | None = None,
) -> dict[str, Any]:
    """Write joints.png, trail.png and (if ``video``) the video of ``traj`` into ``out``.

    ``ref_b``: the reference while hand B holds (default ``ref``); ``seconds``: show only
    the first ``seconds`` of ``traj`` (default: all of it).

    Returns what was written.  A missing GL backend raises
    :class:`brachx.app.render.RenderError` *after* the two pictures are written.
    """
    from brachx.app import render

    out = Path(out)
    if seconds is not None:
        traj = head(traj, max(1, int(round(seconds / traj.dt))))
    js = joint_series(m, traj, ref, ref_b)
    written: dict[str, Any] = {}
    written["joints"] = str(
        render.plot_joints(
            js["t"],
            js["q"],
            js["t"],
            js["ref_q"],
            out / "joints.png",
            events=js["swap_t"],
            title=f"{label}: joint angles in the holding frame (dotted: hand swaps)",
        )
    )
    sl = first_swing(traj)
    written["trail"] = str(
        render.motion_trail(
            m,
            traj.qpos[sl],
            out / "trail.png",
            n_frames=trail_frames,
            title=f"{label}: first swing, {sl.stop * traj.dt:.2f} s, light = earlier",
        )
    )
    written["tracking_rmse_deg"] = tracking_rmse_deg(js)
    if video:
        t0 = time.perf_counter()
        path = render.render_video(
            m, traj.qpos, out / "episode.mp4", fps=fps, width=width, height=height, dt=traj.dt
        )
        written |= {
            "video": str(path),
            "video_frames": len(render.frame_indices(len(traj.qpos), traj.dt, fps)),
            "video_fps": fps,
            "video_size": [width, height],
            "video_bytes": path.stat().st_size,
            "gl_backend": render.gl_backend(),
            "render_s": time.perf_counter() - t0,
        }
    return written


def run(
    out: str | os.PathLike,
    seconds: float = 4.5,
    grasp_kind: str = "teacher",
    checkpoint: str | os.PathLike | None = None,
    video: bool = True,
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    swing: str = "pd",
    gail_checkpoint: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """The replay job (PD on the shipped reference, or the GAIL policy of a checkpoint).

    Returns the summary written to replay.json.
    """
    from brachx.control import brachiation, pd
    from brachx.learn import grasp_net
    from brachx.robot import mjcf

    ref = pd.load_reference()
    cfg = robot_for(seconds, float(ref.t[-1]) + 1.0)
    # fails before anything is written
    grasp_fn = grasp_net.grasp_controller(grasp_kind, cfg.finger_torque_limit, checkpoint)
    swing_fn = None
    if swing == "gail":
        from brachx.learn import gail

        swing_fn = gail.gail_swing(str(gail_checkpoint or DEFAULT_GAIL), cfg=cfg)
    m = mjcf.build_full_model(cfg)
    t0 = time.perf_counter()
    traj = run_episode(m, cfg, seconds, grasp_fn, swing_fn=swing_fn, ref=ref)
    sim_s = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "seconds": seconds,
        "steps": len(traj.qpos),
        "grasp": grasp_kind,
        "grasp_checkpoint": str(checkpoint or DEFAULT_CHECKPOINT)
        if grasp_kind == "regressor"
        else "",
        "swing": swing,
        "bars": cfg.bar_count,
        "swings_started": int(traj.swing.max()) + 1,
        "holds_reached": int(len(np.unique(traj.swing[traj.phase == brachiation.HOLD]))),
        "finite": bool(np.all(np.isfinite(traj.qpos))),
        "simulate_s": sim_s,
    }
    out = Path(out)
    try:
        label = "PD swing" if swing == "pd" else "GAIL swing"
        summary |= write_outputs(m, traj, ref, out, video, fps, width, height, label=label)
    finally:
        write_json_atomic(out / "replay.json", summary)
    return summary


def plan_move(cfg: Any, gap: float) -> tuple[Any, Any, str]:
    """(problem, solution, solver) of the robot ``cfg``'s ricochetal move over ``gap`` [m]
    from its start posture: CasADi + IPOPT where casadi is installed (0.5 s), else the JAX
    solver (about a minute here); the wrists locked at the planned release either way.  An
    InputError names a gap no move crosses."""
    import jax
    import jax.numpy as jnp
    from jax.experimental import enable_x64

    from brachx.trajopt import ricochet

    with enable_x64():
        if importlib.util.find_spec("casadi") is not None:
            from brachx.trajopt import ricochet_ipopt

            r = ricochet_ipopt.plan_flight(cfg, gap)
            prob = ricochet.make_problem(cfg, gap=gap, locks=r["locks"])
            sol, solver = ricochet_ipopt.as_solution(r), "ipopt"
        else:
            probs, sols = ricochet.plan_flights([cfg], gap)
            prob, sol = jax.tree.map(lambda a: a[0], (probs, sols))
            solver = "jax"
        if not bool(np.asarray(sol.converged)):
            raise InputError(
                f"--flight={gap}: no move crosses this gap (max violation "
                f"{float(np.asarray(sol.max_violation)):.2e})"
            )
        f32 = lambda t: jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), t)  # noqa: E731
        return f32(prob), f32(sol), solver


def run_flight(
    out: str | os.PathLike,
    gap: float,
    grasp_kind: str = "teacher",
    checkpoint: str | os.PathLike | None = None,
    video: bool = True,
    look: tuple[float, int, int] = (30.0, 640, 480),
) -> dict[str, Any]:
    """The replay of one ricochetal move over ``gap`` [m] in MuJoCo C (the nominal robot
    from its start posture, bars: the old one, the holding one, the target ``gap`` ahead,
    one past it): swing, let-go, flight, catch, the hold and 1 s of holding after it; the
    joint plot against the move's reference (``brachx.control.ricochet.move_reference``),
    the motion trail of the swing and the flight arc up to the catch, and the video, all
    of the move and ``CATCH_SHOWN`` past it (the hold and a second more are simulated to
    check the grip: ``hand_b_to_target_bar_m`` at the end); ``look``: the video's fps,
    width and height.
    Returns the summary written to replay.json."""
    from brachx.control import brachiation, ricochet
    from brachx.learn import grasp_net
    from brachx.robot import course, mjcf
    from brachx.robot.config import ConfigError, default_robot

    cfg = default_robot().replace(bar_count=4)
    bars = course.flight_row(cfg, gap)
    try:
        m = mjcf.build_full_model(cfg, bars, flight=True)
    except ConfigError as err:
        raise InputError(f"--flight={gap}: {one_line(err)}") from err
    grasp_fn = grasp_net.grasp_controller(grasp_kind, cfg.finger_torque_limit, checkpoint)
    t0 = time.perf_counter()
    prob, sol, solver = plan_move(cfg, gap)
    plan_s = time.perf_counter() - t0
    ref = ricochet.move_reference(prob, sol)
    g = ricochet.move_gains(brachiation.default_gains(), sol)
    seconds = float(sol.t1 + sol.t2) + float(g.hold_time) + 1.0
    bar_force = BarForce(m, m.geom(f"bar{cfg.first_bar + 1}").id)
    t0 = time.perf_counter()
    traj = run_episode(
        m, cfg, seconds, grasp_fn, brachiation.pd_swing(ref, g), ref, g, on_step=bar_force
    )
    sim_s = time.perf_counter() - t0
    force = np.asarray(bar_force.net)  # (T,) [N]
    weight = float(sum(m.body_mass)) * float(-m.opt.gravity[2])
    touch = np.flatnonzero(force > 0)  # the target bar's first contact
    catch = slice(int(touch[0]), int(touch[0] + CATCH_SHOWN / traj.dt)) if len(touch) else None
    d = mujoco_data_at(m, traj.qpos[-1])
    held = float(np.linalg.norm(d.site("grasp_b").xpos[[0, 2]] - bars[2]))
    summary: dict[str, Any] = {
        "flight_gap": gap,
        "swing": f"flight over {gap:g} m ({solver} plan)",
        "solver": solver,
        "t1": float(sol.t1),
        "t2": float(sol.t2),
        "seconds": seconds,
        "steps": len(traj.qpos),
        "grasp": grasp_kind,
        "swings_started": int(traj.swing.max()) + 1,
        "holds_reached": int(len(np.unique(traj.swing[traj.phase == brachiation.HOLD]))),
        "hand_b_to_target_bar_m": held,  # at the end: on the bar within its radius
        # the net contact force on the target bar: its peak over the catch (CATCH_SHOWN from
        # the first contact) and its mean over the last 0.5 s, hanging [N]; the robot's weight
        "catch_peak_force_n": float(force[catch].max()) if catch else 0.0,
        "hang_force_n": float(force[-int(0.5 / traj.dt) :].mean()),
        "weight_n": weight,
        "finite": bool(np.all(np.isfinite(traj.qpos))),
        "plan_s": plan_s,
        "simulate_s": sim_s,
    }
    out = Path(out)
    try:
        # the move and its catch: past it the reference has ended and the holding frame
        # is still the released hand's, until the swap
        summary |= write_outputs(
            m, traj, ref, out, video, *look, label=f"flight over {gap:g} m",
            seconds=float(sol.t1 + sol.t2) + CATCH_SHOWN,
        )  # fmt: skip
        rows = int(round(float(sol.t1 + sol.t2) / traj.dt))  # the move alone
        summary["move_tracking_rmse_deg"] = tracking_rmse_deg(
            joint_series(m, head(traj, rows), ref)
        )
    finally:
        write_json_atomic(out / "replay.json", summary)
    return summary


class BarForce:
    """``on_step`` of :func:`run_episode`: per step, the magnitude of the net contact force
    on one bar geom (world frame, normal and friction together) in ``net`` [N]: the load the
    hand puts on the bar; the fingers' squeeze cancels out of the sum."""

    def __init__(self, m: Any, geom: int) -> None:
        self.m, self.geom, self.net = m, geom, []
        self._f = np.zeros(6)

    def __call__(self, d: Any) -> None:
        import mujoco

        total = np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            if self.geom in (c.geom1, c.geom2):
                mujoco.mj_contactForce(self.m, d, i, self._f)  # in the contact frame
                f = c.frame.reshape(3, 3).T @ self._f[:3]  # frame rows: normal, tangents
                total += f if c.geom2 == self.geom else -f  # the force on geom2 is +f
        self.net.append(float(np.linalg.norm(total)))


def mujoco_data_at(m: Any, qpos: np.ndarray) -> Any:
    """An ``MjData`` of ``m`` at ``qpos`` with its kinematics (site positions) computed."""
    import mujoco

    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return d


def add_video_args(ap: argparse.ArgumentParser) -> None:
    """The video flags of both replays: ``--no-video``, ``--fps``, ``--width``, ``--height``."""
    ap.add_argument("--no-video", action="store_true", help="write only the pictures")
    ap.add_argument("--fps", type=float, default=30.0, help="video frame rate [1/s]")
    ap.add_argument("--width", type=int, default=640, help="video width [px] (multiple of 16)")
    ap.add_argument("--height", type=int, default=480, help="video height [px] (multiple of 16)")


def output_args_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with the video flags or ``--out`` (None: nothing)."""
    if not 0 < args.fps <= 240:
        return f"--fps must be in (0, 240], got {args.fps}"
    if not (16 <= args.width <= 4096 and 16 <= args.height <= 4096):
        return f"--width/--height must be in [16, 4096], got {args.width}x{args.height}"
    if args.out.exists() and not args.out.is_dir():
        return f"--out {str(args.out)!r} exists and is not a directory"
    return None


def probe_video(no_video: bool) -> Exception | None:
    """Why no video can be rendered (None: it can, or none is asked for).  Call it before
    JAX starts its threads: the GL probe forks a subprocess."""
    from brachx.app import render

    if no_video:
        return None
    try:
        render.gl_backend()
    except render.RenderError as err:
        return err
    return None


def no_video_exit(prog: str, err: BaseException, out: Path) -> int:
    """The one line and exit code of a replay whose plots were written but not its video."""
    msg = f"no video: {one_line(err)} (the plots are in {out})"
    return cli.fail(prog, msg, EXIT_NO_VIDEO)


def main(argv: Sequence[str] | None = None) -> int:
    prog = "brachx.replay"
    ap = argparse.ArgumentParser(
        prog=prog,
        description=__doc__.splitlines()[0],
        epilog="With --run WORKDIR: an episode of an evaluation run in MJX and MuJoCo C"
        " (python -m brachx.replay --run WORKDIR --help).",
    )
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--seconds", type=float, default=4.5, help="simulated time [s]")
    ap.add_argument("--grasp", choices=("teacher", "regressor"), default="teacher")
    ap.add_argument("--grasp-checkpoint", type=Path, default=None, help="regressor checkpoint")
    ap.add_argument("--swing", choices=("pd", "gail"), default="pd", help="swing controller")
    ap.add_argument("--gail-checkpoint", type=Path, default=None, help="GAIL policy checkpoint")
    ap.add_argument("--flight", type=float, default=None, metavar="GAP",
                    help="replay one ricochetal move over a gap of GAP m beyond reach")  # fmt: skip
    add_video_args(ap)
    args = ap.parse_args(argv)
    if not 0 < args.seconds <= 120:
        return cli.fail(prog, f"--seconds must be in (0, 120], got {args.seconds}")
    if args.flight is not None and not (np.isfinite(args.flight) and args.flight > 0):
        return cli.fail(prog, f"--flight must be a finite gap > 0 m, got {args.flight}")
    if args.flight is not None and args.swing != "pd":
        return cli.fail(prog, "--flight runs the move's PD tracking: it takes no --swing")
    problem = output_args_problem(args)
    if problem:
        return cli.fail(prog, problem)
    if args.grasp_checkpoint is not None and args.grasp != "regressor":
        return cli.fail(prog, "--grasp-checkpoint needs --grasp regressor")
    ckpt = args.grasp_checkpoint or DEFAULT_CHECKPOINT
    if args.grasp == "regressor" and not Path(ckpt).is_dir():  # before the slow imports
        return cli.fail(prog, f"no grasp-net checkpoint at {ckpt}: directory does not exist")
    gail_ckpt = args.gail_checkpoint or DEFAULT_GAIL
    if args.swing == "gail" and not Path(gail_ckpt).is_dir():
        return cli.fail(prog, f"no GAIL checkpoint at {gail_ckpt}: directory does not exist")
    from brachx.app import render

    video_error = probe_video(args.no_video)
    video = not args.no_video and video_error is None
    look = (args.fps, args.width, args.height)
    try:
        if args.flight is not None:
            s = run_flight(args.out, args.flight, args.grasp, args.grasp_checkpoint, video, look)
        else:
            s = run(args.out, args.seconds, args.grasp, args.grasp_checkpoint, video, *look,
                    args.swing, gail_ckpt)  # fmt: skip
    except (
        CheckpointError,
        InputError,
        FileNotFoundError,
    ) as err:
        return cli.fail(prog, err)
    except render.RenderError as err:
        video_error = err
    if video_error is not None:
        return no_video_exit(prog, video_error, args.out)
    print(
        f"{prog}: {s['seconds']:g} s, {s['swings_started']} swings started,"
        f" {s['holds_reached']} holds reached ({s['swing']} swing, {s['grasp']} grasp)"
    )
    if "catch_peak_force_n" in s:
        print(f"  catch: peak net force on the bar {s['catch_peak_force_n']:.1f} N, hanging"
              f" {s['hang_force_n']:.1f} N (weight {s['weight_n']:.1f} N)")  # fmt: skip
    rmse = s.get("move_tracking_rmse_deg", s["tracking_rmse_deg"])
    what = "the move's" if "move_tracking_rmse_deg" in s else "tracking"
    print(f"  {what} RMSE q1 {rmse[0]:.2f} deg, q2 {rmse[1]:.2f} deg (holding frame)")
    for key in ("joints", "trail", "video"):
        if key in s:
            print(f"  wrote {s[key]}")
    if "video" in s:
        print(
            f"  video: {s['video_frames']} frames at {s['video_fps']:g} fps,"
            f" {s['video_size'][0]}x{s['video_size'][1]}, {s['video_bytes']} bytes,"
            f" {s['gl_backend']}, rendered in {s['render_s']:.1f} s"
        )
    print(f"  wrote {Path(args.out) / 'replay.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
