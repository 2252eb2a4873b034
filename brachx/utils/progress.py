"""Progress of a long job over its units of work (cells, rounds, chunks, sweep runs).

On a terminal, a tqdm bar on stderr with the unit, the count and the estimated time left.
Elsewhere (a log file, CI, a pipe) the bar stays quiet and each completed unit prints one
line on stdout instead: ``eval: cell 2/10 done (pd 0.5x) | 1 min 12 s elapsed, ~4 min 48 s
left``.  A resumed job starts the count at the units it already has (``initial``), and the
estimate of the time left uses only the units run in this process.

tqdm is used for the bar rather than a hand-written one; the per-unit lines are ours
because tqdm prints nothing useful without a terminal.
"""

from __future__ import annotations

import sys
import time
from typing import IO


def fmt_seconds(s: float) -> str:
    """``3 h 05 min``, ``4 min 48 s`` or ``12 s``."""
    s = max(0.0, float(s))
    if s >= 3600:
        return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"
    if s >= 60:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{s:.0f} s"


class Progress:
    """Count ``total`` units of work named ``unit`` for job ``desc``.

    ``enabled``: None shows the bar only on a terminal; False prints nothing at all (not
    even the per-unit lines).  Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        total: int,
        unit: str,
        desc: str,
        initial: int = 0,
        enabled: bool | None = None,
        stream: IO[str] | None = None,
    ) -> None:
        self.total, self.unit, self.desc = int(total), unit, desc
        self.done = int(initial)
        self._start_done = self.done
        self._t0 = time.perf_counter()
        self._quiet = enabled is False
        err = stream or sys.stderr
        self._tty = not self._quiet and bool(getattr(err, "isatty", lambda: False)())
        self._bar = None
        if self._tty:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total, initial=self.done, unit=unit, desc=desc, file=err, leave=True
            )

    def left_s(self) -> float | None:
        """Estimated seconds left from this process's units (None before the first)."""
        ran = self.done - self._start_done
        if ran <= 0:
            return None
        return (time.perf_counter() - self._t0) / ran * (self.total - self.done)

    def update(self, note: str = "", n: int = 1) -> None:
        """``n`` more units done; ``note`` says which (the cell, the round's loss...)."""
        self.done += n
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(n)
        elif not self._quiet:
            left = self.left_s()
            eta = f", ~{fmt_seconds(left)} left" if left is not None and left > 0 else ""
            what = f" ({note})" if note else ""
            elapsed = fmt_seconds(time.perf_counter() - self._t0)
            print(
                f"{self.desc}: {self.unit} {self.done}/{self.total} done{what}"
                f" | {elapsed} elapsed{eta}",
                flush=True,
            )

    def write(self, line: str) -> None:
        """Print ``line`` without breaking the bar."""
        if self._bar is not None:
            self._bar.write(line)
        else:
            print(line, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Stages:
    """Progress of a job whose stages are known only as each starts (a plan request's later
    stages and retries, sized by what the stage before left unconverged): :meth:`stage`
    closes the stage before and opens a :class:`Progress` of its own, ``desc: label``.
    Use as a context manager, or call :meth:`close`."""

    def __init__(
        self, unit: str, desc: str, enabled: bool | None = None, stream: IO[str] | None = None
    ) -> None:
        self.unit, self.desc, self._enabled, self._stream = unit, desc, enabled, stream
        self._bar: Progress | None = None

    def stage(self, label: str, total: int):
        """Open stage ``label`` of ``total`` units; returns the callable that counts ``n``
        more of them done."""
        self.close()
        desc = f"{self.desc}: {label}" if label else self.desc
        bar = Progress(total, self.unit, desc, enabled=self._enabled, stream=self._stream)
        self._bar = bar
        return lambda n=1: bar.update("", n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Stages:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
