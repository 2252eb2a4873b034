"""Command-line smoke runs in subprocesses, with tiny sizes."""

from __future__ import annotations

import subprocess
import sys


def _run(args, timeout=900):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout)


def test_demo_writes_png_and_summary(tmp_path):
    out = _run(["-m", "brachx.demo", "--out", str(tmp_path), "--seconds", "0.2"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert "grip slip after the swing" in out.stdout
    png = tmp_path / "robot.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_rejects_bad_seconds(tmp_path):
    out = _run(["-m", "brachx.demo", "--out", str(tmp_path), "--seconds", "-1"])
    assert out.returncode != 0 and "--seconds" in out.stderr
    assert not (tmp_path / "robot.png").exists()


def test_sim_benchmark_smoke():
    out = _run(
        ["-m", "brachx.bench", "sim", "--models", "swing", "--batches", "2", "--env-steps", "40"]
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "| swing | 2 | MJX | 2 |" in out.stdout and "MJX/C" in out.stdout


def test_bench_rejects_unknown_name_and_field():
    out = _run(["-m", "brachx.bench", "nosuch"])
    assert out.returncode == 2 and "nosuch" in out.stderr
    out = _run(["-m", "brachx.bench", "sim", "--set", "bar_radiuss=1"])
    assert out.returncode == 2 and "bar_radiuss" in out.stderr
