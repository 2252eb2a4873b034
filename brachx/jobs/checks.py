"""Range checks of config fields: each raises :class:`~brachx.utils.errors.InputError` with a
one-line message naming the field and its value (``config.epochs=0: must be >= 1``)."""

from __future__ import annotations

import math
from typing import Any

from brachx.utils.errors import InputError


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


def check_choice(config: Any, key: str, choices: tuple[str, ...]) -> None:
    """``config[key]`` is one of ``choices``."""
    if config[key] not in choices:
        raise InputError(f"config.{key}={config[key]!r}: choose one of {list(choices)}")


def check_positive_ints(config: Any, key: str) -> None:
    """``config[key]`` is a non-empty tuple of integers >= 1 (layer widths)."""
    v = config[key]
    if not (
        isinstance(v, (tuple, list))
        and len(v) > 0
        and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in v)
    ):
        raise InputError(f"config.{key}={v!r}: must be a non-empty tuple of integers >= 1")


def floats(config: Any, key: str) -> list[float]:
    """The comma-separated numbers >= 0 of string field ``key`` (e.g. ``scales = "0,0.5,1"``)."""
    text = config[key]
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{key} = {text!r}: expected comma-separated numbers") from None
    if not vals or any(not math.isfinite(v) or v < 0 for v in vals):
        raise InputError(f"{key} = {text!r}: expected finite numbers >= 0")
    return vals
