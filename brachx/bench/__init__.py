"""Benchmarks that print their numbers: ``python -m brachx.bench <name> [options]``.

Each benchmark is a module ``brachx.bench.<name>`` with ``main(argv) -> int``.
Timings live here, never in unit tests.
"""
