"""Shared fixtures: models are built once per session (they are pure functions of the config).
And ``--compile-log=DIR``: where the suite's time goes, per test and program."""

from __future__ import annotations

import logging
import os
import re

import jax
import pytest

from brachx.control import grasp
from brachx.robot import mjcf, swing_model
from brachx.robot.config import default_robot


@pytest.fixture(scope="session")
def cfg():
    return default_robot()


@pytest.fixture(scope="session")
def full_model(cfg):
    return mjcf.build_full_model(cfg)


@pytest.fixture(scope="session")
def swing(cfg):
    return swing_model.build_swing_model(cfg, hand_b="rigid")  # the paper's 2-DOF model


@pytest.fixture(scope="session")
def closed_qpos(cfg):
    return grasp.closed_start_qpos(cfg)


@pytest.fixture(scope="session")
def quick_compile():
    """XLA compiler options for a test's own program that runs a few steps once: LLVM's
    optimisation off (compile time is such a program's cost; the full model's compile about
    110 s -> 70 s on 2 cores). Never for the jobs' programs, which the tests run as shipped."""
    return {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


@pytest.fixture(scope="module")
def float64_module():
    """Float64 for one test module (a module-level switch would leak into every later test)."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def _kill_when(args, ready, timeout: float = 900.0, cwd=None) -> str:
    """Run ``python *args`` and SIGKILL its process group once ``ready()`` is true (a real
    signal to a real process: no handler runs, nothing is flushed); returns its output.
    Fails if the process ended on its own before it could be killed."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    t_end = time.monotonic() + timeout
    try:
        while proc.poll() is None and not ready():
            if time.monotonic() > t_end:
                raise AssertionError(f"not ready after {timeout:.0f} s: {args}")
            time.sleep(0.05)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"ended before the kill ({proc.returncode}):\n{out}"
    return out


@pytest.fixture(scope="session")
def kill_when():
    """``kill_when(args, ready, timeout)``: start ``python *args``, SIGKILL it mid-run once
    ``ready()`` holds (e.g. its first unit's file exists); returns what it printed."""
    return _kill_when


def _without_timings(doc):
    """``doc`` without the wall-clock fields (``timings``, ``compute_s*``, ``*_s`` times of
    rounds), for comparing two runs' outputs bit for bit."""
    drop = ("timings", "compute_s", "compute_s_per_trajectory", "rollout_s", "round_s", "seconds")
    if isinstance(doc, dict):
        return {k: _without_timings(v) for k, v in doc.items() if k not in drop}
    if isinstance(doc, list):
        return [_without_timings(v) for v in doc]
    return doc


@pytest.fixture(scope="session")
def without_timings():
    return _without_timings


# -- where the suite's time goes: ``pytest --compile-log=DIR`` ---------------------------------

_COMPILE_STEP = re.compile(
    r"Finished (tracing \+ transforming|jaxpr to MLIR module conversion|XLA compilation)"
    r" (?:of )?(\S+).* in ([0-9.]+) sec"
)
# the "Finished ..." lines and the cache hits, both at WARNING with jax_log_compiles on
_JAX_LOGGERS = ("jax._src.dispatch", "jax._src.compiler")


class _CompileLog(logging.Handler):
    """Writes ``test <TAB> step <TAB> program <TAB> seconds`` for every trace, lowering and XLA
    compilation of at least 1 s, and ``test <TAB> cache hit <TAB> program`` for every program
    the persistent cache served, to ``DIR/<worker>.tsv``."""

    def __init__(self, path):
        super().__init__()
        self.test = "(collection)"
        self.file = open(path, "a", buffering=1)  # noqa: SIM115 (open for the session)

    def emit(self, record):
        msg = record.getMessage()
        m = _COMPILE_STEP.search(msg)
        if m and float(m.group(3)) >= 1.0:
            self.file.write(f"{self.test}\t{m.group(1)}\t{m.group(2)}\t{m.group(3)}\n")
        elif msg.startswith("Persistent compilation cache hit"):
            program = msg.split("'")[1]  # ... hit for 'jit_name' with key ...
            self.file.write(f"{self.test}\tcache hit\t{program}\n")

    def arm(self):
        """(Re-)attach: a test may reconfigure logging (Ray does)."""
        jax.config.update("jax_log_compiles", True)
        for name in _JAX_LOGGERS:
            lg = logging.getLogger(name)
            lg.disabled = False
            lg.setLevel(logging.WARNING)
            if self not in lg.handlers:
                lg.addHandler(self)


def pytest_addoption(parser):
    parser.addoption(
        "--compile-log",
        metavar="DIR",
        help="log every JAX trace, lowering and XLA compilation of >= 1 s, and every"
        " persistent-cache hit, with its test, to DIR/<worker>.tsv",
    )


def pytest_configure(config):
    where = config.getoption("--compile-log")
    if where:
        os.makedirs(where, exist_ok=True)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        config._compile_log = _CompileLog(os.path.join(where, f"{worker}.tsv"))
        config._compile_log.arm()


def pytest_runtest_setup(item):
    log = getattr(item.config, "_compile_log", None)
    if log is not None:
        log.test = item.nodeid
        log.arm()
