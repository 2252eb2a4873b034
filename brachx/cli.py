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

Range checks: :data:`VALIDATORS` holds one ``validate(config)`` per job
(built in for ``experts`` and ``grasp``), and a config file may define its
own ``validate(config)`` next to ``get_config()``; both run.  Each raises
:class:`InputError` with a message like ``config.epochs=0: must be >= 1``.
Fields named ``checkpoint`` or ``*_checkpoint`` are *input* checkpoints and
``*_path`` input files: when non-empty they must exist (output folders are
called ``*_dir``).

Each job is ``run(config, workdir) -> metrics`` (a flat dict); the metrics
are also written to ``<workdir>/metrics.json`` when the job did not write one.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib.util
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

CONFIG_JSON = "config.json"
METRICS_JSON = "metrics.json"
EXIT_REJECTED = 2  # bad input found before anything ran
EXIT_FAILED = 1  # the job failed (input error found while running, or a failed sweep run)


class InputError(ValueError):
    """Bad user input (config value, flag, path); the message is one line naming it."""


def one_line(err: BaseException | str) -> str:
    """The message of ``err`` on one line (whitespace collapsed), or its type name."""
    text = " ".join(str(err).split())
    if isinstance(err, KeyError) and len(text) > 1 and text[0] == text[-1] in "'\"":
        text = text[1:-1]  # KeyError quotes its argument
    return text or type(err).__name__


def fail(prog: str, err: BaseException | str, code: int = EXIT_REJECTED) -> int:
    """Print ``prog: <one line>`` to stderr and return ``code``."""
    print(f"{prog}: {one_line(err)}", file=sys.stderr, flush=True)
    return code


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON to ``path`` via a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (tuple, set)):
        return list(obj)
    return str(obj)


def config_dict(config: Any) -> dict:
    """The resolved config as plain JSON-able data (tuples become lists)."""
    d = config.to_dict() if hasattr(config, "to_dict") else dict(vars(config))
    return json.loads(json.dumps(d, default=_json_default))


# --- flags --------------------------------------------------------------------------------


def load_config_module(path: str | os.PathLike):
    """Import the config file at ``path`` as a module (InputError if it cannot be)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"config file {str(path)!r} does not exist")
    spec = importlib.util.spec_from_file_location(f"_brachx_config_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as err:
        raise InputError(f"config file {str(path)!r} failed to load: {one_line(err)}") from None
    if not callable(getattr(module, "get_config", None)):
        raise InputError(f"config file {str(path)!r} has no get_config()")
    return module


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


def check(config: Any, key: str, *, lo=None, hi=None, lo_open=False, hi_open=False) -> None:
    """Range check of scalar field ``key``: lo <= v <= hi (``*_open``: strict)."""
    v = config[key]
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        parts = []
        if lo is not None:
            parts.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            parts.append(f"{'<' if hi_open else '<='} {hi}")
        what = " and ".join(parts) if parts else "a finite number"
        if isinstance(v, float) and not math.isfinite(v):
            what = f"finite and {what}" if parts else what
        raise InputError(f"config.{key}={v!r}: must be {what}")


def check_order(config: Any, low: str, high: str) -> None:
    """``config[low] <= config[high]``."""
    if config[low] > config[high]:
        raise InputError(
            f"config.{low}={config[low]!r} must not exceed config.{high}={config[high]!r}"
        )


def _positive_int_tuple(config: Any, key: str) -> None:
    v = config[key]
    if not (
        isinstance(v, (tuple, list))
        and len(v) > 0
        and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in v)
    ):
        raise InputError(f"config.{key}={v!r}: must be a non-empty tuple of integers >= 1")


def validate_experts(c: Any) -> None:
    """Ranges of configs/experts.py."""
    check(c, "num_experts", lo=1)
    check(c, "mass_range", lo=0, hi=1, hi_open=True)
    check(c, "length_range", lo=0, hi=0.15)
    check(c, "angle_range_deg", lo=0, hi=90)
    check(c, "horizon", lo=0, lo_open=True)
    check(c, "num_nodes", lo=3)
    check(c, "torque_limit", lo=0)
    check(c, "kp", lo=0)
    check(c, "kd", lo=0)
    check(c, "max_iterations", lo=1)


def validate_grasp(c: Any) -> None:
    """Ranges of configs/grasp.py."""
    check(c, "num_train_scenarios", lo=1)
    check(c, "num_val_scenarios", lo=1)
    check(c, "bar_radius_min", lo=0, lo_open=True, hi=0.1)
    check(c, "bar_radius_max", lo=0, lo_open=True, hi=0.1)
    check_order(c, "bar_radius_min", "bar_radius_max")
    check(c, "offset_x_min", lo=0)
    check(c, "offset_x_max", lo=0)
    check_order(c, "offset_x_min", "offset_x_max")
    for key in ("offset_z", "finger_q_noise", "finger_dq_noise", "arm_dq_range"):
        check(c, key, lo=0)
    check(c, "arm_q_noise_deg", lo=0, hi=90)
    check(c, "close_time", lo=0, lo_open=True)
    check(c, "hold_time", lo=0, lo_open=True)
    check(c, "settle_time", lo=0)
    check_order(c, "settle_time", "hold_time")
    check(c, "max_slip", lo=0, lo_open=True)
    for key in ("record_every", "chunk", "epochs", "batch_size"):
        check(c, key, lo=1)
    check(c, "learning_rate", lo=0, lo_open=True)
    _positive_int_tuple(c, "hidden")


VALIDATORS: dict[str, Callable[[Any], None]] = {
    "experts": validate_experts,
    "grasp": validate_grasp,
}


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


def validate(config: Any, module: Any = None) -> None:
    """All checks of ``config``: its job's validator, the config module's ``validate``, paths."""
    if "job" not in config.keys():
        raise InputError("config has no 'job' field")
    if config.job not in JOBS:
        raise InputError(f"unknown job {config.job!r} (known: {', '.join(sorted(JOBS))})")
    if config.job in VALIDATORS:
        VALIDATORS[config.job](config)
    hook = getattr(module, "validate", None) if module is not None else None
    if callable(hook):
        try:
            hook(config)
        except InputError:
            raise
        except (ValueError, TypeError, KeyError) as err:
            raise InputError(one_line(err)) from None
    check_input_checkpoints(config)


# --- jobs ---------------------------------------------------------------------------------


def _experts(config: Any, workdir: Path) -> dict[str, Any]:
    import numpy as np

    from brachx import experts

    resolved = config_dict(config)
    settings = {k: v for k, v in resolved.items() if k != "job"}
    data = experts.run(experts.ExpertSettings(**settings), workdir, resolved)
    conv = np.asarray(data["converged"], bool)
    he = np.asarray(data["hand_error"])[conv]
    metrics = {
        "experts/total": int(conv.size),
        "experts/converged": int(conv.sum()),
        "experts/converged_frac": float(conv.mean()),
        "experts/hand_error_median_m": float(np.median(he)) if he.size else float("nan"),
        "experts/hand_error_max_m": float(np.max(he)) if he.size else float("nan"),
    }
    return metrics


def _grasp(config: Any, workdir: Path) -> dict[str, Any]:
    from brachx import grasp_net

    return grasp_net.train_from_config(config, workdir)


def _gail(config: Any, workdir: Path) -> dict[str, Any] | None:
    from brachx import gail

    return gail.train_from_config(config, workdir)


def _errors(job: str) -> tuple[type[BaseException], ...]:
    """The exceptions that mean "bad input" for ``job`` (one-line messages)."""
    errs: list[type[BaseException]] = [ValueError, FileNotFoundError]
    modules = {
        "grasp": ["brachx.grasp_net"],
        "gail": ["brachx.grasp_net", "brachx.gail"],
        "gail_finetune": ["brachx.grasp_net", "brachx.gail"],
    }
    for name in modules.get(job, []):
        mod = sys.modules.get(name)
        err = getattr(mod, "CheckpointError", None) if mod is not None else None
        if isinstance(err, type) and issubclass(err, BaseException):
            errs.append(err)
    return tuple(errs)


def _eval(config: Any, workdir: Path) -> dict[str, Any] | None:
    from brachx import eval_grid

    return eval_grid.run(config, workdir)


def _table1(config: Any, workdir: Path) -> dict[str, Any] | None:
    from brachx import table1

    return table1.run(config, workdir)


def _gail_finetune(config: Any, workdir: Path) -> dict[str, Any]:
    from brachx import gail_finetune

    return gail_finetune.run(config, workdir)


def _validate_with(module: str) -> Callable[[Any], None]:
    """A validator that calls ``brachx.<module>.validate`` and reports its error as one line."""

    def check_job(c: Any) -> None:
        import importlib

        try:
            importlib.import_module(f"brachx.{module}").validate(c)
        except ValueError as err:
            raise InputError(one_line(err)) from None

    return check_job


VALIDATORS["eval"] = _validate_with("eval_grid")
VALIDATORS["table1"] = _validate_with("table1")
VALIDATORS["gail_finetune"] = _validate_with("gail_finetune")

JOBS: dict[str, Callable[[Any, Path], Mapping[str, Any] | None]] = {
    "experts": _experts,
    "grasp": _grasp,
    "gail": _gail,
    "eval": _eval,
    "table1": _table1,
    "gail_finetune": _gail_finetune,
}


@contextlib.contextmanager
def cleanup_on(
    errors: Callable[[], tuple[type[BaseException], ...]], workdir: Path
) -> Iterator[None]:
    """On an exception in ``errors()``, remove what appeared in ``workdir`` since entry."""
    existed = workdir.exists()
    before = set(os.listdir(workdir)) if existed else set()
    try:
        yield
    except BaseException as err:
        if isinstance(err, errors()):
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
    job = JOBS[config.job]
    with cleanup_on(lambda: _errors(config.job), workdir):
        write_json_atomic(workdir / CONFIG_JSON, config_dict(config))
        metrics = job(config, workdir)
        if metrics is not None and not (workdir / METRICS_JSON).exists():
            from brachx.sweep import flatten_metrics

            write_json_atomic(workdir / METRICS_JSON, flatten_metrics(metrics))
    return metrics


def train(
    config: Any,
    workdir: str | os.PathLike,
    sweep_spec: str = "",
    config_module: Any = None,
    prog: str = "train.py",
) -> int:
    """Validate, then run one job or a sweep of it; returns the exit code."""
    from brachx import sweep

    workdir = Path(workdir)
    if workdir.exists() and not workdir.is_dir():
        return fail(prog, f"--workdir {str(workdir)!r} exists and is not a directory")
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
        except _errors(config.job) as err:
            return fail(prog, err, EXIT_FAILED)
        return 0
    results = sweep.run_sweep(
        runs,
        workdir,
        run_one,
        spec=sweep_spec,
        errors=lambda: _errors(config.job),
        base_config=config_dict(config),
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
