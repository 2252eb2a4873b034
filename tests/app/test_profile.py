"""The profile benchmark: XLA operation times grouped by scope, primitive or line."""

from __future__ import annotations

import re
import subprocess
import sys

from brachx.bench import profile


def test_grouping_leaves_out_loops_and_keeps_only_the_scope_asked_for():
    meta = {
        "fusion.1": ("jit(f)/vmap()/while/body/step/forward/solve/mul", "solver.py:10"),
        "fusion.2": ("jit(f)/while/body/step/forward/fwd_position/add", "smooth.py:5"),
        "while.3": ("jit(f)/while", "scan.py:1"),
        "cholesky.4": ("jit(f)/while/body/step/forward/solve/cholesky", "smooth.py:320"),
    }
    times = {
        "fusion.1": (30.0, 6),
        "fusion.2": (10.0, 2),
        "while.3": (1000.0, 1),
        "cholesky.4": (60.0, 3),
        "ThunkExecutor::Execute": (5000.0, 9),
    }
    rows, total, execs = profile.group(times, meta, "scope", depth=3)
    assert total == 100.0 and execs == 11
    assert rows == [("step/forward/solve", 0.9, 9), ("step/forward/fwd_position", 0.1, 2)]
    rows, total, _ = profile.group(times, meta, "primitive", within="step/forward/solve")
    assert total == 90.0
    assert [r[0] for r in rows] == ["cholesky", "mul"]
    assert profile.group(times, meta, "line", within="nowhere")[0] == []


def test_the_command_traces_a_small_batch_of_solves():
    out = subprocess.run(
        [sys.executable, "-m", "brachx.bench", "profile", "trajopt", "--batch", "2"]
        + ["--calls", "1", "--rows", "50"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    rows = re.findall(r"^\| (\S+) \| ([\d.]+) % \| ([\d,]+) \|$", out.stdout, re.MULTILINE)
    assert len(rows) >= 5, out.stdout
    shares = [float(r[1]) for r in rows]
    assert 99.0 <= sum(shares) <= 100.5 and shares == sorted(shares, reverse=True)
    execs = int(re.search(r"and ([\d,]+) executions per call", out.stdout)[1].replace(",", ""))
    assert execs > 1000  # the Newton steps of two solves, operation by operation


def test_bad_sizes_are_refused_in_one_line():
    out = subprocess.run(
        [sys.executable, "-m", "brachx.bench", "profile", "trajopt", "--calls", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "--calls must be >= 1, got 0" in out.stderr
