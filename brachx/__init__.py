"""brachx: robot brachiation with 16-DOF anthropomorphic hands in JAX and MuJoCo MJX.

Importing the package enables JAX's persistent compilation cache (MJX
programs of the full model take minutes to compile on a 2-core CPU), in
``$BRACHX_JAX_CACHE`` or ``~/.cache/brachx/jax``; set ``BRACHX_JAX_CACHE=off``
to disable it.  It also warns when the JAX/MuJoCo stack differs from the
pinned one, whose absence of the XLA CPU scheduler hang is tested in
``tests/robot/test_no_hang.py``.  And it keeps the two "Failed to import warp" lines that
``mujoco.mjx`` prints at import (the optional Warp backend, not used here) out of every
command's output: the import of ``mujoco.mjx.warp`` runs with those lines filtered.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import os
import sys
import warnings
from importlib import metadata

__version__ = "0.1.0"

PINNED = {"jax": "0.7.2", "jaxlib": "0.7.2", "mujoco": "3.3.7", "mujoco-mjx": "3.3.7"}


def _check_stack() -> None:
    for name, want in PINNED.items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
        if have != want:
            warnings.warn(
                f"brachx is tested with {name}=={want}, found {have}. jax 0.10.2 with"
                " mujoco-mjx 3.17.0 was seen to deadlock in batched MJX rollouts on CPU;"
                " if it hangs, set XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler"
                "=false",
                stacklevel=3,
            )


def _enable_cache() -> None:
    where = os.environ.get("BRACHX_JAX_CACHE", os.path.expanduser("~/.cache/brachx/jax"))
    if where.lower() in ("off", "0", "none", ""):
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", where)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


class _QuietWarpImport(importlib.abc.MetaPathFinder):
    """Runs the import of ``mujoco.mjx.warp`` with its "Failed to import ..." prints dropped."""

    NAME = "mujoco.mjx.warp"

    def find_spec(self, fullname, path, target=None):
        if fullname != self.NAME:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return None
        exec_module = spec.loader.exec_module

        def quiet_exec(module):
            buf = io.StringIO()
            try:
                with contextlib.redirect_stdout(buf):
                    exec_module(module)
            finally:
                for line in buf.getvalue().splitlines(keepends=True):
                    if not line.startswith(
                        ("Failed to import warp", "Failed to import mujoco_warp")
                    ):
                        sys.stdout.write(line)

        spec.loader.exec_module = quiet_exec
        return spec


def _quiet_warp() -> None:
    if not any(isinstance(f, _QuietWarpImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietWarpImport())


_check_stack()
_quiet_warp()
_enable_cache()
