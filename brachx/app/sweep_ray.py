"""The Ray backend of a sweep: one Ray task per run, results gathered as they finish.

``train.py --config=... --workdir=DIR --sweep='seed=0,1,2' --sweep_backend=ray`` starts a
local Ray instance (every core of this machine) and runs each planned run as a task; with
``--ray_address=HOST:PORT`` (or ``auto``) it joins an existing cluster instead.  A task
runs the job exactly as the local backend does (:func:`brachx.app.sweep.execute`: the same
run folder, ``config.json``, ``metrics.json``, the same failure classification), in the
driver's working directory, so the config's relative paths (``checkpoints/...``) mean the
same; on a cluster every node needs the repository at that path and the workdir on a shared
file system.  The summary files are the local backend's, in the planned order, rewritten as
each run finishes.

Ray is an optional extra (``pip install -e .[ray]``); without it ``--sweep_backend=ray`` is
refused before anything runs.  Each task asks for one CPU (``num_cpus=1``): a run is mostly
one XLA compile and a single-threaded rollout loop.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any


def available() -> bool:
    """Whether Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _task(execute, run_fn, config: dict, run_dir: str, cwd: str, errors):
    """A run in a Ray worker: ``execute(run_fn, config, run_dir, errors)`` with the config
    rebuilt from its plain dict, in the driver's working directory."""
    import ml_collections

    os.chdir(cwd)
    return execute(run_fn, ml_collections.ConfigDict(config), Path(run_dir), errors)


def run_remote(
    todo: Sequence[tuple[int, str, Any]],
    workdir: Path,
    execute: Callable[..., tuple[str, dict[str, Any]]],
    run_fn: Callable[[Any, Path], Any],
    errors: tuple[type[BaseException], ...],
    address: str = "",
    log: Callable[[str], None] = print,
) -> Iterator[tuple[int, str, dict[str, Any]]]:
    """Run ``(index, name, config)`` of ``todo`` as Ray tasks, each
    ``execute(run_fn, config, run_dir, errors)`` (the local backend's
    :func:`brachx.app.sweep.execute`); yield ``(index, status, metrics)`` as they finish."""
    import ray

    from brachx.utils.configs import config_dict

    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address or None,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    try:
        task = ray.remote(num_cpus=1)(_task)
        cwd = os.getcwd()
        pending = {
            task.remote(
                execute, run_fn, config_dict(c), str(Path(workdir, name).resolve()), cwd, errors
            ): i
            for i, name, c in todo
        }
        cpus = int(ray.cluster_resources().get("CPU", 0))
        log(f"sweep: {len(pending)} runs as Ray tasks on {cpus} CPUs")
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(ready[0])
            status, flat = ray.get(ready[0])
            yield i, status, flat
    finally:
        if started:
            ray.shutdown()
