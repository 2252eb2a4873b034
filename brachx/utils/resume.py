"""Completed units of a long job, kept in its workdir so that a killed run resumes.

A :class:`UnitStore` is a folder (``<workdir>/cells``, ``<workdir>/rounds``...) holding one
JSON file per completed unit (a cell, a round, a chunk), each written atomically, plus
``store.json`` with the config the units were made with.  A run restarted with the same
command finds its units there and runs only the rest; a run whose config differs from the
store's (except for the fields that choose *which* units to run, ``free``) is refused with
a one-line :class:`~brachx.utils.errors.CheckpointError`, because the stored units would not
be the ones it asked for.

Every unit goes through a JSON round trip when stored (:meth:`UnitStore.put` returns the
stored document), so a run that made a unit itself and a run that read it back continue
with identical values: the resumed run's outputs are bit-identical to the uninterrupted
run's.  Floats survive the round trip exactly (``repr``), NaN too.  Units that are arrays
(a chunk of solutions) are ``.npz`` files (:meth:`UnitStore.put_arrays`), exact as well.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from brachx.utils.errors import CheckpointError
from brachx.utils.files import atomic_path, json_default, write_json_atomic, write_text_atomic

STORE_JSON = "store.json"


def unit_name(*parts: Any) -> str:
    """A file-system-safe name for a unit (``gail@runs/a`` -> ``gail-runs-a``)."""
    text = "_".join(f"{p:g}" if isinstance(p, float) else str(p) for p in parts)
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-")


def roundtrip(doc: Any) -> Any:
    """``doc`` as JSON would give it back (tuples as lists, NumPy scalars as Python's)."""
    return json.loads(json.dumps(doc, default=json_default))


class UnitStore:
    """The completed units of one job's run under ``folder``, made with ``config``."""

    def __init__(
        self, folder: str | os.PathLike, config: Mapping[str, Any], free: Iterable[str] = ()
    ) -> None:
        self.folder = Path(folder)
        self.free = tuple(free)
        self.config = {k: v for k, v in roundtrip(dict(config)).items() if k not in self.free}
        path = self.folder / STORE_JSON
        if path.is_file():
            try:
                old = json.loads(path.read_text())["config"]
            except (OSError, ValueError, KeyError, TypeError) as err:
                raise CheckpointError(f"{path}: unreadable resume record ({err})") from None
            old = {k: v for k, v in old.items() if k not in self.free}
            if old != self.config:
                diff = sorted(
                    k for k in set(old) | set(self.config) if old.get(k) != self.config.get(k)
                )
                raise CheckpointError(
                    f"{self.folder} holds the units of a run with another config (fields {diff});"
                    " rerun with that config or use another workdir"
                )

    def names(self) -> list[str]:
        """Names of the units stored."""
        if not self.folder.is_dir():
            return []
        return sorted(p.stem for p in self.folder.glob("*.json") if p.name != STORE_JSON)

    def get(self, name: str) -> Any | None:
        """The stored unit ``name``, or None (a unit file that does not parse counts as absent:
        it was not written by :meth:`put`, which writes atomically)."""
        path = self.folder / f"{name}.json"
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except ValueError:
            return None

    def _begin(self) -> None:
        if not (self.folder / STORE_JSON).is_file():
            write_json_atomic(self.folder / STORE_JSON, {"config": self.config})

    def get_arrays(self, name: str) -> dict[str, np.ndarray] | None:
        """The stored array unit ``name`` (``{key: array}``), or None."""
        path = self.folder / f"{name}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path) as f:
                return {k: f[k] for k in f.files}
        except (OSError, ValueError):
            return None

    def put_arrays(self, name: str, arrays: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Store ``{key: array}`` as unit ``name`` atomically; returns the arrays as stored."""
        self._begin()
        stored = {k: np.asarray(v) for k, v in arrays.items()}
        with atomic_path(self.folder / f"{name}.npz") as tmp:
            np.savez(tmp, **stored)
        return stored

    def put(self, name: str, doc: Any) -> Any:
        """Store unit ``name`` atomically; returns it as stored (see :func:`roundtrip`)."""
        self._begin()
        stored = roundtrip(doc)
        write_text_atomic(self.folder / f"{name}.json", json.dumps(stored, indent=1) + "\n")
        return stored
