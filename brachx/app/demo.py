"""The main job on the embedded default robot: ``python -m brachx.demo [--out DIR]``.

End to end, on the CPU, in a few minutes:

1. solve the nominal swing (trapezoidal collocation, paper Eq. 3-6) and write
   it to ``out/nominal.npz``;
2. replay one episode of each controller in MuJoCo C and write a video, a
   joint-angle plot and a motion trail per controller;
3. evaluate PD (re-planned per episode) and the shipped GAIL policy
   (``checkpoints/gail``) with the shipped grasp regressor
   (``checkpoints/grasp_net``) on perturbed robots in one jit-compiled MJX
   batch each, over two swings per episode, and in the recovery test;
4. print the paper's Table 1 beside ours (demo-sized: ``--episodes`` per
   cell; the full table is ``python eval.py --config=configs/table1.py``).

The evaluation's rollout compiles in a background thread from the start
(:meth:`brachx.eval.runner.Runner.prepare`), beside steps 1 and 2 and the PD plans.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from brachx.utils.configs import load_config
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR


def demo_config(episodes: int, swings: int, controllers: str):
    """configs/table1.py with demo sizes."""
    c = load_config(CONFIGS_DIR / "table1.py")
    c.episodes, c.swings, c.chunk = episodes, swings, episodes
    c.controllers = controllers
    c.scales = "1"
    c.recovery_scales = "2"
    c.grasp_checkpoint = str(CHECKPOINTS_DIR / "grasp_net")
    c.gail_checkpoint = str(CHECKPOINTS_DIR / "gail")
    return c


def solve_nominal(out: Path) -> str:
    """Solve the default problem in float64, write out/nominal.npz; one line of report."""
    from jax.experimental import enable_x64

    from brachx import trajopt

    with enable_x64():
        # the nominal robot's servo swing model with the release floor and approach wedge
        problem = trajopt.swing_problem()
        t0 = time.perf_counter()
        sol = trajopt.solve_checked(problem, trajopt.SolverOptions(max_iterations=400))
        seconds = time.perf_counter() - t0
        path = trajopt.save_solution(out / "nominal.npz", problem, sol)
        return f"{trajopt.report(sol)} ({seconds:.1f} s incl. compile) -> {path}"


def run(
    out: Path, episodes: int = 8, swings: int = 2, video: bool = True, controllers: str = "pd,gail"
) -> dict:
    """The demo; returns the Table-1 results."""
    from brachx.app import replay
    from brachx.eval.runner import Runner
    from brachx.jobs import table1

    out.mkdir(parents=True, exist_ok=True)
    config = demo_config(episodes, swings, controllers)
    settings = table1.validate(config)
    runner = Runner(config)
    # the first cell's rollout compiles in a background thread from here on
    first = settings["controllers"][0]
    _, scale, angles_only = table1.cell_plan(first, settings["recovery"], settings["scales"])[0]
    runner.prepare(first, scale, angles_only)
    print(f"[1/4] nominal swing: {solve_nominal(out)}", flush=True)
    # the replays run in MuJoCo C while XLA compiles the evaluation's rollout
    print("[2/4] replays (MuJoCo C):", flush=True)
    for ctrl in settings["controllers"]:
        swing = "gail" if ctrl == "gail" else "pd"
        s = replay.run(
            out / f"replay_{swing}",
            seconds=2 * swings + 0.5,
            grasp_kind="regressor",
            checkpoint=config.grasp_checkpoint,
            video=video,
            swing=swing,
            gail_checkpoint=config.gail_checkpoint,
        )
        files = ", ".join(str(s[k]) for k in ("video", "joints", "trail") if k in s)
        print(f"      {swing}: {s['holds_reached']} holds reached; wrote {files}", flush=True)
    print(
        f"[3/4] evaluating {settings['controllers']} on {episodes} perturbed robots x "
        f"{swings} swings (MJX, one compiled rollout shared by the controllers)",
        flush=True,
    )
    t0 = time.perf_counter()
    results = table1.evaluate(runner, settings, episodes, desc="      demo")
    print(f"      {time.perf_counter() - t0:.0f} s", flush=True)
    print("[4/4] Table 1 (demo size)\n")
    print(
        table1.render(results, settings["recovery"], episodes).replace(
            "one swing each", f"{swings} swings each"
        )
    )
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    ap.add_argument("--episodes", type=int, default=8, help="episodes per Table-1 cell")
    ap.add_argument("--swings", type=int, default=2, help="swings per episode")
    ap.add_argument(
        "--controllers", default="pd,gail", help="comma-separated: pd, pd_nominal, gail"
    )
    ap.add_argument("--no-video", action="store_true", help="skip the videos (plots only)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.swings < 1:
        ap.error(f"--episodes and --swings must be >= 1, got {args.episodes}, {args.swings}")
    video = not args.no_video
    if video:
        from brachx.app import render

        try:  # probe GL before JAX starts its threads
            render.gl_backend()
        except render.RenderError as err:
            print(f"brachx.demo: no video ({err}); writing plots only", file=sys.stderr)
            video = False
    try:
        run(args.out, args.episodes, args.swings, video, args.controllers)
    except ValueError as err:
        print(f"brachx.demo: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
