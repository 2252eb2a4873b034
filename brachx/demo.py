"""The main job on the embedded default robot: ``python -m brachx.demo [--out DIR]``.

Builds the full and swing models from the default config, closes hand A on
its bar, lets the robot swing passively from that grip in MuJoCo C and in
MJX, prints a summary and writes a side-view PNG of the robot on its bars.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import mujoco
import numpy as np
from mujoco import mjx

from brachx import grasp, hand, model, sim, swing_model
from brachx.config import default_robot


def run(out: Path, seconds: float = 1.5) -> dict:
    """Run the passive-swing demo, write ``out/robot.png``; return the summary."""
    cfg = default_robot()
    full = model.build_full_model(cfg)
    swing = swing_model.build_swing_model(cfg)
    params = swing_model.acrobot_params(swing)
    qpos0 = grasp.closed_start_qpos(cfg)
    n = int(round(seconds / full.opt.timestep))
    policy, record = grasp.hold_policy(full), grasp.grasp_record(full)

    d = mujoco.MjData(full)
    d.qpos[:] = qpos0
    mujoco.mj_forward(full, d)
    t0 = time.perf_counter()
    rec_c = sim.c_rollout(full, d, n, policy, record)
    c_seconds = time.perf_counter() - t0
    qpos_c = d.qpos.copy()

    mx = mjx.put_model(full)
    roll = jax.jit(lambda d0: sim.mjx_rollout(mx, d0, n, policy, record))
    t0 = time.perf_counter()
    d_mjx, rec_m = roll(sim.make_data(mx, qpos0))
    jax.block_until_ready(rec_m)
    mjx_seconds = time.perf_counter() - t0

    slip_c = float(np.linalg.norm(rec_c["grasp"][-1] - rec_c["grasp"][0]))
    slip_m = float(np.linalg.norm(np.asarray(rec_m["grasp"][-1] - rec_m["grasp"][0])))
    wrist = model.joint_qpos_index(full, "wrist_a")
    png = out / "robot.png"
    from brachx import draw  # matplotlib only when drawing

    draw.save_snapshots(
        full,
        [qpos0, qpos_c],
        png,
        title=f"start posture and after {seconds:.1f} s of passive swing (MuJoCo C)",
    )
    summary = {
        "nq": full.nq,
        "nu": full.nu,
        "hand_dof": hand.HAND_DOF,
        "link_plus_hand_mass_kg": [float(params.mass[1]), cfg.link_mass1 + hand.hand_mass()],
        "bar_spacing_m": cfg.spacing,
        "steps": n,
        "c_seconds": c_seconds,
        "mjx_compile_and_run_seconds": mjx_seconds,
        "slip_c_m": slip_c,
        "slip_mjx_m": slip_m,
        "q1_end_c_deg": float(np.degrees(qpos_c[wrist])),
        "q1_end_mjx_deg": float(np.degrees(np.asarray(d_mjx.qpos[wrist]))),
        "png": str(png),
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    ap.add_argument("--seconds", type=float, default=1.5, help="simulated time [s]")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be > 0, got {args.seconds}")
    s = run(args.out, args.seconds)
    print("brachx demo: passive swing from a friction grip (default robot)")
    print(f"  model: nq={s['nq']} actuators={s['nu']} ({s['hand_dof']} finger DOF per hand)")
    m2, m1 = s["link_plus_hand_mass_kg"]
    print(f"  link + hand mass: {m1:.3f} kg (link 1), {m2:.3f} kg (link 2)")
    print(f"  bar spacing: {s['bar_spacing_m']:.4f} m")
    print(
        f"  {s['steps']} steps: MuJoCo C {s['c_seconds']:.2f} s,"
        f" MJX (compile + run) {s['mjx_compile_and_run_seconds']:.2f} s"
    )
    print(
        f"  grip slip after the swing: C {1000 * s['slip_c_m']:.2f} mm,"
        f" MJX {1000 * s['slip_mjx_m']:.2f} mm"
    )
    print(f"  final q1: C {s['q1_end_c_deg']:.2f} deg, MJX {s['q1_end_mjx_deg']:.2f} deg")
    print(f"  wrote {s['png']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
