"""Parameter sweeps over an ``ml_collections`` config: parse, cartesian product, run, summarise.

A sweep string is space-separated axes ``key=v1,v2,...``; dotted keys reach
into nested ConfigDicts (``gail.lr=3e-4,1e-3``).  Values are parsed to the
type of the field they replace (bool, int, float, str, tuple/list via Python
literals: ``hidden=(32,32),(64,64)``; commas inside brackets or quotes do not
split), so a typo fails before anything runs with a one-line
:class:`SweepError` naming the key and value.

:func:`run_sweep` runs the cartesian product one after another, each run in
its own subfolder named after its overrides (``seed=0,gail.lr=0.001``), then
writes ``summary.csv`` and ``summary.md`` (one row per run: its overrides, its
status and its final metrics) and ``sweep.json`` into the sweep's workdir.  A sweep
restarted with the same command in the same workdir keeps the runs that ``sweep.json``
records as ok and runs the rest (a run that was killed resumes from its own store when its
job keeps one).

Example::

    python train.py --config=configs/gail.py --workdir=runs/sweep \\
        --sweep='seed=0,1,2 gail.lr=3e-4,1e-3'
"""

from __future__ import annotations

import ast
import copy
import csv
import io
import itertools
import json
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from brachx.utils.files import write_text_atomic

SUMMARY_CSV = "summary.csv"
SUMMARY_MD = "summary.md"
SWEEP_JSON = "sweep.json"
METRICS = "metrics.json"
_TRUE = ("true", "yes", "1", "on")
_FALSE = ("false", "no", "0", "off")


class SweepError(ValueError):
    """A sweep string is malformed or names an unknown field or a badly typed value."""


class Axis(NamedTuple):
    """One sweep axis: a dotted config key and the typed values it takes."""

    key: str
    values: tuple[Any, ...]


class RunResult(NamedTuple):
    """Outcome of one run of a sweep."""

    name: str  # subfolder name, e.g. "seed=0,gail.lr=0.001"
    overrides: dict[str, Any]  # key -> typed value
    status: str  # "ok" or "failed: <one-line reason>"
    metrics: dict[str, Any]  # flat, scalar final metrics (possibly empty)


# --- parsing ----------------------------------------------------------------------------


def split_top_level(text: str, sep: str = ",") -> list[str]:
    """Split ``text`` at ``sep`` outside (), [], {} and quotes."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return parts


def _lookup(config: Any, key: str) -> tuple[Any, str]:
    """(parent ConfigDict, leaf name) of dotted ``key``; SweepError if it is not a field."""
    parts = key.split(".")
    node, path = config, []
    for part in parts[:-1]:
        path.append(part)
        if not _has(node, part) or not _is_group(getattr(node, part)):
            raise SweepError(f"unknown config field {key!r}: {'.'.join(path)!r} is not a group")
        node = getattr(node, part)
    leaf = parts[-1]
    if not _has(node, leaf):
        import difflib

        near = difflib.get_close_matches(leaf, _keys(node), n=3)
        hint = "did you mean " + ", ".join(map(repr, near)) + "?" if near else "known here: "
        hint += "" if near else ", ".join(sorted(_keys(node)))
        raise SweepError(f"unknown config field {key!r} ({hint})")
    if _is_group(getattr(node, leaf)):
        raise SweepError(f"config field {key!r} is a group; sweep one of its fields")
    return node, leaf


def _keys(node: Any) -> list[str]:
    return list(node.keys()) if hasattr(node, "keys") else list(vars(node))


def _has(node: Any, name: str) -> bool:
    return name in _keys(node)


def _is_group(value: Any) -> bool:
    return hasattr(value, "keys") and hasattr(value, "to_dict")


def field_type(config: Any, key: str) -> type:
    """The declared type of dotted ``key`` (a placeholder's type when its value is None)."""
    parent, leaf = _lookup(config, key)
    if hasattr(parent, "get_type"):
        try:
            return parent.get_type(leaf)
        except (KeyError, AttributeError):
            pass
    return type(getattr(parent, leaf))


def parse_value(text: str, typ: type, key: str, current: Any = None) -> Any:
    """``text`` as a ``typ`` value for field ``key``; SweepError naming both if it is not."""
    s = text.strip()
    bad = SweepError(f"{key}={text}: expected {typ.__name__}")
    if typ is bool:
        if s.lower() in _TRUE:
            return True
        if s.lower() in _FALSE:
            return False
        raise bad
    if typ is int:
        if not re.fullmatch(r"[+-]?\d+", s):
            raise bad
        return int(s)
    if typ is float:
        try:
            v = float(s)
        except ValueError:
            raise bad from None
        return v
    if typ is str:
        if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
            return s[1:-1]
        return s
    try:
        v = ast.literal_eval(s)
    except (ValueError, SyntaxError):
        raise bad from None
    if typ in (tuple, list):
        if not isinstance(v, (tuple, list)):
            raise bad
        v = typ(v)
        if current:  # element types follow the current value's first element
            et = type(current[0])
            if et in (int, float) and not all(_num_ok(x, et) for x in v):
                raise SweepError(f"{key}={text}: expected a {typ.__name__} of {et.__name__}")
        return v
    if typ is type(None):
        return v
    if not isinstance(v, typ):
        raise bad
    return v


def _num_ok(x: Any, et: type) -> bool:
    if isinstance(x, bool):
        return False
    return isinstance(x, int) if et is int else isinstance(x, (int, float))


def parse(spec: str, config: Any) -> list[Axis]:
    """Axes of sweep string ``spec`` (``'key=v1,v2 other.key=v3'``), typed against ``config``."""
    axes: list[Axis] = []
    tokens = spec.split()
    if not tokens:
        raise SweepError("empty sweep: expected 'key=v1,v2 ...'")
    for tok in tokens:
        key, eq, rhs = tok.partition("=")
        if not eq or not key or not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*", key):
            raise SweepError(f"bad sweep axis {tok!r}: expected key=v1,v2,...")
        if any(a.key == key for a in axes):
            raise SweepError(f"sweep key {key!r} given twice")
        raw = split_top_level(rhs)
        if any(not r.strip() for r in raw):
            raise SweepError(f"bad sweep axis {tok!r}: empty value")
        typ = field_type(config, key)
        parent, leaf = _lookup(config, key)
        values = tuple(parse_value(r, typ, key, getattr(parent, leaf)) for r in raw)
        axes.append(Axis(key, values))
    return axes


def product(axes: Sequence[Axis]) -> list[dict[str, Any]]:
    """The cartesian product of ``axes`` as override dicts, the first axis varying slowest."""
    keys = [a.key for a in axes]
    return [
        dict(zip(keys, combo, strict=True))
        for combo in itertools.product(*(a.values for a in axes))
    ]


def apply(config: Any, overrides: Mapping[str, Any]) -> Any:
    """A deep copy of ``config`` with dotted ``overrides`` set (ConfigDict type checks apply)."""
    new = copy.deepcopy(config)
    for key, value in overrides.items():
        parent, leaf = _lookup(new, key)
        try:
            setattr(parent, leaf, value)
        except (TypeError, ValueError) as err:
            raise SweepError(f"{key}={value!r}: {str(err).splitlines()[0]}") from None
    return new


def format_value(value: Any) -> str:
    """Short, filesystem-safe text of a swept value (tuples as ``32-32``)."""
    if isinstance(value, (tuple, list)):
        return "-".join(format_value(v) for v in value) or "empty"
    text = str(value)
    return re.sub(r"[^\w.+-]", "_", text)


def run_name(overrides: Mapping[str, Any]) -> str:
    """Subfolder name of one run, e.g. ``seed=0,gail.lr=0.001``."""
    return ",".join(f"{k}={format_value(v)}" for k, v in overrides.items())


# --- metrics and summaries --------------------------------------------------------------


def flatten_metrics(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalar entries of ``metrics`` (nested dicts joined with '/'); arrays and lists dropped."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= flatten_metrics(v, f"{name}/")
        elif isinstance(v, (bool, int, float, str)):
            out[name] = v
        elif hasattr(v, "ndim") and getattr(v, "ndim", 1) == 0:  # numpy / jax scalar
            out[name] = v.item()
    return out


def read_metrics(run_dir: str | os.PathLike) -> dict[str, Any]:
    """``run_dir/metrics.json`` flattened, or {} if there is none (or it is unreadable)."""
    path = Path(run_dir) / METRICS
    try:
        return flatten_metrics(json.loads(path.read_text()))
    except (OSError, ValueError, AttributeError):
        return {}


def _cell(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return "" if v is None else str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, (tuple, list)):
        return format_value(v)
    return str(v)


def _columns(results: Sequence[RunResult]) -> tuple[list[str], list[str]]:
    keys = list(dict.fromkeys(k for r in results for k in r.overrides))
    metric_keys = sorted({k for r in results for k in r.metrics})
    return keys, metric_keys


def _csv_value(v: Any) -> Any:
    return format_value(v) if isinstance(v, (tuple, list)) else v


def summary_csv(results: Sequence[RunResult]) -> str:
    """CSV text: run, the swept keys, status, then every metric (full precision)."""
    keys, mkeys = _columns(results)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", *keys, "status", *mkeys])
    for r in results:
        vals = [_csv_value(r.overrides.get(k, "")) for k in keys]
        w.writerow([r.name, *vals, r.status, *(r.metrics.get(k, "") for k in mkeys)])
    return buf.getvalue()


def summary_markdown(results: Sequence[RunResult], title: str = "") -> str:
    """Markdown table of the same (numbers to 4 significant digits)."""
    keys, mkeys = _columns(results)
    head = ["run", *keys, "status", *mkeys]
    lines = [f"# {title}", ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        row = [r.name, *(_cell(r.overrides.get(k)) for k in keys), r.status]
        row += [_cell(r.metrics.get(k)) for k in mkeys]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in row) + " |")
    return "\n".join(lines) + "\n"


def write_summary(
    results: Sequence[RunResult],
    workdir: str | os.PathLike,
    spec: str = "",
    base_config: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Write ``summary.csv``, ``summary.md`` and ``sweep.json`` into ``workdir``; return them."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    paths = [workdir / SUMMARY_CSV, workdir / SUMMARY_MD, workdir / SWEEP_JSON]
    write_text_atomic(paths[0], summary_csv(results))
    write_text_atomic(paths[1], summary_markdown(results, f"sweep `{spec}`" if spec else ""))
    record = {
        "spec": spec,
        "base_config": dict(base_config or {}),
        "runs": [
            {"name": r.name, "overrides": r.overrides, "status": r.status, "metrics": r.metrics}
            for r in results
        ],
    }
    write_text_atomic(paths[2], json.dumps(record, indent=2, sort_keys=True, default=str) + "\n")
    return paths


# --- running ----------------------------------------------------------------------------

RunFn = Callable[[Any, Path], Mapping[str, Any] | None]


def plan(config: Any, spec: str) -> list[tuple[dict[str, Any], Any]]:
    """Every (overrides, config) of sweep ``spec``; raises SweepError before anything runs."""
    combos = product(parse(spec, config))
    names = [run_name(o) for o in combos]
    if len(set(names)) != len(names):
        raise SweepError(f"sweep {spec!r} gives two runs the same folder name")
    return [(o, apply(config, o)) for o in combos]


def execute(
    run_fn: RunFn, config: Any, run_dir: Path, errors: tuple[type[BaseException], ...]
) -> tuple[str, dict[str, Any]]:
    """One run: ``(status, flat final metrics)``.  Its metrics are ``run_fn``'s returned
    mapping, else its ``metrics.json``; an exception in ``errors`` gives status
    ``failed: <one line>``, any other propagates."""
    try:
        metrics = run_fn(config, run_dir)
        flat = flatten_metrics(metrics) if metrics is not None else read_metrics(run_dir)
        return "ok", flat
    except Exception as err:
        if not isinstance(err, errors):
            raise
        msg = " ".join(str(err).split()) or type(err).__name__
        return f"failed: {msg[:300]}", read_metrics(run_dir)


BACKENDS = ("local", "ray")


def run_sweep(
    runs: Sequence[tuple[dict[str, Any], Any]],
    workdir: str | os.PathLike,
    run_fn: RunFn,
    spec: str = "",
    errors: tuple[type[BaseException], ...] = (Exception,),
    base_config: Mapping[str, Any] | None = None,
    log: Callable[[str], None] = print,
    backend: str = "local",
    address: str = "",
) -> list[RunResult]:
    """Run ``run_fn(config, workdir/<name>)`` for each planned run: one after another
    (``backend="local"``), or one Ray task per run (``"ray"``: :mod:`brachx.app.sweep_ray`,
    on a local Ray instance or the cluster at ``address``).

    Each run is :func:`execute`d: an exception in ``errors`` marks that run failed and the
    sweep goes on; any other propagates.  The summary files (in the planned order) are
    rewritten after every run, so an interrupted sweep still has a table of what ran.
    """
    from brachx.utils.progress import Progress

    workdir = Path(workdir)
    done = finished_runs(workdir, spec, base_config)
    names = [run_name(o) for o, _ in runs]
    kept = sum(n in done for n in names)
    if kept:
        log(f"sweep: {kept} of {len(runs)} runs done before, kept")
    slots: list[RunResult | None] = [
        done[n]._replace(overrides=dict(o)) if n in done else None
        for n, (o, _) in zip(names, runs, strict=True)
    ]
    todo = [(i, names[i], c) for i, (_, c) in enumerate(runs) if slots[i] is None]
    bar = Progress(len(runs), "run", "sweep", initial=kept)

    def finished(i: int, status: str, flat: dict[str, Any]) -> None:
        slots[i] = RunResult(names[i], dict(runs[i][0]), status, flat)
        if status != "ok":
            log(f"sweep: run {names[i]} {status}")
        write_summary([r for r in slots if r is not None], workdir, spec, base_config)
        bar.update(f"{names[i]}: {status}")

    try:
        if backend == "ray":
            from brachx.app import sweep_ray

            for i, status, flat in sweep_ray.run_remote(
                todo, workdir, execute, run_fn, errors, address, log
            ):
                finished(i, status, flat)
        else:
            for i, name, config in todo:
                log(f"sweep: run {i + 1}/{len(runs)}: {name}")
                finished(i, *execute(run_fn, config, workdir / name, errors))
    finally:
        bar.close()
    results = [r for r in slots if r is not None]
    write_summary(results, workdir, spec, base_config)
    return results


def finished_runs(
    workdir: str | os.PathLike, spec: str, base_config: Mapping[str, Any] | None
) -> dict[str, RunResult]:
    """The runs that ``workdir/sweep.json`` records as ok, if it holds this sweep (the same
    spec and base config); by name."""
    path = Path(workdir) / SWEEP_JSON
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    base = json.loads(json.dumps(dict(base_config or {}), sort_keys=True, default=str))
    if record.get("spec") != spec or record.get("base_config") != base:
        return {}
    return {
        r["name"]: RunResult(r["name"], r["overrides"], r["status"], r["metrics"])
        for r in record.get("runs", [])
        if r.get("status") == "ok"
    }
