"""Dispatch ``python -m brachx.bench <name> [args]`` to ``brachx.bench.<name>.main``."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import brachx.bench


def _available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(brachx.bench.__path__) if m.name[0] != "_")


def main(argv: list[str]) -> int:
    names = _available()
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: python -m brachx.bench {{{','.join(names)}}} [options]")
        return 0 if argv else 2
    if argv[0] not in names:
        print(f"unknown benchmark {argv[0]!r}; choose one of {names}", file=sys.stderr)
        return 2
    return int(importlib.import_module(f"brachx.bench.{argv[0]}").main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
