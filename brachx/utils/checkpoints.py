"""Exported networks on disk: a directory with ``meta.json`` (what rebuilds the network) and an
Orbax checkpoint ``state/`` of its arrays.

``meta.json`` is removed before a save and written last, atomically, after Orbax has finished
its own atomic save, so a directory without it is an incomplete checkpoint and is refused.
Every failure is a :class:`~brachx.utils.errors.CheckpointError` with a one-line message that
names the path and the ``kind`` of checkpoint (``"grasp-net"``, ``"GAIL policy"``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from brachx.utils.errors import CheckpointError
from brachx.utils.files import write_json_atomic

META = "meta.json"
STATE = "state"


def save_export(path: str | os.PathLike, arrays: Any, meta: dict) -> Path:
    """Write ``arrays`` (a pytree) and ``meta`` as the checkpoint directory ``path``, replacing
    one there; returns the resolved path."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    (path / META).unlink(missing_ok=True)  # until the new state is complete, refuse to load
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(path / STATE, arrays, force=True)
        ckptr.wait_until_finished()
    write_json_atomic(path / META, meta)
    return path


def check_header(meta: Any, where: Path, kind: str, fmt: str, version: int) -> dict:
    """``meta`` if it is a dict of format ``fmt`` and version ``version``."""
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise CheckpointError(f"{where} is not a {kind} checkpoint (format is not {fmt!r})")
    if meta.get("version") != version:
        raise CheckpointError(
            f"incompatible {kind} checkpoint at {where}: version {meta.get('version')!r},"
            f" this brachx reads version {version}"
        )
    return meta


def read_meta(path: Path, kind: str, fmt: str, version: int) -> dict:
    """The checked header of ``path/meta.json`` (the directory must exist and hold it)."""
    if not path.is_dir():
        raise CheckpointError(f"no {kind} checkpoint at {path}: directory does not exist")
    if not (path / META).is_file():
        raise CheckpointError(
            f"no {kind} checkpoint at {path}: {META} missing (incomplete save or wrong path)"
        )
    try:
        meta = json.loads((path / META).read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"unreadable {kind} checkpoint at {path}: {META}: {err}") from None
    return check_header(meta, path, kind, fmt, version)


def require_state(path: Path, kind: str) -> None:
    """``path/state`` exists (an export whose arrays were written), else CheckpointError."""
    if not (path / STATE).is_dir():
        raise CheckpointError(f"incomplete {kind} checkpoint at {path}: {STATE}/ missing")


def orbax_reason(err: BaseException) -> str:
    """An Orbax exception as ``Type: first line`` (at most 200 characters of it)."""
    first = (str(err).strip().splitlines() or [""])[0]
    return f"{type(err).__name__}: {first[:200]}"


def committed(tree: Any) -> Any:
    """``tree`` with every array leaf strongly typed and committed to the default device, as
    Orbax restores arrays.

    A jitted program is lowered for its arguments' types and placement: a fresh state (the
    uncommitted, partly weakly typed output of a jitted init) and the same state restored
    from a checkpoint (committed, strongly typed) get two different programs, each traced,
    lowered and compiled, and the persistent compilation cache cannot serve one with the
    other.  A job passes both kinds through this before the first call, so that a resumed run
    reuses the program of the run it resumes (in the same process or from the cache)."""
    import jax
    import jax.numpy as jnp

    dev = jax.devices()[0]

    def one(a):
        if not isinstance(a, jax.Array):
            return a
        if not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a = jnp.asarray(a, dtype=a.dtype)  # an explicit dtype drops the weak type
        return jax.device_put(a, dev)

    return jax.tree.map(one, tree)


def restore_state(path: Path, target: Any, kind: str, hidden: list[int]) -> Any:
    """The arrays of ``path/state`` restored into the abstract pytree ``target``."""
    import orbax.checkpoint as ocp

    require_state(path, kind)
    try:
        with ocp.StandardCheckpointer() as ckptr:
            return ckptr.restore(path / STATE, target)
    except Exception as err:  # Orbax raises many types; all mean "does not fit"
        raise CheckpointError(
            f"incompatible {kind} checkpoint at {path}: {STATE}/ does not match"
            f" hidden={list(hidden)} ({orbax_reason(err)})"
        ) from None
