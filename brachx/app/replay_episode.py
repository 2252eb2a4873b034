"""Replay one episode of an eval, Table 1 or course run in MJX and in MuJoCo C, and say whether the
two simulators agree on its outcome and with what the evaluation recorded.

``python -m brachx.replay --run WORKDIR --cell NAME --episode I --out DIR [--no-video]
[--seconds S]`` (or ``--controller C --scale X [--angles-only]`` instead of ``--cell``)
reads ``WORKDIR/config.json`` and the cell's file ``WORKDIR/cells/NAME.json`` (its key and
``per_episode`` outcomes), rebuilds episode ``I`` (:mod:`brachx.eval.episode`), runs it in
both simulators and writes into ``DIR``:

* ``mjx/`` and ``c/``: ``joints.png``, ``trail.png`` and ``episode.mp4`` of each simulator's
  trajectory (:func:`brachx.app.replay.write_outputs`);
* ``replay.json``: what was run (run, cell, episode, robot, start angles, controller), the
  outcome the evaluation recorded, the MJX and the C outcome, and the ``agree`` flags.

Bad input (no such run or cell, an episode out of range, a run without cells, a config that
is not the cells') is one line on stderr, exit 2, and nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from brachx.app import cli, replay
from brachx.utils.errors import CheckpointError, InputError
from brachx.utils.files import write_json_atomic
from brachx.utils.paths import REPO_ROOT
from brachx.utils.stats import fmt_rate


@dataclasses.dataclass
class Target:
    """The episode asked for and what the evaluation recorded of it."""

    workdir: Path
    config: Any  # ml_collections.ConfigDict
    cell: str  # the cell's file name, without .json
    controller: str
    scale: float
    angles_only: bool
    episode: int
    recorded: dict[str, Any]  # success (swings,), cause (swings,), fault


def _resolve(path: str) -> str:
    """A checkpoint path of the config: as given, else relative to the repository root
    (where the evaluation commands run)."""
    p = Path(path)
    if p.exists() or p.is_absolute() or not (REPO_ROOT / p).exists():
        return path
    return str(REPO_ROOT / p)


def load_run_config(workdir: Path):
    """``WORKDIR/config.json`` as a ConfigDict, its checkpoint paths resolved."""
    import ml_collections

    path = workdir / cli.CONFIG_JSON
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"no evaluation run at {workdir}: {cli.CONFIG_JSON} is missing") from None
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: unreadable ({err})") from None
    if doc.get("job") not in ("eval", "table1", "course"):
        raise InputError(
            f"{workdir} is a {doc.get('job')!r} run, not an eval, table1 or course run"
        )
    config = ml_collections.ConfigDict(doc)
    for name in ("grasp_checkpoint", "gail_checkpoint"):
        if config.get(name):
            config[name] = _resolve(config[name])
    return config


def find(
    workdir: Path,
    episode: int,
    cell: str | None = None,
    controller: str | None = None,
    scale: float | None = None,
    angles_only: bool = False,
) -> Target:
    """The episode of the run's cell ``cell`` (a file name in ``WORKDIR/cells``), or of the
    cell of (``controller``, ``scale``, ``angles_only``); :class:`InputError` if there is
    none.  Reads only small JSON files (fast, before the slow imports)."""
    from brachx.jobs import eval as eval_job
    from brachx.utils.errors import CheckpointError

    if not workdir.is_dir():
        raise InputError(f"no evaluation run at {workdir}: not a directory")
    config = load_run_config(workdir)
    try:
        store = eval_job.cell_store(config, workdir)
    except CheckpointError as err:
        raise InputError(str(err)) from None
    names = store.names()
    if not names:
        raise InputError(
            f"{workdir} has no finished cells ({eval_job.CELLS}/*.json): nothing to replay"
        )
    if cell is None:
        cell = eval_job.cell_file(controller, float(scale), angles_only)
    doc = store.get(cell)
    if doc is None:
        raise InputError(f"no cell {cell!r} in {store.folder} (there are: {', '.join(names)})")
    key, per = doc.get("key"), doc.get("per_episode")
    if not key or not per:
        raise InputError(f"cell {cell!r} in {store.folder} records no per-episode outcomes")
    n = len(per["success"])
    if not 0 <= episode < n:
        raise InputError(f"--episode {episode} is out of range: cell {cell!r} has 0..{n - 1}")
    ctrl = str(key["controller"])
    if ctrl.startswith("gail@"):
        ctrl = "gail@" + _resolve(ctrl[5:])
    ckpt = ctrl[5:] if ctrl.startswith("gail@") else config.gail_checkpoint
    if ctrl.startswith("gail") and not Path(ckpt).is_dir():
        raise InputError(f"cell {cell!r}: no GAIL checkpoint at {ckpt}")
    if config.grasp == "regressor" and not Path(config.grasp_checkpoint).is_dir():
        raise InputError(f"no grasp-net checkpoint at {config.grasp_checkpoint}")
    recorded = {k: per[k][episode] for k in ("success", "cause", "fault")}
    return Target(
        workdir, config, cell, ctrl, float(key["scale"]), bool(key["angles_only"]), episode,
        recorded,
    )  # fmt: skip


def describe(outcome: dict[str, Any]) -> str:
    """``"swing 1 ok, swing 2 missed, swings 3-20 not reached"`` (plus ``", fault"``)."""
    causes = list(outcome["cause"])
    n = len(causes)
    first = next((k for k in range(n) if all(c == "not reached" for c in causes[k:])), n)
    parts = [f"swing {k + 1} {c}" for k, c in enumerate(causes[:first])]
    if first < n:
        parts.append(
            f"swing {n} not reached" if first == n - 1 else f"swings {first + 1}-{n} not reached"
        )
    return ", ".join(parts) + (", fault" if outcome["fault"] else "")


def holds_reached(rec) -> int:
    """Swings whose hold began (the controller reached HOLD) in a recording."""
    from brachx.control import brachiation as br

    return int(len(np.unique(rec.swing[rec.phase == br.HOLD])))


def run(
    t: Target,
    out: str | Path,
    video: bool = True,
    seconds: float | None = None,
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
) -> dict[str, Any]:
    """Replay ``t`` in both simulators and write the outputs; returns replay.json's doc.

    A missing GL backend raises :class:`brachx.app.render.RenderError` (replay.json and
    the pictures written so far stay).
    """
    from brachx.eval import episode as E

    t0 = time.perf_counter()
    cell = E.cell_episodes(t.config, t.controller, t.scale, t.angles_only)
    ep = cell.episode(t.episode)
    build_s = time.perf_counter() - t0
    o_mjx, r_mjx, tm = E.run_mjx(cell, ep)
    o_c, r_c, tc = E.run_c(ep)
    mjx, c = o_mjx.as_dict(), o_c.as_dict()
    same = lambda a, b: a["success"] == b["success"]  # noqa: E731
    doc: dict[str, Any] = {
        "run": str(t.workdir),
        "cell": t.cell,
        "episode": t.episode,
        "controller": t.controller,
        "scale": t.scale,
        "angles_only": t.angles_only,
        "swings": ep.swings,
        "robot": dataclasses.asdict(ep.cfg),
        "q0_rad": [float(v) for v in ep.q0],
        "plan_converged": ep.plan_converged,
        "seconds": ep.seconds,
        "recorded": t.recorded,
        "mjx": mjx | {"holds_reached": holds_reached(r_mjx), "steps": len(r_mjx.qpos)},
        "c": c | {"holds_reached": holds_reached(r_c), "steps": len(r_c.qpos)},
        "agree": {
            "mjx_recorded": same(mjx, t.recorded),
            "c_mjx": same(c, mjx),
            "c_recorded": same(c, t.recorded),
        },
        "same_cause": {
            "mjx_recorded": mjx["cause"] == t.recorded["cause"],
            "c_mjx": c["cause"] == mjx["cause"],
        },
        "outcome_test": "the evaluation's success test (BrachiationEnv.advance) in both",
        "timings": {"build_s": build_s} | tm | tc,
    }
    out = Path(out)
    try:
        for sim, rec in (("mjx", r_mjx), ("c", r_c)):
            label = f"{t.controller}, {'MJX' if sim == 'mjx' else 'MuJoCo C'}"
            doc[sim]["files"] = replay.write_outputs(
                ep.m, rec, ep.ref, out / sim, video, fps, width, height, label=label,
                ref_b=ep.ref_b, seconds=seconds,
            )  # fmt: skip
    finally:
        write_json_atomic(out / "replay.json", doc)
    return doc


def compare_c(
    t: Target, count: int, out: Path, solver: tuple[int, int] | None = None
) -> dict[str, Any]:
    """Episodes 0 .. count-1 of ``t``'s cell in MuJoCo C under the evaluation's success test,
    beside what the MJX evaluation recorded: per-episode outcomes and the completion rates
    (all swings ok) of both, with 95 % intervals; written to ``out/compare_c.json``.
    ``solver``: C's (Newton, line-search) iterations instead of the model's
    (:func:`brachx.eval.episode.run_c`)."""
    from brachx.eval import episode as E
    from brachx.jobs import eval as eval_job
    from brachx.utils.stats import wilson

    per = eval_job.cell_store(t.config, t.workdir).get(t.cell)["per_episode"]
    cell = E.cell_episodes(t.config, t.controller, t.scale, t.angles_only)
    rows, t0 = [], time.perf_counter()
    for i in range(count):
        ep = cell.episode(i)
        budget = solver or (ep.m.opt.iterations, ep.m.opt.ls_iterations)
        o, _, tc = E.run_c(ep, until_done=True, solver=solver)
        rec = {k: per[k][i] for k in ("success", "cause", "fault")}
        rows.append({"episode": i, "recorded": rec, "c": o.as_dict(), "c_s": tc["c_s"]})
        print(f"  episode {i}: MJX {describe(rec)}; C {describe(o.as_dict())}", flush=True)
    done = lambda o: all(o["success"])  # noqa: E731
    doc = {
        "run": str(t.workdir),
        "cell": t.cell,
        "episodes": count,
        "c_solver": {"iterations": int(budget[0]), "ls_iterations": int(budget[1]),
                     "model_budget": solver is None},
        "completion_mjx": wilson(sum(done(r["recorded"]) for r in rows), count),
        "completion_c": wilson(sum(done(r["c"]) for r in rows), count),
        "swing_success_mjx": wilson(sum(sum(r["recorded"]["success"]) for r in rows),
                                    sum(len(r["recorded"]["success"]) for r in rows)),
        "swing_success_c": wilson(sum(sum(r["c"]["success"]) for r in rows),
                                  sum(len(r["c"]["success"]) for r in rows)),
        "same_outcome": sum(r["c"]["success"] == r["recorded"]["success"] for r in rows),
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
    }  # fmt: skip
    write_json_atomic(out / "compare_c.json", doc)
    return doc


def report(prog: str, doc: dict[str, Any], out: Path) -> None:
    """The lines the command prints: the episode, one per simulator, the verdict."""
    kind = "start angles" if doc["angles_only"] else "robot and start angles"
    print(
        f"{prog}: {doc['cell']} episode {doc['episode']} ({doc['controller']}, "
        f"{doc['scale']:g}x, {kind} perturbed), {doc['swings']} swing(s), {doc['seconds']:.2f} s"
    )
    tim = doc["timings"]
    print(f"  recorded: {describe(doc['recorded'])}")
    print(
        f"  MJX:      {describe(doc['mjx'])} ({doc['mjx']['holds_reached']} holds reached,"
        f" {tim['mjx_s']:.1f} s incl. tracing and compiling)"
    )
    print(
        f"  MuJoCo C: {describe(doc['c'])} ({doc['c']['holds_reached']} holds reached,"
        f" {tim['c_s']:.1f} s)"
    )
    a = doc["agree"]
    verdict = [
        "MJX "
        + ("reproduces" if a["mjx_recorded"] else "does NOT reproduce")
        + " the recorded outcome",
        "MuJoCo C " + ("agrees" if a["c_mjx"] else "DISAGREES") + " with MJX",
    ]
    print(f"  verdict: {'; '.join(verdict)} (per-swing success)")
    for sim in ("mjx", "c"):
        for key in ("joints", "trail", "video"):
            if key in doc[sim].get("files", {}):
                print(f"  wrote {doc[sim]['files'][key]}")
    print(f"  wrote {out / 'replay.json'}")


def main(argv: Sequence[str] | None = None) -> int:
    prog = "brachx.replay"
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument(
        "--run", type=Path, required=True, help="workdir of an eval, table1 or course run"
    )
    ap.add_argument("--cell", default=None, help="cell file name in RUN/cells, e.g. pd_robots_1x")
    ap.add_argument("--controller", default=None, help="instead of --cell: the cell's controller")
    ap.add_argument("--scale", type=float, default=None, help="... and perturbation scale")
    ap.add_argument("--angles-only", action="store_true", help="... of a start-angles-only cell")
    ap.add_argument("--episode", type=int, default=None, help="episode index in the cell (0..)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--seconds", type=float, default=None, help="show only the first S [s]")
    ap.add_argument(
        "--compare-c", type=int, default=None, metavar="N",
        help="instead of one replay: episodes 0..N-1 in MuJoCo C against the recorded outcomes",
    )  # fmt: skip
    ap.add_argument(
        "--c-solver", default="model", choices=("model", "mujoco"),
        help="with --compare-c: C's solver budget, the model's (the MJX one, default) or"
        " MuJoCo's own defaults (a converged reference)",
    )  # fmt: skip
    replay.add_video_args(ap)
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse printed its usage and message
        return int(exc.code or 0)
    if args.c_solver != "model" and args.compare_c is None:
        return cli.fail(prog, f"--c-solver={args.c_solver} goes with --compare-c N")
    if args.compare_c is not None:
        if args.episode is not None:
            return cli.fail(prog, "--compare-c N replaces --episode I; give one of them")
        if args.compare_c < 1:
            return cli.fail(prog, f"--compare-c must be >= 1, got {args.compare_c}")
        args.episode = args.compare_c - 1  # find() checks that the cell has that many
    if args.episode is None:
        return cli.fail(prog, "--run needs --episode I (an index into the cell's episodes)")
    if (args.cell is None) == (args.controller is None):
        return cli.fail(prog, "--run needs either --cell NAME or --controller C --scale X")
    if args.controller is not None and args.scale is None:
        return cli.fail(prog, "--controller needs --scale X")
    if args.cell is not None and (args.scale is not None or args.angles_only):
        return cli.fail(prog, "--scale and --angles-only go with --controller, not --cell")
    if args.seconds is not None and not 0 < args.seconds <= 120:
        return cli.fail(prog, f"--seconds must be in (0, 120], got {args.seconds}")
    problem = replay.output_args_problem(args)
    if problem:
        return cli.fail(prog, problem)
    try:
        target = find(
            args.run, args.episode, args.cell, args.controller, args.scale, args.angles_only
        )
    except InputError as err:
        return cli.fail(prog, err)
    if args.compare_c is not None:
        try:
            from brachx.eval import episode as E

            solver = E.C_DEFAULT_SOLVER if args.c_solver == "mujoco" else None
            doc = compare_c(target, args.compare_c, args.out, solver)
        except (CheckpointError, InputError, FileNotFoundError, ValueError) as err:
            return cli.fail(prog, err)
        cs = doc["c_solver"]
        print(
            f"{prog}: {doc['cell']}, {doc['episodes']} episodes: completed in MJX"
            f" {fmt_rate(doc['completion_mjx'])}, in MuJoCo C {fmt_rate(doc['completion_c'])};"
            f" swings MJX {fmt_rate(doc['swing_success_mjx'])}, C"
            f" {fmt_rate(doc['swing_success_c'])}; same outcome in {doc['same_outcome']}"
            f" of {doc['episodes']} ({doc['wall_s']:.0f} s; C solver {cs['iterations']} Newton,"
            f" {cs['ls_iterations']} line-search iterations); wrote {args.out / 'compare_c.json'}"
        )
        return 0
    from brachx.app import render

    video_error = replay.probe_video(args.no_video)
    video = not args.no_video and video_error is None
    doc = None
    try:
        doc = run(target, args.out, video, args.seconds, args.fps, args.width, args.height)
    except (CheckpointError, InputError, FileNotFoundError, ValueError) as err:
        return cli.fail(prog, err)
    except render.RenderError as err:
        video_error = err
    if doc is not None:
        report(prog, doc, Path(args.out))
    if video_error is not None:
        return replay.no_video_exit(prog, video_error, args.out)
    return 0
