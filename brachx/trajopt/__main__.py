"""``python -m brachx.trajopt``: solve the nominal swing (or a variant), print, write the npz.

``[--N 41] [--T 0.8] [--u_max 12] [--hand_b M] [--release_torque U --release_time T]
[--approach_time T --approach_margin M --approach_slope S] [--target_deg Q1 Q2] [--out F]``
"""

from __future__ import annotations

import argparse
import sys

import jax.numpy as jnp
import numpy as np

from brachx.robot import swing_model
from brachx.robot.config import default_robot
from brachx.trajopt.io import save_solution
from brachx.trajopt.problem import (
    DEFAULT_HORIZON,
    DEFAULT_NUM_NODES,
    TrajoptInputError,
    check_request,
    enable_float64,
    rest_state,
)
from brachx.trajopt.solver import SolverOptions, report, solve_checked
from brachx.trajopt.swing import approach_side, release_floor, swing_problem


def main(argv: list[str] | None = None) -> int:
    """Solve the nominal problem (or a variant), print the report, write the npz."""
    ap = argparse.ArgumentParser(prog="python -m brachx.trajopt", description=main.__doc__)
    ap.add_argument("--N", type=int, default=DEFAULT_NUM_NODES, help="collocation nodes")
    ap.add_argument("--T", type=float, default=DEFAULT_HORIZON, help="horizon [s]")
    ap.add_argument("--u_max", type=float, default=None, help="torque bound [N m]")
    ap.add_argument("--target_deg", type=float, nargs=2, default=None, help="(q1, q2) [deg]")
    ap.add_argument("--out", type=str, default="", help="write the solution here (.npz)")
    ap.add_argument("--float32", action="store_true", help="solve in float32")
    ap.add_argument(
        "--max_iterations", type=int, default=400, help="solver iterations (servo: ~180 needed)"
    )
    ap.add_argument(
        "--hand_b",
        choices=swing_model.HAND_B_MODES,
        default=swing_model.DEFAULT_HAND_B,
        help="swing model of the swinging hand (servo: as the full model moves it)",
    )
    ap.add_argument("--release_torque", type=float, default=None, help="release floor u_r [N m]")
    ap.add_argument(
        "--release_time",
        type=float,
        default=None,
        help="release floor t_r [s]; both default to trajopt.swing.release_floor(hand_b)",
    )
    ap.add_argument("--approach_time", type=float, default=None, help="approach window t_a [s]")
    ap.add_argument(
        "--approach_margin",
        type=float,
        default=None,
        help="approach overshoot m_a [m]",
    )
    ap.add_argument(
        "--approach_slope",
        type=float,
        default=None,
        help="approach wedge s_a [-]; the three default to trajopt.swing.approach_side(hand_b)",
    )
    args = ap.parse_args(argv)
    if not args.float32:
        enable_float64()
    cfg = default_robot()
    try:
        check_request(args.N, args.T, -(args.u_max or 1.0), args.u_max or 1.0)

        def given_or(defaults: tuple[float, ...], *flags: float | None) -> tuple[float, ...]:
            return tuple(d if v is None else v for d, v in zip(defaults, flags, strict=True))

        release = given_or(release_floor(args.hand_b), args.release_torque, args.release_time)
        approach = given_or(
            approach_side(args.hand_b),
            args.approach_time,
            args.approach_margin,
            args.approach_slope,
        )
        problem = swing_problem(
            cfg,
            horizon=args.T,
            u_max=args.u_max,
            hand_b=args.hand_b,
            release=release,
            approach=approach,
        )
        if args.target_deg is not None:
            problem = problem._replace(
                xf=jnp.asarray(rest_state(np.radians(args.target_deg)), problem.xf.dtype)
            )
        sol = solve_checked(
            problem, SolverOptions(num_nodes=args.N, max_iterations=args.max_iterations)
        )
    except (TrajoptInputError, ValueError) as err:
        print(f"trajopt: {err}", file=sys.stderr)
        return 1
    print(f"trajopt: N = {args.N}, T = {args.T} s: {report(sol)}")
    if args.out and bool(sol.converged):
        print(f"trajopt: wrote {save_solution(args.out, problem, sol)}")
    elif args.out:
        print("trajopt: nothing written (did not converge)", file=sys.stderr)
    return 0 if bool(sol.converged) else 1


if __name__ == "__main__":
    sys.exit(main())
