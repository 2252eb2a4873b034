"""Command-line smoke runs in subprocesses, with tiny sizes."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys

import pytest

from brachx import trajopt


def _run(args, timeout=900):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout)


def test_demo_runs_end_to_end_at_tiny_size(tmp_path):
    out = _run(
        [
            "-m",
            "brachx.demo",
            "--out",
            str(tmp_path),
            "--episodes",
            "2",
            "--swings",
            "1",
            "--controllers",
            "pd",
            "--no-video",
        ]
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "[1/4] nominal swing: converged" in out.stdout, out.stdout
    table = out.stdout[out.stdout.index("| metric (per swing)") :]
    assert "PD (re-planned) (ours)" in table and "PD (paper)" in table
    row = next(line for line in table.splitlines() if line.startswith("| grasp success"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # ours: "rate% [lo, hi]" with lo <= rate <= hi; then the paper's "100%"
    m = re.fullmatch(r"(\d+\.\d)% \[(\d+\.\d), (\d+\.\d)\]", cells[1])
    assert m, row
    rate, lo, hi = (float(v) for v in m.groups())
    assert lo <= rate <= hi and rate >= 50.0, row  # PD re-planned catches >= 1 of 2 swings
    assert cells[2] == "100%", row
    problem, sol = trajopt.load_solution(tmp_path / "nominal.npz")
    assert bool(sol["converged"]) and float(sol["objective"]) == pytest.approx(1.62561, rel=1e-5)
    png = tmp_path / "replay_pd" / "trail.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    holds = re.search(r"pd: (\d+) holds reached", out.stdout)
    assert holds and int(holds.group(1)) >= 1, out.stdout[-2000:]  # C replay caught its bar


def test_demo_rejects_bad_sizes(tmp_path):
    out = _run(["-m", "brachx.demo", "--out", str(tmp_path), "--episodes", "0"])
    assert out.returncode != 0 and "--episodes" in out.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "name, args, line",
    [
        (
            "ricochet",
            ["--problems", "6", "--chunk", "4"],
            "--problems=6 must be a multiple of --chunk=4",
        ),
        ("ricochet", ["--problems", "0"], "--problems=0 must be >= 1"),
        ("ricochet", ["--n2", "2"], "--n2=2 must be >= 3 nodes"),
        ("ricochet", ["--ipopt", "-1"], "--ipopt=-1 must be >= 0"),
        ("flight", ["--episodes", "0"], "--episodes=0 must be >= 1"),
        (
            "flight",
            ["--episodes", "6", "--chunk", "4"],
            "--chunk=4 must be >= 1 and divide --episodes=6",
        ),
        ("flight", ["--scale", "nan"], "--scale=nan must be finite and >= 0"),
        ("flight", ["--lock-iterations", "-1"], "--lock-iterations=-1 must be >= 0"),
        ("flight", ["--trigger-radius", "0"], "--trigger-radius=0.0 must be in (0, 1) m"),
        ("flight", ["--lead", "0.7"], "--lead=0.7 must be in [0, 0.5) s"),
        ("flight", ["--flights", "0"], "--flights=0 must be in [1, 10]"),
        ("flight", ["--hold", "inf"], "--hold=inf must be in (0, 5] s"),
        ("flight", ["--wait", "0"], "--wait=0.0 must be in (0, 5] s"),
        ("flight", ["--later-lead", "-0.1"], "--later-lead=-0.1 must be in [0, 0.5) s"),
        *(
            (
                "flight",
                [*a, "--planner", "ipopt"],
                f"--release-box={a[1]!r} must be four finite half-widths >= 0"
                " (q1, q2 [rad], dq1, dq2 [rad/s]), or eight (four below, four above)",
            )
            for a in (
                ["--release-box", "0.1,0.2,0.5"],
                ["--release-box", "0.1,0.2,0.5,nan"],
                ["--release-box", "0.1,0.2,0.5,1,0.1,0.2,-0.5,1"],
            )
        ),
        (
            "flight",
            ["--release-box", "0.1,0.2,0.5,1"],
            "--release-box needs --planner ipopt, not 'jax'",
        ),
        ("flight", ["--gaps", "0.75,x"], "--gaps='0.75,x' must be comma-separated numbers [m]"),
        ("flight", ["--gaps", "0.75,-1"], "--gaps: -1.0 must be finite and > 0 m"),
    ],
)
def test_benches_refuse_bad_arguments_before_they_solve_or_compile(name, args, line, capsys):
    bench = importlib.import_module(f"brachx.bench.{name}")
    assert bench.main(args) == 2
    out = capsys.readouterr()
    assert out.err.strip().splitlines() == [line]
    assert out.out == ""  # nothing drawn, solved or compiled


def test_bench_rejects_unknown_name_and_field():
    out = _run(["-m", "brachx.bench", "nosuch"])
    assert out.returncode == 2 and "nosuch" in out.stderr
    out = _run(["-m", "brachx.bench", "sim", "--set", "bar_radiuss=1"])
    assert out.returncode == 2 and "bar_radiuss" in out.stderr
