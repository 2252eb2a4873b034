"""Job configs: the one way to load a config file, and the bridge between configs and settings.

A job's config file (``configs/<job>.py``) defines ``get_config() -> ConfigDict`` and may
define ``validate(config)``.  Its fields are the fields of the job's settings dataclass,
whose defaults are the single source of every default: the config file builds its
ConfigDict from that dataclass (:func:`config_from`), and the job builds the dataclass back
from the (possibly overridden) config (:func:`settings_from`), so the two cannot disagree.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from brachx.utils.errors import InputError, one_line
from brachx.utils.files import json_default

T = TypeVar("T")


def load_config_module(path: str | os.PathLike) -> ModuleType:
    """Import the config file at ``path`` as a module (:class:`InputError` if it cannot be)."""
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


def load_config(path: str | os.PathLike) -> Any:
    """``get_config()`` of the config file at ``path``."""
    return load_config_module(path).get_config()


def config_dict(config: Any) -> dict:
    """The resolved config as plain JSON-able data (tuples become lists)."""
    d = config.to_dict() if hasattr(config, "to_dict") else dict(vars(config))
    return json.loads(json.dumps(d, default=json_default))


def config_from(settings: Any, **extra: Any) -> Any:
    """A ConfigDict with one field per field of the dataclass instance ``settings``, then
    ``extra`` (the job's own fields: ``job``, output folders, logging)."""
    import ml_collections

    c = ml_collections.ConfigDict()
    for f in dataclasses.fields(settings):
        c[f.name] = getattr(settings, f.name)
    for k, v in extra.items():
        c[k] = v
    return c


def settings_from(cls: type[T], config: Any, **overrides: Any) -> T:
    """The dataclass ``cls`` built from the fields of ``config`` with the same names.

    Sequences become tuples (ConfigDicts store tuples, JSON gives lists); fields the config
    lacks keep the dataclass's defaults; ``overrides`` replace fields afterwards.
    """
    d = config.to_dict() if hasattr(config, "to_dict") else dict(config)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in d:
            v = d[f.name]
            kw[f.name] = tuple(v) if isinstance(v, list | tuple) else v
    return cls(**(kw | overrides))


def names(config: Any, key: str) -> list[str]:
    """The names of a comma-separated field (``"pd, gail"`` -> ``["pd", "gail"]``), in order."""
    return [c.strip() for c in str(config[key]).split(",") if c.strip()]
