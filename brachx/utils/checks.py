"""Checks of config fields: the domains a job declares for its fields and the helpers behind
them.  Each failure raises :class:`~brachx.utils.errors.InputError` with a one-line message
naming the field and its value (``config.epochs=0: must be >= 1 and <= 100000``).

A job module declares every field's domain once, in a table (``FIELDS = {"kp": Real(lo=0,
hi=...), ...}``), and lists the fields that are deliberately free (``FREE``: ``job`` and the
paths, which :func:`brachx.app.cli.check_input_checkpoints` checks); its ``validate`` is
:func:`check_fields` over that table plus the explicit checks of combinations, which raise
:class:`ConflictError`.  A settings class below the jobs may check its own fields with the
same domains (``brachx.learn.gail.settings.GENERATOR_FIELDS``), which the job's table then
includes rather than repeats.  Types are part of a domain: a bool is not a number, a float is not
an integer, a number is not a string.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any

from brachx.utils.errors import InputError

# PRNG seeds are int32-sized; jobs derive further seeds from them (seed + 1000 r + j), which
# stay far inside what jax.random.key takes (int64).
MAX_SEED = 2**31 - 1


class ConflictError(InputError):
    """Fields each inside their domain that cannot hold together (``a`` must not exceed ``b``)."""


def show(v: Any) -> str:
    """``repr(v)``, shortened to stay readable on one line."""
    try:
        text = repr(v)
    except ValueError:  # an int past Python's digit limit
        text = f"<{v.bit_length()}-bit integer>"
    return text if len(text) <= 80 else text[:60] + "..." + text[-10:]


def _bounds(lo, hi, lo_open: bool, hi_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi}")
    if lo is not None and lo == hi and not (lo_open or hi_open):
        return f"{lo}"
    return " and ".join(parts)


def is_real(v: Any) -> bool:
    """A real number (not a bool)."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def is_int(v: Any) -> bool:
    """An integer (not a bool, not a float of integral value)."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def check(
    config: Any,
    key: str,
    *,
    lo=None,
    hi=None,
    lo_open=False,
    hi_open=False,
    integer=False,
    note: str = "",
) -> None:
    """Range check of scalar field ``key``: lo <= v <= hi (``*_open``: strict); with
    ``integer`` the value must be an integer.  ``note`` ends the message (why)."""
    v = config[key]
    typed = is_int(v) if integer else is_real(v)
    finite = typed and (is_int(v) or math.isfinite(v))
    ok = finite
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if ok:
        return
    what = _bounds(lo, hi, lo_open, hi_open)
    if not typed:
        kind = "an integer" if integer else "a number"
        what = f"{kind} {what}" if what else kind
    elif not finite:
        what = f"finite and {what}" if what else "a finite number"
    raise InputError(f"config.{key}={show(v)}: must be {what}" + (f" ({note})" if note else ""))


def check_order(config: Any, low: str, high: str) -> None:
    """``config[low] <= config[high]`` (both already checked to be numbers)."""
    if config[low] > config[high]:
        raise ConflictError(
            f"config.{low}={config[low]!r} must not exceed config.{high}={config[high]!r}"
        )


def check_choice(config: Any, key: str, choices: tuple[str, ...]) -> None:
    """``config[key]`` is one of the strings ``choices``."""
    v = config[key]
    if not (isinstance(v, str) and v in choices):
        raise InputError(f"config.{key}={show(v)}: choose one of {list(choices)}")


def check_positive_ints(config: Any, key: str, hi: int | None = None, max_len: int = 0) -> None:
    """``config[key]`` is a non-empty tuple of integers >= 1 (layer widths), each <= ``hi``
    and at most ``max_len`` of them (0: any number)."""
    v = config[key]
    ok = (
        isinstance(v, (tuple, list))
        and 0 < len(v) <= (max_len or len(v))
        and all(is_int(h) and 1 <= h <= (hi or h) for h in v)
    )
    if not ok:
        what = "integers >= 1" + (f" and <= {hi}" if hi else "")
        count = f"at most {max_len} " if max_len else ""
        raise InputError(f"config.{key}={show(v)}: must be a non-empty tuple of {count}{what}")


def floats(config: Any, key: str, lo: float = 0.0, hi: float | None = None) -> list[float]:
    """The comma-separated finite numbers ``lo <= v <= hi`` of string field ``key``
    (e.g. ``scales = "0,0.5,1"``)."""
    text = config[key]
    what = f"a string of comma-separated numbers {_bounds(lo, hi, False, False)}"
    if not isinstance(text, str):
        raise InputError(f"config.{key}={show(text)}: must be {what}")
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        vals = []
    ok = vals and all(
        math.isfinite(v) and v >= lo and (hi is None or v <= hi) for v in vals
    )  # fmt: skip
    if not ok:
        raise InputError(f"config.{key}={show(text)}: must be {what}")
    return vals


# --- domains: one per field, declared in a job's table ---------------------------------------


@dataclasses.dataclass(frozen=True)
class Real:
    """A finite number, lo <= v <= hi (``*_open``: strict); ints count as numbers."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __call__(self, config: Any, key: str) -> None:
        check(config, key, lo=self.lo, hi=self.hi, lo_open=self.lo_open, hi_open=self.hi_open)


@dataclasses.dataclass(frozen=True)
class Int:
    """An integer lo <= v <= hi; ``note`` says why when the reason is not obvious."""

    lo: int | None = None
    hi: int | None = None
    note: str = ""

    def __call__(self, config: Any, key: str) -> None:
        check(config, key, lo=self.lo, hi=self.hi, integer=True, note=self.note)


@dataclasses.dataclass(frozen=True)
class Flag:
    """A bool (not 0 or 1)."""

    def __call__(self, config: Any, key: str) -> None:
        if not isinstance(config[key], bool):
            raise InputError(f"config.{key}={show(config[key])}: must be True or False")


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of the strings ``choices``."""

    choices: tuple[str, ...]

    def __call__(self, config: Any, key: str) -> None:
        check_choice(config, key, self.choices)


@dataclasses.dataclass(frozen=True)
class Widths:
    """Hidden-layer widths: a non-empty tuple of at most ``max_len`` integers 1 <= h <= hi."""

    hi: int = 4096
    max_len: int = 8

    def __call__(self, config: Any, key: str) -> None:
        check_positive_ints(config, key, self.hi, self.max_len)


@dataclasses.dataclass(frozen=True)
class Numbers:
    """A string of comma-separated finite numbers lo <= v <= hi (e.g. ``"0,0.5,1"``)."""

    lo: float = 0.0
    hi: float | None = None

    def __call__(self, config: Any, key: str) -> None:
        self.values(config, key)

    def values(self, config: Any, key: str) -> list[float]:
        """The numbers of field ``key``, checked."""
        return floats(config, key, self.lo, self.hi)


@dataclasses.dataclass(frozen=True)
class Names:
    """A string of comma-separated names, each one of ``choices`` or ``<prefix>...`` for a
    prefix of ``prefixes`` (e.g. ``gail@DIR``); ``note`` ends the message."""

    choices: tuple[str, ...]
    prefixes: tuple[str, ...] = ()
    note: str = ""

    def __call__(self, config: Any, key: str) -> None:
        v = config[key]
        names = [c.strip() for c in v.split(",") if c.strip()] if isinstance(v, str) else []
        ok = names and all(
            n in self.choices or any(n.startswith(p) and n != p for p in self.prefixes)
            for n in names
        )
        if not ok:
            extra = [f"{p}DIR" for p in self.prefixes]
            raise InputError(
                f"config.{key}={show(v)}: must be comma-separated names from"
                f" {[*self.choices, *extra]}" + (f" ({self.note})" if self.note else "")
            )


def check_text(config: Any, key: str) -> None:
    """A free field is still a string (a path, a name)."""
    if not isinstance(config[key], str):
        raise InputError(f"config.{key}={show(config[key])}: must be a string")


def check_fields(config: Any, fields: Mapping[str, Any], free: Iterable[str] = ()) -> None:
    """Every field of ``config`` in ``fields`` against its domain, every one in ``free`` for
    being a string; other fields (a config file's own) are left to the config file."""
    free = set(free)
    keys = list(config.keys())
    for key in keys:
        if key in fields:
            fields[key](config, key)
        elif key in free:
            check_text(config, key)


# --- domains shared by several jobs ----------------------------------------------------------

MAX_TORQUE = 100.0  # [N m]; the elbow's limit is 12 N m
# The perturbation half-widths (brachx.robot.perturb.Ranges): masses x (1 - r) stay > 0,
# links change by at most 15 cm (of about 30 cm), start angles by at most 90 deg.
PERTURBATION_FIELDS = {
    "mass_range": Real(lo=0, hi=1, hi_open=True),
    "length_range": Real(lo=0, hi=0.15),
    "angle_range_deg": Real(lo=0, hi=90),
}
# PD gains of Eq. (7) [N m / rad, N m s / rad]; the torque is clipped far below what the
# bounds allow, larger gains only make the servo loop stiff.
PD_FIELDS = {"kp": Real(lo=0, hi=10_000), "kd": Real(lo=0, hi=1_000)}
