"""Where a compiled program spends its time: XLA operation times from a ``jax.profiler`` trace.

``python -m brachx.bench profile sim [--batch 256] [--steps 40] [--by scope]``
``python -m brachx.bench profile trajopt [--batch 1] [--by primitive]``
``python -m brachx.bench profile sim --within step/forward/solve --by primitive``

``sim`` traces the simulation benchmark's full-model program (``jit(vmap(scan(mjx.step)))``
from the closed hold, :mod:`brachx.bench.sim`); ``trajopt`` one solve of the paper's
collocation problem, or a batch of its perturbed copies (:mod:`brachx.bench.trajopt`).  The
trace records the time of every XLA operation the CPU runtime executes (``XLA_FLAGS``
``--xla_cpu_enable_xprof_traceme=true``; the command restarts itself with the flag when it is
missing, because it must be set before JAX starts its CPU client).  Each operation is mapped to
the ``op_name`` metadata of the compiled HLO and grouped:

* ``scope``: the JAX name scopes (MJX names its stages: ``step/forward/solve``, ...), with
  ``jit``/``vmap``/loop/call wrappers dropped, to ``--depth`` levels;
* ``primitive``: the JAX primitive at the root of the operation (``div``, ``concatenate``);
* ``line``: the source file and line that made it;

``--within`` keeps only the operations under one scope path.
Loops and calls (``while``, ``conditional``, ``call``) contain other operations and are left
out of the shares.  The executions column counts operation launches per call: a program whose
time goes in many tiny operations (thousands per call) is bound by dispatch, not arithmetic.
The traced run is slower than an untraced one (the recording costs time per operation).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time
from typing import Any

TRACE_FLAG = "--xla_cpu_enable_xprof_traceme=true"
CONTAINERS = ("while", "conditional", "call")  # HLO ops whose time includes other ops
_WRAPPERS = re.compile(
    r"^(jit\(.*\)|vmap\(.*\)|while|body|cond|closed_call|branch_\d+_fun|checkpoint)$"
)
_HLO_LINE = re.compile(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}")


def hlo_metadata(hlo_text: str) -> dict[str, tuple[str, str]]:
    """{HLO instruction name: (op_name, "file.py:line")} from a compiled module's text."""
    meta = {}
    for line in hlo_text.splitlines():
        m = _HLO_LINE.match(line)
        if m:
            md = m.group(2)
            op = re.search(r'op_name="([^"]*)"', md)
            src = re.search(r'source_file="([^"]*)"', md)
            num = re.search(r"source_line=(\d+)", md)
            where = f"{os.path.basename(src.group(1))}:{num.group(1)}" if src and num else "?"
            meta[m.group(1)] = (op.group(1) if op else "", where)
    return meta


def op_times(compiled: Any, args: tuple, calls: int) -> tuple[dict[str, tuple[float, int]], float]:
    """Trace ``calls`` calls of ``compiled(*args)``: ({operation: (total us, executions)},
    wall seconds per call while traced).  Needs :data:`TRACE_FLAG` in ``XLA_FLAGS``."""
    import jax

    jax.block_until_ready(compiled(*args))  # warm
    with tempfile.TemporaryDirectory() as tdir:
        jax.profiler.start_trace(tdir)
        t0 = time.perf_counter()
        for _ in range(calls):
            jax.block_until_ready(compiled(*args))
        wall = (time.perf_counter() - t0) / calls
        jax.profiler.stop_trace()
        files = glob.glob(os.path.join(tdir, "**", "*.trace.json.gz"), recursive=True)
        if not files:
            raise RuntimeError("jax.profiler wrote no trace")
        with gzip.open(files[0]) as f:
            events = json.load(f)["traceEvents"]
    acc: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            acc[e["name"]][0] += e["dur"]
            acc[e["name"]][1] += 1
    return {k: (v[0], v[1]) for k, v in acc.items()}, wall


def group(
    times: dict[str, tuple[float, int]],
    meta: dict[str, tuple[str, str]],
    by: str,
    depth: int = 3,
    within: str = "",
) -> tuple[list[tuple[str, float, int]], float, int]:
    """Rows (key, share of the leaf-operation time, executions), largest first, the leaf time
    [us] and the leaf executions, for the operations of the compiled module ``meta`` (only
    those whose scope path starts with ``within``, if given)."""
    total, execs = 0.0, 0
    acc: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])
    for name, (us, n) in times.items():
        if name not in meta or name.split(".")[0] in CONTAINERS:
            continue
        op_name, where = meta[name]
        parts = op_name.split("/")
        scopes = [p for p in parts[:-1] if p and not _WRAPPERS.match(p)]
        if not "/".join(scopes).startswith(within):
            continue
        if by == "scope":
            key = "/".join(scopes[:depth]) or "(top level)"
        elif by == "primitive":
            key = parts[-1] or "?"
        else:
            key = where
        acc[key][0] += us
        acc[key][1] += n
        total += us
        execs += n
    rows = sorted(((k, v[0] / total, v[1]) for k, v in acc.items()), key=lambda r: -r[1])
    return rows, total, execs


def _sim_program(batch: int, steps: int):
    from brachx.bench import sim
    from brachx.robot.config import default_robot

    m, qpos, ctrl = sim.workload("full", default_robot())
    return sim.mjx_program(m, qpos, ctrl, batch, steps)


def _trajopt_program(batch: int):
    import jax

    from brachx import trajopt
    from brachx.bench.trajopt import _batch

    trajopt.enable_float64()
    options = trajopt.SolverOptions()
    problem = trajopt.swing_problem(hand_b="rigid")
    if batch == 1:
        return jax.jit(lambda p: trajopt.solve(p, options)), (problem,)
    return jax.jit(jax.vmap(lambda p: trajopt.solve(p, options))), (_batch(problem, batch),)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench profile", description=__doc__)
    ap.add_argument("program", choices=("sim", "trajopt"))
    ap.add_argument("--batch", type=int, default=None, help="default: sim 256, trajopt 1")
    ap.add_argument("--steps", type=int, default=40, help="sim: MJX steps per call")
    ap.add_argument("--calls", type=int, default=3, help="traced calls")
    ap.add_argument("--by", choices=("scope", "primitive", "line"), default=None)
    ap.add_argument("--depth", type=int, default=3, help="scope levels kept")
    ap.add_argument("--within", default="", help="only operations under this scope path")
    ap.add_argument("--rows", type=int, default=20)
    args = ap.parse_args(argv)
    for name in ("batch", "steps", "calls", "depth", "rows"):
        value = getattr(args, name)
        if value is not None and value < 1:
            ap.error(f"--{name} must be >= 1, got {value}")
    if TRACE_FLAG not in os.environ.get("XLA_FLAGS", ""):
        env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {TRACE_FLAG}".strip())
        os.execve(sys.executable, [sys.executable, "-m", "brachx.bench", "profile", *argv], env)
    import jax

    if args.program == "sim":
        batch = args.batch or 256
        fn, call_args = _sim_program(batch, args.steps)
        by = args.by or "scope"
        unit = f"batch {batch}, {args.steps} MJX steps per call"
    else:
        batch = args.batch or 1
        fn, call_args = _trajopt_program(batch)
        by = args.by or "primitive"
        unit = f"batch {batch}, one solve per problem"
    compiled = fn.lower(*call_args).compile()
    times, wall = op_times(compiled, call_args, args.calls)
    meta = hlo_metadata(compiled.as_text())
    rows, total, execs = group(times, meta, by, args.depth, args.within)
    if not rows:
        print(f"no operations under scope {args.within!r}", file=sys.stderr)
        return 2
    where = f", under {args.within}" if args.within else ""
    print(
        f"profile {args.program}: {unit}, {args.calls} traced calls, device {jax.devices()[0]}"
        f"{where}"
    )
    print(
        f"wall {wall * 1e3:.2f} ms per call while traced; operations {total / args.calls / 1e3:.2f}"
        f" ms and {execs / args.calls:,.0f} executions per call"
    )
    print(f"| {by} | share | executions per call |")
    print("|---|---|---|")
    for key, share, n in rows[: args.rows]:
        print(f"| {key} | {100 * share:.1f} % | {n / args.calls:,.0f} |")
    return 0
