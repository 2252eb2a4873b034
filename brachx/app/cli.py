"""Shared plumbing of the entry points (``train.py``, ``eval.py``, ``python -m brachx.replay``).

Bad input ends a run with **one line** on stderr naming the problem, a
non-zero exit code and nothing half-written:

* exit 2, *rejected before running*: unknown flag or config field, a value of
  the wrong type (absl / ml_collections parse errors, reworded to one line),
  a value out of range (:func:`validate`), a bad ``--sweep``, a missing input
  checkpoint.  Nothing is written: ``config.json`` is written (atomically)
  only after validation succeeds.
* exit 1, *failed while running* with an input error the job itself raised
  (``ValueError``, ``FileNotFoundError``, a ``CheckpointError``): whatever the
  run created in its workdir is removed again (entries that existed before
  are kept), so a rejected run leaves no files behind.

Range checks: every job module has its ``validate(config)`` (:mod:`brachx.jobs`), driven by
its table of field domains (:mod:`brachx.utils.checks`: type, finite, range, choice) plus its
checks of combinations and of the input checkpoints' ``meta.json``, and a config file may
define its own ``validate(config)`` next to ``get_config()``; both run.  Each raises
:class:`InputError` with a message like ``config.epochs=0: must be >= 1 and <= 100000``.
Fields named ``checkpoint`` or ``*_checkpoint`` are *input* checkpoints and
``*_path`` input files: when non-empty they must exist.  Output folders are called
``*_dir``; they and ``--workdir`` must be writable (a folder, or creatable in the nearest
existing folder above), checked before the job starts.

Each job is ``run(config, workdir) -> metrics`` (a flat dict); the metrics
are also written to ``<workdir>/metrics.json`` when the job did not write one.
A ``--sweep`` runs the job once per point (:mod:`brachx.app.sweep`), here one after
another or, with ``--sweep_backend=ray``, one Ray task per point
(:mod:`brachx.app.sweep_ray`; ``--ray_address`` joins a cluster).
"""

from __future__ import annotations

import contextlib
import difflib
import os
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from brachx.app import sweep
from brachx.jobs import JOBS, job_module
from brachx.utils.configs import config_dict, load_config_module
from brachx.utils.errors import CheckpointError, InputError, one_line
from brachx.utils.files import write_json_atomic

CONFIG_JSON = "config.json"
METRICS_JSON = "metrics.json"
EXIT_REJECTED = 2  # bad input found before anything ran
EXIT_FAILED = 1  # the job failed (input error found while running, or a failed sweep run)


def fail(prog: str, err: BaseException | str, code: int = EXIT_REJECTED) -> int:
    """Print ``prog: <one line>`` to stderr and return ``code``."""
    print(f"{prog}: {one_line(err)}", file=sys.stderr, flush=True)
    return code


# --- flags --------------------------------------------------------------------------------


def _config_arg(argv: Sequence[str], name: str = "config") -> str | None:
    for i, a in enumerate(argv):
        if a.startswith(f"--{name}="):
            return a.split("=", 1)[1]
        if a == f"--{name}" and i + 1 < len(argv):
            return argv[i + 1]
    return None


def unknown_field_message(key: str, known: Sequence[str]) -> str:
    """``unknown config field 'x'`` plus the closest known names."""
    near = difflib.get_close_matches(key.rsplit(".", 1)[-1], list(known), n=3)
    hint = (
        f"did you mean {', '.join(repr(n) for n in near)}?"
        if near
        else "known: " + ", ".join(sorted(known))
    )
    return f"unknown config field {key!r} ({hint})"


def _override_problem(argv: Sequence[str], name: str = "config") -> str | None:
    """The first ``--config.a.b=v`` override whose field does not exist, described."""
    path = _config_arg(argv, name)
    if path is None:
        return None
    try:
        config = load_config_module(path.split(":", 1)[0]).get_config()
    except Exception as err:  # noqa: BLE001 - the config itself is the problem
        return one_line(err)
    prefix = f"--{name}."
    for a in argv:
        if not a.startswith(prefix):
            continue
        key = a[len(prefix) :].split("=", 1)[0]
        node = config
        for i, part in enumerate(key.split(".")):
            keys = list(node.keys()) if hasattr(node, "keys") else []
            if part not in keys:
                dotted = ".".join(key.split(".")[: i + 1])
                return f"{unknown_field_message(dotted, keys)} in {a}"
            node = node[part]
    return None


def absl_flags_parser(
    prog: str, config_flag: str = "config", flag_values: Any = None
) -> Callable[[list[str]], list[str]]:
    """A ``flags_parser`` for :func:`absl.app.run` whose errors are one line and exit 2.

    absl prints two lines for a bad flag, and ml_collections raises a
    traceback for an unknown ``--config.<field>`` override; both become
    ``prog: <problem>``.  ``flag_values`` defaults to ``absl.flags.FLAGS``.
    """
    from absl import flags

    fv = flags.FLAGS if flag_values is None else flag_values

    def parse(argv: list[str]) -> list[str]:
        try:
            return fv(argv)
        except flags.Error as err:
            sys.exit(fail(prog, err))
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            sys.exit(fail(prog, _override_problem(argv[1:], config_flag) or err))

    return parse


def loaded_config(flag_holder: Any, config_path: str | None) -> Any:
    """``flag_holder.value`` (a config_flags holder), or InputError if the file did not load."""
    try:
        return flag_holder.value
    except Exception as err:  # ml_collections defers a load failure to the first access
        if config_path is not None:
            load_config_module(config_path.split(":", 1)[0])  # raises the clearer message
        raise InputError(f"cannot load the config: {one_line(err)}") from None


# --- validation ---------------------------------------------------------------------------


def _walk(config: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k in config.keys():
        v = config[k]
        if hasattr(v, "keys") and hasattr(v, "to_dict"):
            yield from _walk(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def check_input_checkpoints(config: Any) -> None:
    """Non-empty input fields exist: ``checkpoint`` / ``*_checkpoint`` (a directory), ``*_path``."""
    for key, v in _walk(config):
        leaf = key.rsplit(".", 1)[-1]
        if not (isinstance(v, str) and v):
            continue
        if (leaf == "checkpoint" or leaf.endswith("_checkpoint")) and not Path(v).is_dir():
            raise InputError(f"config.{key}={v!r}: no checkpoint there (directory does not exist)")
        if leaf.endswith("_path") and not Path(v).exists():
            raise InputError(f"config.{key}={v!r}: no such file")


def writable_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be an output folder (None if it can): it is not a folder, or the
    nearest folder that exists above it takes no new entry.  The probe makes and removes one
    empty temporary folder there; nothing else is written."""
    import tempfile

    path = Path(path).absolute()
    if path.exists() and not path.is_dir():
        return "exists and is not a directory"
    base = path
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        return f"{str(base)!r} is not a directory"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".brachx-probe-", dir=base))
    except OSError as err:
        return f"cannot write in {str(base)!r} ({err.strerror or err})"
    return None


def check_output_dirs(config: Any) -> None:
    """Non-empty output folders of the config (``*_dir`` fields) can be written."""
    for key, v in _walk(config):
        if key.rsplit(".", 1)[-1].endswith("_dir") and isinstance(v, str) and v:
            problem = writable_problem(v)
            if problem:
                raise InputError(f"config.{key}={v!r}: {problem}")


def validate(config: Any, module: Any = None) -> None:
    """All checks of ``config``: its job's validator, the config module's ``validate``, paths."""
    if "job" not in config.keys():
        raise InputError("config has no 'job' field")
    if not (isinstance(config.job, str) and config.job in JOBS):
        raise InputError(f"unknown job {config.job!r} (known: {', '.join(sorted(JOBS))})")
    for hook in (job_module(config.job).validate, getattr(module, "validate", None)):
        if not callable(hook):
            continue
        try:
            hook(config)
        except InputError:
            raise
        except (ValueError, TypeError, KeyError) as err:
            raise InputError(one_line(err)) from None
    check_input_checkpoints(config)
    check_output_dirs(config)


# --- running ------------------------------------------------------------------------------

# The exceptions a job raises for bad input found while it runs (one-line messages).
JOB_INPUT_ERRORS = (ValueError, FileNotFoundError, CheckpointError)


@contextlib.contextmanager
def cleanup_on(errors: tuple[type[BaseException], ...], workdir: Path) -> Iterator[None]:
    """On an exception in ``errors``, remove what appeared in ``workdir`` since entry."""
    existed = workdir.exists()
    before = set(os.listdir(workdir)) if existed else set()
    try:
        yield
    except BaseException as err:
        if isinstance(err, errors):
            if not existed:
                shutil.rmtree(workdir, ignore_errors=True)
            elif workdir.is_dir():
                for name in set(os.listdir(workdir)) - before:
                    p = workdir / name
                    shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(
                        missing_ok=True
                    )
        raise


def run_one(config: Any, workdir: str | os.PathLike) -> Mapping[str, Any] | None:
    """Write ``config.json``, run the job, write ``metrics.json`` if the job did not.

    An input error of the job removes what the run created and propagates.
    """
    workdir = Path(workdir)
    job = job_module(config.job)
    with cleanup_on(JOB_INPUT_ERRORS, workdir):
        write_json_atomic(workdir / CONFIG_JSON, config_dict(config))
        metrics = job.run(config, workdir)
        if metrics is not None and not (workdir / METRICS_JSON).exists():
            write_json_atomic(workdir / METRICS_JSON, sweep.flatten_metrics(metrics))
    return metrics


def train(
    config: Any,
    workdir: str | os.PathLike,
    sweep_spec: str = "",
    config_module: Any = None,
    prog: str = "train.py",
    backend: str = "local",
    address: str = "",
) -> int:
    """Validate, then run one job or a sweep of it (``backend``: where a sweep's runs go,
    :data:`brachx.app.sweep.BACKENDS`; ``address``: a Ray cluster); returns the exit code."""
    workdir = Path(workdir)
    problem = writable_problem(workdir)
    if problem:
        return fail(prog, f"--workdir {str(workdir)!r}: {problem}")
    if backend not in sweep.BACKENDS:
        return fail(prog, f"--sweep_backend={backend!r}: choose one of {list(sweep.BACKENDS)}")
    if backend != "local" and not sweep_spec.strip():
        return fail(prog, f"--sweep_backend={backend} needs a --sweep")
    if address and backend != "ray":
        return fail(prog, "--ray_address needs --sweep_backend=ray")
    if backend == "ray":
        from brachx.app import sweep_ray

        if not sweep_ray.available():
            return fail(prog, "--sweep_backend=ray: ray is not installed (pip install -e .[ray])")
    try:
        validate(config, config_module)
        runs = sweep.plan(config, sweep_spec) if sweep_spec.strip() else []
        for overrides, c in runs:
            try:
                validate(c, config_module)
            except InputError as err:
                raise InputError(
                    f"sweep run {sweep.run_name(overrides)}: {one_line(err)}"
                ) from None
    except (InputError, sweep.SweepError) as err:
        return fail(prog, err)
    if not runs:
        try:
            run_one(config, workdir)
        except JOB_INPUT_ERRORS as err:
            return fail(prog, err, EXIT_FAILED)
        return 0
    results = sweep.run_sweep(
        runs,
        workdir,
        run_one,
        spec=sweep_spec,
        errors=JOB_INPUT_ERRORS,
        base_config=config_dict(config),
        backend=backend,
        address=address,
    )
    failed = [r for r in results if r.status != "ok"]
    summary = workdir / sweep.SUMMARY_MD
    print(f"sweep: {len(results) - len(failed)}/{len(results)} runs ok; summary in {summary}")
    if failed:
        return fail(
            prog,
            f"{len(failed)} of {len(results)} sweep runs failed (see {workdir / sweep.SUMMARY_MD})",
            EXIT_FAILED,
        )
    return 0


def entry_point(prog: str, jobs: Sequence[str] | None = None) -> Callable[[list[str]], int]:
    """Define the flags of ``train.py`` / ``eval.py`` (``--config``, ``--workdir``,
    ``--sweep``) and return their ``main(argv) -> exit code`` for :func:`absl.app.run`
    (with ``flags_parser=absl_flags_parser(prog)``); ``jobs`` limits the accepted jobs."""
    from absl import flags, logging
    from ml_collections import config_flags

    holder = config_flags.DEFINE_config_file("config", None, "job config file", lock_config=True)
    workdir = flags.DEFINE_string("workdir", None, "output directory")
    spec = flags.DEFINE_string("sweep", "", "space-separated 'key=v1,v2,...' axes to sweep")
    backend = flags.DEFINE_enum(
        "sweep_backend",
        "local",
        list(sweep.BACKENDS),
        "run a sweep here, one run after"
        " another (local), or one Ray task per run (ray; pip install -e .[ray])",
    )
    address = flags.DEFINE_string(
        "ray_address",
        "",
        "with --sweep_backend=ray: an existing Ray cluster (host:port or"
        " 'auto'); empty starts a local Ray instance",
    )
    flags.mark_flags_as_required(["config", "workdir"])

    def main(argv: list[str]) -> int:
        logging.set_verbosity(logging.WARNING)  # keep Orbax/JAX INFO lines out of the output
        if len(argv) > 1:
            return fail(prog, f"unexpected arguments {argv[1:]}")
        path = config_flags.get_config_filename(flags.FLAGS["config"])
        try:
            config = loaded_config(holder, path)
            module = load_config_module(path)
        except InputError as err:
            return fail(prog, err)
        if jobs is not None and config.get("job") not in jobs:
            return fail(prog, f"job {config.get('job')!r} is not one of {', '.join(jobs)}")
        return train(
            config,
            workdir.value,
            spec.value,
            module,
            prog=prog,
            backend=backend.value,
            address=address.value,
        )

    return main
